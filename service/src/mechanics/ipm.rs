//! A primal-dual interior-point method specialised to the per-direction SOCP of
//! [`super::socp`], for the pile that stands and for the relaxed one (with a costly slack
//! pair on every equilibrium row).
//!
//! clarabel factors the whole KKT matrix sparsely at every iteration; on these small
//! problems that is most of its time. Here the structure is used instead: the cone
//! constraints touch one variable block each (λ, or one contact's (a, β1, β2)), so after the
//! Nesterov–Todd scaling their Hessian is block-diagonal with 1×1 and 3×3 blocks, and the
//! Newton system reduces to the Schur complement on the equilibrium rows, S = E H⁻¹ Eᵀ, a
//! dense matrix of 6 (or 3) rows per body, factored by Cholesky. The method is CVXOPT's
//! `coneqp` for a linear objective (Vandenberghe, *The CVXOPT linear and quadratic cone
//! program solvers*, 2010): infeasible start, Mehrotra predictor–corrector.
//!
//! ```text
//! min −λ  s.t.  E x = g                          (equilibrium, dual y)
//!               G x + s = h,  s ∈ K              (dual z ∈ K)
//! K = R₊ (λ ≥ 0) × R₊ (cap − λ ≥ 0) × R₊ per bounded normal (N̄ − a ≥ 0) × Q³ per contact
//! ```
//!
//! Relaxed, the objective is −λ + C Σ (σ⁺ + σ⁻), the equilibrium E x + σ⁺ − σ⁻ = g, and
//! every σ ≥ 0 is one more nonnegative entry of K. A slack's Hessian block is 1×1, so it only
//! adds w⁺² + w⁻² to its row's diagonal of S, which then is always positive definite.
//!
//! Where it does not converge within [`MAX_ITERATIONS`], or its Schur complement is not
//! positive definite (a body whose contacts cannot hold all its rows), it says so and the
//! caller solves with clarabel instead.
//!
//! A problem's buffers are allocated by its first solve and kept for the next (a solve
//! allocates nothing), and each elimination runs block by block over the contacts.
//!
//! A contact's columns are [I; [r]×] B on each of its bodies (B its normal and tangents, r
//! the arm from the body's centre of mass), and every product with them is taken in that
//! form: S is summed per pair of bodies in contact from M = B H⁻¹ Bᵀ and r × M (a third of
//! the products of the 6 × 3 blocks), and its Cholesky factor is computed within S's
//! envelope (a row is zero before the first body its body touches), in sums of four, with
//! the bodies in the order that keeps the envelope small (reverse Cuthill–McKee). A step
//! to the cones' boundary computes a root only for the cones that shorten it.
//!
//! S is dense, so this pays only up to [`MAX_BODIES`] bodies. On the mechanics bench, one
//! object's least effort (21–46 solves) takes 0.21–0.29 of clarabel's time with 1–3
//! bodies, and the 30-object wall at hops 2 (7–13 bodies a neighbourhood) 0.23; per solve
//! it once took 2.2 times clarabel's at 30 bodies (before S's assembly and factorisation
//! were made cheaper, and before an iteration stopped allocating).
//! Its efforts agree with clarabel's to 3e-5 (relative), and the supporting normals to 4e-3.

use nalgebra::{Matrix3, SMatrix, Vector3};

/// The most bodies a problem solved this way has (beyond, clarabel's sparse factors win).
/// With 24 (was 16) the bench's 30-object wall at hops 3, whose neighbourhoods have up to
/// 19 bodies, took 2.32 s against 2.82 s, and clarabel's answers to 2e-5.
pub const MAX_BODIES: usize = 24;
/// Iterations before giving up.
pub const MAX_ITERATIONS: usize = 40;
/// Relative tolerances: on the equilibrium and cone residuals, on the dual residual (as a
/// share of the cone duals' size, as clarabel measures it against Aᵀz: near a limit of the
/// pile they reach 100, and an absolute test stalls a digit short), and on the duality gap
/// (as a share of λ; clarabel's answers accepted as almost solved are held to 5e-5).
const PRIMAL_TOLERANCE: f64 = 1e-7;
const DUAL_TOLERANCE: f64 = 1e-6;
const GAP_TOLERANCE: f64 = 1e-5;
/// Near the solution the elimination loses digits in the duals of cones whose force went to
/// zero, and the iterates can stall and then drift; the best iterate within these looser
/// tolerances (still tighter than clarabel's almost solved) is kept, and returned if the
/// strict ones are not reached.
const LOOSE: f64 = 5.0;
/// At most this many iterative refinements of each corrector's Newton solve (without, up to
/// 9 of 64 solves did not converge), each only while the solve's residual is above
/// [`SOLVED`] of its right-hand side: early iterations need none, the last ones, where W²
/// spans many orders of magnitude, two or three. With one always, 8 of the mechanics
/// bench's 649 solves of the 30-object pile did not converge and were left to clarabel;
/// with these, none.
const REFINEMENTS: usize = 3;
const SOLVED: f64 = 1e-12;
/// The share of the way to the cone's boundary each step goes (0.995 and 0.999 took more
/// iterations on the bench's objects).
const STEP_FRACTION: f64 = 0.99;

/// a · b, in four independent sums (a single running sum makes every product wait for the
/// one before).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// One contact: its columns in the rows of the body its normal points into (`a`) and of the
/// other body (`b`, when it is in the model).
#[derive(Debug, Clone)]
pub struct ContactColumns {
    pub a: usize,
    /// The force's directions, world frame: the normal and the two tangents, as columns.
    /// A contact force x (a, β1, β2) is f = basis · x on body `a`.
    pub basis: Matrix3<f64>,
    /// From body `a`'s centre of mass to the point: f's torque on `a` is arm_a × f.
    pub arm_a: Vector3<f64>,
    /// The other body and the arm from its centre of mass: it takes −f, and −arm_b × f.
    pub b: Option<(usize, Vector3<f64>)>,
    pub mu: f64,
    pub bound: Option<f64>,
}

/// The solution along one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    pub lambda: f64,
    /// The duals of the target's equilibrium rows (the first `per` used).
    pub target_duals: [f64; 6],
    pub iterations: usize,
    /// When relaxed: the slack spent, N and N·m, and the body that needed the most.
    pub slack: Option<Slack>,
}

/// The equilibrium slack of a relaxed solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slack {
    /// Σ (σ⁺ + σ⁻) over every row.
    pub total: f64,
    /// The body whose rows spent the most.
    pub most: usize,
}

impl Slack {
    /// The slack of `pairs`, (σ⁺, σ⁻) per equilibrium row in row order, `per` rows a body
    /// (negative values count as none); `None` without slack variables.
    pub fn of(pairs: &[f64], per: usize) -> Option<Self> {
        let per_body = pairs
            .chunks(2 * per)
            .map(|c| c.iter().map(|v| v.max(0.0)).sum::<f64>());
        let (mut total, mut most) = (0.0, None);
        for (i, v) in per_body.enumerate() {
            total += v;
            // The last of equals.
            if most.is_none_or(|(_, m)| v >= m) {
                most = Some((i, v));
            }
        }
        most.map(|(most, _)| Self { total, most })
    }
}

/// Why there is no solution here (the caller solves with clarabel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// The Schur complement is not positive definite.
    Singular,
    /// No convergence within [`MAX_ITERATIONS`].
    NotConverged,
}

/// A vector of the cone's space: λ's two bounds, the bounded normals, the friction cones.
#[derive(Debug, Clone, Default)]
struct Cone {
    l: [f64; 2],
    b: Vec<f64>,
    q: Vec<Vector3<f64>>,
}

impl Cone {
    fn zeros(nb: usize, nq: usize) -> Self {
        Self {
            l: [0.0; 2],
            b: vec![0.0; nb],
            q: vec![Vector3::zeros(); nq],
        }
    }

    fn dot(&self, o: &Cone) -> f64 {
        self.l[0] * o.l[0]
            + self.l[1] * o.l[1]
            + self.b.iter().zip(&o.b).map(|(a, b)| a * b).sum::<f64>()
            + self.q.iter().zip(&o.q).map(|(a, b)| a.dot(b)).sum::<f64>()
    }

    fn norm(&self) -> f64 {
        self.dot(self).sqrt()
    }

    fn copy_from(&mut self, o: &Cone) {
        self.l = o.l;
        self.b.copy_from_slice(&o.b);
        self.q.copy_from_slice(&o.q);
    }

    fn scale(&mut self, t: f64) {
        self.l[0] *= t;
        self.l[1] *= t;
        self.b.iter_mut().for_each(|v| *v *= t);
        self.q.iter_mut().for_each(|v| *v *= t);
    }

    fn axpy(&mut self, alpha: f64, o: &Cone) {
        self.l[0] += alpha * o.l[0];
        self.l[1] += alpha * o.l[1];
        for (a, b) in self.b.iter_mut().zip(&o.b) {
            *a += alpha * b;
        }
        for (a, b) in self.q.iter_mut().zip(&o.q) {
            *a += alpha * b;
        }
    }

    /// self += alpha · (x ∘ y), the Jordan product.
    fn add_product(&mut self, alpha: f64, x: &Cone, y: &Cone) {
        self.l[0] += alpha * x.l[0] * y.l[0];
        self.l[1] += alpha * x.l[1] * y.l[1];
        for ((o, a), b) in self.b.iter_mut().zip(&x.b).zip(&y.b) {
            *o += alpha * a * b;
        }
        for ((o, x), y) in self.q.iter_mut().zip(&x.q).zip(&y.q) {
            *o += alpha
                * Vector3::new(
                    x.dot(y),
                    x[0] * y[1] + y[0] * x[1],
                    x[0] * y[2] + y[0] * x[2],
                );
        }
    }

    /// out = u with self ∘ u = d (self in the cone's interior).
    fn divide_into(&self, d: &Cone, out: &mut Cone) {
        out.l = [d.l[0] / self.l[0], d.l[1] / self.l[1]];
        for ((o, a), b) in out.b.iter_mut().zip(&self.b).zip(&d.b) {
            *o = b / a;
        }
        for ((o, l), d) in out.q.iter_mut().zip(&self.q).zip(&d.q) {
            let det = l[0] * l[0] - l[1] * l[1] - l[2] * l[2];
            let l1d1 = l[1] * d[1] + l[2] * d[2];
            let u0 = (l[0] * d[0] - l1d1) / det;
            // u1 = (d1 − u0 λ1) / λ0
            *o = Vector3::new(u0, (d[1] - u0 * l[1]) / l[0], (d[2] - u0 * l[2]) / l[0]);
        }
    }

    /// The identity element times `t`, added.
    fn add_identity(&mut self, t: f64) {
        self.l[0] += t;
        self.l[1] += t;
        for v in &mut self.b {
            *v += t;
        }
        for v in &mut self.q {
            v[0] += t;
        }
    }

    /// How far outside the cone: the least t with self + t e in it (negative inside).
    fn outside(&self) -> f64 {
        let mut t = -self.l[0].min(self.l[1]);
        for &v in &self.b {
            t = t.max(-v);
        }
        for v in &self.q {
            t = t.max((v[1] * v[1] + v[2] * v[2]).sqrt() - v[0]);
        }
        t
    }

    /// The largest step α in [0, `most`] that keeps self + α d in the cone.
    fn step(&self, d: &Cone, most: f64) -> f64 {
        let mut alpha = most;
        let mut linear = |x: f64, dx: f64| {
            if dx < 0.0 {
                alpha = alpha.min(-x / dx);
            }
        };
        linear(self.l[0], d.l[0]);
        linear(self.l[1], d.l[1]);
        for (&x, &dx) in self.b.iter().zip(&d.b) {
            linear(x, dx);
        }
        for (x, dx) in self.q.iter().zip(&d.q) {
            // Still inside at the step so far (the cone is convex, x inside it): this cone
            // does not shorten it. Most do not, and the test needs no root.
            let y = x + alpha * dx;
            if y[0] >= 0.0 && y[0] * y[0] >= y[1] * y[1] + y[2] * y[2] {
                continue;
            }
            let jdot = |a: &Vector3<f64>, b: &Vector3<f64>| a[0] * b[0] - a[1] * b[1] - a[2] * b[2];
            let (qa, qb, qc) = (jdot(dx, dx), 2.0 * jdot(x, dx), jdot(x, x).max(0.0));
            // The first α > 0 where (x + α d)ᵀJ(x + α d) = qa α² + qb α + qc reaches 0.
            let root = if qa.abs() < 1e-300 {
                if qb < 0.0 { -qc / qb } else { f64::INFINITY }
            } else {
                let disc = qb * qb - 4.0 * qa * qc;
                if disc < 0.0 {
                    f64::INFINITY
                } else {
                    let t = -0.5 * (qb + qb.signum() * disc.sqrt());
                    let roots = [t / qa, if t != 0.0 { qc / t } else { f64::INFINITY }];
                    roots
                        .into_iter()
                        .filter(|r| *r > 0.0)
                        .fold(f64::INFINITY, f64::min)
                }
            };
            alpha = alpha.min(root);
        }
        alpha
    }
}

/// The Nesterov–Todd scaling at (s, z): W (symmetric) with W z = W⁻¹ s = λ, and W²
/// and W⁻² (the elimination's).
#[derive(Debug, Clone, Default)]
struct Scaling {
    /// Nonnegative parts: w = √(s/z).
    l: [f64; 2],
    b: Vec<f64>,
    /// Friction cones: W, W² and W⁻².
    q: Vec<Matrix3<f64>>,
    q2: Vec<Matrix3<f64>>,
    qi2: Vec<Matrix3<f64>>,
    /// λ = W z.
    lambda: Cone,
}

impl Scaling {
    fn identity(nb: usize, nq: usize) -> Self {
        let mut lambda = Cone::zeros(nb, nq);
        lambda.add_identity(1.0);
        Self {
            l: [1.0; 2],
            b: vec![1.0; nb],
            q: vec![Matrix3::identity(); nq],
            q2: vec![Matrix3::identity(); nq],
            qi2: vec![Matrix3::identity(); nq],
            lambda,
        }
    }

    /// Moves to (s, z), both in the interior; false (and unusable) when they are not.
    fn update(&mut self, s: &Cone, z: &Cone) -> bool {
        let j = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        for (k, (s, z)) in s.q.iter().zip(&z.q).enumerate() {
            let sjs = s[0] * s[0] - s[1] * s[1] - s[2] * s[2];
            let zjz = z[0] * z[0] - z[1] * z[1] - z[2] * z[2];
            if !(sjs > 0.0 && zjz > 0.0 && s[0] > 0.0 && z[0] > 0.0) {
                return false;
            }
            // Divisions by one reciprocal each (a division waits many times a product's
            // time, and every cone has several).
            let (rs, rz) = (sjs.sqrt().recip(), zjz.sqrt().recip());
            let (sn, zn) = (s * rs, z * rz);
            let gamma = ((1.0 + sn.dot(&zn)) / 2.0).sqrt();
            let w = (sn + j * zn) * (2.0 * gamma).recip();
            let beta = (sjs * rz * rz).sqrt().sqrt();
            // W = β (2 v vᵀ − J), v = (w + e) / √(2 (w₀ + 1)); W⁻¹ = (1/β) (2 J v vᵀ J − J).
            let v = (w + Vector3::x()) * (2.0 * (w[0] + 1.0)).sqrt().recip();
            let jv = j * v;
            let wm = (2.0 * v * v.transpose() - j) * beta;
            let wi = (2.0 * jv * jv.transpose() - j) * beta.recip();
            self.q[k] = wm;
            self.q2[k] = wm * wm;
            self.qi2[k] = wi * wi;
        }
        let sqrt_ratio = |s: f64, z: f64| (s > 0.0 && z > 0.0).then(|| (s / z).sqrt());
        for i in 0..2 {
            let Some(w) = sqrt_ratio(s.l[i], z.l[i]) else {
                return false;
            };
            self.l[i] = w;
        }
        for (w, (&s, &z)) in self.b.iter_mut().zip(s.b.iter().zip(&z.b)) {
            let Some(v) = sqrt_ratio(s, z) else {
                return false;
            };
            *w = v;
        }
        let mut lambda = std::mem::take(&mut self.lambda);
        self.times(z, &mut lambda);
        self.lambda = lambda;
        true
    }

    /// out = W v.
    fn times(&self, v: &Cone, out: &mut Cone) {
        out.l = [v.l[0] * self.l[0], v.l[1] * self.l[1]];
        for ((o, x), w) in out.b.iter_mut().zip(&v.b).zip(&self.b) {
            *o = x * w;
        }
        for ((o, x), w) in out.q.iter_mut().zip(&v.q).zip(&self.q) {
            *o = w * x;
        }
    }

    /// v ← W⁻² v.
    fn inverse_squared_in_place(&self, v: &mut Cone) {
        v.l[0] /= self.l[0] * self.l[0];
        v.l[1] /= self.l[1] * self.l[1];
        for (x, w) in v.b.iter_mut().zip(&self.b) {
            *x /= w * w;
        }
        for (x, w) in v.q.iter_mut().zip(&self.qi2) {
            *x = w * *x;
        }
    }

    /// out += alpha · W^(±2) v (`inverse`: W⁻²).
    fn add_squared(&self, alpha: f64, v: &Cone, inverse: bool, out: &mut Cone) {
        let sq = |x: f64, w: f64| if inverse { x / (w * w) } else { x * w * w };
        out.l[0] += alpha * sq(v.l[0], self.l[0]);
        out.l[1] += alpha * sq(v.l[1], self.l[1]);
        for ((o, &x), &w) in out.b.iter_mut().zip(&v.b).zip(&self.b) {
            *o += alpha * sq(x, w);
        }
        let m = if inverse { &self.qi2 } else { &self.q2 };
        for ((o, x), w) in out.q.iter_mut().zip(&v.q).zip(m) {
            *o += alpha * (w * x);
        }
    }
}

/// The primal variables: λ, every contact's (a, β1, β2), and (when relaxed) the slack pair
/// (σ⁺, σ⁻) of every equilibrium row, in row order.
#[derive(Debug, Clone)]
struct Primal {
    lambda: f64,
    f: Vec<Vector3<f64>>,
    slack: Vec<f64>,
}

impl Primal {
    fn zeros(nq: usize, ns: usize) -> Self {
        Self {
            lambda: 0.0,
            f: vec![Vector3::zeros(); nq],
            slack: vec![0.0; ns],
        }
    }

    fn axpy(&mut self, alpha: f64, o: &Primal) {
        self.lambda += alpha * o.lambda;
        for (a, b) in self.f.iter_mut().zip(&o.f) {
            *a += alpha * b;
        }
        for (a, b) in self.slack.iter_mut().zip(&o.slack) {
            *a += alpha * b;
        }
    }

    fn copy_from(&mut self, o: &Primal) {
        self.lambda = o.lambda;
        self.f.copy_from_slice(&o.f);
        self.slack.copy_from_slice(&o.slack);
    }

    fn scale(&mut self, t: f64) {
        self.lambda *= t;
        self.f.iter_mut().for_each(|v| *v *= t);
        self.slack.iter_mut().for_each(|v| *v *= t);
    }

    fn norm(&self) -> f64 {
        let f = self.f.iter().map(|v| v.norm_squared()).sum::<f64>();
        let slack = self.slack.iter().map(|v| v * v).sum::<f64>();
        (self.lambda * self.lambda + f + slack).sqrt()
    }
}

/// The bodies in reverse Cuthill–McKee order (George & Liu, *Computer Solution of Large
/// Sparse Positive Definite Systems*, 1981) of the graph their contacts make: each
/// component breadth first from a body with the fewest neighbours, neighbours by
/// ascending degree, the whole reversed. S's envelope (a body's rows are zero before the
/// first body it touches) is then small, and so are its factorisation and solves: on the
/// neighbourhoods of 40 simulated piles' true geometry, the sum over rows of the
/// envelope's width squared falls by 27 % against the bodies in the model's order.
fn envelope_order(bodies: usize, contacts: &[ContactColumns]) -> Vec<usize> {
    let mut neighbours = vec![Vec::new(); bodies];
    for c in contacts {
        if let Some((b, _)) = c.b
            && b != c.a
        {
            neighbours[c.a].push(b);
            neighbours[b].push(c.a);
        }
    }
    for n in &mut neighbours {
        n.sort_unstable();
        n.dedup();
    }
    let degree = |i: usize| neighbours[i].len();
    let mut seen = vec![false; bodies];
    let mut order = Vec::with_capacity(bodies);
    while order.len() < bodies {
        let start = (0..bodies)
            .filter(|&i| !seen[i])
            .min_by_key(|&i| degree(i))
            .expect("a body not yet placed");
        seen[start] = true;
        let mut next = order.len();
        order.push(start);
        while next < order.len() {
            let v = order[next];
            next += 1;
            let from = order.len();
            for &u in &neighbours[v] {
                if !seen[u] {
                    seen[u] = true;
                    order.push(u);
                }
            }
            order[from..].sort_by_key(|&u| degree(u));
        }
    }
    order.reverse();
    order
}

/// One object's problem in the form this method solves.
#[derive(Debug, Clone)]
pub struct Structured {
    per: usize,
    target: usize,
    contacts: Vec<ContactColumns>,
    /// Contacts whose normal force is bounded, in order.
    bounded: Vec<usize>,
    /// The λ column on the target's rows.
    column: [f64; 6],
    cap: f64,
    /// The equilibrium rows' right-hand side, in the solver's body order.
    g: Vec<f64>,
    /// Each body's place in the solver's order ([`envelope_order`]), and the body at each
    /// place.
    place: Vec<usize>,
    body_at: Vec<usize>,
    /// When relaxed: the cost of a unit of equilibrium slack.
    slack_cost: Option<f64>,
    /// The buffers of the solves, made by the first.
    buffers: Option<Box<Buffers>>,
}

impl Structured {
    /// A problem of `bodies` bodies with `per` rows each (`g`, the equilibrium rows'
    /// right-hand side, in body order); relaxed, with a slack pair per equilibrium row at
    /// `slack_cost` each, when that is given. The solver takes the bodies in the order
    /// that keeps S's envelope small; everything it answers is in the caller's order.
    pub fn new(
        per: usize,
        bodies: usize,
        target: usize,
        mut contacts: Vec<ContactColumns>,
        cap: f64,
        g: Vec<f64>,
        slack_cost: Option<f64>,
    ) -> Self {
        let bounded = (0..contacts.len())
            .filter(|&k| contacts[k].bound.is_some())
            .collect();
        debug_assert_eq!(g.len(), per * bodies);
        let body_at = envelope_order(bodies, &contacts);
        let mut place = vec![0; bodies];
        for (k, &i) in body_at.iter().enumerate() {
            place[i] = k;
        }
        for c in &mut contacts {
            c.a = place[c.a];
            if let Some((b, _)) = &mut c.b {
                *b = place[*b];
            }
        }
        let g = body_at
            .iter()
            .flat_map(|&i| g[per * i..per * i + per].iter().copied())
            .collect();
        Self {
            per,
            target: place[target],
            contacts,
            bounded,
            column: [0.0; 6],
            cap,
            g,
            place,
            body_at,
            slack_cost,
            buffers: None,
        }
    }

    /// The slack variables: a pair per equilibrium row when relaxed, else none. They are
    /// the cone's last nonnegative entries, after the bounded normals (s = σ).
    fn slacks(&self) -> usize {
        if self.slack_cost.is_some() {
            2 * self.rows()
        } else {
            0
        }
    }

    /// The cone's nonnegative entries besides λ's two: the bounded normals, then the
    /// slacks.
    fn nonnegatives(&self) -> usize {
        self.bounded.len() + self.slacks()
    }

    /// Aims the pull: the λ column on the target's rows.
    pub fn set_column(&mut self, column: &[f64]) {
        self.column = [0.0; 6];
        self.column[..column.len()].copy_from_slice(column);
    }

    fn rows(&self) -> usize {
        self.g.len()
    }

    /// Sets body `body`'s weight (its vertical force row's right-hand side), N.
    pub fn set_weight(&mut self, body: usize, newtons: f64) {
        self.g[self.per * self.place[body] + 2] = newtons;
    }

    /// out += alpha · E x.
    fn add_e(&self, alpha: f64, x: &Primal, out: &mut [f64]) {
        for (o, pair) in out.iter_mut().zip(x.slack.chunks_exact(2)) {
            *o += alpha * (pair[0] - pair[1]);
        }
        let per = self.per;
        let t0 = per * self.target;
        for r in 0..per {
            out[t0 + r] += alpha * self.column[r] * x.lambda;
        }
        // A contact's columns are [I; [arm]×] · basis (the force and its torque; without
        // torque rows, the force alone).
        let add = |out: &mut [f64], i: usize, arm: &Vector3<f64>, f: &Vector3<f64>, k: f64| {
            let rows = &mut out[per * i..per * i + per];
            for r in 0..3 {
                rows[r] += k * f[r];
            }
            if per == 6 {
                let t = arm.cross(f);
                for r in 0..3 {
                    rows[3 + r] += k * t[r];
                }
            }
        };
        for (c, x) in self.contacts.iter().zip(&x.f) {
            let f = c.basis * x;
            add(out, c.a, &c.arm_a, &f, alpha);
            if let Some((b, arm_b)) = &c.b {
                add(out, *b, arm_b, &f, -alpha);
            }
        }
    }

    /// What body `i`'s rows of `y` ask of a force at `arm` from its centre of mass:
    /// y_f + y_τ × arm ([I; [arm]×]ᵀ y, as (a × b)·c = (b × c)·a).
    #[inline(always)]
    fn pulled(&self, y: &[f64], i: usize, arm: &Vector3<f64>) -> Vector3<f64> {
        let rows = &y[self.per * i..self.per * i + self.per];
        let v = Vector3::new(rows[0], rows[1], rows[2]);
        if self.per == 6 {
            v + Vector3::new(rows[3], rows[4], rows[5]).cross(arm)
        } else {
            v
        }
    }

    /// Eᵀ y at λ, and at contact k.
    fn et_lambda(&self, y: &[f64]) -> f64 {
        let t0 = self.per * self.target;
        (0..self.per).map(|r| self.column[r] * y[t0 + r]).sum()
    }

    #[inline(always)]
    fn et_contact(&self, y: &[f64], c: &ContactColumns) -> Vector3<f64> {
        let mut v = self.pulled(y, c.a, &c.arm_a);
        if let Some((b, arm_b)) = &c.b {
            v -= self.pulled(y, *b, arm_b);
        }
        c.basis.tr_mul(&v)
    }

    /// out += alpha · (Eᵀ y + Gᵀ z).
    fn add_et_gt(&self, alpha: f64, y: &[f64], z: &Cone, out: &mut Primal) {
        out.lambda += alpha * (self.et_lambda(y) + z.l[1] - z.l[0]);
        for ((o, c), q) in out.f.iter_mut().zip(&self.contacts).zip(&z.q) {
            let g = Vector3::new(-c.mu * q[0], -q[1], -q[2]);
            *o += alpha * (self.et_contact(y, c) + g);
        }
        for (&k, &zb) in self.bounded.iter().zip(&z.b) {
            out.f[k][0] += alpha * zb;
        }
        let zs = &z.b[self.bounded.len()..];
        for ((pair, zs), &y) in out.slack.chunks_exact_mut(2).zip(zs.chunks_exact(2)).zip(y) {
            pair[0] += alpha * (y - zs[0]);
            pair[1] += alpha * (-y - zs[1]);
        }
    }

    /// out += alpha · G x.
    fn add_gx(&self, alpha: f64, x: &Primal, out: &mut Cone) {
        out.l[0] -= alpha * x.lambda;
        out.l[1] += alpha * x.lambda;
        for (o, &k) in out.b.iter_mut().zip(&self.bounded) {
            *o += alpha * x.f[k][0];
        }
        for ((o, c), f) in out.q.iter_mut().zip(&self.contacts).zip(&x.f) {
            *o += alpha * Vector3::new(-c.mu * f[0], -f[1], -f[2]);
        }
        for (o, v) in out.b[self.bounded.len()..].iter_mut().zip(&x.slack) {
            *o -= alpha * v;
        }
    }

    fn h(&self) -> Cone {
        Cone {
            l: [0.0, self.cap],
            b: self
                .bounded
                .iter()
                .map(|&k| self.contacts[k].bound.unwrap_or(0.0))
                .chain(std::iter::repeat_n(0.0, self.slacks()))
                .collect(),
            q: vec![Vector3::zeros(); self.contacts.len()],
        }
    }

    /// Solves along the current column. The buffers of the first solve are kept for the
    /// next ones (a solve then allocates nothing).
    pub fn solve(&mut self) -> Result<Solution, Failure> {
        let mut buffers = self
            .buffers
            .take()
            .unwrap_or_else(|| Box::new(Buffers::new(self)));
        let solution = self.solve_with(&mut buffers);
        self.buffers = Some(buffers);
        solution
    }

    fn solve_with(&self, b: &mut Buffers) -> Result<Solution, Failure> {
        let (nb, nq) = (self.nonnegatives(), self.contacts.len());
        let degree = (2 + nb + nq) as f64;
        let cost = self.slack_cost.unwrap_or(0.0);
        let Buffers {
            work,
            kkt,
            identity,
            scaling,
            h,
            zeros,
            c,
            x,
            y,
            s,
            z,
            unused,
            rx,
            ry,
            rz,
            ds,
            d_s,
            wdz,
            wids,
            aff,
            step,
        } = b;
        let g_norm = self.g.iter().map(|v| v * v).sum::<f64>().sqrt().max(1.0);
        let h_norm = h.norm().max(1.0);
        // The initial point (CVXOPT): the least-squares primal and dual points, shifted into
        // the cone.
        kkt.factor(self, identity)?;
        let (zero_x, zero_y, zero_z) = (&zeros.dx, zeros.dy.as_slice(), &zeros.dz);
        let out = (&mut *x, y.as_mut_slice(), &mut *s);
        kkt.reduced(
            self,
            identity,
            (zero_x, &self.g, h),
            0,
            &mut work.refine,
            out,
        );
        s.scale(-1.0);
        // −c = (1, 0…): the dual point.
        let out = (&mut *unused, y.as_mut_slice(), &mut *z);
        kkt.reduced(
            self,
            identity,
            (c, zero_y, zero_z),
            0,
            &mut work.refine,
            out,
        );
        let shift = |v: &mut Cone| {
            let t = v.outside();
            if t >= -1e-8 {
                v.add_identity(1.0 + t.max(0.0));
            }
        };
        shift(s);
        shift(z);
        let mut best: Option<(f64, Solution)> = None;
        for iteration in 0..MAX_ITERATIONS {
            // Residuals: rx = c + Eᵀy + Gᵀz (c = −e_λ), ry = E x − g, rz = G x + s − h.
            rx.lambda = -1.0;
            rx.f.fill(Vector3::zeros());
            rx.slack.fill(cost);
            self.add_et_gt(1.0, y, z, rx);
            for (r, g) in ry.iter_mut().zip(&self.g) {
                *r = -g;
            }
            self.add_e(1.0, x, ry);
            rz.copy_from(s);
            rz.axpy(-1.0, h);
            self.add_gx(1.0, x, rz);
            let gap = s.dot(z);
            let mu = gap / degree;
            let primal =
                (ry.iter().map(|v| v * v).sum::<f64>().sqrt() / g_norm).max(rz.norm() / h_norm);
            let dual = rx.norm() / z.norm().max(1.0);
            // The objective's size: λ, and the slack's cost when relaxed.
            let slack = Slack::of(&x.slack, self.per).map(|s| Slack {
                most: self.body_at[s.most],
                ..s
            });
            let spent = slack.map_or(0.0, |s| cost * s.total);
            let size = (x.lambda.abs() + spent).max(1.0);
            let met = |t: f64| {
                primal <= t * PRIMAL_TOLERANCE
                    && dual <= t * DUAL_TOLERANCE
                    && gap <= t * GAP_TOLERANCE * size
            };
            if met(LOOSE) {
                let mut target_duals = [0.0; 6];
                let t0 = self.per * self.target;
                target_duals[..self.per].copy_from_slice(&y[t0..t0 + self.per]);
                let solution = Solution {
                    lambda: x.lambda,
                    target_duals,
                    iterations: iteration,
                    slack,
                };
                if met(1.0) {
                    return Ok(solution);
                }
                let merit = (primal / PRIMAL_TOLERANCE)
                    .max(dual / DUAL_TOLERANCE)
                    .max(gap / (GAP_TOLERANCE * size));
                if best.is_none_or(|(m, _)| merit < m) {
                    best = Some((merit, solution));
                }
            } else if let Some((_, solution)) = best {
                return Ok(solution);
            }
            if !scaling.update(s, z) {
                return best.map(|(_, s)| s).ok_or(Failure::NotConverged);
            }
            if let Err(e) = kkt.factor(self, scaling) {
                return best.map(|(_, s)| s).ok_or(e);
            }
            // The right-hand sides are the negated residuals: (−rx, −ry, −rz).
            rx.scale(-1.0);
            ry.iter_mut().for_each(|v| *v = -*v);
            rz.scale(-1.0);
            let lambda = &scaling.lambda;
            // ds_aff = −λ ∘ λ.
            d_s.copy_from(zero_z);
            d_s.add_product(-1.0, lambda, lambda);
            // The predictor only sets σ and the corrector: it is not refined.
            kkt.newton(self, scaling, (rx, ry, rz), d_s, 0, work, aff);
            let alpha_aff = s.step(&aff.ds, 1.0).min(z.step(&aff.dz, 1.0));
            let sigma = (1.0 - alpha_aff).powi(3);
            // The corrector: (W⁻¹ ds_a) ∘ (W dz_a), with W⁻¹ ds_a = λ⋄(ds term) − W dz_a.
            scaling.times(&aff.dz, wdz);
            lambda.divide_into(d_s, wids);
            wids.axpy(-1.0, wdz);
            ds.copy_from(d_s);
            ds.add_product(-1.0, wids, wdz);
            ds.add_identity(sigma * mu);
            kkt.newton(self, scaling, (rx, ry, rz), ds, REFINEMENTS, work, step);
            // Steps beyond 1 / STEP_FRACTION are cut to 1 all the same.
            let alpha = (STEP_FRACTION * s.step(&step.ds, 2.0).min(z.step(&step.dz, 2.0))).min(1.0);
            x.axpy(alpha, &step.dx);
            for (a, b) in y.iter_mut().zip(&step.dy) {
                *a += alpha * b;
            }
            s.axpy(alpha, &step.ds);
            z.axpy(alpha, &step.dz);
            if !(x.norm().is_finite() && s.norm().is_finite() && z.norm().is_finite()) {
                break;
            }
        }
        best.map(|(_, s)| s).ok_or(Failure::NotConverged)
    }
}
/// Everything a solve writes, and the constants it reads, sized for one problem.
#[derive(Debug, Clone)]
struct Buffers {
    work: Work,
    kkt: Kkt,
    /// The identity scaling (the initial point's) and the current one.
    identity: Scaling,
    scaling: Scaling,
    /// G x + s = h's right-hand side.
    h: Cone,
    /// Zero right-hand sides, and −c.
    zeros: Step,
    c: Primal,
    /// The iterate, and the initial point's unused primal.
    x: Primal,
    y: Vec<f64>,
    s: Cone,
    z: Cone,
    unused: Primal,
    /// The residuals.
    rx: Primal,
    ry: Vec<f64>,
    rz: Cone,
    /// The complementarity right-hand sides of the predictor and the corrector, and the
    /// corrector's W dz_a and W⁻¹ ds_a.
    ds: Cone,
    d_s: Cone,
    wdz: Cone,
    wids: Cone,
    /// The predictor's and the corrector's steps.
    aff: Step,
    step: Step,
}

impl Buffers {
    fn new(p: &Structured) -> Self {
        let (nb, nq, n, ns) = (p.nonnegatives(), p.contacts.len(), p.rows(), p.slacks());
        let mut c = Primal::zeros(nq, ns);
        c.lambda = 1.0;
        c.slack.fill(-p.slack_cost.unwrap_or(0.0));
        Self {
            work: Work::new(nb, nq, n, ns),
            kkt: Kkt::new(p),
            identity: Scaling::identity(nb, nq),
            scaling: Scaling::identity(nb, nq),
            h: p.h(),
            zeros: Step::zeros(nb, nq, n, ns),
            c,
            x: Primal::zeros(nq, ns),
            y: vec![0.0; n],
            s: Cone::zeros(nb, nq),
            z: Cone::zeros(nb, nq),
            unused: Primal::zeros(nq, ns),
            rx: Primal::zeros(nq, ns),
            ry: vec![0.0; n],
            rz: Cone::zeros(nb, nq),
            ds: Cone::zeros(nb, nq),
            d_s: Cone::zeros(nb, nq),
            wdz: Cone::zeros(nb, nq),
            wids: Cone::zeros(nb, nq),
            aff: Step::zeros(nb, nq, n, ns),
            step: Step::zeros(nb, nq, n, ns),
        }
    }
}

/// A Newton direction.
#[derive(Debug, Clone)]
struct Step {
    dx: Primal,
    dy: Vec<f64>,
    dz: Cone,
    ds: Cone,
}

impl Step {
    fn zeros(nb: usize, nq: usize, n: usize, ns: usize) -> Self {
        Self {
            dx: Primal::zeros(nq, ns),
            dy: vec![0.0; n],
            dz: Cone::zeros(nb, nq),
            ds: Cone::zeros(nb, nq),
        }
    }
}

/// The buffers of one solve's Newton steps, allocated once: nothing is allocated per
/// iteration.
#[derive(Debug, Clone)]
struct Work {
    newton: NewtonWork,
    refine: RefineWork,
}

/// [`Kkt::newton`]'s: λ ⋄ d_s, W (λ ⋄ d_s), and the third block's right-hand side.
#[derive(Debug, Clone)]
struct NewtonWork {
    u: Cone,
    wu: Cone,
    r3: Cone,
}

/// [`Kkt::reduced`]'s: the residuals of a solve and their correction.
#[derive(Debug, Clone)]
struct RefineWork {
    ex: Primal,
    ey: Vec<f64>,
    ez: Cone,
    cx: Primal,
    cy: Vec<f64>,
    cz: Cone,
}

impl Work {
    fn new(nb: usize, nq: usize, n: usize, ns: usize) -> Self {
        Self {
            newton: NewtonWork {
                u: Cone::zeros(nb, nq),
                wu: Cone::zeros(nb, nq),
                r3: Cone::zeros(nb, nq),
            },
            refine: RefineWork {
                ex: Primal::zeros(nq, ns),
                ey: vec![0.0; n],
                ez: Cone::zeros(nb, nq),
                cx: Primal::zeros(nq, ns),
                cy: vec![0.0; n],
                cz: Cone::zeros(nb, nq),
            },
        }
    }
}

/// The three block right-hand sides of a reduced solve, and its three outputs.
type Rhs<'a> = (&'a Primal, &'a [f64], &'a Cone);
type Out<'a> = (&'a mut Primal, &'a mut [f64], &'a mut Cone);

/// The factored Newton system at one scaling: H⁻¹ per block and the Cholesky factor of S.
#[derive(Debug, Clone)]
struct Kkt {
    h_lambda: f64,
    /// H_k⁻¹ per contact.
    h_inv: Vec<Matrix3<f64>>,
    /// Lower Cholesky factor of S, row-major n × n.
    chol: Vec<f64>,
    /// The reciprocals of its diagonal: the solves multiply by them (a division on every
    /// row of both triangular solves, each waiting for the one before, took a quarter of
    /// an elimination's time).
    inv_diag: Vec<f64>,
    /// Row i of S, and so of its factor, is zero before column `first[i]`: the first row
    /// of the first body that body i's contacts join it to (its envelope).
    first: Vec<usize>,
    n: usize,
    /// S's nonzero blocks, a body's rows by a body's columns (the first below or on the
    /// diagonal): every body's own, then one per pair of bodies in contact.
    blocks: Vec<(usize, usize)>,
    /// Per contact, the indices in `blocks` of its bodies' own and of their pair's.
    block_of: Vec<[usize; 3]>,
    /// The blocks' values while S is summed (the first `per` rows and columns used).
    sums: Vec<SMatrix<f64, 6, 6>>,
}

impl Kkt {
    fn new(p: &Structured) -> Self {
        let n = p.rows();
        // The first body each body's rows reach: itself, or one joined to it by a contact.
        let mut first_body: Vec<usize> = (0..n / p.per).collect();
        for c in &p.contacts {
            if let Some((b, _)) = c.b {
                let (lo, hi) = (c.a.min(b), c.a.max(b));
                first_body[hi] = first_body[hi].min(lo);
            }
        }
        let bodies = n / p.per;
        let mut blocks: Vec<(usize, usize)> = (0..bodies).map(|i| (i, i)).collect();
        let block_of = p
            .contacts
            .iter()
            .map(|c| match c.b {
                Some((b, _)) => {
                    let pair = (c.a.max(b), c.a.min(b));
                    let k = blocks.iter().position(|&x| x == pair).unwrap_or_else(|| {
                        blocks.push(pair);
                        blocks.len() - 1
                    });
                    [c.a, b, k]
                }
                None => [c.a, c.a, c.a],
            })
            .collect();
        Self {
            h_lambda: 0.0,
            h_inv: vec![Matrix3::zeros(); p.contacts.len()],
            chol: vec![0.0; n * n],
            inv_diag: vec![0.0; n],
            first: (0..n).map(|r| p.per * first_body[r / p.per]).collect(),
            n,
            sums: vec![SMatrix::zeros(); blocks.len()],
            blocks,
            block_of,
        }
    }

    fn factor(&mut self, p: &Structured, w: &Scaling) -> Result<(), Failure> {
        let (per, n) = (p.per, self.n);
        // H = Gᵀ W⁻² G, block by block.
        self.h_lambda = 1.0 / (w.l[0] * w.l[0]) + 1.0 / (w.l[1] * w.l[1]);
        let mut bounded = p.bounded.iter().zip(&w.b).peekable();
        for (k, (c, w2)) in p.contacts.iter().zip(&w.q2).enumerate() {
            // H_k = D W⁻² D with D = diag(μ, 1, 1), so H_k⁻¹ = D⁻¹ W² D⁻¹ without inverting
            // (W² is well computed where W⁻² is not).
            // (D⁻¹ only scales the normal's row and column.)
            let mut hi = *w2;
            let inv_mu = 1.0 / c.mu;
            for j in 0..3 {
                hi[(0, j)] *= inv_mu;
                hi[(j, 0)] *= inv_mu;
            }
            if let Some((_, wb)) = bounded.next_if(|(j, _)| **j == k) {
                // The bound adds e₀e₀ᵀ / w_b²: Sherman–Morrison.
                let col = hi.column(0).into_owned();
                hi -= col * col.transpose() / (wb * wb + hi[(0, 0)]);
            }
            self.h_inv[k] = hi;
        }
        // S = E H⁻¹ Eᵀ, its lower triangle (all the factorisation reads). A contact's
        // columns are P_i · basis on body i, with P_i = [I; R_i] and R_i = [arm_i]× (and
        // −P_b on its other body), so with M = basis H⁻¹ basisᵀ (3 × 3) its blocks are
        // P_i M P_jᵀ = [M, (R_j M)ᵀ; R_i M, R_i (R_j M)ᵀ], negated between its two bodies.
        let sums = &mut self.sums;
        sums.fill(SMatrix::zeros());
        // R m, column by column.
        let cross = |arm: &Vector3<f64>, m: &Matrix3<f64>| {
            Matrix3::from_columns(&[
                arm.cross(&m.column(0).into_owned()),
                arm.cross(&m.column(1).into_owned()),
                arm.cross(&m.column(2).into_owned()),
            ])
        };
        // P_i M P_jᵀ into `to`, times k; R_i M and R_j M given where there are torque rows.
        let add = |to: &mut SMatrix<f64, 6, 6>,
                   m: &Matrix3<f64>,
                   r: Option<(&Vector3<f64>, &Matrix3<f64>, &Matrix3<f64>)>,
                   k: f64| {
            let mut tl = to.fixed_view_mut::<3, 3>(0, 0);
            tl += m * k;
            if let Some((arm_i, rm_i, rm_j)) = r {
                let rm_j_t = rm_j.transpose();
                let mut tr = to.fixed_view_mut::<3, 3>(0, 3);
                tr += rm_j_t * k;
                let mut bl = to.fixed_view_mut::<3, 3>(3, 0);
                bl += rm_i * k;
                let mut br = to.fixed_view_mut::<3, 3>(3, 3);
                br += cross(arm_i, &rm_j_t) * k;
            }
        };
        for ((c, hi), &[ia, ib, iab]) in p.contacts.iter().zip(&self.h_inv).zip(&self.block_of) {
            let m = c.basis * hi * c.basis.transpose();
            let rm_a = (per == 6).then(|| cross(&c.arm_a, &m));
            let torque = |arm, rm| rm_a.as_ref().map(|_| (arm, rm, rm));
            add(
                &mut sums[ia],
                &m,
                rm_a.as_ref().and_then(|rm| torque(&c.arm_a, rm)),
                1.0,
            );
            let Some((b, arm_b)) = &c.b else { continue };
            let rm_b = (per == 6).then(|| cross(arm_b, &m));
            add(
                &mut sums[ib],
                &m,
                rm_b.as_ref().and_then(|rm| torque(arm_b, rm)),
                1.0,
            );
            // The pair's block: the rows of the later body, the columns of the earlier.
            let r = rm_a.as_ref().zip(rm_b.as_ref()).map(|(rm_a, rm_b)| {
                if c.a > *b {
                    (&c.arm_a, rm_a, rm_b)
                } else {
                    (arm_b, rm_b, rm_a)
                }
            });
            add(&mut sums[iab], &m, r, -1.0);
        }
        // Into S, with the λ column's block, col colᵀ / H_λ, on the target's rows.
        let col = SMatrix::<f64, 6, 1>::from_column_slice(&p.column);
        sums[p.target] += col * col.transpose() / self.h_lambda;
        let s = &mut self.chol;
        // Only S's envelope below the diagonal is read: zero it, then write the blocks.
        for (i, &f) in self.first.iter().enumerate() {
            s[i * n + f..=i * n + i].fill(0.0);
        }
        for (&(i, j), m) in self.blocks.iter().zip(sums.iter()) {
            for r in 0..per {
                let row = &mut s[(per * i + r) * n + per * j..][..per];
                for (c, v) in row.iter_mut().enumerate() {
                    *v = m[(r, c)];
                }
            }
        }
        // The scale of a pivot too small to trust: the contacts' and λ's, without the slack
        // (whose w² grows without bound where a row's slack is spent, and only makes its
        // own pivot larger).
        let scale = (0..n).map(|i| s[i * n + i]).fold(0.0, f64::max);
        // A slack pair adds H⁻¹ = w² of each to its row's diagonal.
        let ws = &w.b[p.bounded.len()..];
        for (r, pair) in ws.chunks_exact(2).enumerate() {
            s[r * n + r] += pair[0] * pair[0] + pair[1] * pair[1];
        }
        // In-place Cholesky, lower, column by column (the dot products run over contiguous
        // rows), within the envelope: a row's factor is zero where S's row is, before
        // `first`, so neither the products nor the rows that start after column j are
        // touched.
        let first = &self.first;
        for j in 0..n {
            let (done, below) = s.split_at_mut((j + 1) * n);
            let row_j = &mut done[j * n..j * n + j + 1];
            let fj = first[j];
            let d = row_j[j] - dot(&row_j[fj..j], &row_j[fj..j]);
            if d.is_nan() || d <= 1e-13 * scale {
                return Err(Failure::Singular);
            }
            let d = d.sqrt();
            row_j[j] = d;
            let inv = 1.0 / d;
            self.inv_diag[j] = inv;
            let row_j = &row_j[..j];
            for (row_i, &fi) in below.chunks_exact_mut(n).zip(&first[j + 1..]) {
                if fi <= j {
                    let lo = fi.max(fj);
                    row_i[j] = (row_i[j] - dot(&row_i[lo..j], &row_j[lo..j])) * inv;
                }
            }
        }
        Ok(())
    }

    /// b ← S⁻¹ b.
    fn s_solve(&self, b: &mut [f64]) {
        let (n, l, first, inv) = (self.n, &self.chol, &self.first, &self.inv_diag);
        for i in 0..n {
            let f = first[i];
            let v = b[i] - dot(&l[i * n + f..i * n + i], &b[f..i]);
            b[i] = v * inv[i];
        }
        // Lᵀ, by rows of L: once b[i] is final, its column's part leaves the rows above.
        for i in (0..n).rev() {
            b[i] *= inv[i];
            let (f, v) = (first[i], b[i]);
            for (bk, &lik) in b[f..i].iter_mut().zip(&l[i * n + f..i * n + i]) {
                *bk -= lik * v;
            }
        }
    }

    /// Solves  Eᵀdy + Gᵀdz = bx,  E dx = by,  G dx − W² dz = r3  for (dx, dy, dz), refined
    /// by up to `refinements` steps on the residual of the whole system, until it is within
    /// [`SOLVED`] of the right-hand side (near the solution W²
    /// spans many orders of magnitude, and one elimination loses digits).
    fn reduced(
        &self,
        p: &Structured,
        w: &Scaling,
        (bx, by, r3): Rhs,
        refinements: usize,
        work: &mut RefineWork,
        (dx, dy, dz): Out,
    ) {
        self.eliminate(p, w, (bx, by, r3), (dx, dy, dz));
        if refinements == 0 {
            return;
        }
        let sq = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
        let size = (bx.norm().powi(2) + sq(by) + r3.norm().powi(2)).sqrt();
        for _ in 0..refinements {
            // The residuals of the three block rows.
            work.ex.copy_from(bx);
            p.add_et_gt(-1.0, dy, dz, &mut work.ex);
            work.ey.copy_from_slice(by);
            p.add_e(-1.0, dx, &mut work.ey);
            work.ez.copy_from(r3);
            p.add_gx(-1.0, dx, &mut work.ez);
            w.add_squared(1.0, dz, false, &mut work.ez);
            let left = (work.ex.norm().powi(2) + sq(&work.ey) + work.ez.norm().powi(2)).sqrt();
            if left <= SOLVED * size {
                break;
            }
            let (cx, cy, cz) = (&mut work.cx, &mut work.cy, &mut work.cz);
            self.eliminate(p, w, (&work.ex, &work.ey, &work.ez), (cx, cy, cz));
            dx.axpy(1.0, &work.cx);
            for (a, b) in dy.iter_mut().zip(&work.cy) {
                *a += b;
            }
            dz.axpy(1.0, &work.cz);
        }
    }

    /// One elimination: t = H⁻¹ (Gᵀ W⁻² r3 + bx), dy = S⁻¹ (E t − by),
    /// dx = t − H⁻¹ Eᵀ dy, dz = W⁻² (G dx − r3); block by block, into the outputs.
    fn eliminate(&self, p: &Structured, w: &Scaling, (bx, by, r3): Rhs, (dx, dy, dz): Out) {
        let w2 = |v: f64| v * v;
        dx.lambda = (bx.lambda + r3.l[1] / w2(w.l[1]) - r3.l[0] / w2(w.l[0])) / self.h_lambda;
        for (((t, c), (b, q)), wi2) in
            dx.f.iter_mut()
                .zip(&p.contacts)
                .zip(bx.f.iter().zip(&r3.q))
                .zip(&w.qi2)
        {
            let wq = wi2 * q;
            *t = b + Vector3::new(-c.mu * wq[0], -wq[1], -wq[2]);
        }
        for ((&k, &rb), &wb) in p.bounded.iter().zip(&r3.b).zip(&w.b) {
            dx.f[k][0] += rb / w2(wb);
        }
        for (t, hi) in dx.f.iter_mut().zip(&self.h_inv) {
            *t = hi * *t;
        }
        // A slack's H⁻¹ (b − r3 / w²) = w² b − r3.
        let nbd = p.bounded.len();
        for ((t, &b), (&r, &w)) in dx
            .slack
            .iter_mut()
            .zip(&bx.slack)
            .zip(r3.b[nbd..].iter().zip(&w.b[nbd..]))
        {
            *t = w * w * b - r;
        }
        for (d, b) in dy.iter_mut().zip(by) {
            *d = -b;
        }
        p.add_e(1.0, dx, dy);
        self.s_solve(dy);
        dx.lambda -= p.et_lambda(dy) / self.h_lambda;
        for ((t, c), hi) in dx.f.iter_mut().zip(&p.contacts).zip(&self.h_inv) {
            *t -= hi * p.et_contact(dy, c);
        }
        for ((pair, ws), &y) in dx
            .slack
            .chunks_exact_mut(2)
            .zip(w.b[nbd..].chunks_exact(2))
            .zip(dy.iter())
        {
            pair[0] -= ws[0] * ws[0] * y;
            pair[1] += ws[1] * ws[1] * y;
        }
        dz.copy_from(r3);
        dz.scale(-1.0);
        p.add_gx(1.0, dx, dz);
        w.inverse_squared_in_place(dz);
    }

    /// The Newton step: also  G dx + ds = bz,  W⁻¹ ds + W dz = λ ⋄ d_s.
    #[allow(clippy::too_many_arguments)]
    fn newton(
        &self,
        p: &Structured,
        w: &Scaling,
        (bx, by, bz): Rhs,
        d_s: &Cone,
        refinements: usize,
        work: &mut Work,
        step: &mut Step,
    ) {
        let nw = &mut work.newton;
        w.lambda.divide_into(d_s, &mut nw.u);
        w.times(&nw.u, &mut nw.wu);
        nw.r3.copy_from(bz);
        nw.r3.axpy(-1.0, &nw.wu);
        let out = (&mut step.dx, step.dy.as_mut_slice(), &mut step.dz);
        self.reduced(p, w, (bx, by, &nw.r3), refinements, &mut work.refine, out);
        step.ds.copy_from(&nw.wu);
        w.add_squared(-1.0, &step.dz, false, &mut step.ds);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scaling_takes_s_and_z_to_the_same_point() {
        let s = Cone {
            l: [2.0, 0.5],
            b: vec![3.0],
            q: vec![Vector3::new(2.0, 0.3, -1.2), Vector3::new(1.0, 0.0, 0.999)],
        };
        let z = Cone {
            l: [0.1, 4.0],
            b: vec![0.2],
            q: vec![Vector3::new(0.7, -0.5, 0.1), Vector3::new(3.0, 2.9, 0.0)],
        };
        let mut w = Scaling::identity(1, 2);
        assert!(w.update(&s, &z));
        // W z = W⁻¹ s, that is W² z = s.
        let mut d = Cone::zeros(1, 2);
        w.add_squared(1.0, &z, false, &mut d);
        d.axpy(-1.0, &s);
        assert!(d.norm() < 1e-12, "{d:?}");
        // W⁻² undoes W².
        let mut e = Cone::zeros(1, 2);
        w.add_squared(1.0, &s, false, &mut e);
        w.inverse_squared_in_place(&mut e);
        e.axpy(-1.0, &s);
        assert!(e.norm() < 1e-12);
        // λ = W z.
        let mut l = Cone::zeros(1, 2);
        w.times(&z, &mut l);
        l.axpy(-1.0, &w.lambda);
        assert!(l.norm() < 1e-12);
    }

    /// A contact of `a` with `b` (or with the ground).
    fn joining(a: usize, b: Option<usize>) -> ContactColumns {
        ContactColumns {
            a,
            basis: Matrix3::identity(),
            arm_a: Vector3::zeros(),
            b: b.map(|b| (b, Vector3::zeros())),
            mu: 0.5,
            bound: None,
        }
    }

    #[test]
    fn bodies_in_a_chain_are_ordered_along_it_and_each_component_whole() {
        // A chain 3 - 0 - 4 - 1 - 2 (a pile's labels follow no order), a pair 5 - 6 apart
        // from it, and body 7 alone on the ground.
        let contacts: Vec<ContactColumns> = [(3, 0), (0, 4), (4, 1), (1, 2), (6, 5)]
            .iter()
            .map(|&(a, b)| joining(a, Some(b)))
            .chain([joining(7, None), joining(3, None)])
            .collect();
        let order = envelope_order(8, &contacts);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..8).collect::<Vec<_>>(), "{order:?}");
        // Every body's neighbours sit next to it: S is banded, its envelope one body wide.
        let place = |i: usize| order.iter().position(|&b| b == i).unwrap();
        for &(a, b) in &[(3, 0), (0, 4), (4, 1), (1, 2), (6, 5)] {
            assert_eq!(place(a).abs_diff(place(b)), 1, "{a} - {b} in {order:?}");
        }
        // In the model's order the chain's neighbours are up to four places apart (0 and
        // 4), and the envelope as wide.
        let width = |place: &dyn Fn(usize) -> usize| {
            [(3, 0), (0, 4), (4, 1), (1, 2)]
                .iter()
                .map(|&(a, b)| place(a).abs_diff(place(b)))
                .max()
                .unwrap()
        };
        assert_eq!(width(&|i| i), 4);
        assert_eq!(width(&place), 1);
    }
}
