//! The per-direction SOCP of MECHANICS.md, built once per object and re-aimed by changing
//! only its λ column. The structured method (`ipm`) solves it where it applies; clarabel
//! (`update_A`, presolve off, built only when first needed) where it does not, where the
//! structured method does not converge, and to tell a pile that cannot stand when the
//! structured method's relaxed solve does not ([`CANNOT_STAND`]).
//!
//! ```text
//! max λ  s.t.  Σ_k G_ik f_k + [i = T] λ w_d = (0, 0, m_i g, 0, 0, 0)   for every body i
//!              ‖(β_k1, β_k2)‖ ≤ μ_k a_k,  a_k ≤ N̄_k (if bounded)        for every contact k
//!              0 ≤ λ ≤ cap
//! ```
//!
//! w_d = (d, (r − c_T) × d) for a pull at r (r = c_T at the centre of mass); with force-only
//! rows, each body keeps only its three force rows. Variables: λ, then (a, β1, β2) per
//! contact, then (only when relaxed) a slack pair σ⁺, σ⁻ per equilibrium row.
//!
//! The duals of the target's equilibrium rows at the solution give the normal of a plane
//! supporting the set of resisted pulls at the point hit ([`Hit::normal`]): the minimum
//! search re-aims along it.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use nalgebra::{Matrix3, Vector3};

use super::ipm::{self, ContactColumns, Slack, Structured};
use super::{Effort, G, MechanicsError, Model, Other};

/// Which equilibrium rows each body keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rows {
    /// Force and torque (6 per body): the `pile` model.
    ForceTorque,
    /// Force only (3 per body): the `paper` model.
    Force,
}

impl Rows {
    fn per_body(self) -> usize {
        match self {
            Rows::ForceTorque => 6,
            Rows::Force => 3,
        }
    }
}

/// The cost of one newton (or newton-metre) of equilibrium slack against one newton of
/// effort, when a pile that cannot stand is relaxed: large, so slack is spent only where
/// the pile cannot otherwise stand, never to raise the effort.
pub const SLACK_COST: f64 = 1000.0;

/// A pile whose least slack to stand without a pull, by the structured method, is above
/// this share of its weight cannot stand. It stops within 5e-5 of the objective, whose
/// slack costs [`SLACK_COST`] per unit, so the slack it finds for a pile that stands is
/// far below; clarabel's infeasibility test decides below the threshold.
const CANNOT_STAND: f64 = 1e-4;

/// λ within this share of the cap is at the cap: the structured method stops within 5e-5
/// of the optimum.
const AT_CAP: f64 = 1e-4;

/// The solve along one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// The effort.
    pub effort: Effort,
    /// Unit normal (pointing away from the origin) of a plane that supports the set of
    /// resisted pulls where the direction leaves it; `None` at the cap (the set does not
    /// end there) or when the duals are unusable.
    pub normal: Option<[f64; 3]>,
}

/// A sparse matrix as (row, column, value) triplets.
#[derive(Debug, Clone)]
struct Triplets {
    rows: usize,
    columns: usize,
    ri: Vec<usize>,
    ci: Vec<usize>,
    vals: Vec<f64>,
}

/// One object's SOCP, ready to be solved along any direction.
pub struct Problem {
    /// clarabel, built when first needed (the structured method answers most problems).
    solver: Option<DefaultSolver<f64>>,
    /// What clarabel is built from: A (as triplets), q and the cones (b is `b`).
    pending: (Triplets, Vec<f64>, Vec<SupportedConeT<f64>>),
    /// The unscaled values of A's λ column (column 0: the target's rows, in row order).
    lambda_rows: usize,
    target_row0: usize,
    rows: Rows,
    /// Grasp point minus the target's centre of mass.
    arm: Vector3<f64>,
    cap_n: f64,
    relaxed: bool,
    /// When relaxed: the body that needs the most slack to stand without a pull.
    unbalanced_at_rest: Option<usize>,
    per_body: usize,
    bodies: usize,
    slack0: usize,
    /// The right-hand side (masses enter its z-force rows).
    b: Vec<f64>,
    /// The same problem for the structured interior-point method ([`ipm`]), when it
    /// applies (not relaxed, every μ > 0); clarabel solves where it does not converge.
    structured: Option<Structured>,
    /// Solves done by [`ipm`], and those it left to clarabel.
    fast_solves: usize,
    fallbacks: usize,
    /// Iterations of the structured solves.
    fast_iterations: usize,
}

impl std::fmt::Debug for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Problem")
            .field("bodies", &self.bodies)
            .field("rows", &self.rows)
            .field("relaxed", &self.relaxed)
            .finish_non_exhaustive()
    }
}

/// Checks the model's indices and numbers.
pub(super) fn check(model: &Model, target: usize, cap_n: f64) -> Result<(), MechanicsError> {
    let nb = model.bodies.len();
    if target >= nb {
        return Err(MechanicsError::Invalid(format!(
            "target {target} of {nb} bodies"
        )));
    }
    if !cap_n.is_finite() || cap_n <= 0.0 {
        return Err(MechanicsError::Invalid(format!("cap {cap_n} N")));
    }
    for (i, body) in model.bodies.iter().enumerate() {
        let ok = body.mass_kg.is_finite()
            && body.mass_kg >= 0.0
            && body.centre_of_mass.iter().all(|v| v.is_finite());
        if !ok {
            return Err(MechanicsError::Invalid(format!("body {i}: {body:?}")));
        }
    }
    for (k, c) in model.contacts.iter().enumerate() {
        let bad_other = matches!(c.b, Other::Body(j) if j >= nb || j == c.a);
        let n = Vector3::from(c.normal);
        let unit = (n.norm() - 1.0).abs() < 1e-6;
        let point_ok = c.point.iter().all(|v| v.is_finite());
        let bound_ok = c.max_normal_n.is_none_or(|v| v >= 0.0);
        if c.a >= nb || bad_other || !unit || !point_ok || !bound_ok || c.mu.is_nan() || c.mu < 0.0
        {
            return Err(MechanicsError::Invalid(format!("contact {k}: {c:?}")));
        }
    }
    Ok(())
}

/// Checks a direction is a unit vector.
pub(super) fn unit(direction: [f64; 3]) -> Result<Vector3<f64>, MechanicsError> {
    let d = Vector3::from(direction);
    if (d.norm() - 1.0).abs() >= 1e-6 || d.iter().any(|v| !v.is_finite()) {
        return Err(MechanicsError::Invalid(format!(
            "direction {direction:?} is not a unit vector"
        )));
    }
    Ok(d)
}

/// Two unit tangents completing unit `n` to an orthonormal frame.
pub(crate) fn tangents(n: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let t1 = n.cross(&helper).normalize();
    (t1, n.cross(&t1))
}

/// The equilibrium rows of `model` as MECHANICS.md writes them: every body's force (and,
/// with [`Rows::ForceTorque`], torque) rows, as (row, column, value) entries of the contact
/// forces' columns (contact k's (a, β1, β2) are columns 1 + 3k, 2 + 3k, 3 + 3k: column 0 is
/// left to the pull), and the right-hand side (each body's weight in its z-force row).
pub fn equilibrium_rows(model: &Model, rows: Rows) -> (Vec<(usize, usize, f64)>, Vec<f64>) {
    let per_body = rows.per_body();
    let mut entries = Vec::new();
    let mut b = Vec::with_capacity(per_body * model.bodies.len());
    for (i, body) in model.bodies.iter().enumerate() {
        let r0 = per_body * i;
        b.extend([0.0, 0.0, body.mass_kg * G]);
        if rows == Rows::ForceTorque {
            b.extend([0.0, 0.0, 0.0]);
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
            let lever = Vector3::from(c.point) - c_i;
            for (v, axis) in [n, t1, t2].iter().enumerate() {
                let f = axis * sign;
                let torque = lever.cross(&f);
                for row in 0..3 {
                    entries.push((r0 + row, 1 + 3 * k + v, f[row]));
                    if rows == Rows::ForceTorque {
                        entries.push((r0 + 3 + row, 1 + 3 * k + v, torque[row]));
                    }
                }
            }
        }
    }
    (entries, b)
}

impl Problem {
    /// Builds the problem of pulling body `target` of `model` at `at` (its centre of mass
    /// when `None`), capped at `cap_n`. A pile that cannot stand as modelled is built
    /// relaxed ([`Problem::relaxed`]).
    pub fn new(
        model: &Model,
        target: usize,
        rows: Rows,
        at: Option<[f64; 3]>,
        cap_n: f64,
    ) -> Result<Self, MechanicsError> {
        check(model, target, cap_n)?;
        if let Some(r) = at
            && r.iter().any(|v| !v.is_finite())
        {
            return Err(MechanicsError::Invalid(format!("grasp point {r:?}")));
        }
        let mut problem = Self::build(model, target, rows, at, cap_n, None)?;
        // With a zero λ column, the problem is feasible exactly when the pile stands
        // without a pull (and λ is the cap). The structured method answers when it
        // converges; clarabel tells a pile that cannot stand.
        let zero = problem.column(Vector3::zeros());
        if let Some(s) = &mut problem.structured {
            s.set_column(&zero);
            if s.solve()
                .is_ok_and(|sol| sol.lambda >= cap_n * (1.0 - AT_CAP))
            {
                return Ok(problem);
            }
        }
        // The pile cannot stand as modelled: relax it, say so, never answer silently. The
        // structured method tells a pile that needs clearly more than no slack to stand,
        // and the body that needs the most; clarabel's infeasibility test tells the rest.
        let mut relaxed = Self::build(model, target, rows, at, cap_n, Some(SLACK_COST))?;
        let weight_n: f64 = model.bodies.iter().map(|b| b.mass_kg * G).sum();
        if let Some(s) = &mut relaxed.structured {
            s.set_column(&zero);
            if let Ok(sol) = s.solve()
                && let Some(slack) = sol.slack
                && slack.total > CANNOT_STAND * weight_n.max(1.0)
            {
                relaxed.unbalanced_at_rest = Some(slack.most);
                return Ok(relaxed);
            }
        }
        match problem.solve([0.0; 3]) {
            Ok(_) => Ok(problem),
            Err(MechanicsError::CannotStand(_)) => {
                relaxed.unbalanced_at_rest = relaxed
                    .solve([0.0; 3])
                    .ok()
                    .and_then(|h| h.effort.unbalanced);
                Ok(relaxed)
            }
            Err(e) => Err(e),
        }
    }

    /// Whether the pile could not stand as modelled, so every effort is relaxed.
    pub fn relaxed(&self) -> bool {
        self.relaxed
    }

    /// When the pile could not stand as modelled: the body that needs the most slack to
    /// stand without a pull (`None` when it stands, or when the relaxed solve failed).
    pub fn unbalanced_at_rest(&self) -> Option<usize> {
        self.unbalanced_at_rest
    }

    /// Its bodies.
    pub fn bodies(&self) -> usize {
        self.bodies
    }

    /// The grasp point's offset from the target's centre of mass, m.
    pub fn arm(&self) -> [f64; 3] {
        self.arm.into()
    }

    /// Turns the structured method off, so that clarabel solves every direction (to
    /// compare them).
    pub fn clarabel_only(&mut self) {
        self.structured = None;
    }

    /// Solves by the structured method so far, and those it left to clarabel.
    pub fn solves_by_method(&self) -> (usize, usize) {
        (self.fast_solves, self.fallbacks)
    }

    /// The structured solves' iterations so far.
    pub fn structured_iterations(&self) -> usize {
        self.fast_iterations
    }
    /// The cap, N.
    pub fn cap_n(&self) -> f64 {
        self.cap_n
    }

    fn build(
        model: &Model,
        target: usize,
        rows: Rows,
        at: Option<[f64; 3]>,
        cap_n: f64,
        relax: Option<f64>,
    ) -> Result<Self, MechanicsError> {
        let per_body = rows.per_body();
        let nb = model.bodies.len();
        let nc = model.contacts.len();
        let c_t = Vector3::from(model.bodies[target].centre_of_mass);
        let arm = at.map_or(Vector3::zeros(), |r| Vector3::from(r) - c_t);
        let (mut ri, mut ci, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        // Each contact's columns in its bodies' rows, for the structured method.
        let columns: Vec<ContactColumns> = model
            .contacts
            .iter()
            .map(|c| {
                let n = Vector3::from(c.normal);
                let (t1, t2) = tangents(n);
                let arm = |i: usize| {
                    Vector3::from(c.point) - Vector3::from(model.bodies[i].centre_of_mass)
                };
                ContactColumns {
                    a: c.a,
                    basis: Matrix3::from_columns(&[n, t1, t2]),
                    arm_a: arm(c.a),
                    b: match c.b {
                        Other::Body(j) => Some((j, arm(j))),
                        Other::Fixed => None,
                    },
                    mu: c.mu,
                    bound: c.max_normal_n,
                }
            })
            .collect();
        // Equilibrium (zero cone). The λ column first: every target row, zeros kept, so
        // that re-aiming only overwrites values.
        let target_row0 = per_body * target;
        for row in 0..per_body {
            ri.push(target_row0 + row);
            ci.push(0);
            vals.push(1.0);
        }
        let (entries, rest) = equilibrium_rows(model, rows);
        for (r, column, value) in entries {
            ri.push(r);
            ci.push(column);
            vals.push(value);
        }
        b.extend(rest);
        let equilibrium = per_body * nb;
        let slack0 = 1 + 3 * nc;
        let nslack = if relax.is_some() { 2 * equilibrium } else { 0 };
        for r in 0..equilibrium.min(nslack) {
            ri.extend([r, r]);
            ci.extend([slack0 + 2 * r, slack0 + 2 * r + 1]);
            vals.extend([1.0, -1.0]);
        }
        let nx = slack0 + nslack;
        // Nonnegative cone: λ ≥ 0, cap − λ ≥ 0, every slack ≥ 0, N̄_k − a_k ≥ 0.
        let r = equilibrium;
        ri.extend([r, r + 1]);
        ci.extend([0, 0]);
        vals.extend([-1.0, 1.0]);
        b.extend([0.0, cap_n]);
        for k in 0..nslack {
            ri.push(b.len());
            ci.push(slack0 + k);
            vals.push(-1.0);
            b.push(0.0);
        }
        for (k, c) in model.contacts.iter().enumerate() {
            if let Some(bound) = c.max_normal_n {
                ri.push(b.len());
                ci.push(1 + 3 * k);
                vals.push(1.0);
                b.push(bound);
            }
        }
        let nonnegative = b.len() - equilibrium;
        let mut cones: Vec<SupportedConeT<f64>> =
            vec![ZeroConeT(equilibrium), NonnegativeConeT(nonnegative)];
        // Friction cones: s = (μ a, β1, β2) ∈ SOC(3).
        for (k, c) in model.contacts.iter().enumerate() {
            let r = b.len();
            ri.extend([r, r + 1, r + 2]);
            ci.extend([1 + 3 * k, 2 + 3 * k, 3 + 3 * k]);
            vals.extend([-c.mu, -1.0, -1.0]);
            b.extend([0.0, 0.0, 0.0]);
            cones.push(SecondOrderConeT(3));
        }
        let mut q = vec![0.0; nx];
        q[0] = -1.0;
        if let Some(cost) = relax {
            q[slack0..].fill(cost);
        }
        let structured = (nb <= ipm::MAX_BODIES && model.contacts.iter().all(|c| c.mu > 1e-6))
            .then(|| {
                Structured::new(
                    per_body,
                    nb,
                    target,
                    columns,
                    cap_n,
                    b[..equilibrium].to_vec(),
                    relax,
                )
            });
        Ok(Self {
            solver: None,
            pending: (
                Triplets {
                    rows: b.len(),
                    columns: nx,
                    ri,
                    ci,
                    vals,
                },
                q,
                cones,
            ),
            lambda_rows: per_body,
            target_row0,
            rows,
            arm,
            cap_n,
            relaxed: relax.is_some(),
            unbalanced_at_rest: None,
            per_body,
            bodies: nb,
            slack0,
            b,
            structured,
            fast_solves: 0,
            fallbacks: 0,
            fast_iterations: 0,
        })
    }

    /// The λ column for direction `d`: (d, arm × d), or d alone.
    fn column(&self, d: Vector3<f64>) -> Vec<f64> {
        let mut col: Vec<f64> = d.iter().copied().collect();
        if self.rows == Rows::ForceTorque {
            col.extend(self.arm.cross(&d).iter());
        }
        col
    }

    /// Sets every body's mass, kg (in model order), keeping everything else.
    pub fn set_masses(&mut self, masses_kg: &[f64]) -> Result<(), MechanicsError> {
        if masses_kg.len() != self.bodies || masses_kg.iter().any(|m| !m.is_finite() || *m < 0.0) {
            return Err(MechanicsError::Invalid(format!(
                "{} masses for {} bodies: {masses_kg:?}",
                masses_kg.len(),
                self.bodies
            )));
        }
        for (i, m) in masses_kg.iter().enumerate() {
            self.b[self.per_body * i + 2] = m * G;
            if let Some(s) = &mut self.structured {
                s.set_weight(i, m * G);
            }
        }
        match &mut self.solver {
            Some(solver) => solver
                .update_b(&self.b)
                .map_err(|e| MechanicsError::Invalid(format!("mass update: {e}"))),
            None => Ok(()),
        }
    }

    /// clarabel's solver of this problem, built the first time.
    fn clarabel(&mut self) -> Result<&mut DefaultSolver<f64>, MechanicsError> {
        if self.solver.is_none() {
            let (t, q, cones) = &self.pending;
            // Sorting the triplets into columns is most of building the problem, and most
            // objects never need clarabel.
            let a = CscMatrix::new_from_triplets(
                t.rows,
                t.columns,
                t.ri.clone(),
                t.ci.clone(),
                t.vals.clone(),
            );
            let a = &a;
            let p = CscMatrix::zeros((q.len(), q.len()));
            let settings = DefaultSettings {
                verbose: false,
                presolve_enable: false,
                input_sparse_dropzeros: false,
                // Iterative refinement of every KKT solve doubles the time of these small
                // problems and changes nothing measured: over the 20-pile mechanics eval
                // every effort agrees to the digits printed (`stiction-eval mechanics`,
                // both ways).
                iterative_refinement_enable: false,
                ..DefaultSettings::default()
            };
            let solver = DefaultSolver::new(&p, q, a, &self.b, cones, settings)
                .map_err(|e| MechanicsError::Invalid(format!("{e:?}")))?;
            self.solver = Some(solver);
        }
        Ok(self.solver.as_mut().expect("built above"))
    }

    /// The effort along unit direction `direction`.
    pub fn along(&mut self, direction: [f64; 3]) -> Result<Hit, MechanicsError> {
        let d = unit(direction)?;
        let col = self.column(d);
        if let Some(s) = &mut self.structured {
            s.set_column(&col);
            match s.solve() {
                Ok(sol) => {
                    self.fast_solves += 1;
                    self.fast_iterations += sol.iterations;
                    let effort = Effort {
                        newtons: None,
                        relaxed: self.relaxed,
                        slack: sol.slack.map_or(0.0, |s| s.total),
                        unbalanced: sol.slack.map(|s| s.most),
                    };
                    return Ok(self.hit(d, sol.lambda, &sol.target_duals, effort));
                }
                Err(_) => self.fallbacks += 1,
            }
        }
        self.solve(d.into())
    }

    /// The solve's outcome from λ and the target rows' duals.
    fn hit(&self, d: Vector3<f64>, lambda: f64, z: &[f64], mut effort: Effort) -> Hit {
        let at_cap = lambda >= self.cap_n * (1.0 - AT_CAP);
        effort.newtons = (!at_cap).then_some(lambda.max(0.0));
        // The supporting normal: ∂(λ column)/∂d transposed times the target rows' duals.
        let mut u = Vector3::new(z[0], z[1], z[2]);
        if self.rows == Rows::ForceTorque {
            // ∂(arm × d)/∂d = [arm]×, so its transpose adds −arm × z_τ.
            u -= self.arm.cross(&Vector3::new(z[3], z[4], z[5]));
        }
        // The duals enter as Aᵀz = −q at an interior λ, so u·d = 1 there.
        let usable = u.iter().all(|v| v.is_finite()) && u.dot(&d) > 0.0;
        let normal = (usable && !at_cap).then(|| u.normalize().into());
        Hit { effort, normal }
    }

    fn solve(&mut self, direction: [f64; 3]) -> Result<Hit, MechanicsError> {
        let d = Vector3::from(direction);
        let col = self.column(d);
        let index: Vec<usize> = (0..self.lambda_rows).collect();
        let solver = self.clarabel()?;
        solver
            .update_A(&std::iter::zip(&index, &col))
            .map_err(|e| MechanicsError::Invalid(format!("direction update: {e}")))?;
        solver.solve();
        let status = solver.solution.status;
        match status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible
                if !self.relaxed =>
            {
                return Err(MechanicsError::CannotStand(status));
            }
            status => return Err(MechanicsError::Solver(status)),
        }
        let solution = &self.solver.as_ref().expect("solved above").solution;
        let x = &solution.x;
        let lambda = x[0];
        let slack = Slack::of(&x[self.slack0..], self.per_body);
        let effort = Effort {
            newtons: None,
            relaxed: self.relaxed,
            slack: slack.map_or(0.0, |s| s.total),
            unbalanced: slack.map(|s| s.most),
        };
        let z = &solution.z[self.target_row0..self.target_row0 + self.lambda_rows];
        Ok(self.hit(d, lambda, z, effort))
    }
}
