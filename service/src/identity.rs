//! Object identity: which object of a new model is which object known before it.
//!
//! Each object is represented by its box in the world frame: centred on its centre of
//! mass, turned to its major horizontal axis, of its extent (major, minor, height). A new
//! object may take a known object's id when their boxes overlap (the intersection over the
//! union is at least [`IdentityParams::overlap`]), or when their centres of mass are within
//! half the smaller horizontal width (at least [`IdentityParams::near_m`]). Pairs are taken
//! best first, by the intersection over the union, then by distance; each id at most once,
//! each new object at most one id. Every other new object gets a new id, and an id is never
//! reused.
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
}

impl Default for IdentityParams {
    fn default() -> Self {
        Self {
            overlap: 0.15,
            near_m: 0.05,
        }
    }
}

impl IdentityParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        for (key, v, lo, hi) in [
            ("overlap", self.overlap, 0.05, 1.0),
            ("near_m", self.near_m, 0.0, 1.0),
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

/// An object known before a model: its id may pass to the new object that is it.
#[derive(Debug, Clone, Copy, PartialEq)]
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
            let iou = p.major_axis.and_then(unit).map_or(0.0, |axis| {
                let old = box_of(p.centre_of_mass, p.extent, axis);
                let both = new.intersection(&old);
                let union = new.volume() + old.volume() - both;
                if union > 0.0 { both / union } else { 0.0 }
            });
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
}
