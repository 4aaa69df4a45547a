//! Contacts between objects, and with the ground, from two kinds of evidence.
//!
//! **Under an object** (hidden from the camera): its volume columns
//! ([`objects::Column`]) stand on the ground or on the top of the object beneath. An object
//! rests where its columns are shortest: a box on the ground everywhere, a box on another
//! box where it covers it (not where it overhangs), a plank across two blocks on the blocks
//! (not over the gap between them), a leaning plank near its foot. The columns within
//! `rest_gap_m` of the object's shortest (its 5th percentile, against noise) are its
//! resting columns; their feet are contact points on whatever each stands on. An object
//! whose lowest seen point is higher than `rest_gap_m` keeps its ground contacts only if
//! nothing else holds it.
//!
//! **Beside an object** (seen): pixels of two objects `neighbour_px` apart in the image
//! whose points lie within `touch_m` in 3-D are touching. At least `min_pairs` such pixel
//! pairs make a contact, at their midpoints. Its normal is the surface normal of the side
//! whose pixel normals agree best there (the face, not the edge, of a plank leaning on a
//! box), or, with `normal = "centres"`, the line between the centroids (the paper's).
//!
//! A pair one of which rests on the other is left to the first kind. A cylinder rests on a
//! strip under its axis (`cylinder_gap_m`), not on the flank the camera sees. Each contact
//! keeps at most `max_points` points, the corners of its patch's outline in its plane that
//! hold the most of it (they carry every wrench the patch can), and is named
//! by the direction of gravity along its normal: the other object *supports* this one
//! (normal into it points up), *loads* it (points down), or is beside it.

use nalgebra::Vector3;
use serde::Deserialize;

use super::objects::{Base, Column, Object, Shape, at_height};
use super::plane::Plane;
use super::segment::{GROUND, NONE};

/// How contact normals are estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum NormalSource {
    /// The surface's normal at the contact.
    #[default]
    Surface,
    /// Along the line between the two objects' centres (the seed paper's).
    Centres,
}

/// Contact parameters (`[perception.contacts]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactParams {
    /// Columns this much longer than an object's shortest still rest on what is below, m.
    pub rest_gap_m: f64,
    /// Seen points of two objects this close touch, m.
    pub touch_m: f64,
    /// Image distance between the pixels compared, px.
    pub neighbour_px: usize,
    /// Touching pixel pairs that make a contact.
    pub min_pairs: usize,
    /// Points kept per contact (the corners of the patch's outline), 3..=16.
    pub max_points: usize,
    /// Where normals come from.
    pub normal: NormalSource,
    /// A cylinder touches what it rests on where its surface comes within this of it: a
    /// strip under its axis 2·√(2 r gap) wide, m.
    pub cylinder_gap_m: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            rest_gap_m: 0.03,
            touch_m: 0.02,
            neighbour_px: 2,
            min_pairs: 8,
            max_points: 8,
            normal: NormalSource::Surface,
            cylinder_gap_m: 0.002,
        }
    }
}

impl ContactParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        let positive = |key: &str, v: f64, max: f64| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err((
                    key.to_string(),
                    format!("must be above 0 and at most {max}, got {v}"),
                ))
            }
        };
        positive("rest_gap_m", self.rest_gap_m, 1.0)?;
        positive("touch_m", self.touch_m, 0.5)?;
        positive("cylinder_gap_m", self.cylinder_gap_m, 0.1)?;
        if !(1..=20).contains(&self.neighbour_px) {
            return Err((
                "neighbour_px".into(),
                format!("must be between 1 and 20, got {}", self.neighbour_px),
            ));
        }
        if self.min_pairs == 0 {
            return Err(("min_pairs".into(), "must be at least 1, got 0".into()));
        }
        if !(3..=16).contains(&self.max_points) {
            return Err((
                "max_points".into(),
                format!("must be between 3 and 16, got {}", self.max_points),
            ));
        }
        Ok(())
    }
}

/// What a contact joins an object to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum With {
    /// The support plane.
    Ground,
    /// The object with this label.
    Object(u32),
}

/// Which way gravity acts across a contact, seen from the object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The other side holds the object up.
    Support,
    /// The other side rests on the object.
    Load,
    /// Neither: side by side.
    Side,
}

impl Kind {
    /// Its name in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Support => "support",
            Kind::Load => "load",
            Kind::Side => "side",
        }
    }

    /// The kind of a contact whose unit normal (into the object) has this z.
    pub fn of_normal_z(z: f64) -> Self {
        if z >= 0.5 {
            Kind::Support
        } else if z <= -0.5 {
            Kind::Load
        } else {
            Kind::Side
        }
    }
}

/// A contact patch.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectContact {
    /// The object (label) the normal points into.
    pub object: u32,
    /// What touches it.
    pub with: With,
    /// Points of the patch, world frame, m.
    pub points: Vec<[f64; 3]>,
    /// Unit normal into `object`, world frame.
    pub normal: [f64; 3],
}

impl ObjectContact {
    /// Its kind, seen from `object`.
    pub fn kind(&self) -> Kind {
        Kind::of_normal_z(self.normal[2])
    }

    /// The same contact seen from the other object (`None` for the ground).
    pub fn reversed(&self) -> Option<ObjectContact> {
        match self.with {
            With::Ground => None,
            With::Object(other) => Some(ObjectContact {
                object: other,
                with: With::Object(self.object),
                points: self.points.clone(),
                normal: self.normal.map(|v| -v),
            }),
        }
    }
}

/// Every contact of object `label` in `contacts` (which hold each touching pair once), seen
/// from it: its normal into it, the other side in `with`.
pub fn seen_from(
    contacts: &[ObjectContact],
    label: u32,
) -> impl Iterator<Item = ObjectContact> + '_ {
    contacts.iter().filter_map(move |c| {
        if c.object == label {
            Some(c.clone())
        } else if c.with == With::Object(label) {
            c.reversed()
        } else {
            None
        }
    })
}

/// At most `keep` points of `points`, a patch with `normal`: the corners of its outline in
/// the patch's plane. A planar patch's forces, each in the same friction cone, are carried
/// as well by its outline's corners (a force at an inner point is a convex combination of
/// the same force at the corners, and so is its torque), so the corners are all the
/// mechanics needs. Beyond `keep`, the corner whose triangle with its two neighbours is
/// smallest goes first, which keeps the most of the outline's area: a centre of mass over
/// the patch stays over what is kept.
fn outline_corners(points: &[[f64; 3]], keep: usize, normal: Vector3<f64>) -> Vec<[f64; 3]> {
    if points.len() <= keep {
        return points.to_vec();
    }
    let n = if normal.norm() > 1e-9 {
        normal.normalize()
    } else {
        Vector3::z()
    };
    let (t1, t2) = crate::mechanics::socp::tangents(n);
    let flat: Vec<[f64; 2]> = points
        .iter()
        .map(|p| {
            let p = Vector3::from(*p);
            [p.dot(&t1), p.dot(&t2)]
        })
        .collect();
    let mut hull = hull_corners(&flat);
    while hull.len() > keep.max(2) {
        let m = hull.len();
        let area = |k: usize| {
            let (a, b, c) = (hull[(k + m - 1) % m], hull[k], hull[(k + 1) % m]);
            cross(flat[a], flat[b], flat[c]).abs()
        };
        let smallest = (0..m)
            .min_by(|&x, &y| area(x).total_cmp(&area(y)))
            .expect("a hull of more than two corners");
        hull.remove(smallest);
    }
    hull.into_iter().map(|i| points[i]).collect()
}

/// (a − o) × (b − o), in the plane: positive when o, a, b turn counter-clockwise.
fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// The indices of the corners of `points`' convex hull, counter-clockwise (Andrew's
/// monotone chain; points on an edge are not corners). Points all on a line give its two
/// ends, a single point itself.
fn hull_corners(points: &[[f64; 2]]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        (points[a][0].total_cmp(&points[b][0])).then(points[a][1].total_cmp(&points[b][1]))
    });
    order.dedup_by(|a, b| points[*a] == points[*b]);
    if order.len() < 3 {
        return order;
    }
    let reversed: Vec<usize> = order.iter().rev().copied().collect();
    let mut hull: Vec<usize> = Vec::with_capacity(2 * order.len());
    for pass in [&order, &reversed] {
        let start = hull.len();
        for &i in pass {
            while hull.len() >= start + 2
                && cross(
                    points[hull[hull.len() - 2]],
                    points[hull[hull.len() - 1]],
                    points[i],
                ) <= 0.0
            {
                hull.pop();
            }
            hull.push(i);
        }
        hull.pop();
    }
    hull
}

/// The mean of `normals` (unit, NaN for none) and how well they agree (the mean
/// resultant length, 0..=1).
fn mean_normal(normals: impl Iterator<Item = [f32; 3]>) -> Option<(Vector3<f64>, f64)> {
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    for v in normals {
        if !v[0].is_nan() {
            sum += Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            n += 1;
        }
    }
    let len = sum.norm();
    (n > 0 && len > 1e-9).then(|| (sum / len, len / n as f64))
}

/// The contacts of `objects` (described from `labels`, `points` and `normals`, world
/// frame, with their `columns`), resting on `ground`. Each touching pair appears once,
/// its normal into the upper (or, side by side, the lower-labelled) object.
#[allow(clippy::too_many_arguments)]
pub fn find(
    labels: &[u32],
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    width: usize,
    objects: &[Object],
    columns: &[Column],
    ground: &Plane,
    params: &ContactParams,
) -> Vec<ObjectContact> {
    let mut out = Vec::new();
    let by_label = |l: u32| objects.iter().find(|o| o.label == l);
    // Under each object: its resting columns.
    let mut start = 0;
    while start < columns.len() {
        let label = columns[start].label;
        let end = start + columns[start..].partition_point(|c| c.label == label);
        let own = &columns[start..end];
        start = end;
        let mut lengths: Vec<f64> = own.iter().map(|c| c.top - c.below).collect();
        lengths.sort_by(f64::total_cmp);
        let shortest = lengths[(lengths.len() - 1) * 5 / 100];
        let mut groups: Vec<(With, Vec<[f64; 3]>)> = Vec::new();
        for c in own {
            if c.top - c.below > shortest + params.rest_gap_m {
                continue;
            }
            add_foot(&mut groups, c, ground);
        }
        // An object seen nowhere near the ground does not rest on it where its shortest
        // columns happen to stand over ground: whatever holds it there is hidden. It keeps
        // such ground contacts only when nothing else holds it.
        let lowest = by_label(label).map_or(0.0, |o| o.lowest_m);
        if lowest > params.rest_gap_m && groups.iter().any(|(w, _)| *w != With::Ground) {
            groups.retain(|(w, _)| *w != With::Ground);
        }
        // It stands, so if its centre of mass (in plan) lies outside what holds it so far,
        // it also rests somewhere beyond, out of sight: on its shortest columns past the
        // centre (the top end of a leaning plank, on what is under it there).
        if let Some(o) = by_label(label) {
            let com = [o.centre_of_mass[0], o.centre_of_mass[1]];
            let feet: Vec<[f64; 2]> = groups
                .iter()
                .flat_map(|(_, l)| l.iter().map(|p| [p[0], p[1]]))
                .collect();
            if !feet.is_empty() && !inside_hull(&feet, com, BALANCE_MARGIN_M) {
                let n = feet.len() as f64;
                let centre = [
                    feet.iter().map(|f| f[0]).sum::<f64>() / n,
                    feet.iter().map(|f| f[1]).sum::<f64>() / n,
                ];
                let v = [com[0] - centre[0], com[1] - centre[1]];
                let beyond: Vec<&Column> = own
                    .iter()
                    .filter(|c| (c.xy[0] - com[0]) * v[0] + (c.xy[1] - com[1]) * v[1] > 0.0)
                    .collect();
                let least = beyond
                    .iter()
                    .map(|c| c.top - c.below)
                    .fold(f64::INFINITY, f64::min);
                for c in beyond {
                    if c.top - c.below > least + params.rest_gap_m {
                        continue;
                    }
                    add_foot(&mut groups, c, ground);
                }
            }
        }
        for (with, list) in groups {
            let normal = match (with, params.normal) {
                (With::Ground, _) => Vector3::from(ground.normal),
                (With::Object(m), NormalSource::Centres) => {
                    centre_line(by_label(label), by_label(m))
                }
                (With::Object(m), NormalSource::Surface) => by_label(m)
                    .map_or(Vector3::from(ground.normal), |o| {
                        Vector3::from(o.top_normal)
                    }),
            };
            // A cylinder rests on a line under its axis, not on its shortest columns
            // (which lie along the flank the camera sees).
            let points = match by_label(label).map(|o| (o, o.shape)) {
                Some((o, Shape::Cylinder { radius_m, .. })) => {
                    let half = (2.0 * radius_m * params.cylinder_gap_m).sqrt();
                    axis_strip(o, &list, half)
                }
                _ => outline_corners(&list, params.max_points, normal),
            };
            out.push(ObjectContact {
                object: label,
                with,
                points,
                normal: normal.into(),
            });
        }
    }
    // Beside: touching pixel pairs in the image.
    let height = labels.len() / width.max(1);
    let k = params.neighbour_px;
    let touch2 = (params.touch_m * params.touch_m) as f32;
    let mut pairs: std::collections::BTreeMap<(u32, u32), Vec<(usize, usize)>> = Default::default();
    let is_object = |l: u32| l != NONE && l != GROUND;
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            let a = labels[i];
            if !is_object(a) {
                continue;
            }
            let right = (u + k < width).then(|| i + k);
            let down = (v + k < height).then(|| i + k * width);
            for j in [right, down].into_iter().flatten() {
                let b = labels[j];
                if !is_object(b) || b == a {
                    continue;
                }
                let (p, q) = (points[i], points[j]);
                let d2 = (0..3).map(|c| (p[c] - q[c]) * (p[c] - q[c])).sum::<f32>();
                if d2 <= touch2 {
                    let key = if a < b { (a, b) } else { (b, a) };
                    let (ia, ib) = if a < b { (i, j) } else { (j, i) };
                    pairs.entry(key).or_default().push((ia, ib));
                }
            }
        }
    }
    // A pair one of which rests on the other is already known from under it: where their
    // pixels meet is the edge of that contact, seen.
    let resting: Vec<(u32, u32)> = out
        .iter()
        .filter_map(|c| match c.with {
            With::Object(m) => Some((c.object.min(m), c.object.max(m))),
            With::Ground => None,
        })
        .collect();
    for ((a, b), samples) in pairs {
        if samples.len() < params.min_pairs || resting.contains(&(a, b)) {
            continue;
        }
        let mid: Vec<[f64; 3]> = samples
            .iter()
            .map(|&(i, j)| [0, 1, 2].map(|c| (points[i][c] as f64 + points[j][c] as f64) / 2.0))
            .collect();
        let (oa, ob) = (by_label(a), by_label(b));
        let towards_a = centre_line(oa, ob);
        let normal = match params.normal {
            NormalSource::Centres => towards_a,
            NormalSource::Surface => {
                let side_a = mean_normal(samples.iter().map(|&(i, _)| normals[i]));
                let side_b = mean_normal(samples.iter().map(|&(_, j)| normals[j]));
                let face = match (side_a, side_b) {
                    (Some(x), Some(y)) => Some(if x.1 >= y.1 { x.0 } else { y.0 }),
                    (x, y) => x.or(y).map(|v| v.0),
                };
                // Oriented into a (from b's side towards a's).
                face.map(|n| if n.dot(&towards_a) < 0.0 { -n } else { n })
                    .unwrap_or(towards_a)
            }
        };
        // Named from the upper side: the normal into the object points up when it can.
        let contact = ObjectContact {
            object: a,
            with: With::Object(b),
            points: outline_corners(&mid, params.max_points, normal),
            normal: normal.into(),
        };
        out.push(if normal.z < 0.0 {
            contact.reversed().unwrap_or(contact)
        } else {
            contact
        });
    }
    out
}

/// The corners of a strip `half` wide each side of the axis of cylinder `o` (in plan, at
/// the height of the nearest of `feet`), along the part of its length over which `feet`
/// lie.
fn axis_strip(o: &Object, feet: &[[f64; 3]], half: f64) -> Vec<[f64; 3]> {
    let [cx, cy] = o.box_axes[0];
    let c = o.box_centre;
    let along = |p: &[f64; 3]| (p[0] - c[0]) * cx + (p[1] - c[1]) * cy;
    let (lo, hi) = feet
        .iter()
        .map(along)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
            (a.min(t), b.max(t))
        });
    [(lo, -half), (lo, half), (hi, half), (hi, -half)]
        .iter()
        .map(|&(t, w)| {
            let (x, y) = (c[0] + t * cx - w * cy, c[1] + t * cy + w * cx);
            let nearest = feet
                .iter()
                .min_by(|p, q| {
                    let d = |p: &[f64; 3]| (p[0] - x).powi(2) + (p[1] - y).powi(2);
                    d(p).total_cmp(&d(q))
                })
                .map_or(0.0, |p| p[2]);
            [x, y, nearest]
        })
        .collect()
}

/// Adds the foot of column `c` (on what it stands on) to its group in `groups`.
fn add_foot(groups: &mut Vec<(With, Vec<[f64; 3]>)>, c: &Column, ground: &Plane) {
    let with = match c.below_is {
        Base::Ground => With::Ground,
        Base::Object(m) => With::Object(m),
    };
    let p = at_height(ground, c.xy, c.below);
    match groups.iter_mut().find(|(w, _)| *w == with) {
        Some((_, list)) => list.push(p),
        None => groups.push((with, vec![p])),
    }
}

/// How far inside its support an object's centre of mass must lie (in plan) to count as
/// held there, m.
pub const BALANCE_MARGIN_M: f64 = 0.01;

/// Whether `p` lies inside the convex hull of `points` by at least `margin`.
fn inside_hull(points: &[[f64; 2]], p: [f64; 2], margin: f64) -> bool {
    let hull: Vec<[f64; 2]> = hull_corners(points)
        .into_iter()
        .map(|i| points[i])
        .collect();
    if hull.len() < 3 {
        return false;
    }
    (0..hull.len()).all(|i| {
        let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        len > 0.0 && cross(a, b, p) / len >= margin
    })
}

/// The unit line from `b`'s centre of mass to `a`'s (straight up when they coincide or
/// either is unknown).
fn centre_line(a: Option<&Object>, b: Option<&Object>) -> Vector3<f64> {
    match (a, b) {
        (Some(a), Some(b)) => {
            let d = Vector3::from(a.centre_of_mass) - Vector3::from(b.centre_of_mass);
            if d.norm() > 1e-9 {
                d.normalize()
            } else {
                Vector3::z()
            }
        }
        _ => Vector3::z(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_is_inside_a_hull_only_by_the_margin() {
        let square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]];
        assert!(inside_hull(&square, [0.5, 0.5], 0.1));
        assert!(inside_hull(&square, [0.95, 0.5], 0.01));
        assert!(!inside_hull(&square, [0.95, 0.5], 0.1));
        assert!(!inside_hull(&square, [1.5, 0.5], 0.0));
        // A line holds nothing up.
        assert!(!inside_hull(
            &[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
            [1.0, 0.0],
            0.0
        ));
    }

    #[test]
    fn a_round_patch_keeps_the_corners_that_hold_the_most_of_it() {
        // 36 points on a circle of radius 0.1 m around a filled middle, in a vertical
        // plane (a side contact, normal +x): the 8 kept lie on the circle and still hold its
        // centre more than 8 cm inside (a regular octagon's inradius is 9.2 cm).
        let mut patch: Vec<[f64; 3]> = (0..36)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 36.0;
                [0.5, 0.1 * a.cos(), 0.3 + 0.1 * a.sin()]
            })
            .collect();
        for i in -5..=5 {
            for j in -5..=5 {
                patch.push([0.5, 0.01 * i as f64, 0.3 + 0.01 * j as f64]);
            }
        }
        let kept = outline_corners(&patch, 8, Vector3::x());
        assert_eq!(kept.len(), 8);
        for p in &kept {
            let r = (p[1].powi(2) + (p[2] - 0.3).powi(2)).sqrt();
            assert!((r - 0.1).abs() < 1e-9, "{p:?} is not on the outline");
        }
        let flat: Vec<[f64; 2]> = kept.iter().map(|p| [p[1], p[2] - 0.3]).collect();
        assert!(inside_hull(&flat, [0.0, 0.0], 0.08), "{kept:?}");
    }

    #[test]
    fn a_rectangular_patch_keeps_its_four_corners() {
        let mut grid = Vec::new();
        for i in 0..10 {
            for j in 0..5 {
                grid.push([i as f64, j as f64, 0.0]);
            }
        }
        let kept = outline_corners(&grid, 8, Vector3::z());
        // A rectangle's outline has four corners, and they are all that is kept.
        assert_eq!(kept.len(), 4, "{kept:?}");
        for corner in [[0.0, 0.0], [9.0, 0.0], [9.0, 4.0], [0.0, 4.0]] {
            let near = kept
                .iter()
                .any(|p| (p[0] - corner[0]).abs() <= 1.0 && (p[1] - corner[1]).abs() <= 1.0);
            assert!(near, "{corner:?} in {kept:?}");
        }
    }
}
