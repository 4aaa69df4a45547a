//! Mechanics: the extraction effort of every object, the *wrench space stiction manifold*
//! of the seed paper, as the second-order cone programs of MECHANICS.md, solved by an
//! interior-point method specialised to them where it applies, and by clarabel elsewhere.
//!
//! Along a unit direction d, the effort is the largest λ for which every body of the model
//! can still be in static equilibrium under gravity, its contact forces (each in its exact
//! Coulomb cone) and, on the target, the pull λd:
//!
//! ```text
//! max λ  s.t.  Σ_k G_ik f_k + [i = T] λ w_d = (0, 0, m_i g, 0, 0, 0)   for every body i
//!              ‖(β_k1, β_k2)‖ ≤ μ_k a_k                                for every contact k
//!              0 ≤ λ ≤ cap
//! ```
//!
//! with f_k = a_k n_k + β_k1 t_k1 + β_k2 t_k2 acting on the body its normal points into (the
//! opposite on the other one), G_ik f = (f, (p_k − c_i) × f), and w_d = (d, (r − c_T) × d)
//! for a pull at r. The ground and bodies outside the model are fixed. λ = cap means "not
//! extractable this way within the cap". The solver may choose any admissible contact
//! forces, so the effort is an upper bound on the breakaway force.
//!
//! - [`socp`]: the problem, built once per object and re-aimed by its λ column;
//! - `ipm`: the structured solver (block-diagonal cone Hessian, dense Schur complement on
//!   the equilibrium rows) for neighbourhoods of up to 24 bodies;
//! - [`manifold`]: sampled on a Fibonacci sphere, its minimum refined along the duals;
//! - [`paper`]: the seed paper's model, and its closed-form support function;
//! - [`assess`]: mass intervals, wrist torque, end-effector limits, the ranking.
//!
//! A pile that cannot stand as modelled (noisy geometry, a missed contact) is solved with a
//! costly slack on every equilibrium row, and every effort says it was relaxed.

use clarabel::solver::SolverStatus;

pub mod assess;
mod ipm;
pub mod manifold;
pub mod paper;
pub mod polytope;
pub mod socp;

pub use assess::{
    Assessment, Limits, Local, MassIntervals, MechanicsParams, ModelKind, Solver, assess, rank,
};
pub use manifold::{Manifold, Method, Sample, SearchParams};
pub use socp::{Hit, Problem, Rows, SLACK_COST};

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
    /// The most the normal force can be, N (`None`: unbounded). The `paper` model bounds a
    /// load by the weight it carries.
    pub max_normal_n: Option<f64>,
}

/// Bodies and their contacts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Model {
    /// The bodies.
    pub bodies: Vec<Body>,
    /// Their contact points.
    pub contacts: Vec<Contact>,
}

impl Model {
    /// The part of the model within `hops` contacts of body `target`: those bodies keep
    /// their equilibrium; every body farther away is replaced by what it does to them. One
    /// that holds a kept body up (the contact normal into the kept body points up) becomes a
    /// fixed support; one that rests or leans on kept bodies presses on them with at most
    /// the weight it carries ([`paper::carried_weights`]), shared over its contact points
    /// with them (a fixed body there would clamp them with unbounded force), and with no
    /// friction to speak of ([`RIDE_ALONG_MU`]): whether it is held where it is, or would
    /// ride along with what it rests on, is decided beyond the neighbourhood, and fixed there
    /// it would hold the kept body back as nothing loose on it can. Contacts between far
    /// bodies are dropped. Returns the smaller model, the target's index in it, and each of
    /// its bodies' index in `self`.
    pub fn neighbourhood(&self, target: usize, hops: usize) -> (Model, usize, Vec<usize>) {
        let nb = self.bodies.len();
        let mut depth = vec![usize::MAX; nb];
        depth[target.min(nb.saturating_sub(1))] = 0;
        for round in 0..hops {
            for c in &self.contacts {
                if let Other::Body(j) = c.b
                    && c.a < nb
                    && j < nb
                {
                    if depth[c.a] == round && depth[j] > round + 1 {
                        depth[j] = round + 1;
                    }
                    if depth[j] == round && depth[c.a] > round + 1 {
                        depth[c.a] = round + 1;
                    }
                }
            }
        }
        let kept: Vec<usize> = (0..nb).filter(|&i| depth[i] != usize::MAX).collect();
        let carried = paper::carried_weights(self);
        // Contact points of each far body with kept ones.
        let mut boundary_points = vec![0usize; nb];
        for c in &self.contacts {
            if let Other::Body(j) = c.b
                && c.a < nb
                && j < nb
                && (depth[c.a] == usize::MAX) != (depth[j] == usize::MAX)
            {
                boundary_points[if depth[j] == usize::MAX { j } else { c.a }] += 1;
            }
        }
        // A far body `far` touching a kept one at `c` (normal `n` into the kept one).
        let boundary = |c: &Contact, a: usize, far: usize, normal: [f64; 3]| {
            let presses = normal[2] < SUPPORT_NORMAL_Z;
            Contact {
                a,
                b: Other::Fixed,
                normal,
                max_normal_n: presses.then(|| carried[far] / boundary_points[far].max(1) as f64),
                mu: if presses {
                    RIDE_ALONG_MU.min(c.mu)
                } else {
                    c.mu
                },
                ..*c
            }
        };
        let mut new_index = vec![usize::MAX; nb];
        for (k, &i) in kept.iter().enumerate() {
            new_index[i] = k;
        }
        let mut contacts = Vec::new();
        for c in &self.contacts {
            let a = new_index.get(c.a).copied().unwrap_or(usize::MAX);
            let b = match c.b {
                Other::Fixed => None,
                Other::Body(j) => Some(new_index.get(j).copied().unwrap_or(usize::MAX)),
            };
            match (a != usize::MAX, b) {
                (true, None) => contacts.push(Contact { a, ..*c }),
                (true, Some(b)) if b != usize::MAX => contacts.push(Contact {
                    a,
                    b: Other::Body(b),
                    ..*c
                }),
                (true, Some(_)) => {
                    let Other::Body(far) = c.b else { continue };
                    contacts.push(boundary(c, a, far, c.normal));
                }
                // The same contact seen from the kept body.
                (false, Some(b)) if b != usize::MAX => {
                    contacts.push(boundary(c, b, c.a, c.normal.map(|v| -v)))
                }
                _ => {}
            }
        }
        let bodies = kept.iter().map(|&i| self.bodies[i]).collect();
        (
            Model { bodies, contacts },
            new_index.get(target).copied().unwrap_or(0),
            kept,
        )
    }

    /// The model with body `held` held in place by something unseen: it is no longer a
    /// body (every body after it moves down one index), and each of its contacts with
    /// another body becomes that body's contact with something fixed. As a far body in
    /// [`Model::neighbourhood`] does, it holds up what it supports, and presses on what it
    /// rests or leans on with at most the weight it carries, shared over those points (held
    /// fast, it would clamp them).
    pub fn holding(&self, held: usize) -> Model {
        let index = |j: usize| if j > held { j - 1 } else { j };
        // Whether contact `c` is the held body resting or leaning on another one.
        let presses = |c: &Contact| {
            let into_other = match c.b {
                Other::Body(j) if j == held => c.normal[2],
                Other::Body(_) if c.a == held => -c.normal[2],
                _ => return false,
            };
            into_other < SUPPORT_NORMAL_Z
        };
        let carried = paper::carried_weights(self)
            .get(held)
            .copied()
            .unwrap_or(0.0);
        let share = carried / self.contacts.iter().filter(|c| presses(c)).count().max(1) as f64;
        // A contact of the held body, as the other body `a`'s with something fixed.
        let fixed = |c: &Contact, a: usize, normal: [f64; 3]| Contact {
            a: index(a),
            b: Other::Fixed,
            normal,
            max_normal_n: if presses(c) {
                Some(c.max_normal_n.map_or(share, |b| b.min(share)))
            } else {
                c.max_normal_n
            },
            ..*c
        };
        let contacts = (self.contacts.iter())
            .filter_map(|c| match c.b {
                Other::Body(j) if j == held => Some(fixed(c, c.a, c.normal)),
                Other::Body(j) if c.a == held => Some(fixed(c, j, c.normal.map(|v| -v))),
                _ if c.a == held => None,
                Other::Body(j) => Some(Contact {
                    a: index(c.a),
                    b: Other::Body(index(j)),
                    ..*c
                }),
                Other::Fixed => Some(Contact {
                    a: index(c.a),
                    ..*c
                }),
            })
            .collect();
        let bodies = (self.bodies.iter().enumerate())
            .filter(|&(i, _)| i != held)
            .map(|(_, b)| *b)
            .collect();
        Model { bodies, contacts }
    }
}

/// A contact whose normal into a body rises at least this steeply (its z component) holds
/// that body up: a support.
pub const SUPPORT_NORMAL_Z: f64 = 0.5;

/// The friction coefficient of a far body pressing on the neighbourhood
/// ([`Model::neighbourhood`]): its weight, but not its friction. Not zero, so that every
/// friction cone keeps an interior for the structured method; within 0.003 to 0.03 the
/// mechanics eval's figures (40 piles) move by at most 0.4 points of p90, and clarabel
/// agrees. With the full friction of the contact (before): median 5.2 %, p90 40.3 %; with
/// this: 4.6 % and 37.0 % (hops 2, `stiction-eval mechanics --piles 40`).
pub const RIDE_ALONG_MU: f64 = 0.01;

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
    /// The bodies cannot be in equilibrium even without a pull (only without relaxation).
    #[error("the pile cannot stand as modelled: {0:?}")]
    CannotStand(SolverStatus),
    /// The solver failed.
    #[error("the solver stopped with {0:?}")]
    Solver(SolverStatus),
}

/// The effort of pulling body `target` of `model` along unit `direction` at its centre of
/// mass (force and torque rows), capped at `cap_n`. Builds the problem for one direction;
/// to aim it many ways, build a [`Problem`] once.
pub fn effort(
    model: &Model,
    target: usize,
    direction: [f64; 3],
    cap_n: f64,
) -> Result<Effort, MechanicsError> {
    socp::unit(direction)?;
    let mut problem = Problem::new(model, target, Rows::ForceTorque, None, cap_n)?;
    Ok(problem.along(direction)?.effort)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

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
                max_normal_n: None,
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

    /// Body 0: a 5 kg box whose centre (x = 0.3) is beyond where it rests on body 1 (x
    /// within ±0.15), the 10 kg box on the ground: it cannot stand as modelled.
    fn overhanging() -> Model {
        Model {
            bodies: vec![
                Body {
                    mass_kg: 5.0,
                    centre_of_mass: [0.3, 0.0, 0.275],
                },
                Body {
                    mass_kg: 10.0,
                    centre_of_mass: [0.0, 0.0, 0.1],
                },
            ],
            contacts: [
                corners(1, Other::Fixed, 0.0, 0.0, 0.0, 0.2, 0.2),
                corners(0, Other::Body(1), 0.0, 0.0, 0.2, 0.15, 0.15),
            ]
            .concat(),
        }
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

    /// Checks that the structured method's efforts along `directions` agree with clarabel's
    /// to 2e-5, and their supporting normals to 1e-2; returns its solves by method.
    fn agree_with_clarabel(
        case: usize,
        model: &Model,
        (target, rows): (usize, Rows),
        at: Option<[f64; 3]>,
        directions: &[[f64; 3]],
    ) -> (usize, usize) {
        let mut fast = Problem::new(model, target, rows, at, 1000.0).unwrap();
        let mut slow = Problem::new(model, target, rows, at, 1000.0).unwrap();
        slow.clarabel_only();
        for &d in directions {
            let (a, b) = (fast.along(d).unwrap(), slow.along(d).unwrap());
            match (a.effort.newtons, b.effort.newtons) {
                (Some(x), Some(y)) => assert!(
                    (x - y).abs() <= 2e-5 * y.max(1.0),
                    "case {case} along {d:?}: {x} N structured, {y} N clarabel"
                ),
                (x, y) => assert_eq!(x.is_none(), y.is_none(), "case {case} along {d:?}"),
            }
            if let (Some(u), Some(v)) = (a.normal, b.normal) {
                let apart = Vector3::from(u) - Vector3::from(v);
                assert!(apart.norm() < 1e-2, "case {case} along {d:?}: {u:?} {v:?}");
            }
        }
        assert_eq!(slow.solves_by_method(), (0, 0), "case {case}");
        fast.solves_by_method()
    }

    #[test]
    fn the_structured_solver_agrees_with_clarabel_where_it_applies() {
        // The stacked boxes pulled at the centre of mass and at a grasp point, with the top
        // box's normals bounded, and a box pressed by a bounded load (as a far body's is).
        let mut bounded = stacked();
        for c in bounded.contacts.iter_mut().filter(|c| c.a == 1) {
            c.max_normal_n = Some(20.0);
        }
        // The box held down from above by a far load of at most 30 N (as a neighbourhood
        // replaces a body beyond its hops): lifting it takes its weight and that load.
        let mut pressed = single();
        pressed.contacts.push(Contact {
            a: 0,
            b: Other::Fixed,
            point: [0.0, 0.0, 0.2],
            normal: [0.0, 0.0, -1.0],
            mu: MU,
            max_normal_n: Some(30.0),
        });
        close(newtons(&pressed, 0, [0.0, 0.0, 1.0]), 10.0 * G + 30.0);
        // Just off vertical the bound binds too, and the structured method answers there
        // (straight up, where every contact is at its limit at once, it is left to clarabel).
        let near_up = manifold::fibonacci(64)[0];
        let mut p = Problem::new(&pressed, 0, Rows::ForceTorque, None, 1000.0).unwrap();
        let lift = p.along(near_up).unwrap().effort.newtons.unwrap();
        let free = newtons(&single(), 0, near_up);
        assert!(lift > free + 10.0, "{lift} N pressed, {free} N free");
        assert_eq!(p.solves_by_method(), (1, 0));
        let cases = [
            (single(), 0, None),
            (stacked(), 0, None),
            (stacked(), 1, Some([0.05, 0.0, 0.35])),
            (bounded, 0, Some([0.1, 0.1, 0.2])),
            (pressed, 0, None),
        ];
        // With force and torque rows (the pile model) and with force rows only (the paper
        // model, whose contacts' torques are not in the problem).
        for rows in [Rows::ForceTorque, Rows::Force] {
            for (case, (model, target, at)) in cases.iter().enumerate() {
                let directions = manifold::fibonacci(64);
                // Where it does not converge clarabel answers (checked all the same); that
                // is the exception.
                let (structured, fallbacks) =
                    agree_with_clarabel(case, model, (*target, rows), *at, &directions);
                assert_eq!(structured + fallbacks, 64, "case {case}, {rows:?}");
                assert!(
                    structured >= 58,
                    "case {case}, {rows:?}: {fallbacks} of 64 left to clarabel"
                );
            }
        }
    }

    #[test]
    fn relaxed_the_structured_solver_agrees_with_clarabel() {
        // A pile that cannot stand, pulled at either body, and a body nothing holds up.
        let floating = Model {
            bodies: single().bodies,
            contacts: Vec::new(),
        };
        let cases = [(overhanging(), 0), (overhanging(), 1), (floating, 0)];
        for (case, (model, target)) in cases.into_iter().enumerate() {
            let mut fast = Problem::new(&model, target, Rows::ForceTorque, None, 1000.0).unwrap();
            let mut slow = Problem::new(&model, target, Rows::ForceTorque, None, 1000.0).unwrap();
            slow.clarabel_only();
            assert!(fast.relaxed() && slow.relaxed(), "case {case}");
            assert_eq!(fast.unbalanced_at_rest(), Some(0), "case {case}");
            for d in manifold::fibonacci(64) {
                let (a, b) = (fast.along(d).unwrap().effort, slow.along(d).unwrap().effort);
                match (a.newtons, b.newtons) {
                    // To a millinewton where the effort is near zero.
                    (Some(x), Some(y)) => assert!(
                        (x - y).abs() <= 1e-4 * y + 1e-3,
                        "case {case} along {d:?}: {x} N structured, {y} N clarabel"
                    ),
                    (x, y) => assert_eq!(x.is_none(), y.is_none(), "case {case} along {d:?}"),
                }
                assert!(a.relaxed && b.relaxed);
                assert!(
                    (a.slack - b.slack).abs() <= 1e-4 * b.slack.max(1.0),
                    "case {case} along {d:?}: slack {} structured, {} clarabel",
                    a.slack,
                    b.slack
                );
                assert_eq!(a.unbalanced, b.unbalanced, "case {case} along {d:?}");
            }
            let (structured, fallbacks) = fast.solves_by_method();
            assert!(
                structured >= 58,
                "case {case}: {fallbacks} of 64 left to clarabel"
            );
        }
    }

    #[test]
    fn a_frictionless_contact_is_left_to_clarabel() {
        let mut model = single();
        model.contacts[0].mu = 0.0;
        let mut p = Problem::new(&model, 0, Rows::ForceTorque, None, 1000.0).unwrap();
        p.along([0.0, 0.0, 1.0]).unwrap();
        assert_eq!(p.solves_by_method(), (0, 0));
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
                max_normal_n: None,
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

    fn params() -> MechanicsParams {
        MechanicsParams::default()
    }

    #[test]
    fn the_search_finds_the_least_effort_and_its_direction() {
        let m = single();
        let a = assess(&m, 0, &MassIntervals::exact(&m), None, &[], &params()).unwrap();
        let least = MU * 10.0 * G / (1.0 + MU * MU).sqrt();
        close(a.newtons[1].unwrap(), least);
        // At elevation atan μ, in any horizontal heading (the box's corners make it round
        // enough: every heading costs the same).
        let d = a.direction;
        let elevation = d[2].atan2((d[0] * d[0] + d[1] * d[1]).sqrt());
        assert!((elevation - MU.atan()).abs() < 0.02, "{d:?}");
        // Every sample costs at least the minimum; the Fibonacci samples come first.
        let samples = &a.manifold.samples;
        assert!(samples.len() >= params().search.samples);
        assert!(
            samples
                .iter()
                .all(|s| s.newtons.is_none_or(|n| n >= least * 0.995))
        );
        // The top box of a stack alone, and the stack's bottom, the same way.
        let st = stacked();
        let top = assess(&st, 1, &MassIntervals::exact(&st), None, &[], &params()).unwrap();
        close(
            top.newtons[1].unwrap(),
            MU * 5.0 * G / (1.0 + MU * MU).sqrt(),
        );
    }

    fn searching(method: Method) -> MechanicsParams {
        MechanicsParams {
            search: SearchParams {
                method,
                ..SearchParams::default()
            },
            ..params()
        }
    }

    #[test]
    fn both_searches_reproduce_the_analytic_minima() {
        let slide = |kg: f64| MU * kg * G / (1.0 + MU * MU).sqrt();
        let (m, st) = (single(), stacked());
        for method in [Method::Certified, Method::Refined] {
            let p = searching(method);
            let least = |m: &Model, t: usize| {
                assess(m, t, &MassIntervals::exact(m), None, &[], &p).unwrap()
            };
            // The lone box: its least directions form a circle at elevation atan μ.
            close(least(&m, 0).newtons[1].unwrap(), slide(10.0));
            // The top of the stack alone; the bottom carries the top along (the stack
            // slides as one).
            close(least(&st, 1).newtons[1].unwrap(), slide(5.0));
            close(least(&st, 0).newtons[1].unwrap(), slide(15.0));
        }
    }

    #[test]
    fn no_direction_costs_less_than_the_certified_minimum() {
        // The certificate: every effort is at least the lower bound, and the minimum found
        // is within the tolerance above it.
        let p = searching(Method::Certified);
        let tolerance = p.search.tolerance;
        let (m, st) = (single(), stacked());
        for (model, target) in [(&m, 0), (&st, 0), (&st, 1)] {
            let masses = MassIntervals::exact(model);
            let grasp = Some([0.05, 0.0, model.bodies[target].centre_of_mass[2] + 0.05]);
            for at in [None, grasp] {
                let a = assess(model, target, &masses, at, &[], &p).unwrap();
                let found = a.newtons[1].unwrap();
                let mut problem =
                    Problem::new(model, target, Rows::ForceTorque, at, 1000.0).unwrap();
                for d in manifold::fibonacci(400) {
                    let Some(e) = problem.along(d).unwrap().effort.newtons else {
                        continue;
                    };
                    assert!(
                        e >= found / (1.0 + tolerance) * (1.0 - 1e-4),
                        "body {target} at {at:?}: {e} N along {d:?} under the minimum {found} N"
                    );
                }
            }
        }
    }

    #[test]
    fn re_aiming_along_the_supporting_normal_never_climbs() {
        let m = stacked();
        let mut p = Problem::new(&m, 0, Rows::ForceTorque, None, 1000.0).unwrap();
        for d in manifold::fibonacci(40) {
            let hit = p.along(d).unwrap();
            let Some(start) = hit.effort.newtons else {
                continue;
            };
            let (found, _, _) = manifold::refine(&mut p, d, hit, 8).unwrap();
            assert!(found.newtons.unwrap() <= start * (1.0 + 1e-6), "{d:?}");
        }
    }

    #[test]
    fn mass_intervals_scale_the_effort() {
        let m = stacked();
        let masses = MassIntervals {
            low: vec![5.0, 2.5],
            expected: vec![10.0, 5.0],
            high: vec![20.0, 10.0],
        };
        let a = assess(&m, 0, &masses, None, &[[1.0, 0.0, 0.0]], &params()).unwrap();
        let [low, mid, high] = a.newtons.map(Option::unwrap);
        close(low, mid / 2.0);
        close(high, mid * 2.0);
        close(a.along[0].newtons.unwrap(), MU * 15.0 * G);
        assert!(mid <= a.along[0].newtons.unwrap());
    }

    #[test]
    fn uneven_mass_intervals_are_solved_again() {
        // Only the top box's mass is uncertain below, only the bottom one's above: no one
        // factor scales the pile, and each bound is solved (the stack slides as one, so
        // the least effort goes with its total weight).
        let m = stacked();
        let masses = MassIntervals {
            low: vec![10.0, 2.5],
            expected: vec![10.0, 5.0],
            high: vec![20.0, 5.0],
        };
        let a = assess(&m, 0, &masses, None, &[], &params()).unwrap();
        let [low, mid, high] = a.newtons.map(Option::unwrap);
        close(low, mid * 12.5 / 15.0);
        close(high, mid * 25.0 / 15.0);
    }

    #[test]
    fn an_off_centre_lift_tips_the_box_and_the_wrist_carries_the_torque() {
        // Pulled up 0.1 m off centre, the box tips about its far bottom edge (x = −0.2):
        // λ·0.3 = m g·0.2.
        let m = single();
        let r = [0.1, 0.0, 0.2];
        let mut p = Problem::new(&m, 0, Rows::ForceTorque, Some(r), 1000.0).unwrap();
        let up = p.along([0.0, 0.0, 1.0]).unwrap().effort.newtons.unwrap();
        close(up, 10.0 * G * 0.2 / 0.3);
        let a = assess(&m, 0, &MassIntervals::exact(&m), Some(r), &[], &params()).unwrap();
        let d = Vector3::from(a.direction);
        let arm = Vector3::from(r) - Vector3::new(0.0, 0.0, 0.1);
        close(a.torque_nm, a.newtons[2].unwrap() * arm.cross(&d).norm());
        assert!(a.torque_nm > 0.0);
    }

    #[test]
    fn limits_decide_feasibility_and_the_ranking() {
        let st = stacked();
        let all: Vec<Assessment> = (0..2)
            .map(|t| assess(&st, t, &MassIntervals::exact(&st), None, &[], &params()).unwrap())
            .collect();
        // The top box (about 22 N) is cheaper than the stack's bottom.
        let roomy = Limits::default();
        assert_eq!(rank(all.iter().enumerate(), &roomy), vec![1, 0]);
        // A gripper of 10 N can do neither; of 30 N only the top box.
        let weak = Limits {
            max_force_n: 10.0,
            ..roomy
        };
        assert!(all.iter().all(|a| !a.feasible(&weak)));
        let mid = Limits {
            max_force_n: 30.0,
            ..roomy
        };
        assert!(all[1].feasible(&mid) && !all[0].feasible(&mid));
        // An object only partly seen is never feasible, and ranks after one seen whole
        // even when it looks cheaper.
        let mut hidden_top = all.clone();
        hidden_top[1].partly_seen = true;
        assert!(!hidden_top[1].feasible(&roomy));
        assert_eq!(rank(hidden_top.iter().enumerate(), &roomy), vec![0, 1]);
        // Bad limits are named.
        let mut bad = params();
        bad.limits.max_force_n = 2000.0;
        assert_eq!(bad.check().unwrap_err().0, "cap_n");
        let mut bad = params();
        bad.max_hidden = 1.5;
        assert_eq!(bad.check().unwrap_err().0, "max_hidden");
        let mut bad = params();
        bad.min_seen_m2 = -0.1;
        assert_eq!(bad.check().unwrap_err().0, "min_seen_m2");
        let mut bad = params();
        bad.max_grown = f64::NAN;
        assert_eq!(bad.check().unwrap_err().0, "max_grown");
    }

    #[test]
    fn the_paper_model_bounds_loads_by_the_weight_they_carry() {
        let st = stacked();
        // The top box carries its own weight; the bottom its own and the top's.
        let w = paper::carried_weights(&st);
        close(w[1], 5.0 * G);
        close(w[0], 15.0 * G);
        let pm = paper::model(&st, 0).unwrap();
        assert_eq!(pm.bodies.len(), 1);
        assert_eq!(pm.contacts.len(), 2);
        // Sideways the paper counts the top box's weight twice (its load's friction and
        // the extra ground friction): μ(m1 + 2 m2) g.
        let mut p = Problem::new(&pm, 0, Rows::Force, None, 1000.0).unwrap();
        close(
            p.along([1.0, 0.0, 0.0]).unwrap().effort.newtons.unwrap(),
            MU * 20.0 * G,
        );
        // Straight up: its weight and the load's.
        close(
            p.along([0.0, 0.0, 1.0]).unwrap().effort.newtons.unwrap(),
            15.0 * G,
        );
    }

    #[test]
    fn the_solver_agrees_with_the_closed_form_support_function() {
        // A box under a load leaning in from the side, on the ground: force-only, one body.
        let mut st = stacked();
        st.bodies[1].centre_of_mass = [0.12, 0.05, 0.275];
        let pm = paper::model(&st, 0).unwrap();
        let mut p = Problem::new(&pm, 0, Rows::Force, None, 1000.0).unwrap();
        // Along each direction, the solver's supporting normal u certifies its effort:
        // h(u) / (u·d) equals it, and no other normal gives less.
        let normals = manifold::fibonacci(2000);
        for d in manifold::fibonacci(30) {
            let hit = p.along(d).unwrap();
            let Some(effort) = hit.effort.newtons else {
                continue;
            };
            let u = hit.normal.unwrap();
            let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
            close(paper::support(&pm, u) / dot(u, d), effort);
            let bound = normals
                .iter()
                .filter(|&&v| dot(v, d) > 1e-3)
                .map(|&v| paper::support(&pm, v) / dot(v, d))
                .fold(f64::INFINITY, f64::min);
            assert!(bound >= effort * 0.995, "{d:?}: {bound} < {effort}");
        }
        // The least effort is the least support value over unit normals: the search does
        // at least as well as the closed form sampled densely (which cannot land exactly
        // on the edge of a support's cone, where the minimum lies) ...
        let a = assess(
            &st,
            0,
            &MassIntervals::exact(&st),
            None,
            &[],
            &MechanicsParams {
                model: ModelKind::Paper,
                ..params()
            },
        )
        .unwrap();
        let found = a.newtons[1].unwrap();
        let sampled = manifold::fibonacci(20000)
            .iter()
            .map(|&u| paper::support(&pm, u))
            .fold(f64::INFINITY, f64::min);
        assert!(found <= sampled * 1.005, "{found} > {sampled}");
        // ... and where it stops, the direction is its own supporting normal (the nearest
        // point of the manifold), certified by the closed form.
        let hit = p.along(a.direction).unwrap();
        let u = hit.normal.unwrap();
        let gap: f64 = (0..3).map(|i| (u[i] - a.direction[i]).powi(2)).sum();
        assert!(gap.sqrt() < 0.01, "{u:?} vs {:?}", a.direction);
        close(
            paper::support(&pm, u) / (0..3).map(|i| u[i] * a.direction[i]).sum::<f64>(),
            found,
        );
    }

    #[test]
    fn a_neighbour_that_cannot_stand_is_held_and_presses_with_at_most_its_weight() {
        let m = overhanging();
        let exact = MassIntervals::exact(&m);
        let along = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let a = assess(&m, 1, &exact, None, &along, &params()).unwrap();
        assert!(!a.relaxed);
        assert_eq!(a.held, vec![0]);
        // Held, it presses down with up to its 5 kg weight: sideways its friction adds on
        // both faces (as the restrained box on top), and a lift carries it.
        close(a.along[0].newtons.unwrap(), MU * 15.0 * G + MU * 5.0 * G);
        close(a.along[1].newtons.unwrap(), 15.0 * G);
        // Not held, the whole neighbourhood is relaxed; the body that cannot stand is never
        // held when it is the target.
        let no_hold = MechanicsParams {
            hold_unbalanced: false,
            ..params()
        };
        let free = assess(&m, 1, &exact, None, &along, &no_hold).unwrap();
        assert!(free.relaxed && free.held.is_empty());
        let own = assess(&m, 0, &exact, None, &[], &params()).unwrap();
        assert!(own.relaxed && own.held.is_empty());
        // An object assessed with a neighbour held ranks after one with none.
        let mut clean = a.clone();
        clean.held.clear();
        clean.newtons = clean.newtons.map(|n| n.map(|n| n * 2.0));
        let both = [a.clone(), clean];
        assert_eq!(
            rank(both.iter().enumerate(), &Limits::default()),
            vec![1, 0]
        );
    }

    #[test]
    fn far_bodies_become_fixed_supports_or_loads_bounded_by_their_weight_without_friction() {
        // Three boxes stacked; the third one is two contacts away from the bottom box.
        let mut m = stacked();
        m.bodies.push(Body {
            mass_kg: 2.0,
            centre_of_mass: [0.0, 0.0, 0.4],
        });
        m.contacts
            .extend(corners(2, Other::Body(1), 0.0, 0.0, 0.35, 0.1, 0.1));
        let (one, t, kept) = m.neighbourhood(0, 1);
        assert_eq!((one.bodies.len(), t, kept), (2, 0, vec![0, 1]));
        // The third box's contacts now press on the middle one, seen from it, with at most
        // its weight.
        let fixed: Vec<&Contact> = one
            .contacts
            .iter()
            .filter(|c| c.a == 1 && c.b == Other::Fixed)
            .collect();
        assert_eq!(fixed.len(), 4);
        assert!(fixed.iter().all(|c| c.normal == [0.0, 0.0, -1.0]));
        let bound: f64 = fixed.iter().map(|c| c.max_normal_n.unwrap()).sum();
        close(bound, 2.0 * G);
        let side = [1.0, 0.0, 0.0];
        let whole = newtons(&m, 0, side);
        close(whole, MU * 17.0 * G);
        let (two, t2, _) = m.neighbourhood(0, 2);
        close(newtons(&two, t2, side), whole);
        // The top box rides along with the middle one, as in the whole pile: it adds its
        // weight, not its friction. Fixed with its friction, it held the middle box back,
        // and the bottom one was pulled out from under it at μ (17 + 2) g.
        assert!(fixed.iter().all(|c| c.mu <= RIDE_ALONG_MU));
        close(newtons(&one, t, side), whole);
    }

    /// A pile as perceived (the updates bench's pile 4 after its first removal): an 8 kg
    /// box resting on the ground and on the edge of a 1 kg slab, the slab on the ground.
    fn box_on_a_slab() -> Model {
        let contact = |a, b, point, normal: [f64; 3]| Contact {
            a,
            b,
            point,
            normal: Vector3::from(normal).normalize().into(),
            mu: MU,
            max_normal_n: None,
        };
        let (on_slab, ground) = ([0.0321, 0.0103, 0.9994], [-0.0003, -0.0003, 1.0]);
        let box_on_slab = [
            [-0.2965, -0.0234, 0.0709],
            [-0.3343, -0.0222, 0.0709],
            [-0.3305, 0.0980, 0.0693],
            [-0.2927, 0.0968, 0.0693],
        ];
        let box_on_ground = [
            [-0.3029, -0.2273, 0.0003],
            [-0.3407, -0.2261, 0.0003],
            [-0.3263, 0.2332, 0.0004],
            [-0.2885, 0.2320, 0.0004],
        ];
        let slab_on_ground = [
            [-0.1250, 0.1750, 0.0005],
            [-0.1550, 0.1950, 0.0004],
            [-0.2250, 0.1950, 0.0004],
            [-0.2350, 0.0050, 0.0004],
            [-0.2250, -0.0350, 0.0004],
            [-0.1750, -0.0250, 0.0004],
            [-0.2350, -0.0250, 0.0004],
        ];
        let contacts = box_on_slab
            .map(|p| contact(0, Other::Body(1), p, on_slab))
            .into_iter()
            .chain(box_on_ground.map(|p| contact(0, Other::Fixed, p, ground)))
            .chain(slab_on_ground.map(|p| contact(1, Other::Fixed, p, ground)))
            .collect();
        let body = |mass_kg, centre_of_mass| Body {
            mass_kg,
            centre_of_mass,
        };
        Model {
            bodies: vec![
                body(8.09, [-0.3134, 0.0209, 0.0802]),
                body(1.054, [-0.1824, 0.0805, 0.0361]),
            ],
            contacts,
        }
    }

    #[test]
    fn the_structured_solver_answers_where_its_duals_grow_large() {
        // Pushing the slab down and sideways, under the box's edge: the target's duals reach
        // 40 and the cones' 100. With an absolute dual test and one refinement, the solve
        // along the last of the 8 samples (61° down) stalled and was left to clarabel; either
        // the relative test or the refinements answer it.
        // Along the search's 8 samples and 64 more: every one by the structured method.
        let directions = [manifold::fibonacci(8), manifold::fibonacci(64)].concat();
        let solves = agree_with_clarabel(
            0,
            &box_on_a_slab(),
            (1, Rows::ForceTorque),
            None,
            &directions,
        );
        assert_eq!(solves, (72, 0));
    }
}
