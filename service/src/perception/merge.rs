//! The region-merging rules of segmentation (steps 8–10 of [`super::segment`]): what the
//! pixel-level steps leave as separate regions but is one object — the two sides of an
//! object crossed by a closer one, the boards of a pallet, a side seen edge-on.
//!
//! Every rule looks at the boundaries between regions: the pairs of pixels of two regions
//! that face each other in the image, across at most [`REACH`] pixels without a label
//! (a depth edge leaves a seam without data or normals).

use rustc_hash::FxHashMap as HashMap;

use nalgebra::{Matrix3, Vector3};

use super::segment::{
    GROUND, Jump, NONE, SegmentParams, Segmentation, UnionFind, View, for_runs, is_object, relabel,
    relabel_map,
};

/// How far (pixels) across unlabelled pixels a boundary pixel's neighbour is looked for.
const REACH: usize = 4;

/// At most this many boundary pixels of a region are compared when bridging.
const BRIDGE_SAMPLES: usize = 160;

/// Points within this of a boundary pixel make the surface there, m.
const PATCH_M: f64 = 0.06;
/// Two round regions bridged as one pipe or log: the narrower is at least this share of the
/// wider (the pieces of one pipe are as wide as each other). A guard: on the simulated piles
/// 1-60 it bridges the same regions as no limit does; at 0.8 one piece fewer.
const ROUND_WIDTHS: f64 = 0.6;

fn point(points: &[[f32; 3]], i: usize) -> Vector3<f64> {
    let p = points[i];
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Two pixels of different regions facing each other in the image.
#[derive(Debug, Clone, Copy)]
struct Facing {
    /// The pixel of the region with the smaller label.
    i: usize,
    /// The other region's.
    j: usize,
    /// Pixels between them, 1..=REACH.
    k: u8,
}

/// The boundaries of a segmentation, and what the rules need of its regions.
struct Regions<'a> {
    labels: &'a [u32],
    depth: &'a [f32],
    points: &'a [[f32; 3]],
    view: &'a View,
    params: &'a SegmentParams,
    /// Its boundaries, boxes and areas.
    found: Boundaries,
}

/// What [`Regions`] finds in the image, owned, so that it can be carried across a merge of
/// regions instead of found again: merging changes no facing pair but those it makes
/// internal.
pub(super) struct Boundaries {
    /// Per pair of regions (smaller label first), their facing pixels.
    between: HashMap<(u32, u32), Vec<Facing>>,
    /// Each region's image bounding box: (u0, v0, u1, v1), inclusive.
    bbox: Vec<(usize, usize, usize, usize)>,
    /// Each region's surface seen, m².
    area: Vec<f64>,
}

impl Boundaries {
    /// Scans `labels` (objects 1..=count).
    fn find(labels: &[u32], count: u32, depth: &[f32], view: &View) -> Self {
        let (w, h) = (view.width, view.height);
        let n = count as usize + 1;
        let mut between: HashMap<(u32, u32), Vec<Facing>> = HashMap::default();
        let mut bbox = vec![(usize::MAX, usize::MAX, 0, 0); n];
        let mut area = vec![0.0f64; n];
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let a = labels[i];
                if !is_object(a) {
                    continue;
                }
                let b = &mut bbox[a as usize];
                *b = (b.0.min(u), b.1.min(v), b.2.max(u), b.3.max(v));
                area[a as usize] += (depth[i] as f64 / view.fx).powi(2);
                // Rightwards and downwards: every facing pair once.
                for (du, dv) in [(1usize, 0usize), (0, 1)] {
                    for k in 1..=REACH {
                        let (uu, vv) = (u + du * k, v + dv * k);
                        if uu >= w || vv >= h {
                            break;
                        }
                        let j = vv * w + uu;
                        let c = labels[j];
                        if c == NONE {
                            continue;
                        }
                        if is_object(c) && c != a {
                            let facing = if a < c {
                                Facing { i, j, k: k as u8 }
                            } else {
                                Facing {
                                    i: j,
                                    j: i,
                                    k: k as u8,
                                }
                            };
                            between
                                .entry((a.min(c), a.max(c)))
                                .or_default()
                                .push(facing);
                        }
                        break;
                    }
                }
            }
        }
        Self {
            between,
            bbox,
            area,
        }
    }

    /// The boundaries once old label `l` has become `new_id[l]` (of `count` regions): the
    /// facing pairs of merged regions go, the others follow their regions (each list in
    /// the order of the old pairs, whatever the hash map's), boxes and areas add up.
    fn relabeled(self, new_id: &[u32], count: u32) -> Self {
        let n = count as usize + 1;
        let mut bbox = vec![(usize::MAX, usize::MAX, 0, 0); n];
        let mut area = vec![0.0f64; n];
        for (old, (b, a)) in self.bbox.iter().zip(&self.area).enumerate().skip(1) {
            let x = &mut bbox[new_id[old] as usize];
            *x = (x.0.min(b.0), x.1.min(b.1), x.2.max(b.2), x.3.max(b.3));
            area[new_id[old] as usize] += a;
        }
        let mut old: Vec<((u32, u32), Vec<Facing>)> = self.between.into_iter().collect();
        old.sort_unstable_by_key(|(k, _)| *k);
        let mut between: HashMap<(u32, u32), Vec<Facing>> = HashMap::default();
        for ((a, b), facing) in old {
            let (na, nb) = (new_id[a as usize], new_id[b as usize]);
            if na == nb {
                continue;
            }
            let list = between.entry((na.min(nb), na.max(nb))).or_default();
            if na < nb {
                list.extend(facing);
            } else {
                list.extend(facing.into_iter().map(|f| Facing {
                    i: f.j,
                    j: f.i,
                    k: f.k,
                }));
            }
        }
        Self {
            between,
            bbox,
            area,
        }
    }
}

impl<'a> Regions<'a> {
    fn new(
        seg: &'a Segmentation,
        depth: &'a [f32],
        points: &'a [[f32; 3]],
        view: &'a View,
        params: &'a SegmentParams,
    ) -> Self {
        let found = Boundaries::find(&seg.labels, seg.count, depth, view);
        Self::with(seg, found, depth, points, view, params)
    }

    /// Over boundaries already found for `seg`.
    fn with(
        seg: &'a Segmentation,
        found: Boundaries,
        depth: &'a [f32],
        points: &'a [[f32; 3]],
        view: &'a View,
        params: &'a SegmentParams,
    ) -> Self {
        Self {
            labels: &seg.labels,
            depth,
            points,
            view,
            params,
            found,
        }
    }

    /// Its boundaries, to carry across a merge ([`Boundaries::relabeled`]).
    fn into_boundaries(self) -> Boundaries {
        self.found
    }

    /// The pixels of region `a` that lie beside a part of region `c` closer to the camera
    /// (by more than the depth noise and slope allow).
    fn hidden_behind(&self, a: u32, c: u32) -> Vec<usize> {
        let Some(facing) = self.found.between.get(&(a.min(c), a.max(c))) else {
            return Vec::new();
        };
        let jump = Jump::new(self.view, self.params);
        facing
            .iter()
            .filter_map(|f| {
                let (pa, pc) = if a < c { (f.i, f.j) } else { (f.j, f.i) };
                let za = self.depth[pa];
                let limit = jump.at(za, f.k as usize);
                (self.depth[pc] < za - limit).then_some(pa)
            })
            .collect()
    }

    /// The plane of region `region`'s points within [`PATCH_M`] of pixel `centre`'s:
    /// (centroid, unit normal towards the camera); None with fewer than 10 points.
    fn patch(&self, region: u32, centre: usize) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let w = self.view.width;
        let c = point(self.points, centre);
        // A point within PATCH_M in space is within this many pixels in the image.
        let z = (self.depth[centre] as f64 - PATCH_M).max(0.05);
        let reach = (PATCH_M * self.view.fx / z).ceil() as usize + 1;
        let (cu, cv) = (centre % w, centre / w);
        let (u0, v0, u1, v1) = self.found.bbox[region as usize];
        let mut near = Vec::new();
        for v in v0.max(cv.saturating_sub(reach))..=v1.min(cv + reach) {
            for u in u0.max(cu.saturating_sub(reach))..=u1.min(cu + reach) {
                let i = v * w + u;
                if self.labels[i] == region {
                    let p = point(self.points, i);
                    if (p - c).norm_squared() <= PATCH_M * PATCH_M {
                        near.push(p);
                    }
                }
            }
        }
        if near.len() < 10 {
            return None;
        }
        let mean = near.iter().sum::<Vector3<f64>>() / near.len() as f64;
        let scatter = near.iter().fold(Matrix3::zeros(), |m, p| {
            m + (p - mean) * (p - mean).transpose()
        });
        let e = scatter.symmetric_eigen();
        let normal = e.eigenvectors.column(e.eigenvalues.imin()).into_owned();
        let eye = Vector3::from(self.view.eye);
        let towards = if normal.dot(&(eye - mean)) < 0.0 {
            -normal
        } else {
            normal
        };
        Some((mean, towards))
    }
}

/// Step 8: an object crossed by a closer one (a board lying over a barrier, a pipe across
/// a log) is seen as two regions, one each side of the occluder. Two regions are merged
/// when
/// * both disappear behind the same closer region (their boundary with it is a depth jump
///   towards the camera);
/// * the image line between their nearest boundary pixels crosses only pixels closer to
///   the camera than the surface spanning the two would be (no ground, nothing behind it:
///   if the image shows what lies behind, the object is not there), at most half of them
///   without data, and spans at most `bridge_max_gap_m`;
/// * their surfaces next to the occluder (the points within [`PATCH_M`] of those pixels)
///   are parallel within `bridge_deg`, and the line between them leaves those surfaces by
///   at most `bridge_deg` plus `bridge_plane_m`; or both are round (`parts_round_share`,
///   as for the compound-parts rule), their axes as cylinders (square to their normals)
///   parallel within `bridge_deg`, each on the other's axis and about as wide
///   ([`ROUND_WIDTHS`]): a pipe's or a log's surface next to the occluder is curved, the
///   planes fitted to it there tilt with the part of the circumference in view, and a
///   short piece's longest extent can lie across it;
/// * for the planes, a slender region (three times longer than wide) has the other on its
///   axis: two boards lying side by side under a third are two boards;
/// * for the planes, the two (with whatever each is joined to already) lie about as flat
///   together as apart: their points' thickness about their common plane exceeds the
///   thicker one's by at most `bridge_flat_m`. Each pair of a chain can continue the next
///   while the chain steps from one board onto another lying on it (a plank on a pallet).
///
/// Returns the merged segmentation and its boundaries.
pub(super) fn bridge_occlusions(
    mut seg: Segmentation,
    depth: &[f32],
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    view: &View,
    params: &SegmentParams,
) -> (Segmentation, Carried) {
    let regions = Regions::new(&seg, depth, points, view, params);
    if params.bridge_max_gap_m <= 0.0 || seg.count < 2 {
        let boundaries = regions.into_boundaries();
        let parts = None;
        return (seg, Carried { boundaries, parts });
    }
    let w = view.width;
    // Per occluder, the regions behind it and their pixels beside it.
    let mut behind: std::collections::BTreeMap<u32, Vec<(u32, Vec<usize>)>> = Default::default();
    let mut pairs: Vec<(u32, u32)> = regions.found.between.keys().copied().collect();
    pairs.sort_unstable();
    for (a, b) in pairs {
        for (back, front) in [(a, b), (b, a)] {
            let hidden = regions.hidden_behind(back, front);
            if hidden.len() >= 3 {
                behind.entry(front).or_default().push((back, hidden));
            }
        }
    }
    let shapes = parts(&seg.labels, seg.count, points);
    let round = round_parts(&seg.labels, &shapes, normals, params.parts_round_share);
    let sin_deg = params.bridge_deg.to_radians().sin();
    let cos_deg = params.bridge_deg.to_radians().cos();
    // Whether region s's axis line passes within half its width (plus the plane tolerance)
    // of the other region's centroid.
    let axis_meets = |s: &Part, other: &Part| {
        let d = other.centroid - s.centroid;
        (d - s.axis * d.dot(&s.axis)).norm() <= 0.5 * s.width + params.bridge_plane_m
    };
    // A slender region has the other on its axis.
    let on_axis = |s: &Part, other: &Part| !s.slender(3.0) || axis_meets(s, other);
    // Two round regions (the pieces of a pipe or a log) have no plane to continue: they
    // continue each other when their axes as cylinders (square to their normals: a short
    // piece's longest extent can lie across it) are parallel within `bridge_deg`, each has
    // the other on that axis, and they are about as wide.
    // A pass over the image, made only if a round pair is behind one occluder.
    let axes = std::cell::OnceCell::new();
    let coaxial = |a: u32, b: u32, sa: &Part, sb: &Part| {
        let axes = axes.get_or_init(|| cylinder_axes(&seg.labels, seg.count, normals));
        let along = |l: u32, s: &Part| Part {
            axis: axes[l as usize].unwrap_or(s.axis),
            ..*s
        };
        let (sa, sb) = (along(a, sa), along(b, sb));
        sa.axis.dot(&sb.axis).abs() >= cos_deg
            && axis_meets(&sa, &sb)
            && axis_meets(&sb, &sa)
            && sa.width.min(sb.width) >= ROUND_WIDTHS * sa.width.max(sb.width)
    };
    let sample = |list: &[usize]| -> Vec<usize> {
        let stride = list.len().div_ceil(BRIDGE_SAMPLES).max(1);
        list.iter().step_by(stride).copied().collect()
    };
    let mut sets = UnionFind::new(seg.count as usize + 1);
    // Per group of regions joined so far (by its root), its points' moments.
    let mut group: Vec<[f64; 10]> = shapes
        .iter()
        .map(|s| s.map_or([0.0; 10], |s| s.moments))
        .collect();
    for hidden in behind.values() {
        for (x, (a, beside_a)) in hidden.iter().enumerate() {
            for (b, beside_b) in &hidden[x + 1..] {
                let (a, b) = (*a, *b);
                if sets.find(a) == sets.find(b) {
                    continue;
                }
                let (Some(sa), Some(sb)) = (shapes[a as usize], shapes[b as usize]) else {
                    continue;
                };
                // Round pieces are judged by their axes as cylinders alone.
                let both_round = round[a as usize] && round[b as usize];
                let on_axes = on_axis(&sa, &sb) && on_axis(&sb, &sa);
                if !(both_round || on_axes) {
                    continue;
                }
                // The nearest pair of pixels beside the occluder, in the image.
                let mut nearest = (usize::MAX, 0, 0);
                for &i in &sample(beside_a) {
                    for &j in &sample(beside_b) {
                        let (du, dv) = ((i % w).abs_diff(j % w), (i / w).abs_diff(j / w));
                        let d2 = du * du + dv * dv;
                        if d2 < nearest.0 {
                            nearest = (d2, i, j);
                        }
                    }
                }
                let (_, i, j) = nearest;
                let (pa, pb) = (point(points, i), point(points, j));
                if (pb - pa).norm() > params.bridge_max_gap_m
                    || !hidden_between(&regions, (a, i), (b, j))
                {
                    continue;
                }
                // The surfaces where each disappears, next to the nearest pixels or, for a
                // cylinder whose nearest pixels lie on different flanks, around the middle of
                // its pixels beside the occluder.
                let middle = |beside: &[usize]| {
                    let mean = beside
                        .iter()
                        .map(|&i| point(points, i))
                        .sum::<Vector3<f64>>()
                        / beside.len() as f64;
                    let off = |i: usize| (point(points, i) - mean).norm();
                    beside
                        .iter()
                        .copied()
                        .min_by(|&p, &q| off(p).total_cmp(&off(q)))
                        .expect("at least three pixels beside the occluder")
                };
                let continues = |from: usize, to: usize| {
                    let (Some((ca, na)), Some((cb, nb))) =
                        (regions.patch(a, from), regions.patch(b, to))
                    else {
                        return false;
                    };
                    let d = cb - ca;
                    na.dot(&nb) >= cos_deg
                        && d.dot(&(na + nb).normalize()).abs()
                            <= params.bridge_plane_m + d.norm() * sin_deg
                };
                let planes =
                    on_axes && (continues(i, j) || continues(middle(beside_a), middle(beside_b)));
                let round_pair = both_round && coaxial(a, b, &sa, &sb);
                let (ra, rb) = (sets.find(a) as usize, sets.find(b) as usize);
                if !(round_pair || planes) || ra == rb {
                    continue;
                }
                let mut joined = group[ra];
                for (j, v) in joined.iter_mut().zip(group[rb]) {
                    *j += v;
                }
                // Joined by their planes, the two groups must make one flat piece together:
                // a chain of pairs each continuing the next can otherwise step from a board
                // onto another lying on it (a plank on a pallet's deck).
                if !round_pair
                    && thickness(&joined)
                        > thickness(&group[ra]).max(thickness(&group[rb])) + params.bridge_flat_m
                {
                    continue;
                }
                sets.union(a, b);
                group[sets.find(a) as usize] = joined;
            }
        }
    }
    let found = regions.into_boundaries();
    let before = seg.count;
    let (count, new_id) = relabel_map(&mut seg.labels, seg.count, |l| sets.find(l));
    seg.count = count;
    // Nothing bridged, the labels are unchanged (relabel_map keeps their order), and so
    // are their parts and which are round.
    let carried = Carried {
        boundaries: found.relabeled(&new_id, count),
        parts: (count == before).then_some((shapes, round)),
    };
    (seg, carried)
}

/// What the bridge rule hands the compound-parts rule: the regions' boundaries, and their
/// parts and which of them are round when it merged nothing (each is a pass over the image).
pub(super) struct Carried {
    pub boundaries: Boundaries,
    pub parts: Option<(Vec<Option<Part>>, Vec<bool>)>,
}

/// Whether the image line from pixel `i` of region `a` to pixel `j` of region `b` crosses
/// only pixels closer to the camera than the surface between them (its depth interpolated
/// as a plane's, linearly in 1/z), or without data, those at most half.
fn hidden_between(regions: &Regions, (a, i): (u32, usize), (b, j): (u32, usize)) -> bool {
    let (labels, depth, view) = (regions.labels, regions.depth, regions.view);
    let w = view.width;
    let (u0, v0, u1, v1) = (
        (i % w) as f64,
        (i / w) as f64,
        (j % w) as f64,
        (j / w) as f64,
    );
    let steps = (u1 - u0).abs().max((v1 - v0).abs()).ceil() as usize;
    let (inv0, inv1) = (1.0 / depth[i] as f64, 1.0 / depth[j] as f64);
    let jump = Jump::new(view, regions.params);
    let (mut closer, mut empty) = (0usize, 0usize);
    for s in 1..steps {
        let t = s as f64 / steps as f64;
        let (u, v) = (u0 + t * (u1 - u0), v0 + t * (v1 - v0));
        let k = v.round() as usize * w + u.round() as usize;
        let l = labels[k];
        if l == a || l == b {
            continue;
        }
        if l == NONE {
            empty += 1;
            continue;
        }
        if l == GROUND {
            return false;
        }
        let z = 1.0 / (inv0 + t * (inv1 - inv0));
        if (depth[k] as f64) < z - jump.at(z as f32, 1) as f64 {
            closer += 1;
        } else {
            return false;
        }
    }
    closer > 0 && empty <= closer
}

/// Step 10: a small region beside a larger one, nearly touching it in space, is a piece of
/// it: a side seen edge-on, cut off by its own steepness. It joins the neighbour it shares
/// the longest image boundary with, when the median gap across that boundary is at most
/// `absorb_gap_m`.
pub(super) fn absorb_small(
    mut seg: Segmentation,
    found: Boundaries,
    depth: &[f32],
    points: &[[f32; 3]],
    view: &View,
    params: &SegmentParams,
) -> Segmentation {
    let regions = Regions::with(&seg, found, depth, points, view, params);
    let n = seg.count as usize + 1;
    let area = &regions.found.area;
    let mut into = vec![0u32; n];
    let mut best_len = vec![0usize; n];
    let mut pairs: Vec<(&(u32, u32), &Vec<Facing>)> = regions.found.between.iter().collect();
    pairs.sort_unstable_by_key(|(k, _)| **k);
    for (&(a, b), facing) in pairs {
        for (small, other) in [(a, b), (b, a)] {
            if area[small as usize] >= params.absorb_area_m2
                || area[other as usize] <= area[small as usize]
            {
                continue;
            }
            let mut gaps: Vec<f64> = facing
                .iter()
                .map(|f| (point(points, f.i) - point(points, f.j)).norm())
                .collect();
            gaps.sort_by(f64::total_cmp);
            let median = gaps[gaps.len() / 2];
            if median <= params.absorb_gap_m && gaps.len() > best_len[small as usize] {
                best_len[small as usize] = gaps.len();
                into[small as usize] = other;
            }
        }
    }
    drop(regions);
    // Follow chains (a small piece into a piece that itself joins another).
    let target = |mut l: u32| {
        for _ in 0..n {
            if into[l as usize] == 0 {
                break;
            }
            l = into[l as usize];
        }
        l
    };
    seg.count = relabel(&mut seg.labels, seg.count, target);
    seg
}

/// The shape of a region: its principal axis and extents.
#[derive(Debug, Clone, Copy)]
pub(super) struct Part {
    centroid: nalgebra::Vector3<f64>,
    /// Unit major axis.
    axis: nalgebra::Vector3<f64>,
    /// Extent along the axis, from the centroid: (min, max), m.
    along: (f64, f64),
    /// Extent across (along the second axis), m.
    width: f64,
    /// The width of a uniform strip with the same spread across, √(12 σ²), m: a board's
    /// width even where a few of its pixels reach further (the ends of a pallet's
    /// stringers, seen in the gaps beside a deck board, joined to it).
    spread: f64,
    /// Its pixels' count, sums and second moments (x, y, z; xx, xy, xz, yy, yz, zz).
    moments: [f64; 10],
}

/// How thick the points of `moments` ([`Part::moments`]) lie about their best plane:
/// √(12 σ²) off it, m.
fn thickness(m: &[f64; 10]) -> f64 {
    let n = m[0].max(1.0);
    let c = Vector3::new(m[1], m[2], m[3]) / n;
    let cov = packed_symmetric(&m[4..]) / n - c * c.transpose();
    let least = cov.symmetric_eigenvalues().min();
    (12.0 * least.max(0.0)).sqrt()
}

/// A normal whose horizontal component across a part's axis lies in this range slopes
/// across it, as on a round object's flanks (a flat one's top is near 0, its sides near 1).
pub(super) const ROUND_ACROSS: std::ops::RangeInclusive<f32> = 0.25..=0.85;

/// Whether each region of `parts` is round: more than `share` of its pixels have a normal
/// sloping across its axis ([`ROUND_ACROSS`]). A part whose axis is near vertical has no
/// across, and is flat.
fn round_parts(
    labels: &[u32],
    parts: &[Option<Part>],
    normals: &[[f32; 3]],
    share: f64,
) -> Vec<bool> {
    let across: Vec<Option<[f32; 3]>> = parts
        .iter()
        .map(|p| {
            let a = p.as_ref()?.axis;
            // Horizontal, square to the axis.
            let h = nalgebra::Vector3::new(-a.y, a.x, 0.0);
            let len = h.norm();
            (len > 0.3).then(|| [(h.x / len) as f32, (h.y / len) as f32, 0.0])
        })
        .collect();
    let mut sloped = vec![0usize; parts.len()];
    let mut pixels = vec![0usize; parts.len()];
    for_runs(labels, |l, run| {
        let Some(c) = across.get(l as usize).copied().flatten() else {
            return;
        };
        let (mut p, mut s) = (0, 0);
        for n in &normals[run] {
            if !n[0].is_nan() {
                p += 1;
                let h = (n[0] * c[0] + n[1] * c[1]).abs();
                s += ROUND_ACROSS.contains(&h) as usize;
            }
        }
        pixels[l as usize] += p;
        sloped[l as usize] += s;
    });
    sloped
        .iter()
        .zip(&pixels)
        .map(|(&s, &n)| n > 0 && s as f64 > share * n as f64)
        .collect()
}

/// Adds v vᵀ's upper triangle (xx, xy, xz, yy, yz, zz) to `m`.
fn add_outer(m: &mut [f64], [x, y, z]: [f64; 3]) {
    m[0] += x * x;
    m[1] += x * y;
    m[2] += x * z;
    m[3] += y * y;
    m[4] += y * z;
    m[5] += z * z;
}

/// The symmetric matrix whose upper triangle `m` holds, in [`add_outer`]'s order.
fn packed_symmetric(m: &[f64]) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5])
}

/// Each region's axis as a cylinder's: the direction square to its normals (the least
/// eigenvector of their scatter), none for a region with fewer than 10 normals or whose
/// normals do not spread across a plane.
fn cylinder_axes(
    labels: &[u32],
    count: u32,
    normals: &[[f32; 3]],
) -> Vec<Option<nalgebra::Vector3<f64>>> {
    let n = count as usize + 1;
    let mut scatter = vec![[0.0f64; 7]; n];
    for_runs(labels, |l, run| {
        let mut m = [0.0f64; 7];
        for v in &normals[run] {
            if v[0].is_nan() {
                continue;
            }
            add_outer(&mut m[..6], [v[0] as f64, v[1] as f64, v[2] as f64]);
            m[6] += 1.0;
        }
        for (a, v) in scatter[l as usize].iter_mut().zip(m) {
            *a += v;
        }
    });
    scatter
        .iter()
        .map(|m| {
            if m[6] < 10.0 {
                return None;
            }
            let s = packed_symmetric(&m[..6]) / m[6];
            let e = s.symmetric_eigen();
            let mut order = [0, 1, 2];
            order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
            // A cylinder's normals spread around its axis: the middle eigenvalue well above
            // the least.
            (e.eigenvalues[order[1]] > 4.0 * e.eigenvalues[order[0]].max(1e-9))
                .then(|| e.eigenvectors.column(order[0]).into_owned())
        })
        .collect()
}

/// Each region's [`Part`] (none for regions of fewer than 10 pixels).
pub(super) fn parts(labels: &[u32], count: u32, points: &[[f32; 3]]) -> Vec<Option<Part>> {
    use nalgebra::{Matrix3, Vector3};
    let n = count as usize + 1;
    // First and second moments in one pass (f64: a pile spans metres, its objects'
    // spreads centimetres, and the cancellation stays far below that), summed along each
    // run of one label in registers: adding every pixel into its label's sums in memory
    // would make each pixel wait for the one before.
    // As [`Part::moments`]: the count, the sums, the second moments.
    let mut moments = vec![[0.0f64; 10]; n];
    for_runs(labels, |l, range| {
        let mut m = [0.0f64; 10];
        m[0] = range.len() as f64;
        for p in &points[range] {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            m[1] += x;
            m[2] += y;
            m[3] += z;
            add_outer(&mut m[4..], [x, y, z]);
        }
        for (a, v) in moments[l as usize].iter_mut().zip(m) {
            *a += v;
        }
    });
    let pixels = |l: usize| moments[l][0];
    let sum = |l: usize| Vector3::new(moments[l][1], moments[l][2], moments[l][3]);
    let centroid: Vec<Vector3<f64>> = (0..n).map(|l| sum(l) / pixels(l).max(1.0)).collect();
    let scatter: Vec<Matrix3<f64>> = (0..n)
        .map(|l| packed_symmetric(&moments[l][4..]) - centroid[l] * sum(l).transpose())
        .collect();
    // Per region: its major axis, its second axis and its spread across.
    type Axes = (Vector3<f64>, Vector3<f64>, f64);
    let axes: Vec<Option<Axes>> = (0..n)
        .map(|l| {
            if l == 0 || pixels(l) < 10.0 {
                return None;
            }
            let e = scatter[l].symmetric_eigen();
            let mut order = [0, 1, 2];
            order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
            let variance_across = e.eigenvalues[order[1]].max(0.0) / pixels(l);
            Some((
                e.eigenvectors.column(order[0]).into_owned(),
                e.eigenvectors.column(order[1]).into_owned(),
                (12.0 * variance_across).sqrt(),
            ))
        })
        .collect();
    let mut extent = vec![(f64::INFINITY, f64::NEG_INFINITY, 0.0f64, 0.0f64); n];
    for_runs(labels, |l, range| {
        let Some((a, b, _)) = axes[l as usize] else {
            return;
        };
        let c = centroid[l as usize];
        let mut e = extent[l as usize];
        for p in &points[range] {
            let d = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - c;
            let (x, y) = (d.dot(&a), d.dot(&b));
            e.0 = e.0.min(x);
            e.1 = e.1.max(x);
            e.2 = e.2.min(y);
            e.3 = e.3.max(y);
        }
        extent[l as usize] = e;
    });
    (0..n)
        .map(|l| {
            axes[l].map(|(axis, _, spread)| Part {
                centroid: centroid[l],
                axis,
                along: (extent[l].0, extent[l].1),
                width: extent[l].3 - extent[l].2,
                spread,
                moments: moments[l],
            })
        })
        .collect()
}

impl Part {
    /// Length along the axis, m.
    fn length(&self) -> f64 {
        self.along.1 - self.along.0
    }

    /// Whether it is at least `ratio` times longer than wide.
    fn slender(&self, ratio: f64) -> bool {
        self.length() >= ratio * self.width
    }

    /// Whether it is at least `ratio` times longer than its spread across
    /// ([`Part::spread`]): slender but for a few pixels beside it.
    fn mostly_slender(&self, ratio: f64) -> bool {
        self.length() >= ratio * self.spread.min(self.width)
    }
}

/// Step 9: the visible parts of one compound object — a pallet's deck boards, a truss's
/// chords, a barrier's walls — are separate regions with nothing between them but gaps or
/// an edge the camera does not see across. Long, slender regions that are parallel, as long
/// as each other, with their ends aligned and close side by side are taken as parts of one
/// object: loose debris of equal length lying exactly side by side is rarer than a pallet.
/// An end that disappears behind a closer region may fall short of the other's: the rest of
/// the part is hidden. Parts parallel within
/// `parts_exact_deg` (a truss's chords, a pallet's boards) need not have their ends aligned
/// at all: loose debris is hardly ever that parallel. Slender is judged by the spread
/// across ([`Part::mostly_slender`]), so that a deck board joined to the stringer ends seen
/// beside it still counts.
pub(super) fn merge_parts(
    mut seg: Segmentation,
    carried: Carried,
    depth: &[f32],
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    view: &View,
    params: &SegmentParams,
) -> (Segmentation, Boundaries) {
    let Carried {
        boundaries: found,
        parts: known,
    } = carried;
    let (parts, round) = known.unwrap_or_else(|| {
        let parts = parts(&seg.labels, seg.count, points);
        let round = round_parts(&seg.labels, &parts, normals, params.parts_round_share);
        (parts, round)
    });
    let tol = params.parts_end_m;
    // Whether each region's (min, max) end along its axis disappears behind another region.
    let regions = Regions::with(&seg, found, depth, points, view, params);
    let mut hidden_ends = vec![(false, false); seg.count as usize + 1];
    for &(a, b) in regions.found.between.keys() {
        for (back, front) in [(a, b), (b, a)] {
            let Some(part) = parts[back as usize] else {
                continue;
            };
            for i in regions.hidden_behind(back, front) {
                let x = (point(points, i) - part.centroid).dot(&part.axis);
                let ends = &mut hidden_ends[back as usize];
                ends.0 |= x <= part.along.0 + tol;
                ends.1 |= x >= part.along.1 - tol;
            }
        }
    }
    let found = regions.into_boundaries();
    let cos_parallel = params.parts_parallel_deg.to_radians().cos();
    let cos_exact = params.parts_exact_deg.to_radians().cos();
    let slender = |p: &Part| {
        p.length() >= params.parts_min_length_m && p.mostly_slender(params.parts_slender)
    };
    // One end of each: aligned, or the one that falls short is hidden.
    let end_ok = |a: f64, b: f64, a_hidden: bool, b_hidden: bool, max_side: bool| {
        let (short_a, short_b) = if max_side {
            (a < b - tol, b < a - tol)
        } else {
            (a > b + tol, b > a + tol)
        };
        (!short_a || a_hidden) && (!short_b || b_hidden)
    };
    let mut sets = UnionFind::new(seg.count as usize + 1);
    for a in 1..=seg.count as usize {
        let Some(pa) = parts[a].filter(slender) else {
            continue;
        };
        for (b, pb) in parts.iter().enumerate().skip(a + 1) {
            let Some(pb) = pb.filter(slender) else {
                continue;
            };
            if pa.axis.dot(&pb.axis).abs() < cos_parallel || round[a] != round[b] {
                continue;
            }
            // b's extent along a's axis, from a's centroid, and whether those ends are hidden.
            let offset = (pb.centroid - pa.centroid).dot(&pa.axis);
            let (hb0, hb1) = hidden_ends[b];
            let (b0, b1, hb0, hb1) = if pa.axis.dot(&pb.axis) > 0.0 {
                (offset + pb.along.0, offset + pb.along.1, hb0, hb1)
            } else {
                (offset - pb.along.1, offset - pb.along.0, hb1, hb0)
            };
            let (ha0, ha1) = hidden_ends[a];
            let exact = pa.axis.dot(&pb.axis).abs() >= cos_exact;
            let aligned = (exact
                || end_ok(pa.along.0, b0, ha0, hb0, false) && end_ok(pa.along.1, b1, ha1, hb1, true))
                // Most of each lies alongside the other.
                && b1.min(pa.along.1) - b0.max(pa.along.0) >= 0.5 * pa.length().min(b1 - b0);
            let across = pb.centroid - pa.centroid - pa.axis * offset;
            if aligned && across.norm() <= params.parts_max_gap_m {
                sets.union(a as u32, b as u32);
            }
        }
    }
    let (count, new_id) = relabel_map(&mut seg.labels, seg.count, |l| sets.find(l));
    seg.count = count;
    (seg, found.relabeled(&new_id, count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plane_has_no_thickness_and_two_planes_a_step_apart_have() {
        // Points on a tilted plane, and the same points every other one 3 cm off it along
        // its normal: √(12 σ²) about the best plane is 0, and 3 cm · √12 / 2 for the two.
        let normal = nalgebra::Vector3::new(0.0, 0.3, 1.0).normalize();
        let u = nalgebra::Vector3::x();
        let v = normal.cross(&u);
        let moments_of = |step: f64| {
            let mut m = [0.0; 10];
            for i in 0..40 {
                for j in 0..20 {
                    let off = if (i + j) % 2 == 0 { 0.0 } else { step };
                    let p = nalgebra::Vector3::new(1.0, -2.0, 0.5)
                        + u * (0.01 * i as f64)
                        + v * (0.01 * j as f64)
                        + normal * off;
                    m[0] += 1.0;
                    for k in 0..3 {
                        m[1 + k] += p[k];
                    }
                    add_outer(&mut m[4..], [p.x, p.y, p.z]);
                }
            }
            m
        };
        assert!(thickness(&moments_of(0.0)) < 1e-6);
        let stepped = thickness(&moments_of(0.03));
        assert!(
            (stepped - 0.03 * 12f64.sqrt() / 2.0).abs() < 1e-6,
            "{stepped}"
        );
    }

    #[test]
    fn a_cylinders_axis_is_square_to_its_normals_and_a_planes_has_none() {
        // Region 1: the normals of a cylinder along (1, 1, 0)/√2 over the 120° of its
        // circumference in view; region 2: a flat top, all normals up; 3: too few.
        let axis = Vector3::new(1.0, 1.0, 0.0).normalize();
        let (across, up) = (Vector3::new(1.0, -1.0, 0.0).normalize(), Vector3::z());
        let mut labels = Vec::new();
        let mut normals = Vec::new();
        for k in 0..60 {
            let t = (k as f64 / 59.0 - 0.5) * 120f64.to_radians();
            let n = across * t.sin() + up * t.cos();
            labels.push(1);
            normals.push([n.x as f32, n.y as f32, n.z as f32]);
        }
        labels.extend([2; 40]);
        normals.extend([[0.0, 0.0, 1.0]; 40]);
        labels.extend([3; 5]);
        normals.extend([[1.0, 0.0, 0.0]; 5]);
        // Pixels without a normal count for nothing.
        labels.push(1);
        normals.push([f32::NAN; 3]);
        let axes = cylinder_axes(&labels, 3, &normals);
        let found = axes[1].expect("the cylinder has an axis");
        assert!(found.dot(&axis).abs() > 1.0 - 1e-9, "{found:?}");
        assert_eq!((axes[0], axes[2], axes[3]), (None, None, None));
    }

    /// Per pair of regions, its facing pixels (i, j, k).
    type Pairs = Vec<((u32, u32), Vec<(usize, usize, u8)>)>;

    /// Boundaries with their lists sorted, to compare whatever the order found, and boxes.
    fn sorted(b: &Boundaries) -> (Pairs, &[(usize, usize, usize, usize)]) {
        let mut between: Vec<_> = b
            .between
            .iter()
            .map(|(&k, list)| {
                let mut l: Vec<_> = list.iter().map(|f| (f.i, f.j, f.k)).collect();
                l.sort_unstable();
                (k, l)
            })
            .collect();
        between.sort_unstable_by_key(|(k, _)| *k);
        (between, &b.bbox)
    }

    /// A deck board 0.6 × 0.1 m seen every centimetre, joined to the ends of two stringers
    /// beside it (4 cm along, 12 cm across, at its two ends) as region 1: its extent across
    /// is 0.22 m, more than a third of its length, but its spread across is a board's.
    #[test]
    fn a_board_with_stringer_ends_beside_it_is_mostly_slender() {
        let mut points = Vec::new();
        for i in 0..60 {
            for j in 0..10 {
                points.push([i as f32 * 0.01, j as f32 * 0.01, 0.1]);
            }
        }
        for i in (0..4).chain(56..60) {
            for j in 10..22 {
                points.push([i as f32 * 0.01, j as f32 * 0.01, 0.1]);
            }
        }
        let labels = vec![1u32; points.len()];
        let part = parts(&labels, 1, &points)[1].expect("a part of 696 pixels");
        assert!((part.length() - 0.59).abs() < 1e-6, "{}", part.length());
        assert!((part.width - 0.21).abs() < 1e-6, "{}", part.width);
        assert!(!part.slender(3.0));
        assert!(part.mostly_slender(3.0), "spread across {}", part.spread);
        // The board alone: a uniform strip's spread is its width (sampled every centimetre,
        // 10 samples over 9 cm: √(12 σ²) = 0.0995 m).
        let board = parts(&labels[..600], 1, &points[..600])[1].expect("a board");
        assert!((board.spread - 0.0995).abs() < 1e-3, "{}", board.spread);
    }

    #[test]
    fn boundaries_carried_across_a_merge_are_those_found_after_it() {
        // Five regions in a 24 × 10 image, with seams without data and ground between some.
        let (w, h) = (24, 10);
        let labels: Vec<u32> = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                match (u, v) {
                    (5 | 6, _) | (_, 4) => NONE,
                    (11, _) => GROUND,
                    (0..5, 0..4) => 3,
                    (0..5, _) => 1,
                    (7..11, _) => 2,
                    (12..18, 0..4) => 5,
                    _ => 4,
                }
            })
            .collect();
        let view = View {
            width: w,
            height: h,
            fx: 600.0,
            eye: [0.0; 3],
            noise: Default::default(),
            noise_shrink: 1.0,
        };
        let depth: Vec<f32> = (0..w * h).map(|i| 1.0 + 0.01 * (i % 7) as f32).collect();
        let found = Boundaries::find(&labels, 5, &depth, &view);
        assert!(found.between.contains_key(&(1, 2)) && found.between.contains_key(&(1, 3)));
        // Regions 1 and 3 merge, and 4 and 5 (each group named by its first label).
        let root = [0u32, 1, 2, 1, 4, 4];
        let mut merged = labels.clone();
        let (count, new_id) = relabel_map(&mut merged, 5, |l| root[l as usize]);
        assert_eq!((count, &new_id[..]), (3, &[0, 1, 2, 1, 3, 3][..]));
        let carried = found.relabeled(&new_id, count);
        let fresh = Boundaries::find(&merged, count, &depth, &view);
        assert_eq!(sorted(&carried), sorted(&fresh));
        for (a, b) in carried.area.iter().zip(&fresh.area) {
            assert!((a - b).abs() <= 1e-12 * b.max(1e-12), "{a} against {b}");
        }
        assert!(!carried.between.contains_key(&(1, 1)));
        // With nothing merged the labels keep their numbers, so the bridge rule's parts
        // serve the next rule unchanged.
        let mut same = labels.clone();
        let (count, new_id) = relabel_map(&mut same, 5, |l| l);
        assert_eq!(
            (count, &new_id[..], &same),
            (5, &[0, 1, 2, 3, 4, 5][..], &labels)
        );
    }
}
