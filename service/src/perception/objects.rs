//! Per object: centroid and principal axes, a tight oriented box, and the volume down to
//! whatever the object rests on, then the mass interval from a density prior.
//!
//! **Volume.** The camera sees an object's top; what is below is hidden. The volume is the
//! column under the seen top surface down to the support: the ground plane, or the top of
//! the object beneath where that object's footprint reaches. The column is gathered on a
//! horizontal grid of `grid_m` cells: per cell, the highest point of the object seen there.
//! An object seen down to some height is taken to reach at most `hidden_widths` times its
//! minor width lower: its lowest seen point bounds its columns from below (a plank lying
//! across others is about as thick as its seen edge, a block seen from straight above
//! reaches down as far as it is wide). Where the camera saw through a column (its ray to a
//! point farther away passed under the column's top), the column is cleared below that ray
//! ([`carve`]): a truss's inside, the space under a raised end or a pallet's deck. An object
//! fitted with a cuboid is a slab, as thick everywhere as where it is seen to be thinnest:
//! its shortest columns, down to what it rests on or to where the camera saw under it (a
//! low percentile of their lengths, leaving out any shorter than `slab_min_m`, which stand
//! on a neighbour's top guessed too high), are its thickness unless it is seen to be thicker
//! (its points reaching that far below its top plane), and none of its columns is longer (a
//! plank across two blocks is not solid down to the ground between them, nor a plank
//! leaning on a block down to the ground under its raised end, nor a board lying on things
//! it hides, seen under at its edge, down to the ground everywhere else). An object fitted
//! with a cylinder is as round below as above: no column of it is longer than the circle's
//! chord there (a log on the ground does not fill the space beside its belly, nor a log
//! lying across others the space under it). A column still over-fills what is hollow and
//! closed to the camera (a pipe, a barrier's inside), and under-fills what an object hides
//! of itself; the interval the mass is given in is meant to cover both (see
//! [`ObjectParams::volume_band`]).

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use serde::Deserialize;

use super::merge::ROUND_ACROSS;
use super::plane::Plane;
use super::segment::{GROUND, NONE, Segmentation, for_runs};

/// Per-object parameters (`[perception.objects]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectParams {
    /// Density prior, kg/m³: [lowest, expected, highest].
    pub density_kg_m3: [f64; 3],
    /// Cell of the horizontal grid the volume is summed on, m.
    pub grid_m: f64,
    /// The volume lies within [seen × band₀, volume × band₁] (seen: without the ends grown
    /// under what hides them): the mass interval's allowance for what the camera cannot
    /// see. Calibrated on simulated piles 1–20 (`stiction-eval perception`): the 10th
    /// percentile of true over seen volume, and the 90th of true over estimated volume, so
    /// that the true mass lies in the interval for 80 % of the objects there (73 % and 85 %
    /// on piles 21–40 and 41–60; [0.6, 1.3] before: 42, 36 and 38 %). The low end is that
    /// low because hollow debris (a pipe, a barrier) looks solid; the high end, because a
    /// segment can be a part of what is hidden.
    pub volume_band: [f64; 2],
    /// An object whose [`Object::roundness`] exceeds this is fitted with a cylinder...
    pub cylinder_roundness: f64,
    /// ...when at least this share of its pixels with a normal have one sloping across it,
    /// as a cylinder's flanks do (a box's top and sides are level or upright; see
    /// [`Sight::normals`]).
    pub cylinder_sloped_share: f64,
    /// An object may reach this many times its minor width below its lowest seen point
    /// (a camera looking straight down sees no sides; one looking obliquely sees a plank's
    /// edge and nothing under it).
    pub hidden_widths: f64,
    /// A neighbour nearer the camera than an object's edge by more than this, m, hides
    /// the object's continuation there ([`Object::hidden`]).
    pub occluder_step_m: f64,
    /// Beside an object's edge, up to this many pixels without depth are looked past to the
    /// neighbour beyond them (0: only the pixel beside it counts): the stereo shadow a D435
    /// casts beside the edge of something nearer ([`hidden_shares`]).
    pub shadow_px: usize,
    /// A cuboid is as thick as this percentile of its columns' lengths down to what is
    /// below or to where the camera saw under it ([`carve`]), or as it is seen to be if
    /// thicker (0 to 100; 100 leaves every column down to its support).
    pub slab_percentile: f64,
    /// Columns shorter than this, m, tell nothing of a slab's thickness: what seems to lie
    /// under them is a neighbour's surface guessed too high (its box reaches past it).
    pub slab_min_m: f64,
    /// The camera's ray to a point seen this many pixels beyond the edge of something
    /// nearer (in the image, along a row or a column) clears what it passes under
    /// ([`carve`]); 0 clears nothing.
    pub carve_edge_px: usize,
    /// A ray clears a column only where it passes at least this far below the column's
    /// top, and only up to this far short of the point it ends at (noise), m.
    pub carve_margin_m: f64,
    /// An end of an object that disappears under something nearer goes on under it
    /// ([`reach_under`]), by at most this many times its seen length (0: never): its
    /// volume, expected and highest mass grow with it (its lowest mass is the seen part's).
    pub hidden_reach: f64,
}

impl Default for ObjectParams {
    fn default() -> Self {
        Self {
            density_kg_m3: [400.0, 700.0, 2400.0],
            grid_m: 0.01,
            volume_band: [0.18, 2.3],
            hidden_widths: 1.0,
            cylinder_roundness: 0.25,
            cylinder_sloped_share: 0.3,
            occluder_step_m: 0.03,
            shadow_px: 8,
            slab_percentile: 2.0,
            slab_min_m: 0.015,
            carve_edge_px: 2,
            carve_margin_m: 0.03,
            hidden_reach: 1.0,
        }
    }
}

/// One object candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    /// Its label in the segmentation.
    pub label: u32,
    /// Pixels seen.
    pub pixels: usize,
    /// Centroid of the seen points, world frame, m.
    pub centroid: [f64; 3],
    /// Principal axes of the seen points (unit, largest spread first).
    pub axes: [[f64; 3]; 3],
    /// Centre of the oriented box: the seen points along the principal axes, extended
    /// down to the support.
    pub box_centre: [f64; 3],
    /// The box's horizontal axes (unit; major first) and its size along them and up, m.
    pub box_axes: [[f64; 2]; 2],
    /// Size: along the major horizontal axis, the minor one, and height to the support, m.
    pub box_size: [f64; 3],
    /// Height above the ground of its lowest seen point (the 2nd percentile), m.
    pub lowest_m: f64,
    /// Unit normal of its top surface (a plane through the upper half of its top).
    pub top_normal: [f64; 3],
    /// How its top falls away across its minor axis: over the outer quarters of its width,
    /// the median drop below the highest point of the same slice across it, over half its
    /// width, but no more than its curvature across (a flat top tilted sideways falls away
    /// without curving). About 0 for a flat top, tilted or not, about 0.3 for a cylinder
    /// lying down.
    pub roundness: f64,
    /// The fitted primitive.
    pub shape: Shape,
    /// Volume down to the support, m³.
    pub volume_m3: f64,
    /// Centre of mass: the centre of the columns, weighted by their volume (uniform
    /// density), world frame, m.
    pub centre_of_mass: [f64; 3],
    /// Mass: [lowest, expected, highest], kg.
    pub mass_kg: [f64; 3],
    /// The share of its outline where it disappears from view: under a neighbour nearer
    /// the camera, or off the image's edge (0 to 1; see [`hidden_shares`]). What lies
    /// beyond is unseen: more of the object, and whatever rests on it.
    pub hidden: f64,
    /// The area of its top seen from above, m²: the grid cells it was seen in.
    pub seen_m2: f64,
    /// How far its ends go on under what hides them ([`ObjectParams::hidden_reach`]), as a
    /// share of its seen length (0: not at all). What lies on it there is unseen.
    pub grown: f64,
    /// Its top as seen, for telling it again in another model ([`crate::identity`]): per
    /// horizontal cell of [`FOOTPRINT_M`] (world x and y indices) the height of its highest
    /// point seen there above the ground, m; in cell order.
    pub footprint: Vec<(i32, i32, f32)>,
}

/// The side of a [`Object::footprint`] cell, m.
pub const FOOTPRINT_M: f64 = 0.04;

/// The primitive an object is fitted with (the CHIMP report: debris is mostly one or the
/// other).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Its oriented box.
    Cuboid,
    /// A cylinder lying along the box's major axis, through the box centre in plan.
    Cylinder {
        /// Radius: half the box's minor width, m.
        radius_m: f64,
        /// Length: the box's major extent, m.
        length_m: f64,
    },
}

impl Shape {
    /// Its name in the JSON.
    pub fn name(&self) -> &'static str {
        match self {
            Shape::Cuboid => "cuboid",
            Shape::Cylinder { .. } => "cylinder",
        }
    }
}

/// What a column of an object stands on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Base {
    /// The support plane.
    Ground,
    /// The top of the object with this label.
    Object(u32),
}

/// One grid cell of an object's volume.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Column {
    /// The object's label.
    pub label: u32,
    /// The cell's centre, world x and y, m.
    pub xy: [f64; 2],
    /// Height above the ground plane of the object's top there, m.
    pub top: f64,
    /// Height of the highest surface below it: the ground (0) or an object's top, m.
    pub below: f64,
    /// What that surface is.
    pub below_is: Base,
    /// Height the column ends at: `below`, or higher where the object ends first (its
    /// lowest seen point less `hidden_widths` of its width; a slab's thickness under its
    /// top).
    pub base: f64,
}

/// The world point at horizontal position `xy` and `height` above `ground`.
pub fn at_height(ground: &Plane, xy: [f64; 2], height: f64) -> [f64; 3] {
    let n = ground.normal;
    let z = (height + ground.offset - n[0] * xy[0] - n[1] * xy[1]) / n[2];
    [xy[0], xy[1], z]
}

/// Describes every object of `seg`, from its `points` (world frame), resting on `ground`
/// (world frame, normal up) or on each other; also returns every object's columns. Given
/// what the camera saw (`sight`), the columns are cleared where it saw through them
/// ([`carve`]).
pub fn describe(
    seg: &Segmentation,
    points: &[[f32; 3]],
    ground: &Plane,
    sight: Option<Sight>,
    params: &ObjectParams,
) -> (Vec<Object>, Vec<Column>) {
    let n = seg.count as usize + 1;
    let p64 = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    // Heights above the ground, and the centroid and scatter of each object's points.
    let cell = params.grid_m;
    let grid_index = |v: f64| cell_index(v, cell);
    // Each pass sums along runs of one label in registers (see [`for_runs`]).
    let mut sum = vec![Vector3::zeros(); n];
    let mut count = vec![0usize; n];
    let mut bounds = vec![[i32::MAX, i32::MAX, i32::MIN, i32::MIN]; n];
    for_runs(&seg.labels, |l, run| {
        let (mut s, mut b) = (Vector3::zeros(), bounds[l as usize]);
        for p in &points[run.clone()] {
            s += p64(p);
            let (i, j) = (grid_index(p[0] as f64), grid_index(p[1] as f64));
            b = [b[0].min(i), b[1].min(j), b[2].max(i), b[3].max(j)];
        }
        sum[l as usize] += s;
        count[l as usize] += run.len();
        bounds[l as usize] = b;
    });
    let centroid: Vec<Vector3<f64>> = (0..n).map(|l| sum[l] / count[l].max(1) as f64).collect();
    // The scatter: xx, xy, xz, yy, yz, zz.
    let mut second = vec![[0.0f64; 6]; n];
    for_runs(&seg.labels, |l, run| {
        let c = centroid[l as usize];
        let mut m = [0.0f64; 6];
        for p in &points[run] {
            let d = p64(p) - c;
            m[0] += d.x * d.x;
            m[1] += d.x * d.y;
            m[2] += d.x * d.z;
            m[3] += d.y * d.y;
            m[4] += d.y * d.z;
            m[5] += d.z * d.z;
        }
        for (a, v) in second[l as usize].iter_mut().zip(m) {
            *a += v;
        }
    });
    let scatter: Vec<Matrix3<f64>> = second
        .iter()
        .map(|m| Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5]))
        .collect();
    // Horizontal scatter (for the box's yaw).
    let flat: Vec<[f64; 3]> = second.iter().map(|m| [m[0], m[1], m[3]]).collect();
    // The major horizontal axis of each object.
    let yaw: Vec<[f64; 2]> = flat
        .iter()
        .map(|&[xx, xy, yy]| {
            let angle = 0.5 * (2.0 * xy).atan2(xx - yy);
            [angle.cos(), angle.sin()]
        })
        .collect();
    // Extents along the horizontal axes (and the pixels at the least and the most along the
    // major one: its ends), and the top height per grid cell.
    let mut lo = vec![[f64::INFINITY; 2]; n];
    let mut hi = vec![[f64::NEG_INFINITY; 2]; n];
    let mut ends = vec![[0usize; 2]; n];
    let mut top = vec![f64::NEG_INFINITY; n];
    let mut heights: Vec<Vec<f32>> = vec![Vec::new(); n];
    let mut cells = Cells::new(&bounds);
    for_runs(&seg.labels, |l, run| {
        let li = l as usize;
        let (c, [cx, cy]) = (centroid[li], yaw[li]);
        let (mut lo_l, mut hi_l, mut top_l) = (lo[li], hi[li], top[li]);
        let mut ends_l = ends[li];
        let h_l = &mut heights[li];
        for (i, p) in run.clone().zip(&points[run]) {
            let q = p64(p);
            let h = ground.distance(*p);
            let d = q - c;
            let (a, b) = (d.x * cx + d.y * cy, -d.x * cy + d.y * cx);
            if a < lo_l[0] {
                ends_l[0] = i;
            }
            if a > hi_l[0] {
                ends_l[1] = i;
            }
            lo_l = [lo_l[0].min(a), lo_l[1].min(b)];
            hi_l = [hi_l[0].max(a), hi_l[1].max(b)];
            top_l = top_l.max(h);
            h_l.push(h as f32);
            let e = cells.top_mut(l, grid_index(q.x), grid_index(q.y));
            *e = e.max(h);
        }
        (lo[li], hi[li], top[li], ends[li]) = (lo_l, hi_l, top_l, ends_l);
    });
    // The cells seen, once (the grids have holes), in label and grid order.
    let seen_cells: Vec<((u32, i32, i32), f64)> = cells.iter().collect();
    // What lies under a cell of object l: the highest other object whose box footprint
    // covers the cell and whose top surface there is below this cell's top.
    let covers = |m: usize, x: f64, y: f64| {
        let d = Vector3::new(x, y, 0.0) - Vector3::new(centroid[m].x, centroid[m].y, 0.0);
        let [cx, cy] = yaw[m];
        let (a, b) = (d.x * cx + d.y * cy, -d.x * cy + d.y * cx);
        (lo[m][0]..=hi[m][0]).contains(&a) && (lo[m][1]..=hi[m][1]).contains(&b)
    };
    // An object seen down to some height reaches no lower than that: the lowest seen point
    // (the second percentile, against stray pixels) bounds every column from below.
    let bottom: Vec<f64> = heights
        .iter_mut()
        .map(|h| {
            if h.is_empty() {
                return 0.0;
            }
            let k = (h.len() - 1) * 2 / 100;
            *h.select_nth_unstable_by(k, f32::total_cmp).1 as f64
        })
        .collect();
    // Each object's top surface, for what it offers an object above it where the camera
    // cannot see it: a plane through the upper half of its cells (a tilted plank's slope,
    // a log's ridge), within its seen heights.
    let centre_of = |i: i32| (i as f64 + 0.5) * cell;
    let mut upper: Vec<Vec<(f64, f64, f64)>> = vec![Vec::new(); n];
    for &((l, i, j), h) in &seen_cells {
        upper[l as usize].push((centre_of(i), centre_of(j), h));
    }
    let planes: Vec<Option<Vector3<f64>>> = upper
        .iter_mut()
        .map(|c| {
            c.sort_by(|a, b| a.2.total_cmp(&b.2));
            top_plane(&c[c.len() / 2..])
        })
        .collect();
    let surface = |m: usize, x: f64, y: f64| match planes[m] {
        Some(p) => (p.x * x + p.y * y + p.z).clamp(bottom[m], top[m]),
        None => top[m],
    };
    // An end that disappears under something nearer goes on under it: along its major axis
    // as far as it could be hidden there ([`reach_under`]); its volume grows with it, as
    // thick as where it is seen.
    let mut grown = vec![[0.0f64; 2]; n];
    if let Some(sight) = sight.as_ref().filter(|_| params.hidden_reach > 0.0) {
        for l in 1..n {
            let Some(plane) = planes[l].filter(|_| count[l] > 0) else {
                continue;
            };
            let along = Along {
                centre: centroid[l],
                axis: yaw[l],
                lo: lo[l],
                hi: hi[l],
                plane,
            };
            grown[l] = reach_under(
                l as u32, &along, ends[l], seg, points, ground, sight, params,
            );
        }
    }
    let mut columns = Vec::with_capacity(seen_cells.len());
    for &((l, i, j), h) in &seen_cells {
        let (x, y) = (centre_of(i), centre_of(j));
        let (below, below_is) = (1..n)
            .filter(|&m| m != l as usize && count[m] > 0 && covers(m, x, y))
            .map(|m| (surface(m, x, y), Base::Object(m as u32)))
            .filter(|&(s, _)| s < h)
            .fold((0.0, Base::Ground), |a, b| if b.0 > a.0 { b } else { a });
        let li = l as usize;
        let own = bottom[li] - params.hidden_widths * (hi[li][1] - lo[li][1]);
        columns.push(Column {
            label: l,
            xy: [x, y],
            top: h,
            below,
            below_is,
            base: below.max(own),
        });
    }
    if let Some(sight) = sight.filter(|_| params.carve_edge_px > 0) {
        let at: Vec<[i32; 2]> = seen_cells.iter().map(|&((_, i, j), _)| [i, j]).collect();
        carve(&mut columns, &at, points, ground, &sight, cell, params);
    }
    let minor = |m: usize| hi[m][1] - lo[m][1];
    // Roundness: over the outer quarters of the minor axis, how far the top lies below the
    // highest point of its slice across the object (slices two cells thick along the
    // major axis), so that a box carrying another box stays flat.
    let frame = |li: usize, x: f64, y: f64| {
        let [cx, cy] = yaw[li];
        let (dx, dy) = (x - centroid[li].x, y - centroid[li].y);
        (dx * cx + dy * cy, -dx * cy + dy * cx)
    };
    let slice = |a: f64| (a / (2.0 * cell)).floor() as i64;
    let mut ridge: rustc_hash::FxHashMap<(u32, i64), f64> = Default::default();
    for &((l, i, j), h) in &seen_cells {
        let (a, _) = frame(l as usize, centre_of(i), centre_of(j));
        let r = ridge.entry((l, slice(a))).or_insert(f64::NEG_INFINITY);
        *r = r.max(h);
    }
    // A flat top tilted across (a plank leaning sideways, a board on an uneven bed) also
    // falls away below its upper edge: what is round must be curved too. The curvature
    // across: c₃ of the top h = c₀ + c₁ a + c₂ b + c₃ b² fitted over the seen cells (a
    // along the object, b across), 0 for any flat top however tilted; for a cylinder's
    // top, h = r − b²/2r, −c₃ times half the width is 1/2. Its normal equations are summed
    // in the same pass as the drops.
    type Normal = (Matrix4<f64>, Vector4<f64>);
    let mut fit: Vec<Normal> = vec![(Matrix4::zeros(), Vector4::zeros()); n];
    let mut drops: Vec<Vec<f64>> = vec![Vec::new(); n];
    for &((l, i, j), h) in &seen_cells {
        let li = l as usize;
        let (a, b) = frame(li, centre_of(i), centre_of(j));
        let v = Vector4::new(1.0, a, b, b * b);
        fit[li].0 += v * v.transpose();
        fit[li].1 += v * h;
        let (b0, b1) = (lo[li][1], hi[li][1]);
        let quarter = (b1 - b0) / 4.0;
        if b < b0 + quarter || b > b1 - quarter {
            drops[li].push(ridge[&(l, slice(a))] - h);
        }
    }
    let roundness: Vec<f64> = drops
        .iter_mut()
        .enumerate()
        .map(|(l, d)| {
            if d.is_empty() || minor(l) <= 0.0 {
                return 0.0;
            }
            d.sort_by(f64::total_cmp);
            let falls = d[d.len() / 2] / (minor(l) / 2.0);
            let (m, r) = &fit[l];
            let curved = m
                .cholesky()
                .map_or(falls, |c| -c.solve(r)[3] * minor(l) / 2.0);
            falls.min(curved)
        })
        .collect();
    // The primitive each object is fitted with: a cuboid unless its top is round, and its
    // normals slope across it. A box seen obliquely can seem to fall away and curve at its
    // edges (its sides' points in the cells of its outline); its normals say otherwise: of
    // its pixels with a normal, few slope across it, as a cylinder's flanks do (the band of
    // the segmentation's rule for round parts). Only objects whose top is round are counted.
    let round_top: Vec<bool> = roundness
        .iter()
        .map(|&r| r > params.cylinder_roundness)
        .collect();
    let normals = sight.as_ref().map_or(&[][..], |s| s.normals);
    // Per object: pixels with a normal, and of those, sloping across it.
    let mut sloped = vec![(0usize, 0usize); n];
    if normals.len() == seg.labels.len() {
        for_runs(&seg.labels, |l, run| {
            let li = l as usize;
            if !round_top[li] {
                return;
            }
            let [cx, cy] = yaw[li].map(|c| c as f32);
            // Along the run in registers (see [`for_runs`]).
            let (mut with, mut slope) = (0usize, 0usize);
            for q in normals[run].iter().filter(|q| !q[0].is_nan()) {
                with += 1;
                slope += usize::from(ROUND_ACROSS.contains(&(q[1] * cx - q[0] * cy).abs()));
            }
            sloped[li].0 += with;
            sloped[li].1 += slope;
        });
    }
    let cuboid: Vec<bool> = round_top
        .iter()
        .zip(&sloped)
        .map(|(&round, &(with, slope))| {
            !round || (with > 0 && (slope as f64) < params.cylinder_sloped_share * with as f64)
        })
        .collect();
    // A cuboid is a slab: as thick everywhere as where it is thinnest. Where it stands on
    // its shortest columns, or the camera saw under it nearest its top (the percentile
    // `slab_percentile` of its columns' lengths down to their bases, against noise: a ray
    // that passed under a column passed under the slab's bottom too), that is its
    // thickness, and no column of it reaches lower (a plank across two blocks is not solid
    // down to the ground between them).
    // It is at least as thick as it is seen to be: how far its points reach below its top
    // plane (the 98th percentile: a block's side seen obliquely, a plank's edge).
    let mut depths: Vec<Vec<f32>> = vec![Vec::new(); n];
    for_runs(&seg.labels, |l, run| {
        let (Some(q), true) = (planes[l as usize], cuboid[l as usize]) else {
            return;
        };
        let d = &mut depths[l as usize];
        for p in &points[run] {
            let h = ground.distance(*p);
            d.push((q.x * p[0] as f64 + q.y * p[1] as f64 + q.z - h) as f32);
        }
    });
    let mut lengths: Vec<Vec<f64>> = vec![Vec::new(); n];
    for c in &columns {
        let g = c.top - c.base;
        if cuboid[c.label as usize] && g >= params.slab_min_m {
            lengths[c.label as usize].push(g);
        }
    }
    let slab: Vec<Option<f64>> = (0..n)
        .map(|l| {
            let (d, g) = (&mut depths[l], &mut lengths[l]);
            if g.is_empty() {
                return None;
            }
            let seen = if d.is_empty() {
                0.0
            } else {
                let k = (d.len() - 1) * 98 / 100;
                (*d.select_nth_unstable_by(k, f32::total_cmp).1 as f64).max(0.0)
            };
            let k = ((g.len() - 1) as f64 * params.slab_percentile / 100.0) as usize;
            Some(g.select_nth_unstable_by(k, f64::total_cmp).1.max(seen))
        })
        .collect();
    // Each object's principal axes, largest spread first.
    let principal: Vec<[[f64; 3]; 3]> = scatter
        .iter()
        .map(|m| {
            let e = m.symmetric_eigen();
            let mut order = [0, 1, 2];
            order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
            order.map(|k| {
                let c = e.eigenvectors.column(k);
                [c.x, c.y, c.z]
            })
        })
        .collect();
    // A cylinder is as round below as above: a column `x` from its axis (across it, in
    // the ground's plane) is no longer than the circle's chord there, 2 √(r² − x²), r its
    // half width across (longer by 1 / cos of its axis's tilt, at most twice), so that a
    // log on the ground does not fill the space beside its belly, nor a log lying across
    // others the space under it. A cell's centre stands for the whole cell: x is taken half
    // a cell nearer the axis.
    // Per cylinder: its radius, its axis's offset across from the centroid, and the cosine
    // of its tilt.
    let round: Vec<Option<(f64, f64, f64)>> = (0..n)
        .map(|l| {
            let z = principal[l][0][2];
            let cos_tilt = (1.0 - z * z).max(0.0).sqrt().max(0.5);
            (!cuboid[l]).then(|| (minor(l) / 2.0, (lo[l][1] + hi[l][1]) / 2.0, cos_tilt))
        })
        .collect();
    let chord = |li: usize, xy: [f64; 2]| -> Option<f64> {
        let (r, axis, cos_tilt) = round[li]?;
        let (_, across) = frame(li, xy[0], xy[1]);
        let x = ((across - axis).abs() - cell / 2.0).max(0.0);
        Some(2.0 * (r * r - x * x).max(0.0).sqrt() / cos_tilt)
    };
    let mut volume = vec![0.0f64; n];
    let mut moment = vec![Vector3::zeros(); n];
    for c in &mut columns {
        let li = c.label as usize;
        if let Some(t) = slab[li] {
            c.base = c.base.max(c.top - t);
        }
        if let Some(t) = chord(li, c.xy) {
            c.base = c.base.max(c.top - t);
        }
        let v = (c.top - c.base).max(0.0) * cell * cell;
        volume[li] += v;
        moment[li] += Vector3::from(at_height(ground, c.xy, (c.top + c.base) / 2.0)) * v;
    }
    // What an object resting on another hides of it: under each of its columns that stands
    // on another object where that object is not seen itself, the lower object's column
    // from its top surface down to its own lower bound.
    for c in &columns {
        let Base::Object(m) = c.below_is else {
            continue;
        };
        let m = m as usize;
        let (i, j) = (grid_index(c.xy[0]), grid_index(c.xy[1]));
        if cells.get(m as u32, i, j).is_some() {
            continue;
        }
        let mut base = (bottom[m] - params.hidden_widths * minor(m)).max(0.0);
        if let Some(t) = slab[m] {
            base = base.max(c.below - t);
        }
        let v = (c.below - base).max(0.0) * cell * cell;
        volume[m] += v;
        moment[m] += Vector3::from(at_height(ground, c.xy, (c.below + base) / 2.0)) * v;
    }
    // In label and grid order, so that everything built from them is reproducible.
    columns.sort_by(|a, b| {
        (a.label, a.xy[0], a.xy[1])
            .partial_cmp(&(b.label, b.xy[0], b.xy[1]))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut seen = vec![0usize; n];
    let mut footprints: Vec<Vec<(i32, i32, f32)>> = vec![Vec::new(); n];
    let coarse = |i: i32| cell_index((i as f64 + 0.5) * cell, FOOTPRINT_M);
    for &((l, i, j), h) in &seen_cells {
        seen[l as usize] += 1;
        footprints[l as usize].push((coarse(i), coarse(j), h as f32));
    }
    for f in &mut footprints {
        // Highest first within a cell, then one per cell.
        f.sort_unstable_by(|a, b| (a.0, a.1).cmp(&(b.0, b.1)).then(b.2.total_cmp(&a.2)));
        f.dedup_by_key(|c| (c.0, c.1));
    }
    let objects = (1..n)
        .filter(|&l| count[l] > 0)
        .map(|l| {
            let axes = principal[l];
            let [cx, cy] = yaw[l];
            let (ma, mb) = ((lo[l][0] + hi[l][0]) / 2.0, (lo[l][1] + hi[l][1]) / 2.0);
            let c = centroid[l];
            // The volume seen, and with the ends grown under what hides them, as thick as
            // it is on average over its seen length. Its box and centre of mass stay the
            // seen part's: they are what a model is matched with across camera moves
            // (moving the centre with the ends renamed objects when the camera moved).
            let seen_v = volume[l];
            let seen_length = (hi[l][0] - lo[l][0]).max(cell);
            let grown_m = grown[l][0] + grown[l][1];
            let v = seen_v + seen_v / seen_length * grown_m;
            let [d0, d1, d2] = params.density_kg_m3;
            let [b0, b1] = params.volume_band;
            Object {
                label: l as u32,
                pixels: count[l],
                centroid: [c.x, c.y, c.z],
                axes,
                box_centre: [
                    c.x + ma * cx - mb * cy,
                    c.y + ma * cy + mb * cx,
                    top[l] / 2.0,
                ],
                box_axes: [[cx, cy], [-cy, cx]],
                box_size: [hi[l][0] - lo[l][0], hi[l][1] - lo[l][1], top[l]],
                volume_m3: v,
                lowest_m: bottom[l],
                top_normal: planes[l]
                    .map(|p| Vector3::new(-p.x, -p.y, 1.0).normalize().into())
                    .unwrap_or(ground.normal),
                roundness: roundness[l],
                shape: if !cuboid[l] {
                    Shape::Cylinder {
                        radius_m: minor(l) / 2.0,
                        length_m: hi[l][0] - lo[l][0],
                    }
                } else {
                    Shape::Cuboid
                },
                centre_of_mass: if seen_v > 0.0 {
                    (moment[l] / seen_v).into()
                } else {
                    [c.x, c.y, c.z]
                },
                // What is seen is there; what is grown under the occluders may not be.
                mass_kg: [seen_v * b0 * d0, v * d1, v * b1 * d2],
                hidden: 0.0,
                seen_m2: seen[l] as f64 * cell * cell,
                grown: grown_m / seen_length,
                footprint: std::mem::take(&mut footprints[l]),
            }
        })
        .collect();
    (objects, columns)
}

/// An object's extent along its major horizontal axis, and its top.
struct Along {
    /// Its centroid, world frame.
    centre: Vector3<f64>,
    /// Its major horizontal axis (x, y).
    axis: [f64; 2],
    /// Its extent along the axis and across it from the centroid, m.
    lo: [f64; 2],
    hi: [f64; 2],
    /// Its top's plane: height above the ground = p.x·x + p.y·y + p.z.
    plane: Vector3<f64>,
}

/// How far each end (the pixels `ends`, at the least and the most along the axis) of object
/// `label` may go on unseen under something nearer, m: walking the image from the end
/// pixel away from the other end, the camera's ray through each pixel meets the object's
/// top plane at some point; where that point lies behind what the pixel shows (by more
/// than `occluder_step_m`) and within the object's width of its axis, the object may be
/// there, hidden. The walk stops where the pixel shows the ground, or something behind the
/// plane (the object would be seen there: it ends, or goes on as another region), leaves
/// the object's line or the image, or reaches `hidden_reach` times the seen length. A
/// pixel without data, or showing another object at the plane (one lying on it, at the
/// edge of what hides it), neither stops it nor grows it.
#[allow(clippy::too_many_arguments)]
fn reach_under(
    label: u32,
    along: &Along,
    ends: [usize; 2],
    seg: &Segmentation,
    points: &[[f32; 3]],
    ground: &Plane,
    sight: &Sight,
    params: &ObjectParams,
) -> [f64; 2] {
    let w = sight.width;
    let h = seg.labels.len() / w.max(1);
    let pixel = |i: usize| ((i % w) as f64, (i / w) as f64);
    let ((u0, v0), (u1, v1)) = (pixel(ends[0]), pixel(ends[1]));
    let span = (u1 - u0).hypot(v1 - v0);
    if span < 2.0 {
        return [0.0; 2];
    }
    let (du, dv) = ((u1 - u0) / span, (v1 - v0) / span);
    let length = along.hi[0] - along.lo[0];
    let reach = params.hidden_reach * length;
    let (mid, half) = (
        (along.lo[1] + along.hi[1]) / 2.0,
        (along.hi[1] - along.lo[1]) / 2.0,
    );
    let [cx, cy] = along.axis;
    let eye = Vector3::from(sight.eye);
    // How far a point lies above the top plane: affine along a ray.
    let q = along.plane;
    let above = |x: Vector3<f64>| {
        ground.distance([x.x as f32, x.y as f32, x.z as f32]) - (q.x * x.x + q.y * x.y + q.z)
    };
    let from_eye = above(eye);
    let mut grown = [0.0f64; 2];
    for (k, (u, v, sign, start)) in [(u0, v0, -1.0, along.lo[0]), (u1, v1, 1.0, along.hi[0])]
        .into_iter()
        .enumerate()
    {
        for step in 1.. {
            let (x, y) = (u + sign * du * step as f64, v + sign * dv * step as f64);
            if x < 0.0 || y < 0.0 || x > (w - 1) as f64 || y > (h - 1) as f64 {
                break;
            }
            let i = y.round() as usize * w + x.round() as usize;
            let l = seg.labels[i];
            let p = points[i];
            if l == label || l == NONE || p[0].is_nan() {
                continue;
            }
            let seen = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let at_seen = above(seen);
            if (from_eye - at_seen).abs() < 1e-12 {
                break;
            }
            // The ray eye + t (seen − eye) meets the plane at t; t = 1 is the point seen.
            let t = from_eye / (from_eye - at_seen);
            let range = (seen - eye).norm();
            let behind = (t - 1.0) * range;
            if l != GROUND && behind.abs() <= params.occluder_step_m {
                // Something else at its top's level: resting on it, or on what it rests on.
                continue;
            }
            if behind <= params.occluder_step_m {
                break;
            }
            let d = eye + (seen - eye) * t - along.centre;
            let (a, b) = (d.x * cx + d.y * cy, -d.x * cy + d.y * cx);
            let by = sign * (a - start);
            if (b - mid).abs() > half + params.grid_m || by > reach {
                break;
            }
            grown[k] = grown[k].max(by);
        }
    }
    grown
}

/// Per label (index = label, `count + 1` of them): the share of its outline pixels where it
/// disappears from view. An outline pixel is one with a 4-neighbour of another label, or
/// on the image's edge. It is hidden when that neighbour's depth is nearer the camera by
/// more than `step_m` (the object goes on under it), or when it lies on the edge (it goes
/// on out of view). A neighbour without depth is looked past, up to `shadow_px` pixels the
/// same way, to the first pixel with depth, which takes its place: beside the edge of
/// something nearer, a D435 has a band without depth (the stereo shadow, a few pixels
/// wide), and an object that goes on under the nearer one borders only that band. Where no
/// pixel with depth lies within reach, nothing is decided; nor by a neighbour of an object
/// `touching` it (`touching(a, b)`, any order): what rests on an object is in the model,
/// and so is the column the object hides under it ([`describe`]). `depth_m` is the
/// camera's depth (NaN = none).
pub fn hidden_shares(
    labels: &[u32],
    depth_m: &[f32],
    width: usize,
    count: u32,
    step_m: f64,
    shadow_px: usize,
    touching: &dyn Fn(u32, u32) -> bool,
) -> Vec<f64> {
    let n = count as usize + 1;
    let (mut outline, mut hidden) = (vec![0usize; n], vec![0usize; n]);
    if width == 0 {
        return vec![0.0; n];
    }
    let height = labels.len() / width;
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            let l = labels[i];
            if l == NONE || l == GROUND || l as usize >= n {
                continue;
            }
            let on_edge = x == 0 || y == 0 || x + 1 == width || y + 1 == height;
            let (mut edge, mut behind) = (on_edge, on_edge);
            let d = depth_m[i] as f64;
            if !on_edge && !d.is_nan() {
                // Each way: how far the image goes on that way, and the step to the next
                // pixel.
                let ways = [
                    (x, -1isize),
                    (width - 1 - x, 1),
                    (y, -(width as isize)),
                    (height - 1 - y, width as isize),
                ];
                for (room, step) in ways {
                    let j = (i as isize + step) as usize;
                    if labels[j] == l {
                        continue;
                    }
                    // Past pixels without depth (the stereo shadow beside a nearer edge), to
                    // the first with depth.
                    let Some(j) = (1..=room.min(shadow_px + 1))
                        .map(|k| (i as isize + k as isize * step) as usize)
                        .find(|&j| !depth_m[j].is_nan())
                    else {
                        continue;
                    };
                    if labels[j] == l {
                        continue;
                    }
                    edge = true;
                    behind |= (depth_m[j] as f64) < d - step_m && !touching(l, labels[j]);
                }
            }
            // Only where it counts: adding 0 for every inner pixel would chain each pixel's
            // sum to the one before.
            if edge {
                outline[l as usize] += 1;
                hidden[l as usize] += usize::from(behind);
            }
        }
    }
    (0..n)
        .map(|l| hidden[l] as f64 / outline[l].max(1) as f64)
        .collect()
}

/// Clears the columns the camera saw through. The ray from the camera's centre `eye` to a
/// point seen (any label, the ground too) crosses only empty space on its way there, so a
/// column it passes under by `carve_margin_m` or more (stopping that far short of the
/// point) is not solid below the ray: its base rises to the ray. This is how the inside of
/// a truss, the space under a pallet's deck, under a log's belly or under a plank's raised
/// end is seen to be empty, where a column alone would fill it down to the ground. A
/// closed hollow (a pipe, a barrier seen from the side) lets no ray in, and stays full.
///
/// A ray only clears a column inside a stretch of the same object it passes under (not the
/// first cell of it nor the last), and inside the object's cells (not on its outline):
/// there a ray grazing the object's edge or passing along its side crosses the part of a
/// cell the object does not fill.
///
/// Of the rays that pass under a column, the one that clears the most of it passes just
/// under the object, beside its outline in the image: so only the points seen
/// `carve_edge_px` beyond an edge of something nearer by the margin cast rays, on every
/// other row of the image (3 700 to 6 100 rays on the first three simulated piles at
/// 848×480; the objects stage takes 1.6 to 2 ms longer for it on the perception bench).
///
/// `at` is each column's cell (i, j) of side `cell`; `points` are world points (NaN =
/// none) of the image `sight` saw.
fn carve(
    columns: &mut [Column],
    at: &[[i32; 2]],
    points: &[[f32; 3]],
    ground: &Plane,
    sight: &Sight,
    cell: f64,
    params: &ObjectParams,
) {
    let (reach, margin) = (params.carve_edge_px, params.carve_margin_m);
    let (eye, depth, width) = (sight.eye, sight.depth_m, sight.width);
    if reach == 0 || columns.is_empty() || width == 0 || depth.len() != points.len() {
        return;
    }
    // The columns by cell: a dense grid over them, each cell's columns a linked list, and
    // the height a ray must pass below to pass under one of them (the highest top less the
    // margin).
    let (mut lo, mut hi) = ([i32::MAX; 2], [i32::MIN; 2]);
    for &[i, j] in at {
        lo = [lo[0].min(i), lo[1].min(j)];
        hi = [hi[0].max(i), hi[1].max(j)];
    }
    let (ni, nj) = ((hi[0] - lo[0]) as usize + 1, (hi[1] - lo[1]) as usize + 1);
    const END: u32 = u32::MAX;
    let mut head = vec![END; ni * nj];
    let mut next = vec![END; columns.len()];
    let mut under = vec![f64::NEG_INFINITY; ni * nj];
    for (k, (c, &[i, j])) in columns.iter().zip(at).enumerate() {
        let g = (i - lo[0]) as usize * nj + (j - lo[1]) as usize;
        next[k] = head[g];
        head[g] = k as u32;
        under[g] = under[g].max(c.top - margin);
    }
    // Whether each column is inside its object's cells (all four neighbours its own): a
    // ray passing beside an object's side, along it, crosses the cells on its outline at
    // any height, where the object fills only part of the cell.
    let inner: Vec<bool> = (columns.iter().zip(at))
        .map(|(c, &[i, j])| {
            [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().all(|&(di, dj)| {
                let (gi, gj) = (i + di - lo[0], j + dj - lo[1]);
                if gi < 0 || gj < 0 || gi as usize >= ni || gj as usize >= nj {
                    return false;
                }
                let mut k = head[gi as usize * nj + gj as usize];
                while k != END {
                    if columns[k as usize].label == c.label {
                        return true;
                    }
                    k = next[k as usize];
                }
                false
            })
        })
        .collect();
    let roof = under.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let h_eye = ground.distance(eye.map(|v| v as f32));
    if roof <= 0.0 || h_eye <= roof {
        return;
    }
    // The same over tiles of TILE × TILE cells, to pass over what no ray can be under.
    const TILE: usize = 8;
    let (ti, tj) = (ni.div_ceil(TILE), nj.div_ceil(TILE));
    let mut tile_under = vec![f64::NEG_INFINITY; ti * tj];
    for (g, &u) in under.iter().enumerate() {
        let t = (g / nj) / TILE * tj + (g % nj) / TILE;
        tile_under[t] = tile_under[t].max(u);
    }
    // Per ray, the columns it passes under, in order: (column, cell, object, ray height).
    let mut passes: Vec<(u32, usize, u32, f64)> = Vec::new();
    // Per object the ray passes under: its first and last cell.
    let mut stretches: Vec<(u32, usize, usize)> = Vec::new();
    // The eye in cells, and from the grid's corner.
    let e_cells = [eye[0] / cell, eye[1] / cell];
    let (u_eye, v_eye) = (e_cells[0] - lo[0] as f64, e_cells[1] - lo[1] as f64);
    // The points beyond an edge: of the rows and columns at least `reach` from the
    // image's border, those with a neighbour `reach` away along the row or the column
    // nearer by the margin (NaN compares false: no depth is nearer than nothing).
    let height = depth.len() / width;
    let mut rays = Vec::new();
    let mut beyond = Vec::with_capacity(width);
    if width > 2 * reach {
        for y in (reach..height.saturating_sub(reach)).step_by(2) {
            let row = |y: usize| &depth[y * width..][..width];
            let (up, mid, down) = (row(y - reach), row(y), row(y + reach));
            let inner = reach..width - reach;
            beyond.clear();
            beyond.extend(
                (mid[inner.clone()].iter())
                    .zip(&mid[..width - 2 * reach])
                    .zip(&mid[2 * reach..])
                    .zip(up[inner.clone()].iter().zip(&down[inner]))
                    .map(|(((&d, &l), &r), (&u, &w))| {
                        let near = d - margin as f32;
                        (l < near) | (r < near) | (u < near) | (w < near)
                    }),
            );
            let first = y * width + reach;
            rays.extend(
                (beyond.iter().enumerate())
                    .filter(|(_, b)| **b)
                    .map(|(x, _)| first + x),
            );
        }
    }
    for i in rays {
        let p = &points[i];
        if p[0].is_nan() {
            continue;
        }
        let h_p = ground.distance(*p);
        let to = [
            p[0] as f64 - eye[0],
            p[1] as f64 - eye[1],
            p[2] as f64 - eye[2],
        ];
        let length = (to[0] * to[0] + to[1] * to[1] + to[2] * to[2]).sqrt();
        if h_p >= roof || length <= margin {
            continue;
        }
        // From where the ray falls below the roof to `margin` short of the point, within
        // the grid (in cells, u along i and v along j).
        let (du, dv) = (to[0] / cell, to[1] / cell);
        let end = 1.0 - margin / length;
        let (mut t0, mut t1) = ((h_eye - roof) / (h_eye - h_p), end);
        for (start, d, n) in [(u_eye, du, ni), (v_eye, dv, nj)] {
            // start + t d within [0, n].
            if d.abs() < 1e-12 {
                if !(0.0..n as f64).contains(&start) {
                    t1 = t0;
                }
                continue;
            }
            let (ta, tb) = ((0.0 - start) / d, (n as f64 - start) / d);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        // A cell along the ground a step, counted back from the end: where a ray looks
        // depends on the ray alone, not on the grid or the roof (which change with the
        // rest of the image), so the same rays clear an object the same way.
        let dt = 1.0 / (du * du + dv * dv).sqrt();
        if !(t1 > t0 && dt.is_finite()) {
            continue;
        }
        let (farthest, nearest) = (
            ((end - t0) / dt).floor() as usize,
            ((end - t1) / dt).ceil().max(0.0) as usize,
        );
        if nearest > farthest {
            continue;
        }
        // Step k's cell (i, j) from the grid's corner (maybe outside it) and height.
        let step = |k: usize| {
            let t = end - k as f64 * dt;
            (
                cell_index(e_cells[0] + t * du, 1.0) - lo[0],
                cell_index(e_cells[1] + t * dv, 1.0) - lo[1],
                h_eye + t * (h_p - h_eye),
            )
        };
        let tile_of = |i: i32, j: i32| {
            (
                i.clamp(0, ni as i32 - 1) as usize / TILE,
                j.clamp(0, nj as i32 - 1) as usize / TILE,
            )
        };
        passes.clear();
        // From the farthest step down, TILE steps at a time: where the ray passes over
        // every tile those steps cross (it falls, so it is lowest at the last of them),
        // they are skipped.
        let mut k = farthest as isize;
        while k >= nearest as isize {
            let lowest = (k - TILE as isize + 1).max(nearest as isize);
            let (ia, ja, _) = step(k as usize);
            let (ib, jb, h) = step(lowest as usize);
            let ((ia, ja), (ib, jb)) = (tile_of(ia, ja), tile_of(ib, jb));
            let below = [(ia, ja), (ia, jb), (ib, ja), (ib, jb)]
                .iter()
                .map(|&(i, j)| tile_under[i * tj + j])
                .fold(f64::NEG_INFINITY, f64::max);
            if h < below {
                for s in (lowest..=k).rev() {
                    let (gi, gj, h) = step(s as usize);
                    if gi < 0 || gj < 0 || gi as usize >= ni || gj as usize >= nj {
                        continue;
                    }
                    let g = gi as usize * nj + gj as usize;
                    if h >= under[g] {
                        continue;
                    }
                    let mut c = head[g];
                    while c != END {
                        let column = &columns[c as usize];
                        if h < column.top - margin {
                            match passes.last_mut() {
                                Some(last) if last.0 == c => last.3 = last.3.max(h),
                                _ => passes.push((c, g, column.label, h)),
                            }
                        }
                        c = next[c as usize];
                    }
                }
            }
            k = lowest - 1;
        }
        if passes.len() < 3 {
            continue;
        }
        stretches.clear();
        for &(_, g, l, _) in &passes {
            match stretches.iter_mut().find(|s| s.0 == l) {
                Some(s) => s.2 = g,
                None => stretches.push((l, g, g)),
            }
        }
        for &(k, g, l, h) in &passes {
            let Some(&(_, first, last)) = stretches.iter().find(|s| s.0 == l) else {
                continue;
            };
            if g != first && g != last && inner[k as usize] {
                let c = &mut columns[k as usize];
                c.base = c.base.max(h);
            }
        }
    }
}

/// What the camera saw, for [`describe`] to clear what it saw through: its centre (world
/// frame), and the depth image (m, NaN = none; row-major, `width` wide) the points are of.
#[derive(Debug, Clone, Copy)]
pub struct Sight<'a> {
    /// The camera's centre, world frame, m.
    pub eye: [f64; 3],
    /// Depth per pixel, m.
    pub depth_m: &'a [f32],
    /// Image width, pixels.
    pub width: usize,
    /// Per-pixel unit normals (NaN where none), or empty where they are not known (then
    /// the top's shape alone decides cylinder or cuboid).
    pub normals: &'a [[f32; 3]],
}

/// The index of the grid cell (of side `cell`) holding coordinate `v`, ⌊v / cell⌋, for
/// `v / cell` within i32. Once per pixel: f64::floor is a call to libm on the baseline
/// x86-64 target (no SSE4.1), this is not.
fn cell_index(v: f64, cell: f64) -> i32 {
    let t = v / cell;
    let i = t as i32;
    i - i32::from(f64::from(i) > t)
}

/// Per object, the highest point seen in each grid cell: a dense grid over the cells its
/// points span (an object spans a few thousand cells; a hash map of them cost more than the
/// rest of [`describe`]).
struct Cells {
    /// Per label: its first cell (i, j), the grid's width (cells along j), and its tops
    /// (−∞ where it was not seen).
    grids: Vec<([i32; 2], usize, Vec<f64>)>,
}

impl Cells {
    /// Empty grids over each label's bounds (min i, min j, max i, max j; empty when min > max).
    fn new(bounds: &[[i32; 4]]) -> Self {
        let grids = bounds
            .iter()
            .map(|&[i0, j0, i1, j1]| {
                if i0 > i1 || j0 > j1 {
                    return ([0, 0], 0, Vec::new());
                }
                let (ni, nj) = ((i1 - i0) as usize + 1, (j1 - j0) as usize + 1);
                ([i0, j0], nj, vec![f64::NEG_INFINITY; ni * nj])
            })
            .collect();
        Self { grids }
    }

    fn index(&self, l: u32, i: i32, j: i32) -> Option<usize> {
        let ([i0, j0], nj, tops) = self.grids.get(l as usize)?;
        let (di, dj) = (i.checked_sub(*i0)?, j.checked_sub(*j0)?);
        let (di, dj) = (usize::try_from(di).ok()?, usize::try_from(dj).ok()?);
        (dj < *nj && di * nj + dj < tops.len()).then_some(di * nj + dj)
    }

    /// The top of cell (i, j) of label `l`, which must lie within its bounds.
    fn top_mut(&mut self, l: u32, i: i32, j: i32) -> &mut f64 {
        let k = self
            .index(l, i, j)
            .expect("a cell within the label's bounds");
        &mut self.grids[l as usize].2[k]
    }

    /// The top of cell (i, j) of label `l`, if it was seen there.
    fn get(&self, l: u32, i: i32, j: i32) -> Option<f64> {
        let k = self.index(l, i, j)?;
        Some(self.grids[l as usize].2[k]).filter(|h| h.is_finite())
    }

    /// Every cell seen, as ((label, i, j), top), in label and grid order.
    fn iter(&self) -> impl Iterator<Item = ((u32, i32, i32), f64)> + '_ {
        self.grids
            .iter()
            .enumerate()
            .flat_map(|(l, ([i0, j0], nj, tops))| {
                tops.iter()
                    .enumerate()
                    .filter(|(_, h)| h.is_finite())
                    .map(move |(k, &h)| ((l as u32, i0 + (k / nj) as i32, j0 + (k % nj) as i32), h))
            })
    }
}

/// The least-squares plane h = a x + b y + c through `cells` (x, y, h), as (a, b, c); `None`
/// for fewer than three cells or a degenerate spread (then the top height stands in).
fn top_plane(cells: &[(f64, f64, f64)]) -> Option<Vector3<f64>> {
    if cells.len() < 3 {
        return None;
    }
    let n = cells.len() as f64;
    let (mx, my) = (
        cells.iter().map(|c| c.0).sum::<f64>() / n,
        cells.iter().map(|c| c.1).sum::<f64>() / n,
    );
    let mut m = Matrix3::zeros();
    let mut r = Vector3::zeros();
    for &(x, y, h) in cells {
        let v = Vector3::new(x - mx, y - my, 1.0);
        m += v * v.transpose();
        r += v * h;
    }
    let s = m.try_inverse()? * r;
    s.iter()
        .all(|v| v.is_finite())
        .then(|| Vector3::new(s.x, s.y, s.z - s.x * mx - s.y * my))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 6 × 6 image: object 1 a 2 × 2 square at rows 2–3, columns 2–3, at 1.5 m; the rest
    /// ground at 1.6 m, except object 2 at 1.3 m in column 4, rows 2–3 (right of object 1).
    fn scene() -> (Vec<u32>, Vec<f32>) {
        let w = 6;
        let mut labels = vec![GROUND; w * w];
        let mut depth = vec![1.6f32; w * w];
        for y in 2..4 {
            for x in 2..4 {
                labels[y * w + x] = 1;
                depth[y * w + x] = 1.5;
            }
            labels[y * w + 4] = 2;
            depth[y * w + 4] = 1.3;
        }
        (labels, depth)
    }

    /// Height above the ground at (x, y).
    type Height = dyn Fn(f64, f64) -> f64;

    /// Points seen from straight above over the ground z = 0 on a grid of cell centres
    /// (1 cm): each `(label, [x0, y0, x1, y1], top)` in order, a later one covering an
    /// earlier one; `top` gives the height at (x, y).
    fn from_above(parts: &[(u32, [f64; 4], &Height)]) -> (Segmentation, Vec<[f32; 3]>) {
        let mut seen: std::collections::BTreeMap<(i32, i32), (u32, f64)> = Default::default();
        for &(l, [x0, y0, x1, y1], top) in parts {
            for i in (x0 / 0.01).round() as i32..(x1 / 0.01).round() as i32 {
                for j in (y0 / 0.01).round() as i32..(y1 / 0.01).round() as i32 {
                    let (x, y) = ((i as f64 + 0.5) * 0.01, (j as f64 + 0.5) * 0.01);
                    seen.insert((i, j), (l, top(x, y)));
                }
            }
        }
        let (labels, points) = seen
            .iter()
            .map(|(&(i, j), &(l, z))| {
                let p = [(i as f64 + 0.5) * 0.01, (j as f64 + 0.5) * 0.01, z];
                (l, p.map(|v| v as f32))
            })
            .unzip();
        let count = parts.iter().map(|p| p.0).max().unwrap_or(0);
        let n = seen.len();
        (
            Segmentation {
                labels,
                count,
                creases: vec![false; n],
            },
            points,
        )
    }

    const FLAT: Plane = Plane {
        normal: [0.0, 0.0, 1.0],
        offset: 0.0,
    };

    /// A 400 × 300 image (focal length 400 px) from a camera at `eye` looking at `at`, of
    /// boxes (label, lower corner, upper corner) on the ground z = 0, by casting each
    /// pixel's ray: the labels, the depth (along the optical axis) and the world points.
    fn cast(
        eye: [f64; 3],
        at: [f64; 3],
        boxes: &[(u32, [f64; 3], [f64; 3])],
    ) -> (Segmentation, Vec<f32>, Vec<[f32; 3]>) {
        let (w, h, f) = (400usize, 300usize, 400.0);
        let (e, a) = (Vector3::from(eye), Vector3::from(at));
        let forward = (a - e).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let (mut labels, mut depth, mut points) = (Vec::new(), Vec::new(), Vec::new());
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (
                    (x as f64 + 0.5 - w as f64 / 2.0) / f,
                    (y as f64 + 0.5 - h as f64 / 2.0) / f,
                );
                let d = forward + right * u + down * v;
                // The ground, then each box by its slabs.
                let mut hit = (if d.z < 0.0 { -e.z / d.z } else { f64::INFINITY }, GROUND);
                for &(l, lo, hi) in boxes {
                    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                    for k in 0..3 {
                        let (ta, tb) = ((lo[k] - e[k]) / d[k], (hi[k] - e[k]) / d[k]);
                        t0 = t0.max(ta.min(tb));
                        t1 = t1.min(ta.max(tb));
                    }
                    if t0 <= t1 && t0 < hit.0 {
                        hit = (t0, l);
                    }
                }
                let p = e + d * hit.0;
                labels.push(hit.1);
                depth.push(hit.0 as f32);
                points.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        let count = boxes.iter().map(|b| b.0).max().unwrap_or(0);
        let n = labels.len();
        let seg = Segmentation {
            labels,
            count,
            creases: vec![false; n],
        };
        (seg, depth, points)
    }

    /// The volume of object 1 of `boxes` seen from `eye`, cleared where the camera saw
    /// through it or not, and its columns; a slab or not (`slab_percentile` 100).
    fn seen_volume(
        eye: [f64; 3],
        boxes: &[(u32, [f64; 3], [f64; 3])],
        clear: bool,
    ) -> (f64, Vec<Column>) {
        seen_volume_with(eye, boxes, clear, ObjectParams::default().slab_percentile)
    }

    fn seen_volume_with(
        eye: [f64; 3],
        boxes: &[(u32, [f64; 3], [f64; 3])],
        clear: bool,
        slab_percentile: f64,
    ) -> (f64, Vec<Column>) {
        let (seg, depth, points) = cast(eye, [0.0, 0.0, 0.1], boxes);
        let sight = Sight {
            eye,
            depth_m: &depth,
            width: 400,
            normals: &[],
        };
        let (objects, columns) = describe(
            &seg,
            &points,
            &FLAT,
            Some(sight),
            &ObjectParams {
                carve_edge_px: if clear { 2 } else { 0 },
                slab_percentile,
                ..Default::default()
            },
        );
        let one = objects
            .iter()
            .find(|o| o.label == 1)
            .expect("object 1 seen");
        (
            one.volume_m3,
            columns.into_iter().filter(|c| c.label == 1).collect(),
        )
    }

    #[test]
    fn what_the_camera_saw_through_under_a_raised_board_is_cleared_and_the_board_is_not() {
        // A board 0.3 × 0.3 × 0.02 m held 0.18 m above the ground, seen obliquely: the
        // camera sees the ground under its near half.
        // Without the slab rule (below), to see the clearing alone.
        let board = [(1, [-0.15, -0.15, 0.18], [0.15, 0.15, 0.2])];
        let eye = [-1.2, 0.0, 1.0];
        let seen = |clear: bool| seen_volume_with(eye, &board, clear, 100.0);
        let (full, _) = seen(false);
        let (cleared, columns) = seen(true);
        // Without clearing, every column reaches the ground (0.3 × 0.3 × 0.2 m, less the
        // cells on its edge that no pixel's point fell in).
        assert!((full - 0.018).abs() < 0.1 * 0.018, "{full}");
        // The ray grazing the board's near lower edge (from 1.05 m away and 0.82 m above
        // it) falls its 0.18 m over the 0.23 m behind it: under the board, a wedge of
        // 0.3 × 0.23 × 0.18 / 2 = 0.0062 m³ is seen to be empty. Not all of it is cleared
        // (a ray clears only 3 cm below the board's top, stops 3 cm short of the ground,
        // and clears nothing on the board's outline), and nothing beyond it.
        let gone = full - cleared;
        assert!(gone > 0.004 && gone <= 0.0062, "{cleared} of {full}");
        // Nothing of the board itself is cleared: no column's base rises into it.
        let highest = columns.iter().map(|c| c.base).fold(0.0, f64::max);
        assert!(highest <= 0.18 + 1e-9, "{highest}");
        // A tall box elsewhere (it raises the highest top and widens the grid) changes
        // nothing under the board: the same rays clear it the same way.
        let tall = (2, [0.5, 0.4, 0.0], [0.7, 0.6, 0.5]);
        let (with_tall, _) = seen_volume_with(eye, &[board[0], tall], true, 100.0);
        assert_eq!(with_tall, cleared);
    }

    #[test]
    fn a_raised_board_is_a_slab_as_thin_as_the_rays_under_it_show() {
        // The board above, a slab: the camera's rays under its near half show it no
        // thicker there than a ray clears below its top (3 cm, the margin, and a little
        // more where the ray passes lower), so it is that thin everywhere: its far half no
        // longer reaches the ground.
        let board = [(1, [-0.15, -0.15, 0.18], [0.15, 0.15, 0.2])];
        let eye = [-1.2, 0.0, 1.0];
        let (carved, _) = seen_volume_with(eye, &board, true, 100.0);
        let (slab, columns) = seen_volume(eye, &board, true);
        // 0.3 × 0.3 m, 0.02 m thick (0.0018 m³; less the cells on its outline), at most
        // some 5 cm thick where seen to be thin.
        assert!(
            (0.0015..=0.3 * 0.3 * 0.05).contains(&slab),
            "{slab} (carved only {carved})"
        );
        let lowest = columns.iter().map(|c| c.base).fold(f64::INFINITY, f64::min);
        assert!(lowest >= 0.15, "a column reaches down to {lowest}");
        // Without clearing, nothing says how thick it is: it stands on the ground.
        let (solid, _) = seen_volume(eye, &board, false);
        assert!((solid - 0.018).abs() < 0.1 * 0.018, "{solid}");
    }

    #[test]
    fn a_solid_box_seen_obliquely_keeps_its_volume() {
        // A block 0.3 × 0.3 × 0.2 m on the ground: rays pass over its edges and down its
        // sides, never under it.
        let block = [(1, [-0.15, -0.15, 0.0], [0.15, 0.15, 0.2])];
        for eye in [[-1.2, 0.0, 1.0], [-0.9, -0.7, 0.9], [0.2, 1.1, 0.6]] {
            let (full, _) = seen_volume(eye, &block, false);
            let (cleared, _) = seen_volume(eye, &block, true);
            assert!(cleared == full, "from {eye:?}: {cleared} of {full}");
        }
    }

    #[test]
    fn a_board_goes_on_under_the_block_that_hides_its_end_as_far_as_it_could_be_hidden() {
        // A board 1.0 × 0.1 × 0.03 m on the ground along x, seen from -x; a block lying
        // across its far half (x from 0 to 0.4, 0.17 m tall) hides it from x = 0 on, and its
        // shadow reaches x = 0.74 on the ground: the board may go on that far.
        let eye = [-1.2, 0.0, 1.0];
        let boxes = [
            (1, [-0.5, -0.05, 0.0], [0.5, 0.05, 0.03]),
            (2, [0.0, -0.15, 0.03], [0.4, 0.15, 0.2]),
        ];
        let (seg, depth, points) = cast(eye, [0.0, 0.0, 0.1], &boxes);
        let sight = Sight {
            eye,
            depth_m: &depth,
            width: 400,
            normals: &[],
        };
        let board = |hidden_reach: f64| {
            let params = ObjectParams {
                hidden_reach,
                ..Default::default()
            };
            let (objects, _) = describe(&seg, &points, &FLAT, Some(sight), &params);
            objects
                .into_iter()
                .find(|o| o.label == 1)
                .expect("the board")
        };
        let seen = board(0.0);
        assert!((seen.box_size[0] - 0.5).abs() < 0.03, "{:?}", seen.box_size);
        let litres = |o: &Object| o.volume_m3 * 1e3;
        assert!((litres(&seen) - 1.5).abs() < 0.2, "{} l", litres(&seen));
        // By at most its seen length (reach 1): to x = 0.5, its true end, 3 l. Its box and
        // centre of mass stay the seen part's.
        let grown = board(1.0);
        assert!((litres(&grown) - 3.0).abs() < 0.4, "{} l", litres(&grown));
        assert_eq!(grown.box_size, seen.box_size);
        assert_eq!(grown.centre_of_mass, seen.centre_of_mass);
        // What is seen is there, what is grown may not be: the lowest mass is the seen one's.
        assert_eq!(grown.mass_kg[0], seen.mass_kg[0]);
        assert!(grown.mass_kg[2] > 1.8 * seen.mass_kg[2]);
        // It goes on under the block by about its seen length, which `max_grown` reads.
        assert_eq!(seen.grown, 0.0);
        assert!((grown.grown - 1.0).abs() < 0.15, "{}", grown.grown);
        // Further, up to where the ground shows again beyond the block's shadow (0.74 m on,
        // 1.24 m in all); its near end, on open ground, does not grow.
        let far = board(3.0);
        assert!((litres(&far) - 3.7).abs() < 0.4, "{} l", litres(&far));
    }

    #[test]
    fn a_plank_across_two_blocks_is_a_slab_not_solid_down_to_the_ground() {
        // Blocks 1 and 2 (0.2 × 0.4 × 0.15 m) 0.4 m apart; plank 3 (0.8 × 0.2 × 0.025 m)
        // across both, covering the middle of their tops.
        let block = |_: f64, _: f64| 0.15;
        let plank = |_: f64, _: f64| 0.175;
        let (seg, points) = from_above(&[
            (1, [0.0, -0.1, 0.2, 0.3], &block),
            (2, [0.6, -0.1, 0.8, 0.3], &block),
            (3, [0.0, 0.0, 0.8, 0.2], &plank),
        ]);
        let volume = |params: &ObjectParams| {
            let (objects, _) = describe(&seg, &points, &FLAT, None, params);
            objects.iter().map(|o| o.volume_m3).collect::<Vec<_>>()
        };
        let v = volume(&ObjectParams::default());
        // The plank is as thick as where it rests on the blocks...
        let plank = 0.8 * 0.2 * 0.025;
        assert!((v[2] - plank).abs() < 1e-4 * plank, "{v:?}");
        // ... and each block reaches the ground, under the plank too (to a row of cells on
        // the edge of its box, which its seen points span centre to centre).
        for b in &v[..2] {
            assert!(
                (b - 0.2 * 0.4 * 0.15).abs() < 0.03 * 0.2 * 0.4 * 0.15,
                "{v:?}"
            );
        }
        // Without the slab, the plank's columns between the blocks reach the ground: it
        // holds the 0.4 × 0.2 × 0.175 m between them.
        let columns = volume(&ObjectParams {
            slab_percentile: 100.0,
            ..Default::default()
        });
        assert!(columns[2] > plank + 0.4 * 0.2 * 0.15, "{columns:?}");
    }

    #[test]
    fn a_plank_leaning_on_a_block_is_a_slab_as_thick_as_at_its_foot() {
        // Plank 1 (0.025 m thick, 0.2 m wide) with its foot on the ground at x = 0,
        // rising at 10° onto block 2 (0.2 m wide), whose top is where the plank's underside
        // reaches it at x = 0.8 m.
        let (t, slope) = (0.025, 10f64.to_radians().tan());
        let vertical = t * (1.0 + slope * slope).sqrt();
        let plank = move |x: f64, _: f64| vertical + x * slope;
        let block = move |_: f64, _: f64| 0.8 * slope;
        let (seg, points) = from_above(&[
            (2, [0.8, -0.1, 1.0, 0.3], &block),
            (1, [0.0, 0.0, 0.9, 0.2], &plank),
        ]);
        let (objects, _) = describe(&seg, &points, &FLAT, None, &ObjectParams::default());
        // Along the slope, 0.9 m / cos 10°, by 0.2 m, by 0.025 m; its thickness is the 2nd
        // percentile of its columns, which on a slope lies a little way up from the foot
        // (here the 2nd of 90 cells along it, 1.5 cm, 2.6 mm higher).
        let length = 0.9 * (1.0 + slope * slope).sqrt();
        let expected = length * 0.2 * t;
        let v = objects[0].volume_m3;
        assert!(
            v >= expected && v < 1.12 * expected,
            "{v} against {expected}"
        );
        // Solid down to the ground, it would hold the wedge under it.
        let (solid, _) = describe(
            &seg,
            &points,
            &FLAT,
            None,
            &ObjectParams {
                slab_percentile: 100.0,
                ..Default::default()
            },
        );
        assert!(
            solid[0].volume_m3 > 3.0 * expected,
            "{}",
            solid[0].volume_m3
        );
    }

    #[test]
    fn a_plank_tilted_sideways_is_a_cuboid_and_a_log_a_cylinder() {
        // Plank 1 (0.8 × 0.2 m) tilted 25° across its width, resting on its lower edge;
        // log 2 (radius 0.08 m) lying along x, 0.5 m away.
        let slope = 25f64.to_radians().tan();
        let plank = move |_: f64, y: f64| 0.02 + y * slope;
        let r = 0.08;
        let log = move |_: f64, y: f64| r + (r * r - (y - 0.6).powi(2)).max(0.0).sqrt();
        let (seg, points) = from_above(&[
            (1, [0.0, 0.0, 0.8, 0.2], &plank),
            (2, [0.0, 0.6 - r, 0.8, 0.6 + r], &log),
        ]);
        let (objects, _) = describe(&seg, &points, &FLAT, None, &ObjectParams::default());
        let of = |l: u32| objects.iter().find(|o| o.label == l).expect("seen");
        // The plank falls away 0.2 m × tan 25° = 9 cm across, over its lower three quarters
        // more than a quarter of its half width, but it does not curve.
        assert!(of(1).roundness.abs() < 0.05, "{}", of(1).roundness);
        assert_eq!(of(1).shape, Shape::Cuboid);
        assert!(of(2).roundness > 0.25, "{}", of(2).roundness);
        assert!(
            matches!(of(2).shape, Shape::Cylinder { radius_m, .. } if (radius_m - r).abs() < 0.01),
            "{:?}",
            of(2).shape
        );
    }

    #[test]
    fn a_log_is_round_below_as_above_on_the_ground_and_lying_across_two_blocks() {
        // Log 1 (radius 0.08 m, 0.8 m long) along x: on the ground, its columns down to the
        // ground would fill the space beside its belly too, r² (2 + π/2) against π r² a
        // metre (+14 %); lying across blocks 2 and 3 (0.1 m high), the space under it.
        let (r, length) = (0.08, 0.8);
        let round = std::f64::consts::PI * r * r * length;
        let volume = |parts: &[(u32, [f64; 4], &Height)]| {
            let (seg, points) = from_above(parts);
            let (objects, _) = describe(&seg, &points, &FLAT, None, &ObjectParams::default());
            let log = objects.iter().find(|o| o.label == 1).expect("seen");
            assert!(
                matches!(log.shape, Shape::Cylinder { .. }),
                "{:?}",
                log.shape
            );
            log.volume_m3
        };
        let on_ground = move |_: f64, y: f64| r + (r * r - (y - r).powi(2)).max(0.0).sqrt();
        let v = volume(&[(1, [0.0, 0.0, length, 2.0 * r], &on_ground)]);
        assert!((v - round).abs() <= 0.05 * round, "{v} against {round}");
        let lift = 0.1;
        let block = move |_: f64, _: f64| lift;
        let raised = move |x: f64, y: f64| lift + on_ground(x, y);
        let v = volume(&[
            (2, [0.0, -0.1, 0.1, 2.0 * r + 0.1], &block),
            (3, [0.7, -0.1, 0.8, 2.0 * r + 0.1], &block),
            (1, [0.0, 0.0, length, 2.0 * r], &raised),
        ]);
        assert!((v - round).abs() <= 0.05 * round, "{v} against {round}");
    }

    #[test]
    fn a_round_top_is_a_cylinder_only_where_its_normals_slope_across() {
        // Log 1 (radius 0.08 m) lying along x: its top falls away and curves.
        let r = 0.08;
        let log = move |_: f64, y: f64| r + (r * r - (y - r).powi(2)).max(0.0).sqrt();
        let (seg, points) = from_above(&[(1, [0.0, 0.0, 0.8, 2.0 * r], &log)]);
        let shape = |normals: &[[f32; 3]]| {
            let depth = vec![1.0f32; points.len()];
            let sight = Sight {
                eye: [0.0, 0.0, 2.0],
                depth_m: &depth,
                width: points.len(),
                normals,
            };
            let params = ObjectParams {
                carve_edge_px: 0,
                ..Default::default()
            };
            let (objects, _) = describe(&seg, &points, &FLAT, Some(sight), &params);
            objects[0].shape
        };
        // Its own normals, (0, y − r, h − r) / r: most slope across it.
        let round: Vec<[f32; 3]> = points
            .iter()
            .map(|p| {
                [
                    0.0,
                    (p[1] - r as f32) / r as f32,
                    (p[2] - r as f32) / r as f32,
                ]
            })
            .collect();
        assert!(
            matches!(shape(&round), Shape::Cylinder { .. }),
            "{:?}",
            shape(&round)
        );
        // A box's: level on top, upright at its sides (here the outer fifth each side).
        let boxy: Vec<[f32; 3]> = points
            .iter()
            .map(|p| match p[1] as f64 {
                y if y < 0.2 * r => [0.0, -1.0, 0.0],
                y if y > 1.8 * r => [0.0, 1.0, 0.0],
                _ => [0.0, 0.0, 1.0],
            })
            .collect();
        assert_eq!(shape(&boxy), Shape::Cuboid);
        // Without normals the top's shape alone decides.
        assert!(matches!(shape(&[]), Shape::Cylinder { .. }));
    }

    #[test]
    fn a_block_seen_deeper_than_its_shortest_columns_keeps_its_depth() {
        // Block 1's top (0.15 m) and its side, seen down to 0.05 m; block 2 beside it, lower
        // (0.14 m), its box reaching under part of block 1: what is under block 1 there is
        // block 2's top, 1 cm below its own, but block 1 is seen to be 0.1 m thick.
        let block = |x: f64, _: f64| if x < 0.21 { 0.15 } else { 0.05 };
        let lower = |_: f64, _: f64| 0.14;
        let (seg, points) = from_above(&[
            (2, [0.1, 0.0, 0.4, 0.3], &lower),
            (1, [0.0, 0.0, 0.22, 0.2], &block),
        ]);
        let (objects, columns) = describe(&seg, &points, &FLAT, None, &ObjectParams::default());
        let short = columns
            .iter()
            .filter(|c| c.label == 1 && c.below > 0.1)
            .count();
        assert!(
            short > 50,
            "block 2 lies under part of block 1 ({short} cells)"
        );
        // Where it stands on the ground (x < 0.1 m), it reaches at least as low as seen.
        let o = objects.iter().find(|o| o.label == 1).unwrap();
        assert!(o.volume_m3 > 0.1 * 0.2 * 0.1, "{}", o.volume_m3);
    }

    #[test]
    fn cell_indices_are_floors() {
        for v in [
            -1.0, -0.015, -0.01, -0.005, 0.0, 0.005, 0.01, 0.0199, 0.02, 1.234,
        ] {
            assert_eq!(cell_index(v, 0.01), (v / 0.01f64).floor() as i32, "{v}");
        }
    }

    #[test]
    fn an_object_is_hidden_where_it_goes_under_something_nearer_or_off_the_image() {
        let (labels, depth) = scene();
        let apart = |_: u32, _: u32| false;
        let h = hidden_shares(&labels, &depth, 6, 2, 0.03, 8, &apart);
        // All four of object 1's pixels are on its outline; the two next to object 2 (nearer
        // by 0.2 m) are hidden.
        assert_eq!(h[1], 0.5);
        // Object 2 borders object 1 and the ground, both farther: nothing hidden.
        assert_eq!(h[2], 0.0);
        // Nearer by less than the step hides nothing.
        assert_eq!(
            hidden_shares(&labels, &depth, 6, 2, 0.25, 8, &apart)[1],
            0.0
        );
        // An object known to rest on it hides nothing either: it is in the model.
        let touching = |a: u32, b: u32| (a.min(b), a.max(b)) == (1, 2);
        assert_eq!(
            hidden_shares(&labels, &depth, 6, 2, 0.03, 8, &touching)[1],
            0.0
        );
        // Pixels without depth are looked past: without object 2's depth, object 1 borders
        // the farther ground beyond it.
        let mut holes = depth.clone();
        for y in 2..4 {
            holes[y * 6 + 4] = f32::NAN;
        }
        assert_eq!(
            hidden_shares(&labels, &holes, 6, 2, 0.03, 8, &apart)[1],
            0.0
        );
        // On the image's edge, an object goes on out of view.
        let mut edge = labels.clone();
        edge[2 * 6] = 1;
        let h = hidden_shares(&edge, &depth, 6, 2, 0.03, 8, &apart);
        assert!(h[1] > 0.5, "{h:?}");
    }

    #[test]
    fn an_object_is_hidden_under_something_nearer_across_its_stereo_shadow() {
        // Three rows of ground (1.6 m), the middle one holding object 1 (x 1..3, 1.5 m),
        // `band` pixels without depth, and object 2 nearer by 0.2 m (rows of ground above and
        // below, so that object 1 is not on the image's edge).
        let image = |band: usize| {
            let w = 3 + band + 2;
            let mut labels = vec![GROUND; 3 * w];
            let mut depth = vec![1.6f32; 3 * w];
            let row = w;
            for x in 1..3 {
                (labels[row + x], depth[row + x]) = (1, 1.5);
            }
            for x in 3..3 + band {
                (labels[row + x], depth[row + x]) = (NONE, f32::NAN);
            }
            (labels[row + 3 + band], depth[row + 3 + band]) = (2, 1.3);
            (labels, depth, w)
        };
        let apart = |_: u32, _: u32| false;
        for (band, shadow_px, hidden) in [
            // Beside object 2: hidden on the side facing it, one of its two pixels.
            (0, 8, 0.5),
            (0, 0, 0.5),
            // Across a band of 3: only when the band is looked past.
            (3, 0, 0.0),
            (3, 2, 0.0),
            (3, 3, 0.5),
            (3, 8, 0.5),
        ] {
            let (labels, depth, w) = image(band);
            let h = hidden_shares(&labels, &depth, w, 2, 0.03, shadow_px, &apart);
            assert_eq!(h[1], hidden, "band {band}, shadow_px {shadow_px}: {h:?}");
        }
    }
}
