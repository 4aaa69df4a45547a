//! A primal-dual interior-point method specialised to the per-direction SOCP of
//! [`super::socp`], for the pile that stands (no slack).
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
//! Where it does not converge within [`MAX_ITERATIONS`], or its Schur complement is not
//! positive definite (a body whose contacts cannot hold all its rows), it says so and the
//! caller solves with clarabel instead.
//!
//! S is dense, so this pays only up to [`MAX_BODIES`] bodies: per solve it took 0.45–0.5 of
//! clarabel's time at 1–3 bodies and 0.55–0.62 at 7–13, but 2.2 times it at 30 (the wall of
//! the mechanics bench, measured before S's assembly and factorisation were made cheaper). Its efforts agree with clarabel's to 3e-5 (relative), and the
//! supporting normals to 4e-3.

use nalgebra::{Matrix3, SMatrix, Vector3};

/// A contact's columns in its bodies' equilibrium rows (the first `per` rows are used).
type Block = SMatrix<f64, 6, 3>;

/// The most bodies a problem solved this way has (beyond, clarabel's sparse factors win).
pub const MAX_BODIES: usize = 16;
/// Iterations before giving up.
pub const MAX_ITERATIONS: usize = 40;
/// Relative tolerances: on the equilibrium and cone residuals, on the dual residual, and on
/// the duality gap (as a share of λ; clarabel's answers accepted as almost solved are held
/// to 5e-5).
const PRIMAL_TOLERANCE: f64 = 1e-7;
const DUAL_TOLERANCE: f64 = 1e-6;
const GAP_TOLERANCE: f64 = 1e-5;
/// Near the solution the elimination loses digits in the duals of cones whose force went to
/// zero, and the iterates can stall and then drift; the best iterate within these looser
/// tolerances (still tighter than clarabel's almost solved) is kept, and returned if the
/// strict ones are not reached.
const LOOSE: f64 = 5.0;
/// Iterative refinements of each corrector's Newton solve (without, up to 9 of 64 solves
/// did not converge).
const REFINEMENTS: usize = 1;

/// One contact: its columns in the rows of the body its normal points into (`a`) and of the
/// other body (`b`, when it is in the model).
#[derive(Debug, Clone)]
pub struct ContactColumns {
    pub a: usize,
    pub on_a: Block,
    pub b: Option<(usize, Block)>,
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

    fn map2(
        &self,
        o: &Cone,
        f: impl Fn(f64, f64) -> f64,
        g: impl Fn(&Vector3<f64>, &Vector3<f64>) -> Vector3<f64>,
    ) -> Cone {
        Cone {
            l: [f(self.l[0], o.l[0]), f(self.l[1], o.l[1])],
            b: self.b.iter().zip(&o.b).map(|(&a, &b)| f(a, b)).collect(),
            q: self.q.iter().zip(&o.q).map(|(a, b)| g(a, b)).collect(),
        }
    }

    fn scaled(&self, t: f64) -> Cone {
        self.map2(self, |a, _| t * a, |a, _| t * a)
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

    /// The Jordan product x ∘ y.
    fn product(&self, o: &Cone) -> Cone {
        self.map2(
            o,
            |a, b| a * b,
            |x, y| {
                Vector3::new(
                    x.dot(y),
                    x[0] * y[1] + y[0] * x[1],
                    x[0] * y[2] + y[0] * x[2],
                )
            },
        )
    }

    /// u with self ∘ u = d (self in the cone's interior).
    fn divide(&self, d: &Cone) -> Cone {
        self.map2(
            d,
            |a, b| b / a,
            |l, d| {
                let det = l[0] * l[0] - l[1] * l[1] - l[2] * l[2];
                let l1d1 = l[1] * d[1] + l[2] * d[2];
                let u0 = (l[0] * d[0] - l1d1) / det;
                // u1 = (d1 − u0 λ1) / λ0
                Vector3::new(u0, (d[1] - u0 * l[1]) / l[0], (d[2] - u0 * l[2]) / l[0])
            },
        )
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

    /// The largest step α ≥ 0 (∞ when unbounded) that keeps self + α d in the cone.
    fn step(&self, d: &Cone) -> f64 {
        let mut alpha = f64::INFINITY;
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

/// The Nesterov–Todd scaling at (s, z): W (symmetric) with W z = W⁻¹ s = λ.
#[derive(Debug, Clone, Default)]
struct Scaling {
    /// Nonnegative parts: w = √(s/z).
    l: [f64; 2],
    b: Vec<f64>,
    /// Friction cones: W and W⁻¹.
    q: Vec<(Matrix3<f64>, Matrix3<f64>)>,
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
            q: vec![(Matrix3::identity(), Matrix3::identity()); nq],
            lambda,
        }
    }

    /// At (s, z), both in the interior; `None` when they are not.
    fn at(s: &Cone, z: &Cone) -> Option<Self> {
        let mut q = Vec::with_capacity(s.q.len());
        let j = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
        for (s, z) in s.q.iter().zip(&z.q) {
            let sjs = s[0] * s[0] - s[1] * s[1] - s[2] * s[2];
            let zjz = z[0] * z[0] - z[1] * z[1] - z[2] * z[2];
            if !(sjs > 0.0 && zjz > 0.0 && s[0] > 0.0 && z[0] > 0.0) {
                return None;
            }
            let (sn, zn) = (s / sjs.sqrt(), z / zjz.sqrt());
            let gamma = ((1.0 + sn.dot(&zn)) / 2.0).sqrt();
            let w = (sn + j * zn) / (2.0 * gamma);
            let beta = (sjs / zjz).sqrt().sqrt();
            // W = β (2 v vᵀ − J), v = (w + e) / √(2 (w₀ + 1)); W⁻¹ = (1/β) (2 J v vᵀ J − J).
            let v = (w + Vector3::x()) / (2.0 * (w[0] + 1.0)).sqrt();
            let jv = j * v;
            let wm = (2.0 * v * v.transpose() - j) * beta;
            let wi = (2.0 * jv * jv.transpose() - j) / beta;
            q.push((wm, wi));
        }
        let sqrt_ratio = |s: f64, z: f64| (s > 0.0 && z > 0.0).then(|| (s / z).sqrt());
        let l = [sqrt_ratio(s.l[0], z.l[0])?, sqrt_ratio(s.l[1], z.l[1])?];
        let b =
            s.b.iter()
                .zip(&z.b)
                .map(|(&s, &z)| sqrt_ratio(s, z))
                .collect::<Option<Vec<f64>>>()?;
        let mut scaling = Self {
            l,
            b,
            q,
            lambda: Cone::default(),
        };
        scaling.lambda = scaling.apply(z, 1);
        Some(scaling)
    }

    /// W^power v, for power in {−2, −1, 1, 2}.
    fn apply(&self, v: &Cone, power: i32) -> Cone {
        let nonnegative = |x: f64, w: f64| match power {
            1 => x * w,
            -1 => x / w,
            2 => x * w * w,
            _ => x / (w * w),
        };
        Cone {
            l: [
                nonnegative(v.l[0], self.l[0]),
                nonnegative(v.l[1], self.l[1]),
            ],
            b: v.b
                .iter()
                .zip(&self.b)
                .map(|(&x, &w)| nonnegative(x, w))
                .collect(),
            q: v.q
                .iter()
                .zip(&self.q)
                .map(|(x, (w, wi))| match power {
                    1 => w * x,
                    -1 => wi * x,
                    2 => w * (w * x),
                    _ => wi * (wi * x),
                })
                .collect(),
        }
    }
}

/// The primal variables: λ and every contact's (a, β1, β2).
#[derive(Debug, Clone)]
struct Primal {
    lambda: f64,
    f: Vec<Vector3<f64>>,
}

impl Primal {
    fn axpy(&mut self, alpha: f64, o: &Primal) {
        self.lambda += alpha * o.lambda;
        for (a, b) in self.f.iter_mut().zip(&o.f) {
            *a += alpha * b;
        }
    }

    fn norm(&self) -> f64 {
        (self.lambda * self.lambda + self.f.iter().map(|v| v.norm_squared()).sum::<f64>()).sqrt()
    }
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
    /// The equilibrium rows' right-hand side.
    pub g: Vec<f64>,
}

impl Structured {
    /// A problem of `bodies` bodies with `per` rows each.
    pub fn new(
        per: usize,
        bodies: usize,
        target: usize,
        contacts: Vec<ContactColumns>,
        cap: f64,
        g: Vec<f64>,
    ) -> Self {
        let bounded = (0..contacts.len())
            .filter(|&k| contacts[k].bound.is_some())
            .collect();
        debug_assert_eq!(g.len(), per * bodies);
        Self {
            per,
            target,
            contacts,
            bounded,
            column: [0.0; 6],
            cap,
            g,
        }
    }

    /// Aims the pull: the λ column on the target's rows.
    pub fn set_column(&mut self, column: &[f64]) {
        self.column = [0.0; 6];
        self.column[..column.len()].copy_from_slice(column);
    }

    fn rows(&self) -> usize {
        self.g.len()
    }

    /// E x.
    fn e(&self, x: &Primal) -> Vec<f64> {
        let per = self.per;
        let mut out = vec![0.0; self.rows()];
        let t0 = per * self.target;
        for r in 0..per {
            out[t0 + r] += self.column[r] * x.lambda;
        }
        for (c, f) in self.contacts.iter().zip(&x.f) {
            let va = c.on_a * f;
            for r in 0..per {
                out[per * c.a + r] += va[r];
            }
            if let Some((b, on_b)) = &c.b {
                let vb = on_b * f;
                for r in 0..per {
                    out[per * b + r] += vb[r];
                }
            }
        }
        out
    }

    /// Eᵀ y.
    fn et(&self, y: &[f64]) -> Primal {
        let per = self.per;
        let t0 = per * self.target;
        let lambda = (0..per).map(|r| self.column[r] * y[t0 + r]).sum();
        let rows = |i: usize| {
            let mut v = SMatrix::<f64, 6, 1>::zeros();
            v.as_mut_slice()[..per].copy_from_slice(&y[per * i..per * i + per]);
            v
        };
        let f = self
            .contacts
            .iter()
            .map(|c| {
                let mut v = c.on_a.transpose() * rows(c.a);
                if let Some((b, on_b)) = &c.b {
                    v += on_b.transpose() * rows(*b);
                }
                v
            })
            .collect();
        Primal { lambda, f }
    }

    /// G x.
    fn gx(&self, x: &Primal) -> Cone {
        Cone {
            l: [-x.lambda, x.lambda],
            b: self.bounded.iter().map(|&k| x.f[k][0]).collect(),
            q: self
                .contacts
                .iter()
                .zip(&x.f)
                .map(|(c, f)| Vector3::new(-c.mu * f[0], -f[1], -f[2]))
                .collect(),
        }
    }

    /// Gᵀ z.
    fn gt(&self, z: &Cone) -> Primal {
        let mut f: Vec<Vector3<f64>> = self
            .contacts
            .iter()
            .zip(&z.q)
            .map(|(c, q)| Vector3::new(-c.mu * q[0], -q[1], -q[2]))
            .collect();
        for (&k, &zb) in self.bounded.iter().zip(&z.b) {
            f[k][0] += zb;
        }
        Primal {
            lambda: z.l[1] - z.l[0],
            f,
        }
    }

    fn h(&self) -> Cone {
        Cone {
            l: [0.0, self.cap],
            b: self
                .bounded
                .iter()
                .map(|&k| self.contacts[k].bound.unwrap_or(0.0))
                .collect(),
            q: vec![Vector3::zeros(); self.contacts.len()],
        }
    }

    /// Solves along the current column.
    pub fn solve(&self) -> Result<Solution, Failure> {
        let (nb, nq) = (self.bounded.len(), self.contacts.len());
        let degree = (2 + nb + nq) as f64;
        let h = self.h();
        let g_norm = self.g.iter().map(|v| v * v).sum::<f64>().sqrt().max(1.0);
        let h_norm = h.norm().max(1.0);
        // The initial point (CVXOPT): the least-squares primal and dual points, shifted into
        // the cone.
        let identity = Scaling::identity(nb, nq);
        let kkt = Kkt::factor(self, &identity)?;
        let zero_primal = Primal {
            lambda: 0.0,
            f: vec![Vector3::zeros(); nq],
        };
        let (x, _, z0) = kkt.reduced(self, &identity, &zero_primal, &self.g, &h, 0);
        let mut s = z0.scaled(-1.0);
        let c = Primal {
            lambda: 1.0,
            f: vec![Vector3::zeros(); nq],
        };
        // −c = (1, 0…): the dual point.
        let (_, y, mut z) = kkt.reduced(
            self,
            &identity,
            &c,
            &vec![0.0; self.rows()],
            &Cone::zeros(nb, nq),
            0,
        );
        let shift = |v: &mut Cone| {
            let t = v.outside();
            if t >= -1e-8 {
                v.add_identity(1.0 + t.max(0.0));
            }
        };
        shift(&mut s);
        shift(&mut z);
        let (mut x, mut y) = (x, y);
        let mut best: Option<(f64, Solution)> = None;
        for iteration in 0..MAX_ITERATIONS {
            // Residuals: rx = c + Eᵀy + Gᵀz (c = −e_λ), ry = E x − g, rz = G x + s − h.
            let mut rx = self.et(&y);
            rx.axpy(1.0, &self.gt(&z));
            rx.lambda -= 1.0;
            let ry: Vec<f64> = self.e(&x).iter().zip(&self.g).map(|(a, b)| a - b).collect();
            let mut rz = self.gx(&x);
            rz.axpy(1.0, &s);
            rz.axpy(-1.0, &h);
            let gap = s.dot(&z);
            let mu = gap / degree;
            let primal =
                (ry.iter().map(|v| v * v).sum::<f64>().sqrt() / g_norm).max(rz.norm() / h_norm);
            let dual = rx.norm();
            let size = x.lambda.abs().max(1.0);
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
            let Some(scaling) = Scaling::at(&s, &z) else {
                return best.map(|(_, s)| s).ok_or(Failure::NotConverged);
            };
            let kkt = match Kkt::factor(self, &scaling) {
                Ok(kkt) => kkt,
                Err(e) => return best.map(|(_, s)| s).ok_or(e),
            };
            let neg = |p: &Primal| Primal {
                lambda: -p.lambda,
                f: p.f.iter().map(|v| -v).collect(),
            };
            let bx = neg(&rx);
            let by: Vec<f64> = ry.iter().map(|v| -v).collect();
            let bz = rz.scaled(-1.0);
            let lambda = &scaling.lambda;
            let ds_aff = lambda.product(lambda).scaled(-1.0);
            // The predictor only sets σ and the corrector: it is not refined.
            let aff = kkt.newton(self, &scaling, &bx, &by, &bz, &ds_aff, 0);
            let alpha_aff = s.step(&aff.ds).min(z.step(&aff.dz)).min(1.0);
            let sigma = (1.0 - alpha_aff).powi(3);
            // The corrector: (W⁻¹ ds_a) ∘ (W dz_a), with W⁻¹ ds_a = λ⋄(ds term) − W dz_a.
            let wdz = scaling.apply(&aff.dz, 1);
            let mut wids = lambda.divide(&ds_aff);
            wids.axpy(-1.0, &wdz);
            let mut ds = ds_aff;
            ds.axpy(-1.0, &wids.product(&wdz));
            ds.add_identity(sigma * mu);
            let step = kkt.newton(self, &scaling, &bx, &by, &bz, &ds, REFINEMENTS);
            let alpha = (0.99 * s.step(&step.ds).min(z.step(&step.dz))).min(1.0);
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

/// A Newton direction.
struct Step {
    dx: Primal,
    dy: Vec<f64>,
    dz: Cone,
    ds: Cone,
}

/// The factored Newton system at one scaling: H⁻¹ per block and the Cholesky factor of S.
struct Kkt {
    h_lambda: f64,
    /// H_k⁻¹ per contact.
    h_inv: Vec<Matrix3<f64>>,
    /// Lower Cholesky factor of S, row-major n × n.
    chol: Vec<f64>,
    n: usize,
}

impl Kkt {
    fn factor(p: &Structured, w: &Scaling) -> Result<Self, Failure> {
        let per = p.per;
        let n = p.rows();
        // H = Gᵀ W⁻² G, block by block.
        let h_lambda = 1.0 / (w.l[0] * w.l[0]) + 1.0 / (w.l[1] * w.l[1]);
        let mut h_inv = Vec::with_capacity(p.contacts.len());
        let mut bounded = p.bounded.iter().zip(&w.b).peekable();
        for (k, (c, (wm, _))) in p.contacts.iter().zip(&w.q).enumerate() {
            // H_k = D W⁻² D with D = diag(μ, 1, 1), so H_k⁻¹ = D⁻¹ W² D⁻¹ without inverting
            // (W² is well computed where W⁻² is not).
            let di = Matrix3::from_diagonal(&Vector3::new(1.0 / c.mu, 1.0, 1.0));
            let mut hi = di * (wm * wm) * di;
            if let Some((_, wb)) = bounded.next_if(|(j, _)| **j == k) {
                // The bound adds e₀e₀ᵀ / w_b²: Sherman–Morrison.
                let col = hi.column(0).into_owned();
                hi -= col * col.transpose() / (wb * wb + hi[(0, 0)]);
            }
            h_inv.push(hi);
        }
        // S = E H⁻¹ Eᵀ, its lower triangle (all the factorisation reads).
        let mut s = vec![0.0; n * n];
        let mut add = |i: usize, j: usize, m: &SMatrix<f64, 6, 6>| {
            for r in 0..per {
                for col in 0..per {
                    s[(per * i + r) * n + per * j + col] += m[(r, col)];
                }
            }
        };
        let col = SMatrix::<f64, 6, 1>::from_column_slice(&p.column);
        add(p.target, p.target, &(col * col.transpose() / h_lambda));
        for (c, hi) in p.contacts.iter().zip(&h_inv) {
            let ma = c.on_a * hi;
            add(c.a, c.a, &(ma * c.on_a.transpose()));
            if let Some((b, on_b)) = &c.b {
                let ab = ma * on_b.transpose();
                if c.a > *b {
                    add(c.a, *b, &ab);
                } else {
                    add(*b, c.a, &ab.transpose());
                }
                add(*b, *b, &(on_b * hi * on_b.transpose()));
            }
        }
        // In-place Cholesky, lower, row by row (the dot products run over contiguous rows).
        let scale = (0..n).map(|i| s[i * n + i]).fold(0.0, f64::max);
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        for j in 0..n {
            let (done, below) = s.split_at_mut((j + 1) * n);
            let row_j = &mut done[j * n..j * n + j + 1];
            let d = row_j[j] - dot(&row_j[..j], &row_j[..j]);
            if d.is_nan() || d <= 1e-13 * scale {
                return Err(Failure::Singular);
            }
            let d = d.sqrt();
            row_j[j] = d;
            let row_j = &row_j[..j];
            for row_i in below.chunks_exact_mut(n) {
                row_i[j] = (row_i[j] - dot(&row_i[..j], row_j)) / d;
            }
        }
        Ok(Self {
            h_lambda,
            h_inv,
            chol: s,
            n,
        })
    }

    fn h_solve(&self, r: &Primal) -> Primal {
        Primal {
            lambda: r.lambda / self.h_lambda,
            f: self.h_inv.iter().zip(&r.f).map(|(h, v)| h * v).collect(),
        }
    }

    fn s_solve(&self, mut b: Vec<f64>) -> Vec<f64> {
        let (n, l) = (self.n, &self.chol);
        for i in 0..n {
            let mut v = b[i];
            for k in 0..i {
                v -= l[i * n + k] * b[k];
            }
            b[i] = v / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = b[i];
            for k in i + 1..n {
                v -= l[k * n + i] * b[k];
            }
            b[i] = v / l[i * n + i];
        }
        b
    }

    /// Solves  Eᵀdy + Gᵀdz = bx,  E dx = by,  G dx − W² dz = r3  for (dx, dy, dz), refined
    /// by [`REFINEMENTS`] steps on the residual of the whole system (near the solution W²
    /// spans many orders of magnitude, and one elimination loses digits).
    fn reduced(
        &self,
        p: &Structured,
        w: &Scaling,
        bx: &Primal,
        by: &[f64],
        r3: &Cone,
        refinements: usize,
    ) -> (Primal, Vec<f64>, Cone) {
        let (mut dx, mut dy, mut dz) = self.eliminate(p, w, bx, by, r3);
        for _ in 0..refinements {
            // The residuals of the three block rows.
            let mut ex = bx.clone();
            ex.axpy(-1.0, &p.et(&dy));
            ex.axpy(-1.0, &p.gt(&dz));
            let ey: Vec<f64> = p.e(&dx).iter().zip(by).map(|(a, b)| b - a).collect();
            let mut ez = r3.clone();
            ez.axpy(-1.0, &p.gx(&dx));
            ez.axpy(1.0, &w.apply(&dz, 2));
            let (cx, cy, cz) = self.eliminate(p, w, &ex, &ey, &ez);
            dx.axpy(1.0, &cx);
            for (a, b) in dy.iter_mut().zip(&cy) {
                *a += b;
            }
            dz.axpy(1.0, &cz);
        }
        (dx, dy, dz)
    }

    fn eliminate(
        &self,
        p: &Structured,
        w: &Scaling,
        bx: &Primal,
        by: &[f64],
        r3: &Cone,
    ) -> (Primal, Vec<f64>, Cone) {
        let mut r1 = p.gt(&w.apply(r3, -2));
        r1.axpy(1.0, bx);
        let t = self.h_solve(&r1);
        let rhs: Vec<f64> = p.e(&t).iter().zip(by).map(|(a, b)| a - b).collect();
        let dy = self.s_solve(rhs);
        let mut dx = t;
        dx.axpy(-1.0, &self.h_solve(&p.et(&dy)));
        let mut gdx = p.gx(&dx);
        gdx.axpy(-1.0, r3);
        let dz = w.apply(&gdx, -2);
        (dx, dy, dz)
    }

    /// The Newton step: also  G dx + ds = bz,  W⁻¹ ds + W dz = λ ⋄ d_s.
    #[allow(clippy::too_many_arguments)]
    fn newton(
        &self,
        p: &Structured,
        w: &Scaling,
        bx: &Primal,
        by: &[f64],
        bz: &Cone,
        d_s: &Cone,
        refinements: usize,
    ) -> Step {
        let wu = w.apply(&w.lambda.divide(d_s), 1);
        let mut r3 = bz.clone();
        r3.axpy(-1.0, &wu);
        let (dx, dy, dz) = self.reduced(p, w, bx, by, &r3, refinements);
        let mut ds = wu;
        ds.axpy(-1.0, &w.apply(&dz, 2));
        Step { dx, dy, dz, ds }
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
        let w = Scaling::at(&s, &z).unwrap();
        let a = w.apply(&z, 1);
        let b = w.apply(&s, -1);
        let mut d = a.clone();
        d.axpy(-1.0, &b);
        assert!(d.norm() < 1e-12, "{a:?} {b:?}");
        let back = w.apply(&w.apply(&s, 2), -2);
        let mut e = back.clone();
        e.axpy(-1.0, &s);
        assert!(e.norm() < 1e-12);
    }
}
