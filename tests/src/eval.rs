//! Perception evaluated on simulated piles: each pile generated, rendered with full D435
//! noise, analysed from one frame and from fused frames, and scored against its truth.

use std::time::Duration;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stiction_service::perception::contacts::With;
use stiction_service::perception::deproject::RayTable;
use stiction_service::perception::{self, Analysis, PerceptionParams};
use stiction_shared::FrameHeader;
use stiction_sim::catalogue::Catalogue;
use stiction_sim::output::default_camera;
use stiction_sim::physics::Scene;
use stiction_sim::render::{self, Noise};

use crate::score::{self, Edge, GraphScore, SegmentationScore};

/// One pile's scores.
#[derive(Debug, Clone)]
pub struct PileScore {
    /// The pile's seed.
    pub seed: u64,
    /// From the first frame alone.
    pub single: SegmentationScore,
    /// From all the frames, fused.
    pub fused: SegmentationScore,
    /// The contact graph from the first frame.
    pub single_graph: GraphScore,
    /// The contact graph from the fused frames.
    pub fused_graph: GraphScore,
    /// The single-frame analysis's time per stage.
    pub timings: Vec<(&'static str, Duration)>,
}

/// A pile, its truth and its analyses.
#[derive(Debug)]
pub struct Evaluated {
    /// The scores.
    pub score: PileScore,
    /// The single-frame analysis.
    pub single: Analysis,
    /// The fused analysis.
    pub fused: Analysis,
    /// The true labels.
    pub labels: Vec<u16>,
    /// The true depth, m (0 = no hit).
    pub true_depth_m: Vec<f64>,
    /// Each object's kind, by id.
    pub kinds: std::collections::HashMap<u16, String>,
    /// Each object's true mass (kg) and its material's density (kg/m³), by id.
    pub masses: std::collections::HashMap<u16, (f64, f64)>,
    /// The true contact graph.
    pub true_edges: Vec<Edge<u16>>,
    /// Each object's true geometry, by id.
    pub shapes: std::collections::HashMap<u16, stiction_sim::catalogue::ShapeKind>,
}

impl Evaluated {
    /// For each matched object of `analysis` whose true shape is a box or a (solid or
    /// hollow) cylinder: whether it was fitted with the right primitive, by true shape.
    pub fn shape_checks(
        &self,
        score: &SegmentationScore,
        analysis: &Analysis,
    ) -> Vec<(bool, bool)> {
        use stiction_service::perception::objects::Shape;
        use stiction_sim::catalogue::ShapeKind;
        score
            .matches
            .iter()
            .filter_map(|&(t, p, _)| {
                let o = analysis.objects.iter().find(|o| o.label == p)?;
                let round = matches!(o.shape, Shape::Cylinder { .. });
                match self.shapes.get(&t)? {
                    ShapeKind::Box => Some((false, !round)),
                    ShapeKind::Cylinder | ShapeKind::Tube => Some((true, round)),
                    _ => None,
                }
            })
            .collect()
    }
}

/// A matched object's mass estimate next to the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct MassCheck {
    /// The true mass, kg.
    pub true_kg: f64,
    /// Estimated volume × the true material's density, kg.
    pub estimated_kg: f64,
    /// Whether the true mass lies in the object's reported mass interval, rescaled from the
    /// prior's density range to the true density.
    pub inside: bool,
    /// The object's kind.
    pub kind: String,
    /// Its true label, and the label of the segment matched to it.
    pub labels: (u16, u32),
}

impl Evaluated {
    /// The mass estimate of every matched object of `analysis`, with the density prior set
    /// to the object's true material (as issue 4 asks), widened by the volume band.
    pub fn masses(
        &self,
        score: &SegmentationScore,
        analysis: &Analysis,
        params: &PerceptionParams,
    ) -> Vec<MassCheck> {
        let [d0, _, d2] = params.objects.density_kg_m3;
        score
            .matches
            .iter()
            .filter_map(|&(id, label, _)| {
                let o = analysis.objects.iter().find(|o| o.label == label)?;
                let (true_kg, rho) = self.masses[&id];
                let estimated_kg = o.volume_m3 * rho;
                // The reported interval, at the true density instead of the prior's range.
                let (low, high) = (o.mass_kg[0] / d0 * rho, o.mass_kg[2] / d2 * rho);
                Some(MassCheck {
                    true_kg,
                    estimated_kg,
                    inside: (low..=high).contains(&true_kg),
                    kind: self.kinds[&id].clone(),
                    labels: (id, label),
                })
            })
            .collect()
    }

    /// What each unmatched predicted segment of `analysis` covers: its pixels and the true
    /// labels making up most of it.
    pub fn false_positives(&self, score: &SegmentationScore, analysis: &Analysis) -> Vec<String> {
        let labels = &analysis.segmentation.labels;
        let mut out = Vec::new();
        for l in 1..=analysis.segmentation.count {
            if score.matches.iter().any(|m| m.1 == l) {
                continue;
            }
            let mut parts: std::collections::HashMap<u16, usize> = Default::default();
            let mut size = 0;
            for (i, &x) in labels.iter().enumerate() {
                if x == l {
                    *parts.entry(self.labels[i]).or_default() += 1;
                    size += 1;
                }
            }
            let mut parts: Vec<(u16, usize)> = parts.into_iter().collect();
            // Largest first, ties by label (the map's order differs from run to run).
            parts.sort_by_key(|p| (std::cmp::Reverse(p.1), p.0));
            let described: Vec<String> = parts
                .iter()
                .take(2)
                .map(|&(t, n)| {
                    let name = match t {
                        0 => "ground".to_string(),
                        u16::MAX => "none".to_string(),
                        t => format!("{} {t}", self.kinds.get(&t).map_or("?", |k| k.as_str())),
                    };
                    format!("{:.0}% {name}", 100.0 * n as f64 / size as f64)
                })
                .collect();
            out.push(format!("seg {l} ({size} px): {}", described.join(", ")));
        }
        out
    }

    /// The contact edges between matched objects that `analysis` missed or made up.
    pub fn edge_errors(&self, score: &SegmentationScore, analysis: &Analysis) -> Vec<String> {
        let name = |t: Option<u16>| match t {
            None => "ground".to_string(),
            Some(t) => format!("{} {t}", self.kinds.get(&t).map_or("?", |k| k.as_str())),
        };
        let true_of = |p: u32| score.matches.iter().find(|m| m.1 == p).map(|m| m.0);
        let matched = |t: u16| score.matches.iter().any(|m| m.0 == t);
        let norm = |(a, b): Edge<u16>| match b {
            Some(b) if b < a => (b, Some(a)),
            _ => (a, b),
        };
        let predicted: Vec<(Edge<u16>, &str)> = analysis
            .contacts
            .iter()
            .filter_map(|c| {
                let a = true_of(c.object)?;
                let b = match c.with {
                    With::Ground => None,
                    With::Object(l) => Some(true_of(l)?),
                };
                Some((norm((a, b)), c.kind().name()))
            })
            .collect();
        let mut out = Vec::new();
        for &e in &self.true_edges {
            let e = norm(e);
            if matched(e.0) && e.1.is_none_or(matched) && !predicted.iter().any(|p| p.0 == e) {
                out.push(format!("missed {} - {}", name(Some(e.0)), name(e.1)));
            }
        }
        for (e, kind) in &predicted {
            if !self.true_edges.iter().any(|&t| norm(t) == *e) {
                out.push(format!(
                    "made up {} - {} ({kind})",
                    name(Some(e.0)),
                    name(e.1)
                ));
            }
        }
        out
    }

    /// Why each visible true object of `analysis` went unmatched: its kind, pixels, and
    /// the predicted segments holding at least a fifth of it (with their share of it, and
    /// how much of each segment is other objects).
    pub fn misses(&self, score: &SegmentationScore, analysis: &Analysis) -> Vec<String> {
        let labels = &analysis.segmentation.labels;
        let mut out = Vec::new();
        let mut ids: Vec<u16> = self.kinds.keys().copied().collect();
        ids.sort();
        for id in ids {
            if score.matches.iter().any(|m| m.0 == id) {
                continue;
            }
            let mine: Vec<usize> = (0..labels.len())
                .filter(|&i| self.labels[i] == id)
                .collect();
            if mine.len() < 50 {
                continue;
            }
            let mut parts: std::collections::HashMap<u32, usize> = Default::default();
            for &i in &mine {
                *parts.entry(labels[i]).or_default() += 1;
            }
            let mut parts: Vec<(u32, usize)> = parts.into_iter().collect();
            // Largest first, ties by label (the map's order differs from run to run).
            parts.sort_by_key(|p| (std::cmp::Reverse(p.1), p.0));
            let described: Vec<String> = parts
                .iter()
                .filter(|(_, n)| *n * 5 >= mine.len())
                .map(|&(l, n)| {
                    let name = match l {
                        0 => "ground".to_string(),
                        u32::MAX => "none".to_string(),
                        l => {
                            let size = labels.iter().filter(|&&x| x == l).count();
                            format!(
                                "seg {l} ({:.0}% of seg is others)",
                                100.0 * (size - n) as f64 / size as f64
                            )
                        }
                    };
                    format!("{:.0}% {name}", 100.0 * n as f64 / mine.len() as f64)
                })
                .collect();
            out.push(format!(
                "object {id} {} ({} px): {}",
                self.kinds[&id],
                mine.len(),
                described.join(", ")
            ));
        }
        out
    }
}

/// The time of an analysis's `wanted` stages, ms.
pub fn stages_ms(timings: &[(&str, Duration)], wanted: impl Fn(&str) -> bool) -> f64 {
    timings
        .iter()
        .filter(|(name, _)| wanted(name))
        .map(|(_, d)| d.as_secs_f64() * 1e3)
        .sum()
}

/// Generates pile `seed` of `objects` objects, renders `frames` noisy frames from the
/// default camera, and scores the analyses of the first and of all of them.
pub fn pile(
    catalogue: &Catalogue,
    seed: u64,
    objects: usize,
    frames: usize,
    params: &PerceptionParams,
) -> Result<Evaluated, String> {
    let pile = stiction_sim::pile::generate(catalogue, seed, objects).map_err(|e| e.to_string())?;
    scene(&pile.scene, seed, frames, params)
}

/// Renders `frames` noisy frames of `scene` from the default camera (noise seeded by
/// `seed`), and scores the analyses of the first and of all of them.
pub fn scene(
    scene: &Scene,
    seed: u64,
    frames: usize,
    params: &PerceptionParams,
) -> Result<Evaluated, String> {
    let camera = default_camera();
    let noise = Noise::D435;
    let clean = render::render(scene, &camera, noise.baseline_m);
    let depth: Vec<Vec<u16>> = (0..frames.max(1))
        .map(|f| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9) + f as u64);
            noise.apply(&clean, &camera, &mut rng)
        })
        .collect();
    let header = FrameHeader::new(
        1,
        camera.width,
        camera.height,
        camera.depth_unit_m as f32,
        camera.intrinsics(),
        Some(camera.world_from_camera),
    );
    let rays = RayTable::new(&header.intrinsics, header.width, header.height)
        .map_err(|e| e.to_string())?;
    let run = |frames: &[&[u16]]| {
        perception::analyze(frames, &header, &rays, params).map_err(|e| e.to_string())
    };
    let single = run(&[&depth[0]])?;
    let all: Vec<&[u16]> = depth.iter().map(|d| d.as_slice()).collect();
    let fused = run(&all)?;
    let grade = |a: &Analysis| {
        score::segmentation(
            &a.segmentation.labels,
            &clean.labels,
            &clean.depth_m,
            camera.fx,
        )
    };
    let true_edges: Vec<Edge<u16>> = stiction_sim::pile::contacts(scene)
        .iter()
        .map(|c| {
            let id = |i: usize| scene.bodies[i].id as u16;
            let b = match c.b {
                stiction_sim::pile::Other::Ground => None,
                stiction_sim::pile::Other::Object(j) => Some(id(j)),
            };
            (id(c.a), b)
        })
        .collect();
    let graph = |a: &Analysis, s: &SegmentationScore| {
        let predicted: Vec<Edge<u32>> = a
            .contacts
            .iter()
            .map(|c| {
                let b = match c.with {
                    With::Ground => None,
                    With::Object(l) => Some(l),
                };
                (c.object, b)
            })
            .collect();
        score::contact_graph(&predicted, &true_edges, s)
    };
    let (single_score, fused_score) = (grade(&single), grade(&fused));
    Ok(Evaluated {
        score: PileScore {
            seed,
            single_graph: graph(&single, &single_score),
            fused_graph: graph(&fused, &fused_score),
            single: single_score,
            fused: fused_score,
            timings: single.timings.clone(),
        },
        single,
        fused,
        labels: clean.labels,
        true_depth_m: clean.depth_m,
        kinds: scene
            .bodies
            .iter()
            .map(|b| (b.id as u16, b.item.kind.clone()))
            .collect(),
        true_edges,
        shapes: scene
            .bodies
            .iter()
            .map(|b| (b.id as u16, b.item.shape))
            .collect(),
        masses: (0..scene.bodies.len())
            .map(|i| {
                let b = &scene.bodies[i];
                (b.id as u16, (scene.mass(i), b.item.density_kg_m3))
            })
            .collect(),
    })
}

/// A colour for label `l` (ground dark grey, none black).
fn colour(l: u32) -> [u8; 3] {
    match l {
        0 => [60, 60, 60],
        u32::MAX => [0, 0, 0],
        l => {
            let h = (l as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
            [
                64 + (h & 0xBF) as u8,
                64 + ((h >> 8) & 0xBF) as u8,
                64 + ((h >> 16) & 0xBF) as u8,
            ]
        }
    }
}

/// Writes the true labels (left) and the predicted ones (right, crease pixels white) side
/// by side as a PNG.
pub fn write_comparison(
    path: &std::path::Path,
    width: usize,
    truth: &[u16],
    predicted: &[u32],
    creases: &[bool],
) -> std::io::Result<()> {
    let height = truth.len() / width;
    let mut rgb = Vec::with_capacity(truth.len() * 6);
    for v in 0..height {
        for u in 0..width {
            let t = truth[v * width + u];
            rgb.extend(colour(if t == u16::MAX { u32::MAX } else { t as u32 }));
        }
        for u in 0..width {
            let i = v * width + u;
            if creases.get(i).copied().unwrap_or(false) {
                rgb.extend([255, 255, 255]);
            } else {
                rgb.extend(colour(predicted[i]));
            }
        }
    }
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut encoder = png::Encoder::new(file, 2 * width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
    writer
        .write_image_data(&rgb)
        .map_err(std::io::Error::other)?;
    Ok(())
}
