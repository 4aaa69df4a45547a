//! Perception of a changed region only. When a frame differs from the model in one region
//! of the image (an object pulled out, its neighbours settling), the rest of the model
//! stands: its depth, its normals and its labels are kept, and only the region is
//! segmented again. [`grow`] gives the region: the changed pixels, a margin around them,
//! and every object of the model they touch, whole (so that no object is cut in two by the
//! region's edge, and one that shows more of itself once its neighbour is gone is found
//! whole). [`reanalyze`] segments it and describes every object again, with their
//! contacts, so that the objects around the region see their new neighbours.
//!
//! An object outside the region keeps its pixels, depth and normals, so it is described
//! exactly as before, and its mechanics can be taken over ([`crate::reuse`]).

use super::segment::{self, GROUND, NONE, Segmentation, View, is_object, top_label};
use super::{Cloud, Laps, PerceptionError, PerceptionParams, finish, fuse};
use super::{deproject::RayTable, plane::Plane, world::Transform};
use stiction_shared::FrameHeader;

/// The model a region is perceived again in: its pose and support plane, and per pixel
/// its smoothed depth (m, NaN = none), normals and labels.
#[derive(Debug, Clone, Copy)]
pub struct Prior<'a> {
    /// Its pose.
    pub world_from_camera: Transform,
    /// Its support plane, world frame.
    pub ground: Plane,
    /// Its depth.
    pub depth_m: &'a [f32],
    /// Its normals, world frame.
    pub normals: &'a [[f32; 3]],
    /// Its labels.
    pub labels: &'a [u32],
}

/// The region to perceive again when the pixels `changed` (row-major, `width` wide) show
/// a change: them, the pixels within `margin_px` of them, and every pixel of each object
/// of `labels` those reach.
pub fn grow(labels: &[u32], changed: &[bool], width: usize, margin_px: usize) -> Vec<bool> {
    let mut region = dilate(changed, width, margin_px);
    let mut reached = vec![false; top_label(labels) as usize + 1];
    for (&l, &r) in labels.iter().zip(&region) {
        if r && is_object(l) {
            reached[l as usize] = true;
        }
    }
    for (r, &l) in region.iter_mut().zip(labels) {
        *r |= is_object(l) && reached[l as usize];
    }
    region
}

/// `mask` grown by `r` pixels each way (a square), `width` wide.
fn dilate(mask: &[bool], width: usize, r: usize) -> Vec<bool> {
    if r == 0 || width == 0 {
        return mask.to_vec();
    }
    // Only the mask's box, grown by `r`, can change.
    let Some(b) = Bounds::of(mask, width, r) else {
        return vec![false; mask.len()];
    };
    let mut across = vec![false; mask.len()];
    for v in b.v0..b.v1 {
        let row = v * width;
        sweep(b.u0..b.u1, r, |u| mask[row + u], |u| across[row + u] = true);
    }
    let mut out = vec![false; mask.len()];
    for u in b.u0..b.u1 {
        sweep(
            b.v0..b.v1,
            r,
            |v| across[v * width + u],
            |v| out[v * width + u] = true,
        );
    }
    out
}

/// Calls `set` at every index of `range` within `r` of an index where `get` holds.
fn sweep(
    range: std::ops::Range<usize>,
    r: usize,
    get: impl Fn(usize) -> bool,
    mut set: impl FnMut(usize),
) {
    // Forwards, then backwards, from the last index where `get` held.
    let mut pass = |indices: &mut dyn Iterator<Item = usize>| {
        let mut near: Option<usize> = None;
        for k in indices {
            if get(k) {
                near = Some(k);
            }
            if near.is_some_and(|n| n.abs_diff(k) <= r) {
                set(k);
            }
        }
    };
    pass(&mut range.clone());
    pass(&mut range.rev());
}

/// Analyses `frames` (as [`super::analyze`]) in `region` only ([`grow`]: it holds every
/// object of `prior` it reaches, whole): there the frames' depth is segmented again;
/// elsewhere the prior's depth, normals and labels stand. Every object is described again
/// and every contact found again.
pub fn reanalyze(
    frames: &[&[u16]],
    header: &FrameHeader,
    rays: &RayTable,
    params: &PerceptionParams,
    prior: &Prior,
    region: &[bool],
) -> Result<super::Analysis, PerceptionError> {
    let (width, height) = (header.width as usize, header.height as usize);
    let n = width * height;
    if [
        prior.depth_m.len(),
        prior.normals.len(),
        prior.labels.len(),
        region.len(),
    ]
    .iter()
    .any(|&len| len != n)
    {
        return Err(PerceptionError::Prior);
    }
    if !rays.matches(&header.intrinsics, header.width, header.height) {
        return Err(PerceptionError::Rays);
    }
    let mut laps = Laps::start();
    let params = &params.for_frames(frames.len());
    let seg = &params.segment;
    let view = View {
        width,
        height,
        fx: header.intrinsics.fx as f64,
        eye: [0.0; 3],
        noise: params.noise,
        noise_shrink: params.fusion.noise_shrink(frames.len()),
    };
    // The region's box, with room around it for the smoothing's and the normals'
    // neighbourhoods: inside the region, the box's pixels are as the whole frame's.
    let pad = seg
        .smoothing_radius
        .max(seg.step.max(1) + seg.normal_radius)
        + 2;
    // The composed depth in the world frame, in the prior's pose.
    let in_world = |depth_m: Vec<f32>, laps: &mut Laps| {
        super::in_world(
            depth_m,
            header,
            rays,
            params,
            Some(prior.world_from_camera),
            view,
            laps,
        )
    };
    let Some(bounds) = Bounds::of(region, width, pad) else {
        laps.lap("fuse");
        let cloud = in_world(prior.depth_m.to_vec(), &mut laps)?;
        let segmentation = renumbered(prior.labels.to_vec(), vec![false; n]);
        return Ok(finish(
            cloud,
            prior.ground,
            prior.normals.to_vec(),
            segmentation,
            params,
            laps,
        ));
    };
    let boxed: Vec<Vec<u16>> = frames.iter().map(|f| bounds.cut(f)).collect();
    let boxed: Vec<&[u16]> = boxed.iter().map(|f| f.as_slice()).collect();
    let raw = fuse::fuse(
        &boxed,
        header.depth_scale_m,
        view.fx,
        &params.noise,
        &params.fusion,
    )?;
    laps.lap("fuse");
    let boxed_view = View {
        width: bounds.width(),
        height: bounds.height(),
        ..view
    };
    let smoothed = segment::smooth(
        &raw.depth_m,
        &boxed_view,
        seg.smoothing_radius,
        seg.smoothing_sigmas,
    );
    // The region takes the frames' depth; the rest keeps the prior's.
    let mut depth_m = prior.depth_m.to_vec();
    for (i, s) in bounds.pixels() {
        if region[i] {
            depth_m[i] = smoothed[s];
        }
    }
    laps.lap("smooth");
    let cloud = in_world(depth_m, &mut laps)?;
    let Cloud {
        depth_m, points, ..
    } = &cloud;
    let depth_s = bounds.cut(depth_m);
    let (inside_s, points_s): (Vec<bool>, Vec<[f32; 3]>) =
        super::crop(&bounds.cut(points), &params.workspace);
    laps.lap("crop");
    let view = View {
        eye: cloud.view.eye,
        ..boxed_view
    };
    let object = segment::candidates(&depth_s, &points_s, &prior.ground, &inside_s, &view, seg);
    let normals_s = segment::normals(&points_s, &depth_s, &object, &view, seg);
    laps.lap("normals");
    let sub = segment::segment(
        &depth_s, &points_s, &normals_s, &object, &inside_s, &view, seg,
    );
    // The region takes the new labels (numbered after the prior's) and normals; the rest
    // keeps the prior's.
    let offset = top_label(prior.labels);
    let mut labels = prior.labels.to_vec();
    let mut normals = prior.normals.to_vec();
    let mut creases = vec![false; n];
    for (i, s) in bounds.pixels() {
        if !region[i] {
            continue;
        }
        labels[i] = match sub.labels[s] {
            l @ (GROUND | NONE) => l,
            l => offset + l,
        };
        normals[i] = normals_s[s];
        creases[i] = sub.creases[s];
    }
    // A segment the region's edge cut down below the smallest object is dropped.
    let mut area = vec![0.0f64; (offset + sub.count) as usize + 1];
    let new = |l: u32| l > offset && is_object(l);
    for (i, _) in bounds.pixels() {
        if new(labels[i]) {
            area[labels[i] as usize] += (depth_m[i] as f64 / view.fx).powi(2);
        }
    }
    for (i, _) in bounds.pixels() {
        if new(labels[i]) && area[labels[i] as usize] < seg.min_area_m2 {
            labels[i] = NONE;
        }
    }
    laps.lap("segment");
    let segmentation = renumbered(labels, creases);
    laps.lap("compose");
    Ok(finish(
        cloud,
        prior.ground,
        normals,
        segmentation,
        params,
        laps,
    ))
}

/// The segmentation of `labels` with its objects numbered 1..=count in the order of their
/// numbers (gaps closed).
fn renumbered(mut labels: Vec<u32>, creases: Vec<bool>) -> Segmentation {
    let mut new = vec![0u32; top_label(&labels) as usize + 1];
    for &l in &labels {
        if is_object(l) {
            new[l as usize] = 1;
        }
    }
    let mut count = 0;
    for k in new.iter_mut().skip(1) {
        if *k == 1 {
            count += 1;
            *k = count;
        }
    }
    for l in labels.iter_mut() {
        if is_object(*l) {
            *l = new[*l as usize];
        }
    }
    Segmentation {
        labels,
        count,
        creases,
    }
}

/// A box of the image: columns `u0..u1`, rows `v0..v1`, of an image `width` wide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Bounds {
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
    image_width: usize,
}

impl Bounds {
    /// The box of `mask`'s pixels, `pad` wider each way (within the image); none if the
    /// mask is empty.
    fn of(mask: &[bool], width: usize, pad: usize) -> Option<Self> {
        let height = mask.len() / width.max(1);
        let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
        for (i, _) in mask.iter().enumerate().filter(|&(_, &m)| m) {
            let (u, v) = (i % width, i / width);
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u + 1), v0.min(v), v1.max(v + 1));
        }
        (u0 < u1).then(|| Self {
            u0: u0.saturating_sub(pad),
            u1: (u1 + pad).min(width),
            v0: v0.saturating_sub(pad),
            v1: (v1 + pad).min(height),
            image_width: width,
        })
    }

    fn width(&self) -> usize {
        self.u1 - self.u0
    }

    fn height(&self) -> usize {
        self.v1 - self.v0
    }

    /// The box's part of an image, row-major.
    fn cut<T: Copy>(&self, image: &[T]) -> Vec<T> {
        (self.v0..self.v1)
            .flat_map(|v| {
                let row = v * self.image_width;
                image[row + self.u0..row + self.u1].iter().copied()
            })
            .collect()
    }

    /// Every pixel of the box: (index in the image, index in the box).
    fn pixels(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (self.v0..self.v1).flat_map(move |v| {
            (self.u0..self.u1).map(move |u| {
                (
                    v * self.image_width + u,
                    (v - self.v0) * self.width() + (u - self.u0),
                )
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_top_label_is_the_highest_object_label() {
        assert_eq!(top_label(&[]), 0);
        assert_eq!(top_label(&[NONE, GROUND, NONE]), 0);
        assert_eq!(top_label(&[GROUND, 3, NONE, 7, 2, GROUND]), 7);
        assert_eq!(top_label(&[NONE - 1, NONE]), NONE - 1);
    }

    #[test]
    fn the_region_is_the_change_its_margin_and_every_object_it_reaches_whole() {
        // 12 × 6: object 1 in columns 0..3, object 2 in columns 8..12, ground between.
        let (w, h) = (12, 6);
        let labels: Vec<u32> = (0..w * h)
            .map(|i| match i % w {
                0..3 => 1,
                8.. => 2,
                _ => GROUND,
            })
            .collect();
        let mut changed = vec![false; w * h];
        changed[2 * w + 4] = true;
        // A margin of 1 reaches neither object: the change and the 3 × 3 around it.
        let region = grow(&labels, &changed, w, 1);
        assert_eq!(region.iter().filter(|&&r| r).count(), 9);
        assert!(region[w + 3] && region[3 * w + 5] && !region[2 * w + 2]);
        // A margin of 2 reaches object 1 (column 2 is 2 away), which comes whole; not 2.
        let region = grow(&labels, &changed, w, 2);
        assert!((0..h).all(|v| (0..3).all(|u| region[v * w + u])));
        assert!((0..h).all(|v| (8..12).all(|u| !region[v * w + u])));
        // Nothing changed: no region.
        assert!(!grow(&labels, &vec![false; w * h], w, 3).contains(&true));
    }

    #[test]
    fn a_box_cuts_and_walks_the_pixels_of_its_part_of_the_image() {
        let (w, h) = (6, 5);
        let mut mask = vec![false; w * h];
        mask[2 * w + 3] = true;
        let b = Bounds::of(&mask, w, 1).expect("a box");
        assert_eq!((b.u0, b.u1, b.v0, b.v1), (2, 5, 1, 4));
        let image: Vec<usize> = (0..w * h).collect();
        let cut = b.cut(&image);
        assert_eq!(cut.len(), 9);
        assert!(b.pixels().all(|(i, s)| cut[s] == i));
        // Padding stops at the image's edges.
        let corner = Bounds::of(&[true, false, false, false], 2, 5).expect("a box");
        assert_eq!((corner.u0, corner.u1, corner.v0, corner.v1), (0, 2, 0, 2));
        assert!(Bounds::of(&mask.iter().map(|_| false).collect::<Vec<_>>(), w, 1).is_none());
    }

    #[test]
    fn renumbering_closes_the_gaps_and_keeps_ground_and_no_data() {
        let labels = vec![GROUND, 4, NONE, 9, 4, 2];
        let s = renumbered(labels, vec![false; 6]);
        assert_eq!(s.labels, vec![GROUND, 2, NONE, 3, 2, 1]);
        assert_eq!(s.count, 3);
    }
}
