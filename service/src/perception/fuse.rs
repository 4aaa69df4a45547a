//! Temporal fusion: consecutive depth frames of a scene that stands still, merged pixel by
//! pixel into one image with less noise.
//!
//! Per pixel: the valid samples (0 = no data is not a sample), their median, the samples
//! within `outlier_sigmas` σ of the median (σ from the camera's [`NoiseModel`] at that
//! depth: a flying pixel or a stray match in one frame is dropped, not averaged in), and the
//! mean of those. A pixel seen in too few frames stays without data rather than trusting a
//! single reading. With n frames the noise of a still surface shrinks by about √n.

use serde::Deserialize;

use super::NoiseModel;

/// Temporal fusion's parameters (`[perception.fusion]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionParams {
    /// A sample further than this many σ from the pixel's median is an outlier.
    pub outlier_sigmas: f64,
    /// A pixel needs valid, agreeing samples in at least this share of the frames.
    pub min_agreeing: f64,
    /// The tolerances counted in σ (smoothing, depth jumps, ground) take n fused frames to
    /// shrink the noise by n to this power. Each fused pixel's noise does shrink by √n
    /// (0.5, the default), but the edge-preserving smoothing after it does not gain as much
    /// on the narrower band: on the simulated piles the smoothed depth's residual shrinks by
    /// 1.5–1.9 over 5 frames, not 2.2 (the `noise_probe` example).
    pub noise_exponent: f64,
    /// Fused frames are smoothed less: see [`FusionParams::smoothing_radius`]. Off by
    /// default: on simulated piles it finds more objects in 5 fused frames, but it merges a
    /// plank with the two blocks it lies across (see `config/stictiond.toml`).
    pub shrink_smoothing: bool,
}

impl FusionParams {
    /// How many times smaller the noise of `frames` fused frames is taken to be than one
    /// frame's: `frames` to the power [`FusionParams::noise_exponent`].
    pub fn noise_shrink(&self, frames: usize) -> f64 {
        (frames.max(1) as f64).powf(self.noise_exponent)
    }

    /// The segmentation's smoothing radius for `frames` fused frames, `radius` being one
    /// frame's. With [`FusionParams::shrink_smoothing`], the radius whose smoothing leaves
    /// the fused depth about as noisy as one frame's smoothed depth: the window's width
    /// 2r + 1 times the fusion's [`FusionParams::noise_shrink`] nearest one frame's
    /// 2·`radius` + 1 (never wider). The normals and the creases then see about the noise
    /// they see on one frame (the `noise_probe` example, piles 1–20: 0.19–0.24 of one
    /// frame's σ with 5 frames at radius 1, 0.26–0.30 with one at radius 2), and the edges
    /// the smoothing blurs are sharper. With radius 2 and exponent 0.5: 2 for one frame, 1
    /// for 2 to 6 frames, 0 from 7.
    pub fn smoothing_radius(&self, radius: usize, frames: usize) -> usize {
        if !self.shrink_smoothing {
            return radius;
        }
        let width = (2 * radius + 1) as f64 / self.noise_shrink(frames);
        (((width - 1.0) / 2.0).round().max(0.0) as usize).min(radius)
    }
}

impl Default for FusionParams {
    fn default() -> Self {
        Self {
            outlier_sigmas: 3.0,
            min_agreeing: 0.5,
            noise_exponent: 0.5,
            shrink_smoothing: false,
        }
    }
}

/// Most frames one fusion takes.
pub const MAX_FRAMES: usize = 32;

/// A fused depth image.
#[derive(Debug, Clone, PartialEq)]
pub struct Fused {
    /// Depth per pixel, m; NaN where there is no data.
    pub depth_m: Vec<f32>,
    /// Samples averaged per pixel.
    pub samples: Vec<u8>,
}

/// Why frames cannot be fused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FuseError {
    /// Nothing to fuse, or more than [`MAX_FRAMES`].
    #[error("{0} frames: fusion takes 1 to {MAX_FRAMES}")]
    FrameCount(usize),
    /// The frames are not the same size.
    #[error("frame {index} has {len} pixels, the first has {first}")]
    Size {
        /// Which frame.
        index: usize,
        /// Its pixel count.
        len: usize,
        /// The first frame's.
        first: usize,
    },
}

/// Fuses `frames` (z16 units of `depth_scale_m`) of a still scene, seen by a camera of focal
/// length `fx` pixels.
pub fn fuse(
    frames: &[&[u16]],
    depth_scale_m: f32,
    fx: f64,
    noise: &NoiseModel,
    params: &FusionParams,
) -> Result<Fused, FuseError> {
    if frames.is_empty() || frames.len() > MAX_FRAMES {
        return Err(FuseError::FrameCount(frames.len()));
    }
    let n = frames[0].len();
    if let Some((index, f)) = frames.iter().enumerate().find(|(_, f)| f.len() != n) {
        return Err(FuseError::Size {
            index,
            len: f.len(),
            first: n,
        });
    }
    let needed = ((params.min_agreeing * frames.len() as f64).ceil() as usize).max(1);
    if frames.len() == 1 {
        // One frame: nothing to agree on; every reading stands.
        let depth_m = frames[0]
            .iter()
            .map(|&d| {
                if d == 0 {
                    f32::NAN
                } else {
                    d as f32 * depth_scale_m
                }
            })
            .collect();
        let samples = frames[0].iter().map(|&d| u8::from(d != 0)).collect();
        return Ok(Fused { depth_m, samples });
    }
    let scale = depth_scale_m as f64;
    let mut depth_m = vec![f32::NAN; n];
    let mut samples = vec![0u8; n];
    let mut values = [0u16; MAX_FRAMES];
    for i in 0..n {
        let mut k = 0;
        for f in frames {
            if f[i] != 0 {
                values[k] = f[i];
                k += 1;
            }
        }
        if k < needed {
            continue;
        }
        let valid = &mut values[..k];
        valid.sort_unstable();
        // The lower median for even counts: a stray far reading does not pull it.
        let median = valid[(k - 1) / 2] as f64 * scale;
        let band = params.outlier_sigmas * noise.sigma_m(median, fx);
        let (mut sum, mut count) = (0.0, 0usize);
        for &d in valid.iter() {
            let z = d as f64 * scale;
            if (z - median).abs() <= band {
                sum += z;
                count += 1;
            }
        }
        if count >= needed {
            depth_m[i] = (sum / count as f64) as f32;
            samples[i] = count as u8;
        }
    }
    Ok(Fused { depth_m, samples })
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// `count` frames of a wall at 1.5 m with D435 noise and 10 % dropouts, in 0.1 mm units.
    fn frames(count: usize, seed: u64) -> Vec<Vec<u16>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sigma = NoiseModel::default().sigma_m(1.5, 420.0);
        (0..count)
            .map(|_| {
                (0..20_000)
                    .map(|_| {
                        if rng.random::<f64>() < 0.1 {
                            0
                        } else {
                            ((1.5 + sigma * gaussian(&mut rng)) * 1e4).round() as u16
                        }
                    })
                    .collect()
            })
            .collect()
    }

    fn spread(depth: &[f32]) -> f64 {
        let v: Vec<f64> = depth
            .iter()
            .filter(|d| !d.is_nan())
            .map(|&d| d as f64)
            .collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn five_still_frames_shrink_the_noise_by_about_root_five() {
        let f = frames(5, 1);
        let refs: Vec<&[u16]> = f.iter().map(|f| f.as_slice()).collect();
        let noise = NoiseModel::default();
        let one = fuse(&refs[..1], 1e-4, 420.0, &noise, &FusionParams::default()).unwrap();
        let five = fuse(&refs, 1e-4, 420.0, &noise, &FusionParams::default()).unwrap();
        let ratio = spread(&one.depth_m) / spread(&five.depth_m);
        eprintln!("5 fused frames: noise {ratio:.3}x smaller");
        // Not quite √5 = 2.24: with 10 % dropouts a pixel averages 5 samples with p = 0.59,
        // 4 with p = 0.33 and 3 with p = 0.07, so the expected ratio is
        // 1/√(0.59/5 + 0.33/4 + 0.07/3) ≈ 2.1.
        assert!((1.95..2.25).contains(&ratio), "noise shrank {ratio:.2}x");
        // A pixel needs 3 agreeing samples of 5: with 10 % dropouts it loses that with
        // probability P(3 or more dropouts) = 0.86 %, so about 19,829 of 20,000 keep data.
        let valid = five.depth_m.iter().filter(|d| !d.is_nan()).count();
        assert!((19_750..19_900).contains(&valid), "{valid}");
    }

    #[test]
    fn a_flying_pixel_in_one_frame_is_dropped_and_a_lone_reading_is_not_trusted() {
        let noise = NoiseModel::default();
        let frames: [&[u16]; 5] = [
            &[15000, 15000, 0],
            &[15010, 15000, 0],
            &[14990, 15000, 0],
            &[15005, 19000, 0],
            &[15000, 15000, 15000],
        ];
        let fused = fuse(&frames, 1e-4, 420.0, &noise, &FusionParams::default()).unwrap();
        assert!(
            (fused.depth_m[0] - 1.5001).abs() < 1e-6,
            "{}",
            fused.depth_m[0]
        );
        assert_eq!(fused.samples[1], 4, "the 1.9 m reading is an outlier");
        assert!((fused.depth_m[1] - 1.5).abs() < 1e-6);
        assert!(fused.depth_m[2].is_nan(), "seen once in five frames");
    }

    #[test]
    fn fused_frames_shrink_the_noise_the_tolerances_allow_for_by_the_exponent() {
        let root = FusionParams::default();
        assert!((root.noise_shrink(5) - 5f64.sqrt()).abs() < 1e-12);
        assert_eq!(root.noise_shrink(1), 1.0);
        assert_eq!(root.noise_shrink(0), 1.0, "no frames count as one");
        let quarter = FusionParams {
            noise_exponent: 0.25,
            ..root
        };
        assert!((quarter.noise_shrink(16) - 2.0).abs() < 1e-12);
        let mut params = super::super::PerceptionParams::default();
        params.fusion.noise_exponent = 0.6;
        let (key, why) = params.check().unwrap_err();
        assert_eq!(key, "fusion.noise_exponent", "{why}");
    }

    #[test]
    fn fused_frames_are_smoothed_less_as_their_noise_shrinks() {
        let p = FusionParams {
            shrink_smoothing: true,
            ..FusionParams::default()
        };
        let radii: Vec<usize> = [1, 2, 3, 6, 7, 32]
            .iter()
            .map(|&n| p.smoothing_radius(2, n))
            .collect();
        assert_eq!(radii, [2, 1, 1, 1, 0, 0]);
        assert_eq!(p.smoothing_radius(0, 5), 0);
        assert_eq!(p.smoothing_radius(4, 4), 2, "9 wide over 2 is 4.5: 5 wide");
        let flat = FusionParams {
            noise_exponent: 0.0,
            ..p
        };
        assert_eq!(
            flat.smoothing_radius(2, 32),
            2,
            "no noise shrinks, no radius either"
        );
        assert_eq!(
            FusionParams::default().smoothing_radius(2, 32),
            2,
            "off by default"
        );
    }

    #[test]
    fn mismatched_frames_are_refused() {
        let noise = NoiseModel::default();
        let p = FusionParams::default();
        assert_eq!(
            fuse(&[], 1e-3, 420.0, &noise, &p),
            Err(FuseError::FrameCount(0))
        );
        let frames: [&[u16]; 2] = [&[1, 2, 3], &[1, 2]];
        assert_eq!(
            fuse(&frames, 1e-3, 420.0, &noise, &p),
            Err(FuseError::Size {
                index: 1,
                len: 2,
                first: 3
            })
        );
    }
}
