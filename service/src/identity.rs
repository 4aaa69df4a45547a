//! Object identity: which object of a new model is which object known before it.
//!
//! Each object is represented by its box in the world frame: centred on its centre of
//! mass, turned to its major horizontal axis, of its extent (major, minor, height); and,
//! where both models perceived it, by its top as seen (its footprint: per 4 cm cell the
//! height of its highest point seen there). A new object may take a known object's id when
//! their boxes or their tops overlap (the intersection over the union is at least
//! [`IdentityParams::overlap`]; two tops share a cell when their heights there are within
//! [`TOP_M`]), or when their centres of mass are within half the smaller horizontal width
//! (at least [`IdentityParams::near_m`]). Pairs are taken best first, by the larger of the
//! two overlaps, then by distance; each id at most once, each new object at most one id.
//! Every other new object gets a new id, and an id is never reused.
//!
//! An id no new object takes is kept in reserve while a new object's top covers most of
//! its object's top ([`IdentityParams::absorbed`]): two objects segmented as one (a merge
//! that other noisy frames may not make). The merged segment takes one id; when a later
//! model splits them again, the other takes its id back instead of a new one. An object
//! taken out leaves no top where it lay (what it hid lies lower), so its id is not kept.
//!
//! The top is what survives a segmentation that cuts the same object differently: a part
//! of an object seen as its own segment in one model and the whole object in the next
//! have boxes of other axes and centres, but share the cells of that part. An object that
//! lay under another shares no cell with it: its top is lower.
//!
//! Overlap, not the centre's distance alone, is what survives a camera move: a long object
//! seen from another side shows another part of itself, its centre of mass shifts along it,
//! but its box still covers most of the old one. The union, not the smaller box, is the
//! measure: a brick that a segment of a truss and the brick hid must not inherit the
//! segment's id when the truss is taken away, though its box lies inside the old one.

use serde::Deserialize;

use crate::perception::objects::Object;

/// `[model.identity]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentityParams {
    /// A new object may take a known id when their boxes' intersection is at least this
    /// share of their union...
    pub overlap: f64,
    /// ... or when their centres of mass are this close, whatever their size, m.
    pub near_m: f64,
    /// A known id no new object takes is kept for the next model while one new object's
    /// top covers at least this share of its object's top (within [`TOP_M`] of height).
    pub absorbed: f64,
}

impl Default for IdentityParams {
    fn default() -> Self {
        Self {
            overlap: 0.15,
            near_m: 0.05,
            absorbed: 0.6,
        }
    }
}

impl IdentityParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        for (key, v, lo, hi) in [
            ("overlap", self.overlap, 0.05, 1.0),
            ("near_m", self.near_m, 0.0, 1.0),
            ("absorbed", self.absorbed, 0.05, 1.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err((
                    key.into(),
                    format!("must be between {lo} and {hi}, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// Two tops share a footprint cell when their heights there differ by at most this, m.
pub const TOP_M: f64 = 0.04;

/// An object known before a model: its id may pass to the new object that is it.
#[derive(Debug, Clone, PartialEq)]
pub struct Known {
    /// Its id.
    pub id: u64,
    /// Its centre of mass, world frame, m.
    pub centre_of_mass: [f64; 3],
    /// Its extent (major, minor, height), m.
    pub extent: [f64; 3],
    /// Its major horizontal axis (unit), or `None` when not known (a registry written
    /// before axes were kept): then only the centre's distance counts.
    pub major_axis: Option<[f64; 2]>,
    /// Its top as seen ([`Object::footprint`]); empty when not known (the registry keeps
    /// none).
    pub footprint: Vec<(i32, i32, f32)>,
}

/// The cells two footprints (in cell order) both have, at heights within [`TOP_M`].
fn top_shared(a: &[(i32, i32, f32)], b: &[(i32, i32, f32)]) -> usize {
    let (mut x, mut y, mut shared) = (0, 0, 0usize);
    while x < a.len() && y < b.len() {
        match (a[x].0, a[x].1).cmp(&(b[y].0, b[y].1)) {
            std::cmp::Ordering::Less => x += 1,
            std::cmp::Ordering::Greater => y += 1,
            std::cmp::Ordering::Equal => {
                shared += usize::from(((a[x].2 - b[y].2).abs() as f64) <= TOP_M);
                x += 1;
                y += 1;
            }
        }
    }
    shared
}

/// The intersection over the union of two footprints (in cell order): the cells both
/// have, at heights within [`TOP_M`], over the cells either has. 0 when either is empty.
fn top_overlap(a: &[(i32, i32, f32)], b: &[(i32, i32, f32)]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return 0.0;
    }
    let shared = top_shared(a, b);
    shared as f64 / (a.len() + b.len() - shared) as f64
}

/// The share of footprint `old`'s cells that `new` has at heights within [`TOP_M`]. 0
/// when either is empty.
fn top_covered(old: &[(i32, i32, f32)], new: &[(i32, i32, f32)]) -> f64 {
    if old.is_empty() || new.is_empty() {
        return 0.0;
    }
    top_shared(old, new) as f64 / old.len() as f64
}

/// An object's box: centre, major horizontal axis, half extents.
#[derive(Debug, Clone, Copy)]
struct Box3 {
    centre: [f64; 3],
    axis: [f64; 2],
    half: [f64; 3],
}

impl Box3 {
    fn volume(&self) -> f64 {
        8.0 * self.half[0] * self.half[1] * self.half[2]
    }

    /// Its plan's corners, counter-clockwise.
    fn corners(&self) -> [[f64; 2]; 4] {
        let [cx, cy, _] = self.centre;
        let [ax, ay] = self.axis;
        let (u, v) = (
            [ax * self.half[0], ay * self.half[0]],
            [-ay * self.half[1], ax * self.half[1]],
        );
        [
            [cx - u[0] - v[0], cy - u[1] - v[1]],
            [cx + u[0] - v[0], cy + u[1] - v[1]],
            [cx + u[0] + v[0], cy + u[1] + v[1]],
            [cx - u[0] + v[0], cy - u[1] + v[1]],
        ]
    }

    /// The volume both boxes hold, m³.
    fn intersection(&self, other: &Box3) -> f64 {
        let (a0, a1) = (self.centre[2] - self.half[2], self.centre[2] + self.half[2]);
        let (b0, b1) = (
            other.centre[2] - other.half[2],
            other.centre[2] + other.half[2],
        );
        let dz = a1.min(b1) - a0.max(b0);
        if dz <= 0.0 {
            return 0.0;
        }
        dz * clipped_area(&self.corners(), &other.corners())
    }
}

/// The area of convex polygon `subject` inside convex polygon `clip` (both
/// counter-clockwise): Sutherland–Hodgman clipping, then the shoelace formula.
fn clipped_area(subject: &[[f64; 2]], clip: &[[f64; 2]]) -> f64 {
    let mut poly: Vec<[f64; 2]> = subject.to_vec();
    for k in 0..clip.len() {
        if poly.is_empty() {
            return 0.0;
        }
        let (p, q) = (clip[k], clip[(k + 1) % clip.len()]);
        // Left of p→q (or on it) is inside.
        let side = |x: [f64; 2]| (q[0] - p[0]) * (x[1] - p[1]) - (q[1] - p[1]) * (x[0] - p[0]);
        let input = std::mem::take(&mut poly);
        for (i, &cur) in input.iter().enumerate() {
            let prev = input[(i + input.len() - 1) % input.len()];
            let (sc, sp) = (side(cur), side(prev));
            if (sc >= 0.0) != (sp >= 0.0) {
                let t = sp / (sp - sc);
                poly.push([
                    prev[0] + t * (cur[0] - prev[0]),
                    prev[1] + t * (cur[1] - prev[1]),
                ]);
            }
            if sc >= 0.0 {
                poly.push(cur);
            }
        }
    }
    let n = poly.len();
    let twice: f64 = (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    (0.5 * twice).max(0.0)
}

fn unit(axis: [f64; 2]) -> Option<[f64; 2]> {
    let n = axis[0].hypot(axis[1]);
    (n.is_finite() && n > 1e-9).then(|| [axis[0] / n, axis[1] / n])
}

fn box_of(centre: [f64; 3], extent: [f64; 3], axis: [f64; 2]) -> Box3 {
    Box3 {
        centre,
        axis,
        half: extent.map(|e| 0.5 * e.max(0.0)),
    }
}

/// Ids for `objects` (label, id): a known object's, else new ones from `next_id`.
pub fn associate(
    objects: &[Object],
    known: &[Known],
    next_id: &mut u64,
    params: &IdentityParams,
) -> Vec<(u32, u64)> {
    let mut candidates: Vec<(f64, f64, u32, u64)> = Vec::new();
    for o in objects {
        let new = box_of(o.centre_of_mass, o.box_size, o.box_axes[0]);
        for p in known {
            let d: f64 = (0..3)
                .map(|i| (o.centre_of_mass[i] - p.centre_of_mass[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            let reach = (0.5 * o.box_size[0].min(o.box_size[1]))
                .min(0.5 * p.extent[0].min(p.extent[1]))
                .max(params.near_m);
            let boxes = p.major_axis.and_then(unit).map_or(0.0, |axis| {
                let old = box_of(p.centre_of_mass, p.extent, axis);
                let both = new.intersection(&old);
                let union = new.volume() + old.volume() - both;
                if union > 0.0 { both / union } else { 0.0 }
            });
            let iou = boxes.max(top_overlap(&o.footprint, &p.footprint));
            if iou >= params.overlap || d <= reach {
                candidates.push((iou, d, o.label, p.id));
            }
        }
    }
    // Best pairs first, so that a good match is not lost to a poorer one.
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.total_cmp(&b.1)));
    let mut taken: Vec<u64> = Vec::new();
    let mut pairs: Vec<(u32, u64)> = Vec::new();
    for (_, _, label, id) in candidates {
        if pairs.iter().any(|&(l, _)| l == label) || taken.contains(&id) {
            continue;
        }
        pairs.push((label, id));
        taken.push(id);
    }
    for o in objects {
        if !pairs.iter().any(|&(l, _)| l == o.label) {
            pairs.push((o.label, *next_id));
            *next_id += 1;
        }
    }
    pairs
}

/// The objects of `known` whose ids `pairs` ([`associate`]) gave to no object of
/// `objects`, but whose tops one of them covers (at least [`IdentityParams::absorbed`]):
/// objects segmented together with another, whose ids the next model may give back.
pub fn absorbed(
    objects: &[Object],
    known: &[Known],
    pairs: &[(u32, u64)],
    params: &IdentityParams,
) -> Vec<Known> {
    known
        .iter()
        .filter(|k| !pairs.iter().any(|&(_, id)| id == k.id))
        .filter(|k| {
            objects
                .iter()
                .any(|o| top_covered(&k.footprint, &o.footprint) >= params.absorbed)
        })
        .cloned()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(c: [f64; 2], half: f64) -> Vec<[f64; 2]> {
        vec![
            [c[0] - half, c[1] - half],
            [c[0] + half, c[1] - half],
            [c[0] + half, c[1] + half],
            [c[0] - half, c[1] + half],
        ]
    }

    #[test]
    fn clipping_gives_the_area_two_rectangles_share() {
        // Two unit squares offset by half a side share half a square.
        let a = clipped_area(&square([0.0, 0.0], 0.5), &square([0.5, 0.0], 0.5));
        assert!((a - 0.5).abs() < 1e-12, "{a}");
        // Disjoint: nothing; one inside the other: the smaller.
        assert_eq!(
            clipped_area(&square([0.0, 0.0], 0.5), &square([3.0, 0.0], 0.5)),
            0.0
        );
        let inside = clipped_area(&square([0.0, 0.0], 0.1), &square([0.0, 0.0], 0.5));
        assert!((inside - 0.04).abs() < 1e-12, "{inside}");
        // A square turned by 45° over an equal one: the regular octagon, 2(√2 − 1).
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let diamond = vec![[0.0, -s], [s, 0.0], [0.0, s], [-s, 0.0]];
        let octagon = clipped_area(&diamond, &square([0.0, 0.0], 0.5));
        assert!(
            (octagon - 2.0 * (2f64.sqrt() - 1.0)).abs() < 1e-12,
            "{octagon}"
        );
    }

    #[test]
    fn boxes_share_volume_only_where_their_heights_meet() {
        let plank = box_of([0.0, 0.0, 0.05], [1.0, 0.2, 0.1], [1.0, 0.0]);
        // The same plank's box from another view: shifted 20 cm along itself, shorter.
        let seen = box_of([0.2, 0.0, 0.05], [0.6, 0.2, 0.1], [1.0, 0.0]);
        let both = plank.intersection(&seen);
        assert!((both - 0.6 * 0.2 * 0.1).abs() < 1e-12, "{both}");
        // A board lying on top of it, across it: no volume in common.
        let on_top = box_of([0.0, 0.0, 0.12], [0.8, 0.1, 0.04], [0.0, 1.0]);
        assert!(plank.intersection(&on_top).abs() < 1e-12);
        // Turned by 90° at the same height: the square where they cross.
        let across = box_of([0.0, 0.0, 0.05], [1.0, 0.2, 0.1], [0.0, 1.0]);
        let cross = plank.intersection(&across);
        assert!((cross - 0.2 * 0.2 * 0.1).abs() < 1e-12, "{cross}");
    }

    /// The footprint of a rectangle of cells [x0, x1) × [y0, y1) whose top is at `top`.
    fn cells(x: std::ops::Range<i32>, y: std::ops::Range<i32>, top: f32) -> Vec<(i32, i32, f32)> {
        x.flat_map(|i| y.clone().map(move |j| (i, j, top)))
            .collect()
    }

    fn object(
        label: u32,
        centre: [f64; 3],
        size: [f64; 3],
        axis: [f64; 2],
        footprint: Vec<(i32, i32, f32)>,
    ) -> Object {
        Object {
            label,
            pixels: 100,
            centroid: centre,
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            box_centre: centre,
            box_axes: [axis, [-axis[1], axis[0]]],
            box_size: size,
            lowest_m: 0.0,
            top_normal: [0.0, 0.0, 1.0],
            roundness: 0.0,
            shape: crate::perception::objects::Shape::Cuboid,
            volume_m3: size.iter().product(),
            centre_of_mass: centre,
            mass_kg: [1.0; 3],
            hidden: 0.0,
            seen_m2: 0.01,
            grown: 0.0,
            footprint,
        }
    }

    fn known(o: &Object, id: u64, with_top: bool) -> Known {
        Known {
            id,
            centre_of_mass: o.centre_of_mass,
            extent: o.box_size,
            major_axis: Some(o.box_axes[0]),
            footprint: if with_top {
                o.footprint.clone()
            } else {
                Vec::new()
            },
        }
    }

    #[test]
    fn tops_overlap_where_they_share_cells_at_the_same_height() {
        let a = cells(0..10, 0..4, 0.2);
        assert_eq!(top_overlap(&a, &a), 1.0);
        // Half of it: 20 cells of 40.
        assert_eq!(top_overlap(&a, &cells(0..5, 0..4, 0.21)), 0.5);
        // The same cells 10 cm lower: nothing shared.
        assert_eq!(top_overlap(&a, &cells(0..10, 0..4, 0.1)), 0.0);
        assert_eq!(top_overlap(&a, &[]), 0.0);
    }

    #[test]
    fn a_part_seen_alone_keeps_its_id_when_the_whole_object_is_seen() {
        // A narrow strip of a 0.72 × 0.28 m slab, its box along x, seen before; then the
        // whole slab, whose box lies along y (cells of 4 cm: 7 × 18, the strip 18 × 3 of its
        // cells at the same height).
        let strip = object(
            1,
            [0.03, -0.17, 0.2],
            [0.72, 0.12, 0.4],
            [1.0, 0.0],
            cells(-9..9, -5..-2, 0.3),
        );
        let slab = object(
            1,
            [0.04, -0.28, 0.12],
            [0.72, 0.28, 0.32],
            [0.0, 1.0],
            cells(-9..9, -10..-3, 0.3),
        );
        let params = IdentityParams::default();
        // By their boxes and centres alone, a new id.
        let mut next = 10;
        let ids = associate(
            std::slice::from_ref(&slab),
            &[known(&strip, 4, false)],
            &mut next,
            &params,
        );
        assert_eq!(ids, [(1, 10)]);
        // By their tops, the strip's.
        let ids = associate(
            std::slice::from_ref(&slab),
            &[known(&strip, 4, true)],
            &mut next,
            &params,
        );
        assert_eq!(ids, [(1, 4)]);
    }

    #[test]
    fn an_object_that_lay_under_another_does_not_take_its_id_by_their_tops() {
        // A board over a brick, the brick's top 6 cm below the board's over the same cells.
        let board = object(
            1,
            [0.0, 0.0, 0.13],
            [0.6, 0.12, 0.16],
            [1.0, 0.0],
            cells(-7..8, -1..2, 0.16),
        );
        let brick = object(
            1,
            [0.3, 0.0, 0.05],
            [0.2, 0.1, 0.1],
            [1.0, 0.0],
            cells(5..10, -1..2, 0.1),
        );
        let mut next = 10;
        let ids = associate(
            std::slice::from_ref(&brick),
            &[known(&board, 4, true)],
            &mut next,
            &IdentityParams::default(),
        );
        assert_eq!(ids, [(1, 10)]);
    }

    #[test]
    fn two_objects_segmented_as_one_take_both_ids_back_when_split_again() {
        // A box beside a board on the ground; then one segment over both (the board's id,
        // its top covering the box's); then the two again.
        let (box_top, board_top) = (cells(0..5, 0..4, 0.18), cells(5..15, 0..4, 0.04));
        let a = object(
            1,
            [0.1, 0.08, 0.09],
            [0.2, 0.16, 0.18],
            [1.0, 0.0],
            box_top.clone(),
        );
        let b = object(
            2,
            [0.4, 0.08, 0.02],
            [0.4, 0.16, 0.04],
            [1.0, 0.0],
            board_top.clone(),
        );
        let merged = object(
            1,
            [0.25, 0.08, 0.06],
            [0.6, 0.16, 0.18],
            [1.0, 0.0],
            [box_top, board_top].concat(),
        );
        let params = IdentityParams::default();
        let before = [known(&a, 4, true), known(&b, 5, true)];
        let mut next = 10;
        let ids = associate(std::slice::from_ref(&merged), &before, &mut next, &params);
        assert_eq!(ids.len(), 1);
        let kept = absorbed(std::slice::from_ref(&merged), &before, &ids, &params);
        let other = if ids[0].1 == 4 { 5 } else { 4 };
        assert_eq!(kept.iter().map(|k| k.id).collect::<Vec<_>>(), [other]);
        // Split again: both ids back, none new.
        let mut known_then = vec![known(&merged, ids[0].1, true)];
        known_then.extend(kept);
        let mut ids = associate(&[a.clone(), b.clone()], &known_then, &mut next, &params);
        ids.sort();
        assert_eq!(ids, [(1, 4), (2, 5)]);
        assert_eq!(next, 10);
        // Without the id kept in reserve, the one split off gets a new id.
        let ids = associate(&[a, b.clone()], &known_then[..1], &mut next, &params);
        assert!(ids.iter().any(|&(_, id)| id == 10), "{ids:?}");
        // The box taken out is not kept: what it hid (a slab below where it lay) covers
        // none of its top, nor does its neighbour.
        let lower = object(
            3,
            [0.12, 0.1, 0.01],
            [0.3, 0.2, 0.02],
            [1.0, 0.0],
            cells(0..7, 0..5, 0.02),
        );
        let now = [lower, b];
        let ids = associate(&now, &before, &mut next, &params);
        assert_eq!(ids, [(2, 5), (3, 11)]);
        assert!(absorbed(&now, &before, &ids, &params).is_empty());
    }
}
