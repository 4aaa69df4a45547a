//! A removal seen without perception. When a new frame differs from the model's depth only
//! where one object of the model was, and there only by being farther from the camera (what
//! was there is gone, and what it hid shows), the new scene is the model without that
//! object. The daemon then builds that model at once, from the old one's objects minus this
//! one: no segmentation, only the mechanics of the objects whose neighbourhood changed. The
//! frames that follow refine it with full perception, as after any quick model
//! ([`crate::model`]).
//!
//! A pixel differs as in [`crate::change`]: both depths present, apart by more than its
//! noise allows. Anything else, a pixel that came nearer (an object moved or fell there), a
//! change spread over several objects, or too little of the object changed, is left to
//! perception.

use serde::Deserialize;

use crate::change::{ChangeParams, Depths, Differs};
use crate::perception::NoiseModel;
use crate::perception::objects::Object;
use crate::perception::segment::{for_runs, is_object, top_label};

/// `[model.removal]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RemovalParams {
    /// Whether a removal is modelled without perception.
    pub enabled: bool,
    /// At least this share of the differing pixels lies on the object (or within
    /// `margin_px` of it)...
    pub within: f64,
    /// ...at most this share of them came nearer...
    pub nearer: f64,
    /// ...at least this share of the object's pixels differ...
    pub gone: f64,
    /// ...by a mean of at least this share of its height farther (what it stood on shows,
    /// rather than the object sunk a little).
    pub deeper: f64,
    /// Pixels this close to the object count as on it (its edge blurs in the depth).
    pub margin_px: usize,
}

impl Default for RemovalParams {
    fn default() -> Self {
        Self {
            enabled: true,
            within: 0.9,
            nearer: 0.05,
            gone: 0.5,
            deeper: 0.5,
            margin_px: 3,
        }
    }
}

impl RemovalParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        for (key, v) in [
            ("within", self.within),
            ("nearer", self.nearer),
            ("gone", self.gone),
            ("deeper", self.deeper),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err((
                    key.into(),
                    format!("must be a share between 0 and 1, got {v}"),
                ));
            }
        }
        if self.margin_px > 32 {
            return Err((
                "margin_px".into(),
                format!("must be at most 32, got {}", self.margin_px),
            ));
        }
        Ok(())
    }
}

/// How a frame differs from the model ([`differences`]).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Differences {
    /// The pixels that differ (row-major indices).
    pub pixels: Vec<usize>,
    /// Of them, those that came nearer.
    pub nearer: usize,
    /// The objects at least `gone` of whose pixels differ (an object perception split in
    /// segments is several), by label.
    pub gone: Vec<u32>,
    /// The differing pixels on them...
    pub on: usize,
    /// ...and those within the margin of them.
    pub beside: usize,
}

impl Differences {
    /// How many pixels differ.
    pub fn total(&self) -> usize {
        self.pixels.len()
    }

    /// The depth a model edited by a removal compares the next frames with: `frame`'s
    /// (raw units of `depth_scale_m`) where it differs from `model_m`, the model's elsewhere.
    pub fn depth_after(&self, model_m: &[f32], frame: &[u16], depth_scale_m: f32) -> Vec<f32> {
        let mut depth = model_m.to_vec();
        for &i in &self.pixels {
            depth[i] = frame[i] as f32 * depth_scale_m;
        }
        depth
    }

    /// The objects taken out, if that is all they show (never when `params` disable it).
    pub fn removal(&self, params: &RemovalParams) -> Option<Vec<u32>> {
        let total = self.total();
        let ok = params.enabled
            && total > 0
            && !self.gone.is_empty()
            && self.nearer as f64 <= params.nearer * total as f64
            && (self.on + self.beside) as f64 >= params.within * total as f64;
        ok.then(|| self.gone.clone())
    }
}

/// How the frame of `depths` differs from the model's depth: [`Differences::removal`]
/// gives the objects taken out, if that is all it shows (usually one; an object perception
/// split in segments is several). `labels` are the model's objects' pixels and `objects` its
/// objects.
pub fn differences(
    depths: &Depths,
    labels: &[u32],
    objects: &[Object],
    noise: &NoiseModel,
    change: &ChangeParams,
    params: &RemovalParams,
) -> Differences {
    let (model_m, frame, width) = (depths.model_m, depths.frame, depths.width);
    if width == 0 || labels.len() != frame.len() || model_m.len() != frame.len() {
        return Differences::default();
    }
    let height = frame.len() / width;
    let differs = Differs::new(noise, depths.fx, change);
    let n = top_label(labels) as usize + 1;
    // Per label: its pixels with a depth in both, those of them that differ, and by how
    // much farther they are in all.
    let (mut seen, mut differ) = (vec![0usize; n], vec![0usize; n]);
    let mut farther = vec![0.0f64; n];
    // Differing pixels on no object, to be put on one within the margin.
    let mut stray = Vec::new();
    let (mut pixels, mut nearer) = (Vec::new(), 0usize);
    // This pass took 2.1 ms at 848×480 (the updates bench), now 1.1: an object's pixels
    // with a depth in both are counted along each run of its label (as [`for_runs`] says;
    // adding each pixel into its label's count made each wait for the one before), and the
    // tests have no short cuts (a frame's holes and its noise about the threshold made
    // their branches unpredictable).
    for_runs(labels, |l, run| {
        seen[l as usize] += run.filter(|&i| has_depth(frame[i], model_m[i])).count();
    });
    // 64 pixels at a time: which of them differ, as the bits of a word (a loop without
    // branches), then those few one by one, in order.
    let scale = depths.depth_scale_m;
    let chunks = frame
        .chunks(64)
        .zip(model_m.chunks(64))
        .zip(labels.chunks(64));
    for (c, ((raws, zs), ls)) in chunks.enumerate() {
        let mut mask = 0u64;
        for (k, (&raw, &z)) in raws.iter().zip(zs).enumerate() {
            let here = has_depth(raw, z) & differs.at(raw as f32 * scale, z);
            mask |= u64::from(here) << k;
        }
        while mask != 0 {
            let k = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let (i, z, l) = (64 * c + k, zs[k], ls[k]);
            let now = raws[k] as f32 * scale;
            pixels.push(i);
            nearer += usize::from(now < z);
            if is_object(l) {
                differ[l as usize] += 1;
                farther[l as usize] += (now - z) as f64;
            } else {
                stray.push(i);
            }
        }
    }
    let thickness = |l: usize| {
        objects
            .iter()
            .find(|o| o.label as usize == l)
            .map_or(f64::INFINITY, |o| o.box_size[2])
    };
    let gone: Vec<u32> = (0..n)
        .filter(|&l| {
            differ[l] > 0
                && differ[l] as f64 >= params.gone * seen[l] as f64
                && farther[l] / differ[l] as f64 >= params.deeper * thickness(l)
        })
        .map(|l| l as u32)
        .collect();
    let is_gone = |l: u32| is_object(l) && (l as usize) < n && gone.binary_search(&l).is_ok();
    let on = gone.iter().map(|&l| differ[l as usize]).sum();
    let m = params.margin_px as isize;
    let near_gone = |i: usize| {
        let (x, y) = ((i % width) as isize, (i / width) as isize);
        (-m..=m).any(|dy| {
            (-m..=m).any(|dx| {
                let (u, v) = (x + dx, y + dy);
                (0..width as isize).contains(&u)
                    && (0..height as isize).contains(&v)
                    && is_gone(labels[v as usize * width + u as usize])
            })
        })
    };
    let beside = if gone.is_empty() {
        0
    } else {
        stray.iter().filter(|&&i| near_gone(i)).count()
    };
    Differences {
        pixels,
        nearer,
        gone,
        on,
        beside,
    }
}

/// Whether a pixel has a depth in the frame (`raw`, 0: none) and in the model (`z`, NaN or
/// 0: none), tested without short cuts.
fn has_depth(raw: u16, z: f32) -> bool {
    (raw != 0) & (z > 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::segment::GROUND;

    /// A 40 × 30 model at 1.6 m: object 1 in columns 5..15, object 2 in columns 20..30,
    /// rows 10..20, both 0.2 m nearer; the rest ground.
    fn model() -> (Vec<f32>, Vec<u32>) {
        let (w, h) = (40, 30);
        let mut depth = vec![1.6f32; w * h];
        let mut labels = vec![GROUND; w * h];
        for y in 10..20 {
            for x in (5..15).chain(20..30) {
                depth[y * w + x] = 1.4;
                labels[y * w + x] = if x < 15 { 1 } else { 2 };
            }
        }
        (depth, labels)
    }

    fn raw(depth: &[f32]) -> Vec<u16> {
        depth.iter().map(|z| (z * 1000.0).round() as u16).collect()
    }

    /// The fixture's two objects, 0.2 m tall (only their label and height matter here).
    fn objects() -> Vec<Object> {
        use crate::perception::objects::Shape;
        (1..=2)
            .map(|label| Object {
                label,
                pixels: 100,
                centroid: [0.0; 3],
                axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                box_centre: [0.0; 3],
                box_axes: [[1.0, 0.0], [0.0, 1.0]],
                box_size: [0.1, 0.1, 0.2],
                lowest_m: 0.0,
                top_normal: [0.0, 0.0, 1.0],
                roundness: 0.0,
                shape: Shape::Cuboid,
                volume_m3: 0.002,
                centre_of_mass: [0.0; 3],
                mass_kg: [1.0; 3],
                hidden: 0.0,
                seen_m2: 0.01,
                grown: 0.0,
                footprint: Vec::new(),
            })
            .collect()
    }

    /// The fixture's images, 40 wide, 1 mm per raw unit, seen at fx = 400 px.
    fn depths<'a>(model_m: &'a [f32], frame: &'a [u16]) -> Depths<'a> {
        Depths {
            model_m,
            frame,
            depth_scale_m: 0.001,
            width: 40,
            fx: 400.0,
        }
    }

    fn judge(depth: &[f32], labels: &[u32], frame: &[u16]) -> Differences {
        differences(
            &depths(depth, frame),
            labels,
            &objects(),
            &NoiseModel::default(),
            &ChangeParams::default(),
            &RemovalParams::default(),
        )
    }

    fn find(depth: &[f32], labels: &[u32], frame: &[u16]) -> Option<Vec<u32>> {
        judge(depth, labels, frame).removal(&RemovalParams::default())
    }

    #[test]
    fn the_differing_pixels_are_those_a_pixel_by_pixel_test_finds() {
        // Object 2 gone, holes in the frame and in the model's depth, and differing ground
        // pixels beside object 2 and far from it: over 1200 pixels, 18¾ words of 64.
        let (mut depth, labels) = model();
        let mut frame = depth.clone();
        for y in 10..20 {
            for x in 20..30 {
                frame[y * 40 + x] = 1.6;
            }
        }
        for (i, z) in frame.iter_mut().enumerate() {
            match i % 23 {
                0 => *z = 0.0,
                5 if i % 3 == 0 => *z -= 0.05,
                _ => {}
            }
        }
        for i in (0..depth.len()).step_by(31) {
            depth[i] = if i % 2 == 0 { f32::NAN } else { 0.0 };
        }
        for y in 12..18 {
            frame[y * 40 + 31] = 1.7;
        }
        let frame = raw(&frame);
        let judged = judge(&depth, &labels, &frame);
        let differs = Differs::new(&NoiseModel::default(), 400.0, &ChangeParams::default());
        let mut pixels = Vec::new();
        for (i, (&r, &z)) in frame.iter().zip(&depth).enumerate() {
            if r != 0 && z > 0.0 && differs.at(r as f32 * 0.001, z) {
                pixels.push(i);
            }
        }
        let now = |i: usize| frame[i] as f32 * 0.001;
        let nearer = pixels.iter().filter(|&&i| now(i) < depth[i]).count();
        let on = pixels.iter().filter(|&&i| labels[i] == 2).count();
        assert!(
            pixels.len() > 100 && nearer > 5,
            "{} {nearer}",
            pixels.len()
        );
        assert_eq!(judged.pixels, pixels);
        assert_eq!((judged.nearer, judged.on), (nearer, on));
        assert_eq!(judged.gone, vec![2]);
    }

    #[test]
    fn an_object_taken_out_is_found_and_anything_else_is_left_to_perception() {
        let (depth, labels) = model();
        // Nothing changed: no removal.
        assert_eq!(find(&depth, &labels, &raw(&depth)), None);
        // Object 2 gone: the ground shows where it was.
        let mut gone = depth.clone();
        for y in 10..20 {
            for x in 20..30 {
                gone[y * 40 + x] = 1.6;
            }
        }
        assert_eq!(find(&depth, &labels, &raw(&gone)), Some(vec![2]));
        // The next frames are compared with the ground there, the model elsewhere.
        let after = judge(&depth, &labels, &raw(&gone)).depth_after(&depth, &raw(&gone), 0.001);
        assert_eq!((after[15 * 40 + 25], after[15 * 40 + 10]), (1.6, 1.4));
        // The model's depth blurred its edge a pixel into the ground, which now shows
        // farther: still object 2.
        let mut blurred = depth.clone();
        for y in 10..20 {
            blurred[y * 40 + 30] = 1.55;
        }
        assert_eq!(find(&blurred, &labels, &raw(&gone)), Some(vec![2]));
        // Object 2 gone and object 1 moved up by 5 cm: something came nearer.
        let mut moved = gone.clone();
        for y in 10..20 {
            for x in 5..15 {
                moved[y * 40 + x] = 1.35;
            }
        }
        assert_eq!(find(&depth, &labels, &raw(&moved)), None);
        // Object 2 gone and object 1 sunk by 5 cm: the change is on two objects.
        let mut sunk = gone.clone();
        for y in 10..20 {
            for x in 5..15 {
                sunk[y * 40 + x] = 1.45;
            }
        }
        assert_eq!(find(&depth, &labels, &raw(&sunk)), None);
        // Both objects taken out at once (or one object perception split in two): both.
        let mut both = gone.clone();
        for y in 10..20 {
            for x in 5..15 {
                both[y * 40 + x] = 1.6;
            }
        }
        assert_eq!(find(&depth, &labels, &raw(&both)), Some(vec![1, 2]));
        // A corner of object 2 farther (a chip off it): too little of it changed.
        let mut chipped = depth.clone();
        for y in 10..13 {
            for x in 20..23 {
                chipped[y * 40 + x] = 1.6;
            }
        }
        assert_eq!(find(&depth, &labels, &raw(&chipped)), None);
        // Disabled: never.
        let off = RemovalParams {
            enabled: false,
            ..Default::default()
        };
        let r = differences(
            &depths(&depth, &raw(&gone)),
            &labels,
            &objects(),
            &NoiseModel::default(),
            &ChangeParams::default(),
            &off,
        );
        assert_eq!(r.removal(&off), None);
    }
}
