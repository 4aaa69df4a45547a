//! Scores of perception against the simulator's truth: objects matched by label IoU, the
//! measures issue 4 asks for.

use std::collections::HashMap;

use stiction_service::perception::segment::{GROUND, NONE};

/// The label PNG's ground and no-hit values (stiction-sim's convention).
const TRUE_GROUND: u16 = 0;
const TRUE_NONE: u16 = u16::MAX;

/// How a segmentation compares with the true labels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SegmentationScore {
    /// Visible true objects.
    pub truth: usize,
    /// Predicted objects.
    pub predicted: usize,
    /// (true id, predicted label, IoU) of each match at IoU ≥ 0.5.
    pub matches: Vec<(u16, u32, f64)>,
    /// The visible true objects' ids.
    pub visible: Vec<u16>,
}

impl SegmentationScore {
    /// Matched objects.
    pub fn true_positives(&self) -> usize {
        self.matches.len()
    }

    /// F1 of the objects at IoU ≥ 0.5 (1 when there is nothing to find and nothing found).
    pub fn f1(&self) -> f64 {
        let tp = self.true_positives() as f64;
        let denominator = (self.truth + self.predicted) as f64;
        if denominator == 0.0 {
            1.0
        } else {
            2.0 * tp / denominator
        }
    }

    /// Adds another image's counts to these.
    pub fn add(&mut self, other: &SegmentationScore) {
        self.truth += other.truth;
        self.predicted += other.predicted;
        self.matches.extend(other.matches.iter().copied());
        self.visible.extend(other.visible.iter().copied());
    }

    /// Mean IoU of the matches (NaN without any).
    pub fn mean_iou(&self) -> f64 {
        self.matches.iter().map(|m| m.2).sum::<f64>() / self.matches.len() as f64
    }
}

/// A true object counts as visible, and so is to be found, when the surface it shows is at
/// least this, m². Fixed, so that no segmentation parameter moves what it is scored
/// against (it is the segmentation's `min_area_m2` until that rose to 0.007).
pub const VISIBLE_M2: f64 = 0.0015;

/// Scores `predicted` labels against `truth` labels. A true object counts as visible when
/// the surface it shows is at least [`VISIBLE_M2`] (each pixel at depth z shows (z/fx)²,
/// `depth_m` is the true depth). Pixels the truth calls ground or no-hit count for neither
/// side's objects, so an object that takes in a rim of ground loses IoU for it.
pub fn segmentation(
    predicted: &[u32],
    truth: &[u16],
    depth_m: &[f64],
    fx: f64,
) -> SegmentationScore {
    let min_area_m2 = VISIBLE_M2;
    let mut true_area: HashMap<u16, f64> = HashMap::new();
    let mut true_pixels: HashMap<u16, usize> = HashMap::new();
    let mut predicted_pixels: HashMap<u32, usize> = HashMap::new();
    let mut both: HashMap<(u16, u32), usize> = HashMap::new();
    for ((&p, &t), &z) in predicted.iter().zip(truth).zip(depth_m) {
        let is_object = t != TRUE_GROUND && t != TRUE_NONE;
        if is_object {
            *true_area.entry(t).or_default() += (z / fx).powi(2);
            *true_pixels.entry(t).or_default() += 1;
        }
        if p != GROUND && p != NONE {
            *predicted_pixels.entry(p).or_default() += 1;
            if is_object {
                *both.entry((t, p)).or_default() += 1;
            }
        }
    }
    let visible: Vec<u16> = true_area
        .iter()
        .filter(|(_, a)| **a >= min_area_m2)
        .map(|(t, _)| *t)
        .collect();
    let mut candidates: Vec<(u16, u32, f64)> = both
        .iter()
        .filter(|((t, _), _)| visible.contains(t))
        .map(|(&(t, p), &n)| {
            let union = true_pixels[&t] + predicted_pixels[&p] - n;
            (t, p, n as f64 / union as f64)
        })
        .filter(|m| m.2 >= 0.5)
        .collect();
    // At IoU ≥ 0.5 a match is unique either way; sorting makes the order deterministic.
    candidates.sort_by(|a, b| b.2.total_cmp(&a.2));
    let mut visible = visible;
    visible.sort_unstable();
    SegmentationScore {
        truth: visible.len(),
        predicted: predicted_pixels.len(),
        matches: candidates,
        visible,
    }
}

/// One edge of a contact graph: two objects, or an object and the ground (`None`), the
/// smaller id first.
pub type Edge<T> = (T, Option<T>);

fn edge<T: Ord + Copy>(a: T, b: Option<T>) -> Edge<T> {
    match b {
        Some(b) if b < a => (b, Some(a)),
        _ => (a, b),
    }
}

/// How a predicted contact graph compares with the true one.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GraphScore {
    /// True edges between visible objects (or a visible object and the ground).
    pub truth: usize,
    /// Predicted edges.
    pub predicted: usize,
    /// Predicted edges that are true edges (both ends matched to the right objects).
    pub correct: usize,
    /// The same three counted only over edges whose objects were all matched: the
    /// contact stage's own quality, apart from the segmentation's.
    pub truth_matched: usize,
    /// See `truth_matched`.
    pub predicted_matched: usize,
}

impl GraphScore {
    /// Edge F1 over everything.
    pub fn f1(&self) -> f64 {
        f1(self.correct, self.truth, self.predicted)
    }

    /// Edge F1 over the edges of matched objects.
    pub fn f1_matched(&self) -> f64 {
        f1(self.correct, self.truth_matched, self.predicted_matched)
    }

    /// Adds another pile's counts.
    pub fn add(&mut self, o: &GraphScore) {
        self.truth += o.truth;
        self.predicted += o.predicted;
        self.correct += o.correct;
        self.truth_matched += o.truth_matched;
        self.predicted_matched += o.predicted_matched;
    }
}

fn f1(correct: usize, truth: usize, predicted: usize) -> f64 {
    if truth + predicted == 0 {
        1.0
    } else {
        2.0 * correct as f64 / (truth + predicted) as f64
    }
}

/// Scores `predicted` edges (by predicted label) against `truth` edges (by true id), with
/// the objects matched as in `segmentation`. True edges of objects too small to be visible
/// are left out; a predicted edge of an unmatched object is wrong.
pub fn contact_graph(
    predicted: &[Edge<u32>],
    truth: &[Edge<u16>],
    segmentation: &SegmentationScore,
) -> GraphScore {
    let visible = |t: u16| segmentation.visible.binary_search(&t).is_ok();
    let true_of = |p: u32| segmentation.matches.iter().find(|m| m.1 == p).map(|m| m.0);
    let matched = |t: u16| segmentation.matches.iter().any(|m| m.0 == t);
    let mut truth_edges: Vec<Edge<u16>> = truth
        .iter()
        .filter(|(a, b)| visible(*a) && b.is_none_or(visible))
        .map(|&(a, b)| edge(a, b))
        .collect();
    truth_edges.sort_unstable();
    truth_edges.dedup();
    let mut mapped: Vec<Option<Edge<u16>>> = predicted
        .iter()
        .map(|&(a, b)| {
            let a = true_of(a)?;
            let b = match b {
                None => None,
                Some(b) => Some(true_of(b)?),
            };
            Some(edge(a, b))
        })
        .collect();
    mapped.sort_unstable();
    mapped.dedup_by(|x, y| x.is_some() && x == y);
    let correct = mapped
        .iter()
        .flatten()
        .filter(|e| truth_edges.binary_search(e).is_ok())
        .count();
    GraphScore {
        truth: truth_edges.len(),
        predicted: mapped.len(),
        correct,
        truth_matched: truth_edges
            .iter()
            .filter(|(a, b)| matched(*a) && b.is_none_or(matched))
            .count(),
        predicted_matched: mapped.iter().flatten().count(),
    }
}
