//! The manifold sampled on a Fibonacci sphere, and its exact minimum by refinement.
//!
//! The set of pulls an object resists is convex, and its boundary along direction d is the
//! effort ε(d). The smallest pull that frees the object is the point of that boundary
//! nearest the origin. From a sample, [`Problem::along`]'s supporting normal u (u·d = 1)
//! bounds every other direction: ε(d') ≤ ε(d) / (u·d'), least at d' = u / ‖u‖, which is at
//! most ε(d). Re-aiming along u therefore never climbs, and stops where the direction is
//! its own normal: the nearest boundary point. The landscape over the sphere has several
//! such points (a box has one per face), so the search starts from the best few samples.

use serde::Deserialize;

use super::{Effort, Hit, MechanicsError, Problem};

/// How the sphere is sampled and the minimum refined (`[mechanics.search]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchParams {
    /// Directions on the Fibonacci sphere.
    pub samples: usize,
    /// The best this many samples start a refinement each.
    pub starts: usize,
    /// At most this many re-aims per start.
    pub steps: usize,
}

impl Default for SearchParams {
    fn default() -> Self {
        Self {
            samples: 32,
            starts: 2,
            steps: 8,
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
        let moved = (0..3)
            .map(|i| (next[i] - best.0.direction[i]).powi(2))
            .sum::<f64>();
        if moved < 1e-12 {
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
    let mut solves = samples.len();
    // The best samples, least first (at the cap last).
    let mut order: Vec<usize> = (0..samples.len()).collect();
    let key = |s: &Sample| s.newtons.unwrap_or(f64::INFINITY);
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
