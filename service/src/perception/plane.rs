//! The support plane: the ground the pile stands on, found by RANSAC on a subsample of the
//! cloud and refined by least squares on its inliers, with each point's tolerance set by the
//! depth noise at its range.
//!
//! With a known world frame the plane is constrained to be within `max_tilt_deg` of
//! horizontal (perpendicular to gravity); without one ([`fit`] with `up = None`) the
//! dominant plane facing the camera wins.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

use super::NoiseModel;

/// The support plane's parameters (`[perception.plane]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlaneParams {
    /// RANSAC hypotheses, at most: it stops as soon as a plane with more support than the
    /// best so far has become unlikely ([`RANSAC_CONFIDENCE`]).
    pub iterations: usize,
    /// The fit looks at every `stride`-th point (valid or not) of the cloud: a 848×480
    /// frame has far more points than a plane needs.
    pub stride: usize,
    /// RANSAC looks at every `sample_stride`-th of those.
    pub sample_stride: usize,
    /// A point is on the plane within this many σ of the depth noise at its range...
    pub inlier_sigmas: f64,
    /// ... and never closer than this, m (the plane's own roughness).
    pub min_inlier_m: f64,
    /// With a known world frame: the plane's normal may be this far from vertical, degrees.
    pub max_tilt_deg: f64,
    /// At least this share of the valid points must lie on the plane.
    pub min_support: f64,
}

impl Default for PlaneParams {
    fn default() -> Self {
        Self {
            iterations: 200,
            stride: 3,
            sample_stride: 13,
            inlier_sigmas: 3.0,
            min_inlier_m: 0.008,
            max_tilt_deg: 25.0,
            min_support: 0.05,
        }
    }
}

/// RANSAC stops once the chance that none of its hypotheses so far came from three points
/// of the best plane's support is below 1 − this.
pub const RANSAC_CONFIDENCE: f64 = 0.9999;

/// A plane `normal · p = offset`, normal unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Offset along the normal, m.
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` from the plane (positive on the normal's side), m.
    pub fn distance(&self, p: [f32; 3]) -> f64 {
        let n = self.normal;
        n[0] * p[0] as f64 + n[1] * p[1] as f64 + n[2] * p[2] as f64 - self.offset
    }
}

/// A fitted support plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFit {
    /// The plane, its normal pointing towards the camera (up, out of the ground).
    pub plane: Plane,
    /// Points within tolerance, of the valid points looked at.
    pub inliers: usize,
    /// Valid points looked at.
    pub valid: usize,
    /// RMS distance of the inliers, m.
    pub rms_m: f64,
}

/// Why no support plane was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlaneError {
    /// Too few valid points to fit anything.
    #[error("only {0} valid depth points: not enough to find the ground")]
    TooFewPoints(usize),
    /// The best plane carries too little of the cloud.
    #[error(
        "no support plane: the best candidate holds {inliers} of {valid} points, \
         under the required {required:.0}%"
    )]
    NoSupport {
        /// Points on the best plane.
        inliers: usize,
        /// Valid points.
        valid: usize,
        /// The required share, percent.
        required: f64,
    },
}

/// Fits the support plane to `points` (NaN = no data), seen from `eye` (the camera centre,
/// in the points' frame). `up`, when known, is the world's up direction; the normal must
/// then be within `max_tilt_deg` of it. `fx` and `noise` set each point's tolerance.
pub fn fit(
    points: &[[f32; 3]],
    eye: [f64; 3],
    up: Option<[f64; 3]>,
    fx: f64,
    noise: &NoiseModel,
    params: &PlaneParams,
) -> Result<PlaneFit, PlaneError> {
    let valid: Vec<[f32; 3]> = points
        .iter()
        .step_by(params.stride.max(1))
        .copied()
        .filter(|p| !p[0].is_nan())
        .collect();
    if valid.len() < 100 {
        return Err(PlaneError::TooFewPoints(valid.len()));
    }
    let tolerance = |p: &[f32; 3]| -> f64 {
        let range = (v(*p) - Vector3::from(eye)).norm();
        (params.inlier_sigmas * noise.sigma_m(range, fx)).max(params.min_inlier_m)
    };
    let sample: Vec<[f32; 3]> = valid
        .iter()
        .step_by(params.sample_stride.max(1))
        .copied()
        .collect();
    let tol: Vec<f64> = sample.iter().map(tolerance).collect();
    let cos_tilt = params.max_tilt_deg.to_radians().cos();
    // Deterministic: the same frame gives the same plane.
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let mut best: Option<(usize, Plane)> = None;
    let mut needed = params.iterations;
    let mut tried = 0;
    while tried < needed {
        tried += 1;
        let pick = |rng: &mut ChaCha8Rng| sample[rng.random_range(0..sample.len())];
        let Some(plane) = through(pick(&mut rng), pick(&mut rng), pick(&mut rng), eye) else {
            continue;
        };
        if let Some(up) = up
            && Vector3::from(plane.normal).dot(&Vector3::from(up)) < cos_tilt
        {
            continue;
        }
        let count = sample
            .iter()
            .zip(&tol)
            .filter(|(p, t)| plane.distance(**p).abs() <= **t)
            .count();
        if best.is_none_or(|(c, _)| count > c) {
            best = Some((count, plane));
            // Hypotheses enough that one of them drew three of these inliers.
            let share = count as f64 / sample.len() as f64;
            let miss = 1.0 - share.powi(3);
            if miss < 1.0 {
                let n = ((1.0 - RANSAC_CONFIDENCE).ln() / miss.max(1e-12).ln()).ceil();
                needed = needed.min(n.max(1.0) as usize);
            }
        }
    }
    let Some((_, mut plane)) = best else {
        return Err(PlaneError::NoSupport {
            inliers: 0,
            valid: valid.len(),
            required: params.min_support * 100.0,
        });
    };
    // Refine: least squares on the inliers, twice (the first pass tightens the inlier set),
    // then count and measure the inliers of the final plane.
    let all_tol: Vec<f64> = valid.iter().map(tolerance).collect();
    let members = |plane: &Plane| -> Vec<[f32; 3]> {
        valid
            .iter()
            .zip(&all_tol)
            .filter(|(p, t)| plane.distance(**p).abs() <= **t)
            .map(|(p, _)| *p)
            .collect()
    };
    for _ in 0..2 {
        if let Some(refined) = least_squares(&members(&plane), eye) {
            plane = refined;
        }
    }
    let on_plane = members(&plane);
    let inliers = on_plane.len();
    let rms = (on_plane
        .iter()
        .map(|p| plane.distance(*p).powi(2))
        .sum::<f64>()
        / inliers.max(1) as f64)
        .sqrt();
    if (inliers as f64) < params.min_support * valid.len() as f64 {
        return Err(PlaneError::NoSupport {
            inliers,
            valid: valid.len(),
            required: params.min_support * 100.0,
        });
    }
    Ok(PlaneFit {
        plane,
        inliers,
        valid: valid.len(),
        rms_m: rms,
    })
}

/// The plane through three points, its normal towards `eye`; `None` if they are collinear.
fn through(a: [f32; 3], b: [f32; 3], c: [f32; 3], eye: [f64; 3]) -> Option<Plane> {
    let a = v(a);
    let n = (v(b) - a).cross(&(v(c) - a));
    let len = n.norm();
    if len < 1e-9 {
        return None;
    }
    Some(facing(n / len, a, eye))
}

/// The least-squares plane of `points` (centroid and least principal axis); `None` for
/// fewer than three points.
fn least_squares(points: &[[f32; 3]], eye: [f64; 3]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let centroid = points.iter().map(|p| v(*p)).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = v(*p) - centroid;
        cov += d * d.transpose();
    }
    let eigen = SymmetricEigen::new(cov / n);
    let (k, _) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let normal = eigen.eigenvectors.column(k).into_owned();
    Some(facing(normal.normalize(), centroid, eye))
}

/// The plane with normal ±`n` through `p`, oriented so the eye is on its positive side.
fn facing(n: Vector3<f64>, p: Vector3<f64>, eye: [f64; 3]) -> Plane {
    let eye = Vector3::from(eye);
    let n = if n.dot(&(eye - p)) < 0.0 { -n } else { n };
    Plane {
        normal: [n.x, n.y, n.z],
        offset: n.dot(&p),
    }
}

fn v(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The defaults, looking at every point of these small clouds.
    fn every_point() -> PlaneParams {
        PlaneParams {
            stride: 1,
            ..PlaneParams::default()
        }
    }

    /// A noisy ground z = 0 seen from 1.5 m, with a box-shaped bump on it.
    fn ground_with_bump(seed: u64) -> Vec<[f32; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut points = Vec::new();
        for i in 0..200 {
            for j in 0..200 {
                let (x, y) = (i as f32 * 0.01 - 1.0, j as f32 * 0.01 - 1.0);
                let z = if x.abs() < 0.3 && y.abs() < 0.3 {
                    0.2
                } else {
                    0.0
                };
                let noise: f32 = rng.random_range(-0.004..0.004);
                points.push([x, y, z + noise]);
            }
        }
        points.push([f32::NAN; 3]);
        points
    }

    #[test]
    fn the_ground_is_found_under_a_pile_with_or_without_gravity() {
        let points = ground_with_bump(1);
        for up in [Some([0.0, 0.0, 1.0]), None] {
            let fit = fit(
                &points,
                [0.0, -1.0, 1.5],
                up,
                420.0,
                &NoiseModel::default(),
                &PlaneParams::default(),
            )
            .unwrap();
            assert!(fit.plane.normal[2] > 0.9999, "{:?}", fit.plane);
            assert!(fit.plane.offset.abs() < 0.001, "{:?}", fit.plane);
            // The bump (9 % of the points) is not ground.
            let share = fit.inliers as f64 / fit.valid as f64;
            assert!((0.89..0.92).contains(&share), "{share}");
        }
    }

    #[test]
    fn a_wall_is_not_the_ground_when_gravity_is_known() {
        // Mostly wall (x = 0), a little ground.
        let mut points = Vec::new();
        for i in 0..200 {
            for j in 0..100 {
                points.push([0.0, i as f32 * 0.01, j as f32 * 0.01]);
            }
        }
        for i in 0..100 {
            for j in 0..60 {
                points.push([0.05 + i as f32 * 0.01, j as f32 * 0.01, 0.0]);
            }
        }
        let fit = fit(
            &points,
            [1.0, 1.0, 1.5],
            Some([0.0, 0.0, 1.0]),
            420.0,
            &NoiseModel::default(),
            &every_point(),
        )
        .unwrap();
        assert!(fit.plane.normal[2] > 0.999, "{:?}", fit.plane);
    }

    #[test]
    fn no_plane_in_too_few_points_is_an_error() {
        let points = vec![[0.0f32, 0.0, 1.0]; 10];
        let e = fit(
            &points,
            [0.0; 3],
            None,
            420.0,
            &NoiseModel::default(),
            &every_point(),
        )
        .unwrap_err();
        assert_eq!(e, PlaneError::TooFewPoints(10));
    }
}
