//! Segmentation of the organised cloud into object candidates by local convexity, designed
//! for a stereo camera's noise.
//!
//! The idea is LCCP's: where two surfaces meet at a concave edge they are two objects; where
//! they meet at a convex one they are one. LCCP decides it between supervoxels; here it is
//! decided between pixels a few pixels apart, on depth smoothed just enough that their
//! normals are trustworthy, so it needs no supervoxels and runs in one pass over the image:
//!
//! 1. [`smooth`]: an edge-preserving average of the depth image (neighbours further than a
//!    few σ of the depth noise are left out), so the noise shrinks but depth edges stay.
//! 2. [`normals`]: from the organised neighbourhood, `step` pixels either side.
//! 3. Ground pixels: within a few σ of the support plane.
//! 4. Creases: two pixels `step` apart whose normals differ by more than `crease_deg` and
//!    meet concavely — (n₁ − n₂)·(p₁ − p₂) < 0, LCCP's test — mark the pixel between them.
//!    A box on another box, a log against a log, a plank leaning on a block all meet at one.
//! 5. Regions: connected pixels that are neither ground nor crease nor across a depth jump
//!    (the step between neighbours is larger than the noise and the surface's slope
//!    allow). A step smeared over two or three pixels by a mixed pixel is a jump too: the
//!    pair that rises with it beyond noise, or the plateau of two mixed pixels between its
//!    two halves (a plank's edge seen from beyond, where no crease shows). Regions smaller
//!    than `min_area_m2` are fragments.
//! 6. Crease and fragment pixels join the adjacent region they continue without a jump,
//!    growing outward pixel by pixel; what no region reaches is left unlabelled.
//! 7. Regions whose common boundary is, on average over all its pixel pairs, not concave
//!    are merged: a crease test between two pixels can be fooled by noise, the mean over a
//!    boundary hardly. Unless the boundary steps down to a parallel surface (its mean
//!    *rise*, see [`SegmentParams::merge_rise`], is high): a plank on a pallet, a brick on a
//!    board meet at no concave edge, their normals being parallel.
//! 8. The two sides of an object crossed by a closer one are merged: regions that both
//!    disappear behind the same occluder, continue each other's surface across it, and
//!    between which the image shows only the occluder (a board over a barrier, a pipe
//!    across a log).
//! 9. The visible parts of a compound object (pallet boards, truss chords: parallel,
//!    equally long, ends aligned or hidden, side by side, all round or all flat) are
//!    merged.
//! 10. A small region nearly touching a larger neighbour in space joins it (a side seen
//!     edge-on, cut off by its own steepness).
//!
//! Steps 8–10 are in `merge.rs`.

use serde::Deserialize;

use super::NoiseModel;
use super::merge;
use super::plane::Plane;

/// The label of a pixel on the support plane.
pub const GROUND: u32 = 0;
/// The label of a pixel without data, outside the workspace, or in no object.
pub const NONE: u32 = u32::MAX;

/// Whether label `l` is an object's (not [`GROUND`] nor [`NONE`]).
pub fn is_object(l: u32) -> bool {
    l != NONE && l != GROUND
}

/// The highest object label of `labels` (0 when there is none).
pub fn top_label(labels: &[u32]) -> u32 {
    // Shifted by one, NONE wraps to 0 and GROUND is 1: the maximum needs no branch (and
    // vectorises; filtering took 0.35 ms at 848×480).
    labels
        .iter()
        .map(|&l| l.wrapping_add(1))
        .max()
        .unwrap_or(0)
        .saturating_sub(1)
}

/// Segmentation parameters (`[perception.segment]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentParams {
    /// Half-width of the smoothing window, pixels (0: no smoothing).
    pub smoothing_radius: usize,
    /// Neighbours whose depth differs by more than this many σ are not averaged in.
    pub smoothing_sigmas: f64,
    /// Normals and creases look this many pixels either side.
    pub step: usize,
    /// Normals are averaged over this many pixels either side (0: not at all).
    pub normal_radius: usize,
    /// A pixel within this many σ of the support plane is ground...
    pub ground_sigmas: f64,
    /// ...or within this distance, m.
    pub ground_min_m: f64,
    /// Neighbours further apart in depth than this many σ plus `jump_slope` pixel footprints
    /// per pixel of distance are on different surfaces.
    pub jump_sigmas: f64,
    /// The steepest surface slope, in footprints per pixel, that is still one surface.
    pub jump_slope: f64,
    /// Two normals `step` apart that differ by more than this and meet concavely are a
    /// crease, degrees...
    pub crease_deg: f64,
    /// ...concavely enough: LCCP's (n₁ − n₂)·(p₁ − p₂) below minus this times |p₁ − p₂|
    /// (about −1 across a right-angled crease; noise between normals 30° apart reaches at
    /// most ±0.52).
    pub crease_concavity: f32,
    /// Regions smaller than this are fragments, m² (of surface seen).
    pub min_area_m2: f64,
    /// Two regions whose boundary's mean concavity (LCCP's (n₁ − n₂)·(p₁ − p₂), per metre
    /// of distance: −1 across a right-angled crease) is above minus this are merged...
    pub merge_concavity: f64,
    /// ...when their boundary has at least this many pixel pairs, and its mean rise (how
    /// far one side lies off the other's surface, |(n₁ + n₂)·(p₁ − p₂)| / (|n₁ + n₂|
    /// |p₁ − p₂|): 0 on one surface and across an edge, near 1 across a step down to a
    /// parallel surface, which concavity cannot see) is at most this.
    pub merge_rise: f64,
    /// ...when their boundary has at least this many pixel pairs.
    pub merge_min_pairs: u32,
    /// Parts of one compound (step 8) are parallel within this, degrees...
    pub parts_parallel_deg: f64,
    /// ...have their ends within this of each other, m...
    pub parts_end_m: f64,
    /// ...are at most this far apart across, m...
    pub parts_max_gap_m: f64,
    /// ...and at least this long, m...
    pub parts_min_length_m: f64,
    /// ...and at least this many times longer than their spread across (a uniform strip's
    /// width with the same variance), so that their axis means something...
    pub parts_slender: f64,
    /// ...and alike: all round or all flat. A part is round when more than this share of
    /// its pixels have a normal sloping across its axis (a horizontal component across it
    /// between 0.25 and 0.85), as a log's or a pipe's do and a board's never (1: never
    /// round, the rule off).
    pub parts_round_share: f64,
    /// Parts parallel within this need not have their ends aligned, degrees.
    pub parts_exact_deg: f64,
    /// A region smaller than this (m² seen) joins a larger neighbour (step 9)...
    pub absorb_area_m2: f64,
    /// ...when the median gap across their image boundary is at most this, m.
    pub absorb_gap_m: f64,
    /// Two regions either side of a closer occluder (step 9) are one object when at most
    /// this far apart (0: never), m...
    pub bridge_max_gap_m: f64,
    /// ...their surfaces next to the occluder are parallel within this, and the line
    /// between them leaves those surfaces by at most this, degrees...
    pub bridge_deg: f64,
    /// ...plus this, m.
    pub bridge_plane_m: f64,
    /// Regions joined that way must lie in one plane together about as well as apart: the
    /// thickness of their points about their common plane may exceed the thicker group's
    /// by at most this, m (1 or more: no such test).
    pub bridge_flat_m: f64,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            smoothing_radius: 2,
            smoothing_sigmas: 2.5,
            step: 3,
            normal_radius: 3,
            ground_sigmas: 3.0,
            ground_min_m: 0.01,
            jump_sigmas: 4.0,
            jump_slope: 3.0,
            crease_deg: 10.0,
            crease_concavity: 0.0,
            min_area_m2: 0.007,
            merge_concavity: 0.15,
            merge_rise: 0.25,
            merge_min_pairs: 20,
            parts_parallel_deg: 6.0,
            parts_end_m: 0.05,
            parts_max_gap_m: 0.35,
            parts_min_length_m: 0.3,
            parts_slender: 1.5,
            parts_round_share: 0.3,
            parts_exact_deg: 1.5,
            absorb_area_m2: 0.014,
            absorb_gap_m: 0.01,
            bridge_max_gap_m: 0.5,
            bridge_deg: 12.0,
            bridge_plane_m: 0.015,
            bridge_flat_m: 0.01,
        }
    }
}

/// What segmentation needs of the camera: the image size, the focal length, where the
/// camera is (world frame), and its noise.
#[derive(Debug, Clone, Copy)]
pub struct View {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length, pixels.
    pub fx: f64,
    /// The camera centre, world frame.
    pub eye: [f64; 3],
    /// The depth noise of one frame.
    pub noise: NoiseModel,
    /// How many times smaller the noise is than one frame's: 1 for a single frame, more
    /// for fused frames ([`super::fuse::FusionParams::noise_shrink`]).
    pub noise_shrink: f64,
}

impl View {
    /// σ of one pixel's depth at depth `z`, after fusion (before smoothing), m.
    pub fn sigma_m(&self, z: f64) -> f64 {
        self.sigma_per_z2() * z * z
    }

    /// σ of one pixel's depth divided by the depth squared, after fusion, 1/m: the
    /// constant of [`View::sigma_m`], for loops over every pixel.
    pub fn sigma_per_z2(&self) -> f64 {
        self.noise.sigma_m(1.0, self.fx) / self.noise_shrink.max(1.0)
    }
}

/// The edge-preserving smoothing of a depth image (metres, NaN = no data): a separable mean
/// over `2·radius + 1` pixels each way, leaving out neighbours more than `sigmas` σ away
/// from the centre pixel. Its noise is about `2·radius + 1` times smaller where the surface
/// is smooth.
pub fn smooth(depth_m: &[f32], view: &View, radius: usize, sigmas: f64) -> Vec<f32> {
    let (w, h) = (view.width, view.height);
    if radius == 0 {
        return depth_m.to_vec();
    }
    let per_z2 = (sigmas * view.sigma_per_z2()) as f32;
    // Each pass adds, per pixel, the neighbours within the gate of the centre; NaN (no data)
    // fails every comparison, as a neighbour and as a centre. Row by row, so that the
    // compiler can vectorise the inner loops.
    let mut sum = vec![0.0f32; w];
    let mut count = vec![0u32; w];
    let mut across = vec![f32::NAN; depth_m.len()];
    for v in 0..h {
        let row = &depth_m[v * w..(v + 1) * w];
        for o in -(radius as isize)..=radius as isize {
            let lo = (-o).max(0) as usize;
            let hi = (w as isize - o.max(0)) as usize;
            let shifted = &row[(lo as isize + o) as usize..(hi as isize + o) as usize];
            gate_add(
                &row[lo..hi],
                shifted,
                per_z2,
                &mut sum[lo..hi],
                &mut count[lo..hi],
            );
        }
        finish(&mut sum, &mut count, &mut across[v * w..(v + 1) * w]);
    }
    let mut out = vec![f32::NAN; depth_m.len()];
    for v in 0..h {
        let centre = &across[v * w..(v + 1) * w];
        for vv in v.saturating_sub(radius)..(v + radius + 1).min(h) {
            let other = &across[vv * w..(vv + 1) * w];
            gate_add(centre, other, per_z2, &mut sum, &mut count);
        }
        finish(&mut sum, &mut count, &mut out[v * w..(v + 1) * w]);
    }
    out
}

/// Writes the means `sum / count` (NaN where nothing was counted) into `out`, and clears
/// `sum` and `count` for the next row.
fn finish(sum: &mut [f32], count: &mut [u32], out: &mut [f32]) {
    for ((s, n), o) in sum.iter_mut().zip(count.iter_mut()).zip(out) {
        *o = if *n > 0 { *s / *n as f32 } else { f32::NAN };
        *s = 0.0;
        *n = 0;
    }
}

/// Adds each of `other` to `sum` (and counts it) where it lies within the gate
/// (`per_z2` · z²) of the same place's `centre`.
fn gate_add(centre: &[f32], other: &[f32], per_z2: f32, sum: &mut [f32], count: &mut [u32]) {
    for (((&c, &d), s), n) in centre.iter().zip(other).zip(sum).zip(count) {
        let inside = (d - c).abs() <= per_z2 * c * c;
        *s += if inside { d } else { 0.0 };
        *n += inside as u32;
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The largest depth step between two pixels `k` apart that is still one surface:
/// `jump_sigmas` σ of the smoothed depth plus `jump_slope` pixel footprints per pixel.
#[derive(Debug, Clone, Copy)]
pub(super) struct Jump {
    per_z2: f32,
    per_z_px: f32,
}

impl Jump {
    pub(super) fn new(view: &View, params: &SegmentParams) -> Self {
        Self {
            per_z2: (params.jump_sigmas * view.sigma_per_z2() / gain(params)) as f32,
            per_z_px: (params.jump_slope / view.fx) as f32,
        }
    }

    /// The step at depth `z` between pixels `k` apart, m.
    #[inline]
    pub(super) fn at(&self, z: f32, k: usize) -> f32 {
        z * (self.per_z2 * z + k as f32 * self.per_z_px)
    }

    /// Its part that noise alone gives (`jump_sigmas` σ of the smoothed depth), m.
    #[inline]
    pub(super) fn noise(&self, z: f32) -> f32 {
        self.per_z2 * z * z
    }
}

/// The smoothing's noise reduction.
pub(super) fn gain(params: &SegmentParams) -> f64 {
    (2 * params.smoothing_radius + 1) as f64
}

/// Per-pixel unit normals of organised `points` (world frame, NaN = no data), towards the
/// camera, at the pixels `wanted` (the object candidates: the ground's are never used); NaN
/// elsewhere and where the neighbourhood `step` pixels either side has no data or crosses a
/// depth jump. `depth` is the image the points came from.
pub fn normals(
    points: &[[f32; 3]],
    depth: &[f32],
    wanted: &[bool],
    view: &View,
    params: &SegmentParams,
) -> Vec<[f32; 3]> {
    let (w, h, s) = (view.width, view.height, params.step.max(1));
    let jump = Jump::new(view, params);
    let mut out = vec![[f32::NAN; 3]; points.len()];
    let eye = view.eye.map(|c| c as f32);
    for v in s..h.saturating_sub(s) {
        for u in s..w.saturating_sub(s) {
            let i = v * w + u;
            let z = depth[i];
            if z.is_nan() || !wanted[i] {
                continue;
            }
            let limit = jump.at(z, s);
            let ok = |j: usize| (depth[j] - z).abs() <= limit;
            let (l, r, t, b) = (i - s, i + s, i - s * w, i + s * w);
            // Central differences where both sides continue the surface, else one-sided.
            let du = match (ok(l), ok(r)) {
                (true, true) => sub(points[r], points[l]),
                (false, true) => sub(points[r], points[i]),
                (true, false) => sub(points[i], points[l]),
                (false, false) => continue,
            };
            let dv = match (ok(t), ok(b)) {
                (true, true) => sub(points[b], points[t]),
                (false, true) => sub(points[b], points[i]),
                (true, false) => sub(points[i], points[t]),
                (false, false) => continue,
            };
            let n = cross(du, dv);
            let len = dot(n, n).sqrt();
            if len.is_nan() || len <= 0.0 {
                continue;
            }
            let towards = sub(eye, points[i]);
            let sign = if dot(n, towards) < 0.0 { -1.0 } else { 1.0 };
            out[i] = n.map(|c| sign * c / len);
        }
    }
    smooth_normals(&out, depth, view, params)
}

/// Averages each normal with its neighbours' within `normal_radius` pixels (separably,
/// leaving out neighbours across a depth jump), and renormalises: a normal from differences
/// a few pixels long is noisy by some 10° on a D435 frame, enough to fake a crease.
fn smooth_normals(
    normals: &[[f32; 3]],
    depth: &[f32],
    view: &View,
    params: &SegmentParams,
) -> Vec<[f32; 3]> {
    let r = params.normal_radius;
    if r == 0 {
        return normals.to_vec();
    }
    let (w, h) = (view.width, view.height);
    let jump = Jump::new(view, params);
    let pass = |input: &[[f32; 3]], horizontal: bool| -> Vec<[f32; 3]> {
        let mut out = vec![[f32::NAN; 3]; input.len()];
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if input[i][0].is_nan() {
                    continue;
                }
                let limit = jump.at(depth[i], r);
                let mut acc = [0.0f32; 3];
                let (lo, hi) = if horizontal {
                    (u.saturating_sub(r), (u + r + 1).min(w))
                } else {
                    (v.saturating_sub(r), (v + r + 1).min(h))
                };
                for k in lo..hi {
                    let j = if horizontal { v * w + k } else { k * w + u };
                    let n = input[j];
                    if n[0].is_nan() || (depth[j] - depth[i]).abs() > limit {
                        continue;
                    }
                    acc = [acc[0] + n[0], acc[1] + n[1], acc[2] + n[2]];
                }
                let len = dot(acc, acc).sqrt();
                if len > 0.0 {
                    out[i] = acc.map(|c| c / len);
                }
            }
        }
        out
    };
    let across = pass(normals, true);
    pass(&across, false)
}

/// A segmentation: a label per pixel ([`GROUND`], [`NONE`], or an object 1..=count).
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// Row-major labels.
    pub labels: Vec<u32>,
    /// Number of objects.
    pub count: u32,
    /// Whether each pixel was found on a crease (step 4), for pictures and diagnosis.
    pub creases: Vec<bool>,
}

/// The runs of equal consecutive values: each value and its range of indices.
pub(super) fn runs<T: Copy + PartialEq>(
    values: &[T],
) -> impl Iterator<Item = (T, std::ops::Range<usize>)> + '_ {
    let mut i = 0;
    std::iter::from_fn(move || {
        let &v = values.get(i)?;
        let start = i;
        i = run_end(values, i + 1, v);
        Some((v, start..i))
    })
}

/// The first index from `i` on whose value is not `v` (or the length). Whole chunks are
/// compared without stopping early, which the compiler turns into vector compares: the
/// stages after segmentation scan the label image this way a dozen times a frame, along
/// runs hundreds of pixels long.
fn run_end<T: Copy + PartialEq>(values: &[T], mut i: usize, v: T) -> usize {
    const CHUNK: usize = 16;
    while let Some(chunk) = values.get(i..i + CHUNK) {
        if !chunk.iter().fold(true, |all, &x| all & (x == v)) {
            break;
        }
        i += CHUNK;
    }
    while i < values.len() && values[i] == v {
        i += 1;
    }
    i
}

/// Calls `f(label, pixels)` for each run of consecutive pixels of one object label (not
/// [`NONE`] or [`GROUND`]): a per-label sum taken along a run stays in registers, where adding
/// each pixel into its label's sum in memory makes it wait for the pixel before.
pub(crate) fn for_runs(labels: &[u32], mut f: impl FnMut(u32, std::ops::Range<usize>)) {
    for (l, run) in runs(labels) {
        if is_object(l) {
            f(l, run);
        }
    }
}

/// Disjoint sets over pixel indices, by size, with path halving.
pub(super) struct UnionFind {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl UnionFind {
    pub(super) fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }

    pub(super) fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }

    pub(super) fn union(&mut self, a: u32, b: u32) {
        let (a, b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        let (big, small) = if self.size[a as usize] >= self.size[b as usize] {
            (a, b)
        } else {
            (b, a)
        };
        self.parent[small as usize] = big;
        self.size[big as usize] += self.size[small as usize];
    }
}

/// Two pixels `step` apart, seen by [`step_pairs`].
struct StepPair {
    /// The first pixel's index.
    i: usize,
    /// The second's.
    j: usize,
    /// From the first to the second, (right, down), pixels.
    offset: (usize, usize),
    /// Cosine of the angle between their normals.
    cos: f32,
    /// LCCP's measure per unit distance, (n_i − n_j)·(p_i − p_j) / |p_i − p_j|: about −1
    /// across a right-angled concave crease, +1 across a convex edge, 0 on a plane.
    concavity: f32,
}

/// Visits every pair of pixels `step` apart (rightwards and downwards) that both pass
/// `keep`, both have normals, and lie on one surface (no depth jump between them).
fn step_pairs(
    depth: &[f32],
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    view: &View,
    params: &SegmentParams,
    keep: impl Fn(usize) -> bool,
    mut visit: impl FnMut(StepPair),
) {
    let (w, h, s) = (view.width, view.height, params.step.max(1));
    let jump = Jump::new(view, params);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            if !keep(i) || normals[i][0].is_nan() {
                continue;
            }
            let limit = jump.at(depth[i], s);
            for (du, dv) in [(s, 0), (0, s)] {
                if u + du >= w || v + dv >= h {
                    continue;
                }
                let j = (v + dv) * w + (u + du);
                if !keep(j) || normals[j][0].is_nan() || (depth[j] - depth[i]).abs() > limit {
                    continue;
                }
                let d = sub(points[i], points[j]);
                let len = dot(d, d).sqrt();
                if len <= 0.0 {
                    continue;
                }
                visit(StepPair {
                    i,
                    j,
                    offset: (du, dv),
                    cos: dot(normals[i], normals[j]),
                    concavity: dot(sub(normals[i], normals[j]), d) / len,
                });
            }
        }
    }
}

/// Step 3: the object candidates, the pixels with data inside the workspace (`inside`)
/// further from the support plane `ground` (world frame, normal up) than `ground_sigmas` σ
/// of the smoothed depth and `ground_min_m`; the others with data inside are ground.
pub fn candidates(
    depth: &[f32],
    points: &[[f32; 3]],
    ground: &Plane,
    inside: &[bool],
    view: &View,
    params: &SegmentParams,
) -> Vec<bool> {
    let per_z2 = params.ground_sigmas * view.sigma_per_z2() / gain(params);
    depth
        .iter()
        .zip(points)
        .zip(inside)
        .map(|((&z, &p), &inside)| {
            if z.is_nan() || !inside {
                return false;
            }
            let z = z as f64;
            ground.distance(p) > (per_z2 * z * z).max(params.ground_min_m)
        })
        .collect()
}

/// Segments the organised cloud: `depth` (smoothed, metres, NaN = no data), its `points`
/// and `normals` (world frame), the object candidates `object` ([`candidates`]), and
/// `inside` (whether each pixel is in the workspace).
pub fn segment(
    depth: &[f32],
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    object: &[bool],
    inside: &[bool],
    view: &View,
    params: &SegmentParams,
) -> Segmentation {
    let (w, h, s) = (view.width, view.height, params.step.max(1));
    let n = w * h;
    let jump = Jump::new(view, params);
    // Pixels with data in the workspace that are not object candidates are ground.
    let mut labels: Vec<u32> = (0..n)
        .map(|i| {
            if !object[i] && inside[i] && !depth[i].is_nan() {
                GROUND
            } else {
                NONE
            }
        })
        .collect();
    // Creases.
    let cos_crease = params.crease_deg.to_radians().cos();
    let mut crease = vec![false; n];
    let cos_crease = cos_crease as f32;
    step_pairs(
        depth,
        points,
        normals,
        view,
        params,
        |i| object[i],
        |pair| {
            if pair.cos < cos_crease && pair.concavity < -params.crease_concavity {
                // Every pixel from one to the other: a crease line with a gap would let the
                // regions on its two sides grow into one.
                let (u, v, (du, dv)) = (pair.i % w, pair.i / w, pair.offset);
                for k in 0..=s {
                    crease[(v + dv * k / s) * w + (u + du * k / s)] = true;
                }
            }
        },
    );
    // Regions: the runs of members joined along each row, then the runs joined down the
    // image (a union-find over the runs, not over every pixel).
    let member = |i: usize| object[i] && !crease[i];
    // Pixels i and j = i + k (k: 1 rightwards, w downwards). A pair with the step `own` is
    // not joined when it is part of a step spread over two pixels (smoothing, a mixed
    // pixel): it rises beyond what noise gives, the same way as the pixels either side of
    // it, two apart, which differ beyond the 2-pixel jump. Nor when it is a plateau of two
    // mixed pixels in a step spread over three. The pair next to a cut step, rising no more
    // than noise, is joined. `before` and `after`: whether the pixels before the pair and
    // after it exist.
    let joined = |i: usize, k: usize, before: bool, after: bool| {
        let (z, j) = (depth[i], i + k);
        let (limit, noise) = (jump.at(z, 1), jump.noise(z));
        let own = depth[j] - z;
        if own.abs() > limit {
            return false;
        }
        if own.abs() <= noise {
            // A plateau of two mixed pixels: between two steps the same way, beyond noise
            // each, beyond the 3-pixel jump together.
            if !(before && after) {
                return true;
            }
            let (rise, fall) = (z - depth[i - k], depth[j + k] - depth[j]);
            let plateau = rise.abs() > noise
                && fall.abs() > noise
                && rise * fall > 0.0
                && (rise + fall).abs() > jump.at(z, 3);
            return !plateau;
        }
        let wide = jump.at(z, 2);
        let spread = |a: usize, b: usize| {
            let across = depth[b] - depth[a];
            across.abs() > wide && own * across > 0.0
        };
        let cut = (before && spread(i - k, j)) || (after && spread(i, j + k));
        !cut
    };
    let mut run_of = vec![NONE; n];
    let mut found = 0u32;
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            if !member(i) {
                continue;
            }
            run_of[i] = if u > 0 && run_of[i - 1] != NONE && joined(i - 1, 1, u > 1, u + 1 < w) {
                run_of[i - 1]
            } else {
                found += 1;
                found - 1
            };
        }
    }
    let mut sets = UnionFind::new(found as usize);
    for v in 0..h.saturating_sub(1) {
        for u in 0..w {
            let i = v * w + u;
            let (a, b) = (run_of[i], run_of[i + w]);
            if a != NONE && b != NONE && joined(i, w, v > 0, v + 2 < h) {
                sets.union(a, b);
            }
        }
    }
    // Region areas (each pixel sees (z/fx)² of a surface facing the camera).
    let roots: Vec<u32> = run_of
        .iter()
        .map(|&r| if r == NONE { NONE } else { sets.find(r) })
        .collect();
    // Along runs of one root (regions are runs along rows), as in [`for_runs`].
    let mut area = vec![0.0f64; found as usize];
    for (root, run) in runs(&roots) {
        if root != NONE {
            let seen: f64 = depth[run]
                .iter()
                .map(|&z| (z as f64 / view.fx).powi(2))
                .sum();
            area[root as usize] += seen;
        }
    }
    let mut id_of_root = vec![0u32; found as usize];
    let mut count = 0;
    for (root, run) in runs(&roots) {
        if root != NONE && area[root as usize] >= params.min_area_m2 {
            let id = &mut id_of_root[root as usize];
            if *id == 0 {
                count += 1;
                *id = count;
            }
            labels[run].fill(*id);
        }
    }
    // Crease and fragment pixels join the region they continue, growing outward one pixel a
    // round: each takes, of the regions its neighbours had before the round, the one nearest
    // in depth within the jump. A pixel's chances change only when a neighbour is taken, so
    // each round looks only at the waiting neighbours of the pixels taken in the last.
    let beside = |i: usize| {
        let (u, v) = (i % w, i / w);
        [
            (u > 0).then(|| i - 1),
            (u + 1 < w).then(|| i + 1),
            (v > 0).then(|| i - w),
            (v + 1 < h).then(|| i + w),
        ]
    };
    let mut frontier: Vec<usize> = (0..n)
        .filter(|&i| {
            object[i]
                && labels[i] == NONE
                && beside(i)
                    .into_iter()
                    .flatten()
                    .any(|j| is_object(labels[j]))
        })
        .collect();
    let mut queued = vec![false; n];
    let mut taken: Vec<(usize, u32)> = Vec::new();
    loop {
        taken.clear();
        for &i in &frontier {
            let limit = jump.at(depth[i], 1);
            let mut best: Option<(f32, u32)> = None;
            for j in beside(i).into_iter().flatten() {
                let l = labels[j];
                if is_object(l) {
                    let d = (depth[j] - depth[i]).abs();
                    if d <= limit && best.is_none_or(|(bd, _)| d < bd) {
                        best = Some((d, l));
                    }
                }
            }
            if let Some((_, l)) = best {
                taken.push((i, l));
            }
        }
        if taken.is_empty() {
            break;
        }
        for &(i, l) in &taken {
            labels[i] = l;
        }
        frontier.clear();
        for &(i, _) in &taken {
            for j in beside(i).into_iter().flatten() {
                if object[j] && labels[j] == NONE && !queued[j] {
                    queued[j] = true;
                    frontier.push(j);
                }
            }
        }
        for &j in &frontier {
            queued[j] = false;
        }
    }
    let convex = merge_convex(labels, count, depth, points, normals, view, params);
    // The three rules share the regions' boundaries, carried across each one's merges.
    let (bridged, carried) = merge::bridge_occlusions(convex, depth, points, normals, view, params);
    let (parts, boundaries) =
        merge::merge_parts(bridged, carried, depth, points, normals, view, params);
    let mut seg = merge::absorb_small(parts, boundaries, depth, points, view, params);
    seg.creases = crease;
    seg
}

/// Step 7: regions that meet along a boundary that is, on the whole, not concave are one
/// object. A crease found between two pixels can be noise; the boundary between two
/// regions is hundreds of pixel pairs, and a real crease is concave along all of it.
fn merge_convex(
    mut labels: Vec<u32>,
    count: u32,
    depth: &[f32],
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    view: &View,
    params: &SegmentParams,
) -> Segmentation {
    // Per pair of regions (smaller label first): Σ concavity, Σ rise, pair count.
    let mut boundary: rustc_hash::FxHashMap<(u32, u32), (f64, f64, u32)> = Default::default();
    let is_object = |l: u32| l != NONE && l != GROUND;
    step_pairs(
        depth,
        points,
        normals,
        view,
        params,
        |i| is_object(labels[i]),
        |pair| {
            let (a, b) = (labels[pair.i], labels[pair.j]);
            if a != b {
                let entry = boundary.entry((a.min(b), a.max(b))).or_default();
                entry.0 += pair.concavity as f64;
                entry.1 += rise(&pair, points, normals) as f64;
                entry.2 += 1;
            }
        },
    );
    let mut sets = UnionFind::new(count as usize + 1);
    for (&(a, b), &(concavity, rise, n)) in &boundary {
        let n_f = n as f64;
        if n >= params.merge_min_pairs
            && concavity / n_f >= -params.merge_concavity
            && rise / n_f <= params.merge_rise
        {
            sets.union(a, b);
        }
    }
    let merged = relabel(&mut labels, count, |l| sets.find(l));
    Segmentation {
        labels,
        count: merged,
        creases: Vec::new(),
    }
}

/// How far the pixels of `pair` lie off each other's surface:
/// |(n₁ + n₂)·(p₁ − p₂)| / (|n₁ + n₂| |p₁ − p₂|), about 0 on one surface and across a convex
/// or a concave edge (the mean normal is square to the line between them), near 1 across a
/// step down to a parallel surface (a plank on a pallet, a brick on a board).
fn rise(pair: &StepPair, points: &[[f32; 3]], normals: &[[f32; 3]]) -> f32 {
    let (ni, nj) = (normals[pair.i], normals[pair.j]);
    let mean = [ni[0] + nj[0], ni[1] + nj[1], ni[2] + nj[2]];
    let d = sub(points[pair.i], points[pair.j]);
    let scale = (dot(mean, mean) * dot(d, d)).sqrt();
    if scale > 0.0 {
        dot(mean, d).abs() / scale
    } else {
        0.0
    }
}

/// Renumbers the objects of `labels` (1..=count) so that each takes the number of its
/// group, `root(label)` naming the group, numbered 1.. in order of first label; returns the
/// number of groups. Ground and no-data pixels stay as they are.
pub(super) fn relabel(labels: &mut [u32], count: u32, root: impl FnMut(u32) -> u32) -> u32 {
    relabel_map(labels, count, root).0
}

/// [`relabel`], with each old label's new one (index 0, the ground, stays 0).
pub(super) fn relabel_map(
    labels: &mut [u32],
    count: u32,
    mut root: impl FnMut(u32) -> u32,
) -> (u32, Vec<u32>) {
    let mut new_id = vec![0u32; count as usize + 1];
    let mut groups = 0;
    for l in 1..=count {
        let r = root(l) as usize;
        if new_id[r] == 0 {
            groups += 1;
            new_id[r] = groups;
        }
        new_id[l as usize] = new_id[r];
    }
    // Nothing merged (the usual case for each rule): every label keeps its number.
    if groups != count {
        for l in labels.iter_mut() {
            if *l != NONE && *l != GROUND {
                *l = new_id[*l as usize];
            }
        }
    }
    (groups, new_id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_cover_every_index_once_and_for_runs_only_objects() {
        let labels = [3, 3, GROUND, GROUND, 1, NONE, 1, 1, 1, 3];
        let all: Vec<(u32, std::ops::Range<usize>)> = runs(&labels).collect();
        assert_eq!(
            all,
            vec![
                (3, 0..2),
                (GROUND, 2..4),
                (1, 4..5),
                (NONE, 5..6),
                (1, 6..9),
                (3, 9..10)
            ]
        );
        let mut objects = Vec::new();
        for_runs(&labels, |l, run| objects.push((l, run)));
        assert_eq!(objects, vec![(3, 0..2), (1, 4..5), (1, 6..9), (3, 9..10)]);
        assert_eq!(runs::<u32>(&[]).count(), 0);
    }

    #[test]
    fn runs_longer_than_a_chunk_end_where_the_value_changes() {
        // Run lengths either side of the 16-value chunks, and one past several of them.
        let lengths = [1, 15, 16, 17, 31, 32, 33, 70, 2, 16];
        let mut labels = Vec::new();
        for (k, &n) in lengths.iter().enumerate() {
            labels.extend(std::iter::repeat_n(k as u32 % 3, n));
        }
        let found: Vec<usize> = runs(&labels).map(|(_, r)| r.len()).collect();
        // Neighbouring runs of one value (k % 3 repeats every third) stay apart here.
        assert_eq!(found, lengths);
    }
}
