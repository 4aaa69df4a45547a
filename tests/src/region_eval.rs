//! Perception of a changed region ([`stiction_service::perception::region`]) against
//! perception of the whole frame, along simulated removal sequences: the model of each state
//! is perceived whole from its fused frames, as the daemon's refined model is; the first
//! frame after the next removal is then perceived both ways, as the daemon's quick model,
//! and each is scored against the truth.

use std::time::{Duration, Instant};

use stiction_service::mechanics::MechanicsParams;
use stiction_service::model::{self, Frame, ModelParams, Next, Perceived, Snapshot};
use stiction_service::perception::deproject::RayTable;
use stiction_service::perception::objects::Object;
use stiction_service::perception::segment::{GROUND, NONE};
use stiction_service::perception::{self, Analysis, PerceptionParams};

use crate::score::{self, SegmentationScore};

/// One removal, perceived both ways.
#[derive(Debug, Clone)]
pub struct RegionStep {
    /// The pile's seed.
    pub seed: u64,
    /// The state after the removal (1 after the first).
    pub step: usize,
    /// The share of the image perceived again; none when the region was too large and the
    /// whole frame was perceived (then `regional` is the whole frame's).
    pub share: Option<f64>,
    /// The whole frame perceived.
    pub whole: SegmentationScore,
    /// The region perceived again in the model.
    pub regional: SegmentationScore,
    /// Perception time of each.
    pub whole_time: Duration,
    /// ...
    pub regional_time: Duration,
    /// The regional perception's time per stage.
    pub regional_stages: Vec<(&'static str, Duration)>,
    /// The model's objects outside the region...
    pub outside: usize,
    /// ...and those of them the regional perception describes as the model did, to
    /// rounding.
    pub same: usize,
    /// Tiles the last frame of the state before changed against the model of its other
    /// frames ([`stiction_service::change::compare`]): a false change, the scene stood.
    pub false_tiles: usize,
    /// Of the objects of the model built from each, (assessments taken over, objects).
    pub whole_reused: (usize, usize),
    /// ...
    pub regional_reused: (usize, usize),
}

/// Every removal of simulated pile `seed` (`objects` objects, `frames` frames of each
/// state), perceived both ways with `params`, the region chosen by `model`. With `images`,
/// each removal's labels both ways beside the true ones, the region's edge in white, are
/// written there.
pub fn removal_sequence(
    seed: u64,
    objects: usize,
    frames: usize,
    params: &PerceptionParams,
    model: &ModelParams,
    mechanics: &MechanicsParams,
    images: Option<&std::path::Path>,
) -> Result<Vec<RegionStep>, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let seq = crate::simulated_sequence(dir.path(), seed, objects, frames, true)
        .map_err(|e| e.to_string())?;
    let recorded = crate::sequence_frames(dir.path(), &seq);
    let of_step = |k: usize| crate::step_frames(&recorded, &seq.steps[k]);
    let header = recorded.first().ok_or("no frames")?.header;
    let rays = RayTable::new(&header.intrinsics, header.width, header.height)
        .map_err(|e| e.to_string())?;
    let fx = header.intrinsics.fx as f64;
    let mut out = Vec::new();
    for k in 1..seq.steps.len() {
        let before: Vec<&[u16]> = of_step(k - 1).iter().map(|f| f.depth.as_slice()).collect();
        let prior =
            perception::analyze(&before, &header, &rays, params).map_err(|e| e.to_string())?;
        let false_tiles = match before.split_last() {
            Some((last, others)) if !others.is_empty() => {
                let model_m = perception::analyze(others, &header, &rays, params)
                    .map_err(|e| e.to_string())?
                    .depth_m;
                let depths = stiction_service::change::Depths {
                    model_m: &model_m,
                    frame: last,
                    depth_scale_m: header.depth_scale_m,
                    width: header.width as usize,
                    fx,
                };
                stiction_service::change::compare(&depths, &params.noise, &model.change)
                    .changed
                    .len()
            }
            _ => 0,
        };
        let perceived = Perceived::of(&prior);
        let built = model::build(&perceived, &Next::first(), mechanics, model);
        let snapshot = Snapshot::new(
            1,
            header,
            before.len(),
            prior.depth_m.clone(),
            perceived,
            built,
            Duration::ZERO,
        );
        let first = *of_step(k).first().ok_or("a state without frames")?;
        let frame = Frame {
            header: first.header,
            depth: first.depth.clone(),
        };
        let t0 = Instant::now();
        let whole = perception::analyze(&[&frame.depth], &frame.header, &rays, params)
            .map_err(|e| e.to_string())?;
        let whole_time = t0.elapsed();
        let t0 = Instant::now();
        let change = model::change_of(&snapshot, &frame, params, model);
        let since = model::Since::Changed(&change);
        let region = model::region_to_perceive(&snapshot, &frame, since, params, model);
        let regional = match (&region, snapshot.perceived.prior(&snapshot.depth_m)) {
            (Some(region), Some(p)) => perception::region::reanalyze(
                &[&frame.depth],
                &frame.header,
                &rays,
                params,
                &p,
                region,
            ),
            _ => perception::analyze(&[&frame.depth], &frame.header, &rays, params),
        }
        .map_err(|e| e.to_string())?;
        let regional_time = t0.elapsed();
        let (truth_w, _, truth) =
            stiction_sim::render::read_labels(&dir.path().join(&seq.steps[k].labels))
                .map_err(|e| e.to_string())?;
        if truth_w != header.width || truth.len() != frame.depth.len() {
            return Err("the truth labels are of another size than the frames".into());
        }
        let depth_m: Vec<f64> = frame
            .depth
            .iter()
            .map(|&d| d as f64 * header.depth_scale_m as f64)
            .collect();
        let scored =
            |a: &Analysis| score::segmentation(&a.segmentation.labels, &truth, &depth_m, fx);
        if let Some(dir) = images {
            let w = header.width as usize;
            // The region's edge drawn over the regional labels.
            let edge: Vec<bool> = region.as_ref().map_or(vec![false; truth.len()], |r| {
                (0..r.len())
                    .map(|i| {
                        r[i] && [i.checked_sub(1), i.checked_sub(w), Some(i + 1), Some(i + w)]
                            .into_iter()
                            .any(|j| j.is_none_or(|j| !r.get(j).copied().unwrap_or(false)))
                    })
                    .collect()
            });
            let name = |what: &str| dir.join(format!("seed-{seed}-removal-{k}-{what}.png"));
            std::fs::create_dir_all(dir)
                .and_then(|_| {
                    let (l, r) = (&regional.segmentation.labels, &whole.segmentation.labels);
                    crate::eval::write_comparison(&name("region"), w, &truth, l, &edge)?;
                    crate::eval::write_comparison(&name("whole"), w, &truth, r, &[])
                })
                .map_err(|e| format!("cannot write the images into {}: {e}", dir.display()))?;
        }
        let (outside, same) = described_as_before(&prior, &regional, region.as_deref());
        let known = snapshot.known();
        let next = Next {
            version: 2,
            first_new_id: 1000,
            known: &known,
            previous: Some(&snapshot),
            scales: Default::default(),
        };
        let reused = |a: &Analysis| {
            let b = model::build(&Perceived::of(a), &next, mechanics, model);
            (b.reused, b.objects.len())
        };
        out.push(RegionStep {
            seed,
            step: k,
            share: region
                .as_ref()
                .map(|r| r.iter().filter(|&&x| x).count() as f64 / r.len() as f64),
            whole: scored(&whole),
            regional: scored(&regional),
            whole_time,
            regional_time,
            regional_stages: regional.timings.clone(),
            outside,
            same,
            false_tiles,
            whole_reused: reused(&whole),
            regional_reused: reused(&regional),
        });
    }
    Ok(out)
}

/// Whether two descriptions are of the same pixels and agree in every figure but the label
/// and the box's orientation, to rounding (1e-9 relative: sums taken in another order).
fn alike(a: &Object, b: &Object) -> bool {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0);
    let all = |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(&x, &y)| close(x, y));
    a.pixels == b.pixels
        && a.shape.name() == b.shape.name()
        && all(&a.centroid, &b.centroid)
        && all(&a.box_size, &b.box_size)
        && all(&a.centre_of_mass, &b.centre_of_mass)
        && all(&a.mass_kg, &b.mass_kg)
        && all(
            &[a.volume_m3, a.lowest_m, a.roundness, a.hidden, a.seen_m2],
            &[b.volume_m3, b.lowest_m, b.roundness, b.hidden, b.seen_m2],
        )
}

/// Of the objects of `prior` outside `region` (none: every object), how many there are and
/// how many `regional` describes as `prior` did ([`alike`]).
fn described_as_before(
    prior: &Analysis,
    regional: &Analysis,
    region: Option<&[bool]>,
) -> (usize, usize) {
    let (mut outside, mut same) = (0, 0);
    for o in &prior.objects {
        let Some(i) = prior.segmentation.labels.iter().position(|&l| l == o.label) else {
            continue;
        };
        if region.is_none_or(|r| r[i]) {
            continue;
        }
        outside += 1;
        let l = regional.segmentation.labels[i];
        if l == NONE || l == GROUND {
            continue;
        }
        same += usize::from(
            regional
                .objects
                .iter()
                .find(|n| n.label == l)
                .is_some_and(|n| alike(n, o)),
        );
    }
    (outside, same)
}
