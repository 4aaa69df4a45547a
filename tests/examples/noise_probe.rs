//! How much fusion shrinks the noise the segmentation sees: per simulated pile, the robust σ
//! (1.4826 × the median absolute residual against the true depth, in units of one frame's
//! σ at that depth) of the raw and of the smoothed depth, over object pixels 3 pixels or
//! more inside their object, for one frame and for 5 fused frames (these smoothed with one
//! frame's radius, and with the radius `[perception.fusion] shrink_smoothing` gives them).
//! The evidence behind `[perception.fusion] noise_exponent` and `shrink_smoothing`.
//!
//!     cargo run --release -p stiction-tests --example noise_probe [-- PILES]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stiction_service::perception::NoiseModel;
use stiction_service::perception::fuse::{self, FusionParams};
use stiction_service::perception::segment::{self, SegmentParams, View};
use stiction_sim::catalogue::Catalogue;
use stiction_sim::output::default_camera;
use stiction_sim::render::{self, Noise};

fn main() {
    let piles: u64 = std::env::args()
        .nth(1)
        .map(|a| a.parse().expect("PILES: a count"))
        .unwrap_or(4);
    let catalogue = Catalogue::builtin();
    let camera = default_camera();
    let noise = Noise::D435;
    let model = NoiseModel::default();
    let seg = SegmentParams::default();
    let (w, h) = (camera.width as usize, camera.height as usize);
    println!(
        " seed | raw 1  raw 5 | smoothed 1  smoothed 5  thinner 5 | shrink raw  smoothed  thinner"
    );
    for seed in 1..=piles {
        let pile = stiction_sim::pile::generate(&catalogue, seed, 10).expect("a pile");
        let clean = render::render(&pile.scene, &camera, noise.baseline_m);
        // The eval's frames: the same noise seeds.
        let depth: Vec<Vec<u16>> = (0..5)
            .map(|f| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9) + f);
                noise.apply(&clean, &camera, &mut rng)
            })
            .collect();
        // Object pixels whose 7 × 7 neighbourhood is all the same object.
        let inside = |i: usize| {
            let (u, v) = (i % w, i / w);
            let l = clean.labels[i];
            if l == 0 || l >= 1000 || u < 3 || v < 3 || u + 3 >= w || v + 3 >= h {
                return false;
            }
            (v - 3..=v + 3).all(|y| (u - 3..=u + 3).all(|x| clean.labels[y * w + x] == l))
        };
        let mut row = Vec::new();
        for n in [1usize, 5] {
            let frames: Vec<&[u16]> = depth[..n].iter().map(|d| d.as_slice()).collect();
            let params = FusionParams {
                noise_exponent: 0.5,
                shrink_smoothing: true,
                ..FusionParams::default()
            };
            let raw = fuse::fuse(
                &frames,
                camera.depth_unit_m as f32,
                camera.fx,
                &model,
                &params,
            )
            .expect("fusable frames");
            let view = View {
                width: w,
                height: h,
                fx: camera.fx,
                eye: [0.0; 3],
                noise: model,
                noise_shrink: params.noise_shrink(n),
            };
            let smoothed = segment::smooth(
                &raw.depth_m,
                &view,
                seg.smoothing_radius,
                seg.smoothing_sigmas,
            );
            let thinner = segment::smooth(
                &raw.depth_m,
                &view,
                params.smoothing_radius(seg.smoothing_radius, n),
                seg.smoothing_sigmas,
            );
            let robust = |depth: &[f32]| {
                let mut r: Vec<f64> = (0..w * h)
                    .filter(|&i| inside(i) && depth[i].is_finite())
                    .map(|i| {
                        let z = clean.depth_m[i];
                        ((depth[i] as f64 - z) / model.sigma_m(z, camera.fx)).abs()
                    })
                    .collect();
                r.sort_by(f64::total_cmp);
                1.4826 * r[r.len() / 2]
            };
            row.push((robust(&raw.depth_m), robust(&smoothed), robust(&thinner)));
        }
        let [(r1, s1, _), (r5, s5, t5)] = [row[0], row[1]];
        println!(
            " {seed:>4} | {r1:.3}  {r5:.3} |      {s1:.3}       {s5:.3}      {t5:.3} |       {:.2}      {:.2}     {:.2}",
            r1 / r5,
            s1 / s5,
            s1 / t5
        );
    }
}
