//! The manifold sampled on a Fibonacci sphere, and its exact minimum.
//!
//! The set of pulls an object resists is convex, and its boundary along direction d is the
//! effort ε(d). The smallest pull that frees the object is the point of that boundary
//! nearest the origin. From a sample, [`Problem::along`]'s supporting normal u (u·d = 1)
//! bounds every other direction: ε(d') ≤ ε(d) / (u·d'), least at d' = u / ‖u‖, which is at
//! most ε(d). Re-aiming along u therefore never climbs, and stops where the direction is
//! its own normal: the nearest boundary point. The landscape over the sphere has several
//! such points (a box has one per face), so the search starts from the best few samples.
//!
//! Two searches use this ([`Method`]):
//! - **certified** (the default): the points found, ε(d)·d (or the cap where the object
//!   holds beyond it), lie in the convex set of resisted pulls, so their convex hull does
//!   too, and the distance L from the origin to the hull's nearest face is a lower bound on
//!   the least effort; the best effort found, U, is an upper one. Each further solve goes
//!   along the nearest face's normal: it either lands within the tolerance of L or adds a
//!   point beyond that face (the expanding-polytope step of EPA). Once a solve's supporting
//!   plane promises an effort within the tolerance of L along its own normal (ε(u) ≤
//!   ε(d)·(u·d)), the next solve goes there instead. The search stops when
//!   U ≤ L·(1 + tolerance), so the minimum is proven, and the best direction is polished by
//!   re-aiming until it is its own normal to within the normals' precision. Samples that do
//!   not enclose the origin, or a gap still open after `max_solves`, fall back to the
//!   refined search from the samples solved.
//! - **refined**: the best `starts` samples are re-aimed, with no proof that no other
//!   basin is lower.

use nalgebra::Vector3;
use serde::Deserialize;

use super::polytope::Polytope;
use super::{Effort, Hit, MechanicsError, Problem};

/// How the minimum is found (`[mechanics.search] method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Proven to within `tolerance` by an expanding polytope, then refined.
    Certified,
    /// The best samples refined, unproven.
    Refined,
}

impl Method {
    /// Its name in the config and the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Method::Certified => "certified",
            Method::Refined => "refined",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        super::assess::named(
            s,
            [Method::Certified, Method::Refined],
            Method::name,
            "search method",
        )
    }
}

/// How the sphere is sampled and the minimum found (`[mechanics.search]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchParams {
    /// The search.
    pub method: Method,
    /// Directions on the Fibonacci sphere. The certified search adds its own where the
    /// minimum is, so 8 do (the same least efforts as 16 on the mechanics bench's objects
    /// and end to end, with 8 to 21 % fewer solves); the refined search wants 16 to 32.
    pub samples: usize,
    /// The refined search: the best this many samples start a refinement each.
    pub starts: usize,
    /// At most this many re-aims per refinement (and for the certified search's polish).
    pub steps: usize,
    /// The certified search: the least effort found is at most this share above the
    /// proven lower bound.
    pub tolerance: f64,
    /// The certified search: at most this many solves, samples included, before it falls
    /// back to refining.
    pub max_solves: usize,
}

impl Default for SearchParams {
    fn default() -> Self {
        Self {
            method: Method::Certified,
            samples: 8,
            starts: 2,
            steps: 8,
            tolerance: 0.01,
            max_solves: 96,
        }
    }
}

impl SearchParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(4..=4096).contains(&self.samples) {
            return Err((
                "samples".into(),
                format!("must be between 4 and 4096, got {}", self.samples),
            ));
        }
        if !(1..=self.samples).contains(&self.starts) {
            return Err((
                "starts".into(),
                format!("must be between 1 and samples, got {}", self.starts),
            ));
        }
        if self.steps > 100 {
            return Err((
                "steps".into(),
                format!("must be at most 100, got {}", self.steps),
            ));
        }
        if !(self.tolerance.is_finite() && (1e-4..=1.0).contains(&self.tolerance)) {
            return Err((
                "tolerance".into(),
                format!("must be between 0.0001 and 1, got {}", self.tolerance),
            ));
        }
        if !(self.samples..=100_000).contains(&self.max_solves) {
            return Err((
                "max_solves".into(),
                format!(
                    "must be between samples ({}) and 100000, got {}",
                    self.samples, self.max_solves
                ),
            ));
        }
        Ok(())
    }
}

/// `n` directions spread evenly over the unit sphere: z_i = 1 − (2i+1)/n, φ_i = i·π(3 − √5).
pub fn fibonacci(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2 * i + 1) as f64 / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = i as f64 * golden;
            [r * phi.cos(), r * phi.sin(), z]
        })
        .collect()
}

/// The effort along one direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Unit direction, world frame.
    pub direction: [f64; 3],
    /// The effort there (see [`Effort::newtons`]).
    pub newtons: Option<f64>,
}

/// An object's manifold: its samples and its minimum.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifold {
    /// The effort along every sample direction.
    pub samples: Vec<Sample>,
    /// The least effort found and where.
    pub minimum: Sample,
    /// The solve there (its relaxation flags).
    pub effort: Effort,
    /// Solves spent, samples included.
    pub solves: usize,
}

/// A re-aim counts as a step down when the effort falls by more than this share: below it,
/// what falls is the solvers' precision (the structured one agrees with clarabel to 3e-5),
/// not the effort.
const FALL: f64 = 1e-5;

/// A supporting normal this close to the direction solved, radians, is that direction:
/// the structured solver's normals agree with clarabel's to 4e-3, so a re-aim by less
/// moves within their error.
const AIM: f64 = 4e-3;

/// The cosine between unit directions `a` and `b`.
fn cos(a: [f64; 3], b: [f64; 3]) -> f64 {
    Vector3::from(a).dot(&Vector3::from(b))
}

/// Whether unit directions `a` and `b` are within [`AIM`] of each other.
fn same_aim(a: [f64; 3], b: [f64; 3]) -> bool {
    1.0 - cos(a, b) < 0.5 * AIM * AIM
}

/// The bound a solve's supporting plane puts on the effort along its own normal n: the
/// set of resisted pulls lies on the origin's side of the plane through ε(d)·d, so
/// ε(n) ≤ ε(d)·(n·d), below ε(d) wherever n ≠ d.
fn promised(sample: &Sample, hit: &Hit) -> Option<(f64, [f64; 3])> {
    let (n, e) = (hit.normal?, sample.newtons?);
    Some((e * cos(n, sample.direction), n))
}

/// Re-aims from `start`, solved as `hit`, along the supporting normals until the effort
/// stops falling. Returns the best direction and its effort, and the solves spent.
pub fn refine(
    problem: &mut Problem,
    start: [f64; 3],
    mut hit: Hit,
    steps: usize,
) -> Result<(Sample, Effort, usize), MechanicsError> {
    let mut best = (
        Sample {
            direction: start,
            newtons: hit.effort.newtons,
        },
        hit.effort,
    );
    let mut solves = 0;
    for _ in 0..steps {
        let Some(next) = hit.normal else { break };
        if same_aim(next, best.0.direction) {
            break;
        }
        let trial = problem.along(next)?;
        solves += 1;
        match (trial.effort.newtons, best.0.newtons) {
            (Some(t), Some(b)) if t < b * (1.0 - FALL) => {}
            (Some(_), None) => {}
            _ => break,
        }
        best = (
            Sample {
                direction: next,
                newtons: trial.effort.newtons,
            },
            trial.effort,
        );
        hit = trial;
    }
    Ok((best.0, best.1, solves))
}

/// Samples the manifold of `problem` and finds its minimum.
pub fn search(problem: &mut Problem, params: &SearchParams) -> Result<Manifold, MechanicsError> {
    let mut samples = Vec::with_capacity(params.samples);
    let mut hits = Vec::with_capacity(params.samples);
    for d in fibonacci(params.samples) {
        let hit = problem.along(d)?;
        samples.push(Sample {
            direction: d,
            newtons: hit.effort.newtons,
        });
        hits.push(hit);
    }
    match params.method {
        Method::Refined => refine_best(problem, samples, &hits, params),
        Method::Certified => certify(problem, samples, hits, params),
    }
}

/// The least effort of a sample, the cap's samples last.
fn key(s: &Sample) -> f64 {
    s.newtons.unwrap_or(f64::INFINITY)
}

/// The refined search from `samples` already solved (as `hits`): the best `starts` are
/// re-aimed.
fn refine_best(
    problem: &mut Problem,
    samples: Vec<Sample>,
    hits: &[Hit],
    params: &SearchParams,
) -> Result<Manifold, MechanicsError> {
    let mut solves = samples.len();
    // The best samples, least first (at the cap last).
    let mut order: Vec<usize> = (0..samples.len()).collect();
    order.sort_by(|&a, &b| key(&samples[a]).total_cmp(&key(&samples[b])));
    let mut minimum = samples[order[0]];
    let mut effort = hits[order[0]].effort;
    for &i in order.iter().take(params.starts) {
        if samples[i].newtons.is_none() {
            break;
        }
        let (found, e, spent) = refine(problem, samples[i].direction, hits[i], params.steps)?;
        solves += spent;
        if key(&found) < key(&minimum) {
            minimum = found;
            effort = e;
        }
    }
    Ok(Manifold {
        samples,
        minimum,
        effort,
        solves,
    })
}

/// The certified search from `samples` already solved (see the module's docs).
fn certify(
    problem: &mut Problem,
    mut samples: Vec<Sample>,
    mut hits: Vec<Hit>,
    params: &SearchParams,
) -> Result<Manifold, MechanicsError> {
    let cap = problem.cap_n();
    let point = |s: &Sample| Vector3::from(s.direction) * s.newtons.unwrap_or(cap);
    let points: Vec<Vector3<f64>> = samples.iter().map(point).collect();
    let Some(mut hull) = Polytope::around_origin(&points) else {
        tracing::debug!("certified search: the samples do not enclose the origin; refining");
        return refine_best(problem, samples, &hits, params);
    };
    let mut best = (0..samples.len())
        .min_by(|&a, &b| key(&samples[a]).total_cmp(&key(&samples[b])))
        .expect("at least 4 samples");
    loop {
        let face = hull.nearest();
        let lower = face.offset;
        let upper = samples[best].newtons.unwrap_or(cap);
        if upper <= lower * (1.0 + params.tolerance) {
            break;
        }
        if samples.len() >= params.max_solves {
            tracing::debug!(
                lower,
                upper,
                "certified search: the gap is open after {} solves; refining",
                samples.len()
            );
            return refine_best(problem, samples, &hits, params);
        }
        // Along the nearest face's normal, unless a solve's supporting plane already
        // promises an effort within the tolerance of the bound along its own normal, not
        // yet solved: that solve closes the gap, and is the polish's first re-aim too.
        let closing = hits
            .iter()
            .zip(&samples)
            .filter_map(|(h, s)| promised(s, h))
            .filter(|&(bound, n)| {
                bound <= lower * (1.0 + params.tolerance)
                    && !samples.iter().any(|s| same_aim(s.direction, n))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let d = closing.map_or(face.normal.into(), |(_, n)| n);
        let hit = problem.along(d)?;
        let s = Sample {
            direction: d,
            newtons: hit.effort.newtons,
        };
        // A point not beyond the face means ε(d) ≤ lower: the gap closes on the next pass.
        hull.add(point(&s));
        samples.push(s);
        hits.push(hit);
        if key(&s) < key(&samples[best]) {
            best = samples.len() - 1;
        }
    }
    let mut solves = samples.len();
    let (mut minimum, mut effort) = (samples[best], hits[best].effort);
    if minimum.newtons.is_some() {
        let (found, e, spent) = refine(problem, minimum.direction, hits[best], params.steps)?;
        solves += spent;
        if key(&found) < key(&minimum) {
            (minimum, effort) = (found, e);
        }
    }
    Ok(Manifold {
        samples,
        minimum,
        effort,
        solves,
    })
}
