//! Mechanics: the extraction effort of an object along a direction, as the second-order
//! cone program of MECHANICS.md (`pile` model, force and torque rows), solved by clarabel.
//!
//! Along a unit direction d, the effort is the largest λ for which every body of the model
//! can still be in static equilibrium under gravity, its contact forces (each in its exact
//! Coulomb cone) and, on the target, the force λd at its centre of mass:
//!
//! ```text
//! max λ  s.t.  Σ_k G_ik f_k + [i = T] λ (d, 0) = (0, 0, m_i g, 0, 0, 0)   for every body i
//!              ‖(β_k1, β_k2)‖ ≤ μ_k a_k                                  for every contact k
//!              0 ≤ λ ≤ cap
//! ```
//!
//! with f_k = a_k n_k + β_k1 t_k1 + β_k2 t_k2 acting on the body its normal points into (the
//! opposite on the other one), and G_ik f = (f, (p_k − c_i) × f). The ground and bodies
//! outside the model are fixed. λ = cap means "not extractable this way within the cap".
//!
//! A pile that cannot stand as modelled (noisy geometry, a missed contact) is solved again
//! with a costly slack on every equilibrium row, and the effort says it was relaxed.
//!
//! Not built yet (issue 5): the `paper` model, the minimum over directions (Fibonacci
//! sphere and refinement), grasp points and wrist torque, mass intervals.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use nalgebra::Vector3;

/// Gravity, m/s².
pub const G: f64 = 9.81;

/// A rigid body of the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass, world frame (z up), m.
    pub centre_of_mass: [f64; 3],
}

/// What a contact point joins body `a` to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Other {
    /// Another body of the model, by index.
    Body(usize),
    /// Something fixed: the ground, or a body outside the model.
    Fixed,
}

/// One contact point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// The body the normal points into.
    pub a: usize,
    /// What it touches.
    pub b: Other,
    /// The point, world frame, m.
    pub point: [f64; 3],
    /// Unit normal, into `a`.
    pub normal: [f64; 3],
    /// Friction coefficient.
    pub mu: f64,
}

/// Bodies and their contacts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Model {
    /// The bodies.
    pub bodies: Vec<Body>,
    /// Their contact points.
    pub contacts: Vec<Contact>,
}

/// The effort along one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effort {
    /// The largest force the pile resists along the direction, N; `None` when it resists
    /// even the cap.
    pub newtons: Option<f64>,
    /// Whether the pile could not stand as modelled and was relaxed: its equilibrium was
    /// allowed `slack` of imbalance. A relaxed effort is an estimate to flag, not to trust.
    pub relaxed: bool,
    /// The imbalance allowed, summed over the equilibrium rows, N and N·m (0 unless relaxed).
    pub slack: f64,
    /// The body that needed the most of it (`None` unless relaxed).
    pub unbalanced: Option<usize>,
}

/// Why an effort could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MechanicsError {
    /// A body or contact index, a direction or a value is unusable.
    #[error("invalid model: {0}")]
    Invalid(String),
    /// The bodies cannot be in equilibrium even without a pull, and relaxing failed too.
    #[error("the pile cannot stand as modelled, even relaxed: {0:?}")]
    CannotStand(SolverStatus),
    /// The solver failed.
    #[error("the solver stopped with {0:?}")]
    Solver(SolverStatus),
}

/// Two unit tangents completing `n` to an orthonormal frame.
fn tangents(n: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = n.cross(&helper).normalize();
    (t1, n.cross(&t1))
}

/// The effort of pulling body `target` of `model` along unit `direction` at its centre of
/// mass, capped at `cap_n`.
pub fn effort(
    model: &Model,
    target: usize,
    direction: [f64; 3],
    cap_n: f64,
) -> Result<Effort, MechanicsError> {
    let nb = model.bodies.len();
    if target >= nb {
        return Err(MechanicsError::Invalid(format!(
            "target {target} of {nb} bodies"
        )));
    }
    let d = Vector3::from(direction);
    if (d.norm() - 1.0).abs() >= 1e-6 || d.iter().any(|v| v.is_nan()) {
        return Err(MechanicsError::Invalid(format!(
            "direction {direction:?} is not a unit vector"
        )));
    }
    if !cap_n.is_finite() || cap_n <= 0.0 {
        return Err(MechanicsError::Invalid(format!("cap {cap_n} N")));
    }
    for (k, c) in model.contacts.iter().enumerate() {
        let bad_other = matches!(c.b, Other::Body(j) if j >= nb || j == c.a);
        let n = Vector3::from(c.normal);
        let unit = (n.norm() - 1.0).abs() < 1e-6;
        let point_ok = c.point.iter().all(|v| v.is_finite());
        if c.a >= nb || bad_other || !unit || !point_ok || c.mu.is_nan() || c.mu < 0.0 {
            return Err(MechanicsError::Invalid(format!("contact {k}: {c:?}")));
        }
    }
    match solve(model, target, d, cap_n, None)? {
        Some(effort) => Ok(effort),
        // The pile cannot stand as modelled: relax it, say so, never answer silently.
        None => solve(model, target, d, cap_n, Some(SLACK_COST))?
            .ok_or(MechanicsError::CannotStand(SolverStatus::PrimalInfeasible)),
    }
}

/// The cost of one newton (or newton-metre) of equilibrium slack against one newton of
/// effort, when a pile that cannot stand is relaxed: large, so slack is spent only where
/// the pile cannot otherwise stand, never to raise the effort.
pub const SLACK_COST: f64 = 1000.0;

/// Builds and solves the SOCP; with `relax`, every equilibrium row gets a slack of that
/// cost. `Ok(None)` when it is infeasible (only without `relax`).
fn solve(
    model: &Model,
    target: usize,
    d: Vector3<f64>,
    cap_n: f64,
    relax: Option<f64>,
) -> Result<Option<Effort>, MechanicsError> {
    let nb = model.bodies.len();
    // Variables: λ, then (a, β1, β2) per contact.
    let nc = model.contacts.len();
    let nx = 1 + 3 * nc;
    let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    let mut b = Vec::new();
    // Equilibrium: 6 rows per body (zero cone).
    for (i, body) in model.bodies.iter().enumerate() {
        let r0 = 6 * i;
        b.extend([0.0, 0.0, body.mass_kg * G, 0.0, 0.0, 0.0]);
        if i == target {
            for (k, dk) in d.iter().enumerate() {
                rows.push(r0 + k);
                cols.push(0);
                vals.push(*dk);
            }
        }
        let c_i = Vector3::from(body.centre_of_mass);
        for (k, c) in model.contacts.iter().enumerate() {
            let sign = if c.a == i {
                1.0
            } else if c.b == Other::Body(i) {
                -1.0
            } else {
                continue;
            };
            let n = Vector3::from(c.normal);
            let (t1, t2) = tangents(n);
            let arm = Vector3::from(c.point) - c_i;
            for (v, axis) in [n, t1, t2].iter().enumerate() {
                let f = axis * sign;
                let torque = arm.cross(&f);
                for row in 0..3 {
                    rows.push(r0 + row);
                    cols.push(1 + 3 * k + v);
                    vals.push(f[row]);
                    rows.push(r0 + 3 + row);
                    cols.push(1 + 3 * k + v);
                    vals.push(torque[row]);
                }
            }
        }
    }
    let equilibrium_rows = 6 * nb;
    // Slack: σ⁺ − σ⁻ on every equilibrium row, both ≥ 0, after the contact variables.
    let slack0 = nx;
    let nslack = if relax.is_some() {
        2 * equilibrium_rows
    } else {
        0
    };
    for r in 0..nslack / 2 {
        rows.extend([r, r]);
        cols.extend([slack0 + 2 * r, slack0 + 2 * r + 1]);
        vals.extend([1.0, -1.0]);
    }
    let nx = nx + nslack;
    // 0 ≤ λ ≤ cap (nonnegative cone): s = λ, s = cap − λ.
    let r = equilibrium_rows;
    rows.extend([r, r + 1]);
    cols.extend([0, 0]);
    vals.extend([-1.0, 1.0]);
    b.extend([0.0, cap_n]);
    // Friction cones: s = (μ a, β1, β2) ∈ SOC(3).
    let mut cones: Vec<SupportedConeT<f64>> =
        vec![ZeroConeT(equilibrium_rows), NonnegativeConeT(2 + nslack)];
    for k in 0..nslack {
        rows.push(equilibrium_rows + 2 + k);
        cols.push(slack0 + k);
        vals.push(-1.0);
        b.push(0.0);
    }
    let cone_rows = equilibrium_rows + 2 + nslack;
    for (k, c) in model.contacts.iter().enumerate() {
        let r = cone_rows + 3 * k;
        rows.extend([r, r + 1, r + 2]);
        cols.extend([1 + 3 * k, 2 + 3 * k, 3 + 3 * k]);
        vals.extend([-c.mu, -1.0, -1.0]);
        b.extend([0.0, 0.0, 0.0]);
        cones.push(SecondOrderConeT(3));
    }
    let m = b.len();
    let a = CscMatrix::new_from_triplets(m, nx, rows, cols, vals);
    let p = CscMatrix::zeros((nx, nx));
    let mut q = vec![0.0; nx];
    q[0] = -1.0;
    if let Some(cost) = relax {
        q[slack0..].fill(cost);
    }
    let settings = DefaultSettings {
        verbose: false,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
        .map_err(|e| MechanicsError::Invalid(format!("{e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let x = &solver.solution.x;
            let lambda = x[0];
            let slack = &x[slack0..];
            // Per body: its 6 rows × (σ⁺, σ⁻).
            let per_body: Vec<f64> = slack
                .chunks(12)
                .map(|c| c.iter().map(|v| v.max(0.0)).sum())
                .collect();
            let unbalanced = per_body
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| i);
            Ok(Some(Effort {
                newtons: (lambda < cap_n * (1.0 - 1e-6)).then_some(lambda.max(0.0)),
                slack: per_body.iter().sum(),
                relaxed: relax.is_some(),
                unbalanced,
            }))
        }
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible
            if relax.is_none() =>
        {
            Ok(None)
        }
        status => Err(MechanicsError::Solver(status)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MU: f64 = 0.5;

    /// A box of `mass` whose bottom face (half sizes hx, hy) sits at height `z0`, centred at
    /// (x, y), with a contact at each bottom corner against `other`.
    fn corners(a: usize, other: Other, x: f64, y: f64, z0: f64, hx: f64, hy: f64) -> Vec<Contact> {
        [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .map(|(sx, sy)| Contact {
                a,
                b: other,
                point: [x + sx * hx, y + sy * hy, z0],
                normal: [0.0, 0.0, 1.0],
                mu: MU,
            })
            .collect()
    }

    /// The 10 kg box (0.4 × 0.4 × 0.2 m) on the ground.
    fn single() -> Model {
        Model {
            bodies: vec![Body {
                mass_kg: 10.0,
                centre_of_mass: [0.0, 0.0, 0.1],
            }],
            contacts: corners(0, Other::Fixed, 0.0, 0.0, 0.0, 0.2, 0.2),
        }
    }

    /// With a free 5 kg box (0.3 × 0.3 × 0.15 m) on top.
    fn stacked() -> Model {
        let mut m = single();
        m.bodies.push(Body {
            mass_kg: 5.0,
            centre_of_mass: [0.0, 0.0, 0.275],
        });
        m.contacts
            .extend(corners(1, Other::Body(0), 0.0, 0.0, 0.2, 0.15, 0.15));
        m
    }

    fn newtons(m: &Model, target: usize, d: [f64; 3]) -> f64 {
        effort(m, target, d, 1000.0).unwrap().newtons.unwrap()
    }

    fn close(measured: f64, expected: f64) {
        assert!(
            (measured - expected).abs() <= 0.005 * expected,
            "{measured} N, expected {expected} N"
        );
    }

    #[test]
    fn a_box_on_the_ground_breaks_free_at_mu_m_g_sideways_and_m_g_up() {
        close(newtons(&single(), 0, [1.0, 0.0, 0.0]), MU * 10.0 * G);
        close(newtons(&single(), 0, [0.0, 0.0, 1.0]), 10.0 * G);
    }

    #[test]
    fn at_elevation_atan_mu_it_takes_mu_m_g_over_the_root_of_one_plus_mu_squared() {
        let a = MU.atan();
        let least = MU * 10.0 * G / (1.0 + MU * MU).sqrt();
        close(newtons(&single(), 0, [a.cos(), 0.0, a.sin()]), least);
        // And it is the least: a little above or below costs more.
        for e in [a - 0.2, a + 0.2] {
            assert!(newtons(&single(), 0, [e.cos(), 0.0, e.sin()]) > least * 1.005);
        }
    }

    #[test]
    fn a_free_box_on_top_adds_its_weight() {
        close(newtons(&stacked(), 0, [1.0, 0.0, 0.0]), MU * 15.0 * G);
    }

    #[test]
    fn a_top_box_held_by_a_frictionless_wall_adds_its_friction_too() {
        let mut m = stacked();
        // A wall at x = −0.15 (the top box's left face), fixed, frictionless, pushing +x.
        for (y, z) in [(-0.1, 0.22), (0.1, 0.22), (-0.1, 0.33), (0.1, 0.33)] {
            m.contacts.push(Contact {
                a: 1,
                b: Other::Fixed,
                point: [-0.15, y, z],
                normal: [1.0, 0.0, 0.0],
                mu: 0.0,
            });
        }
        // Pulled towards −x the bottom box drags the top one into the wall.
        close(
            newtons(&m, 0, [-1.0, 0.0, 0.0]),
            MU * 15.0 * G + MU * 5.0 * G,
        );
    }

    #[test]
    fn lifting_a_box_with_another_off_centre_on_it_tips_it_below_both_weights() {
        let mut m = single();
        // A 5 kg box resting across the bottom box's edge, its centre above x = 0.15.
        m.bodies.push(Body {
            mass_kg: 5.0,
            centre_of_mass: [0.15, 0.0, 0.275],
        });
        m.contacts
            .extend(corners(1, Other::Body(0), 0.1, 0.0, 0.2, 0.1, 0.15));
        let up = newtons(&m, 0, [0.0, 0.0, 1.0]);
        assert!(up < 15.0 * G * 0.995, "{up}");
        assert!(up >= 10.0 * G * 0.995, "{up}");
    }

    #[test]
    fn bad_models_are_named() {
        let m = single();
        assert!(matches!(
            effort(&m, 3, [1.0, 0.0, 0.0], 100.0),
            Err(MechanicsError::Invalid(_))
        ));
        assert!(matches!(
            effort(&m, 0, [2.0, 0.0, 0.0], 100.0),
            Err(MechanicsError::Invalid(_))
        ));
        // Nothing holds a body up: it cannot stand; relaxed, its weight is the slack.
        let floating = Model {
            bodies: m.bodies.clone(),
            contacts: Vec::new(),
        };
        let e = effort(&floating, 0, [1.0, 0.0, 0.0], 100.0).unwrap();
        assert!(e.relaxed && e.unbalanced == Some(0), "{e:?}");
        assert!((e.slack - 10.0 * G).abs() < 0.01 * 10.0 * G, "{e:?}");
        // A pile that stands is never relaxed.
        let e = effort(&m, 0, [1.0, 0.0, 0.0], 100.0).unwrap();
        assert!(
            !e.relaxed && e.slack == 0.0 && e.unbalanced.is_none(),
            "{e:?}"
        );
        // Held down beyond the cap: not extractable this way.
        assert_eq!(effort(&m, 0, [0.0, 0.0, 1.0], 50.0).unwrap().newtons, None);
    }
}
