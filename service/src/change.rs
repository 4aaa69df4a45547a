//! Change detection: which regions of a new depth frame differ from the depth the model was
//! built from, beyond the camera's noise.
//!
//! The image is cut into square tiles. A pixel differs when both it and the model have depth
//! there and they disagree by more than `sigmas` times the noise at that range (at least
//! `min_m`); a tile has changed when at least `tile_fraction` of its comparable pixels
//! differ, or when most of them moved one way by more than one σ (`shift_share`): a tile
//! is some 16 times less noisy than a pixel, so an object thinner than one pixel's noise is
//! seen to go. A frame with no changed tile only confirms the model.

use serde::Deserialize;

use crate::perception::NoiseModel;

/// `[model.change]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChangeParams {
    /// Tile side, pixels.
    pub tile_px: usize,
    /// A pixel differs beyond this many noise σ at its range...
    pub sigmas: f64,
    /// ... and at least this much, m.
    pub min_m: f64,
    /// A tile has changed when this share of its comparable pixels differ.
    pub tile_fraction: f64,
    /// Tiles with fewer comparable pixels than this are not judged.
    pub min_pixels: usize,
    /// A tile has also changed when the share of its comparable pixels farther than one σ
    /// minus the share nearer than one σ is at least this, either way: the whole tile moved.
    /// An object thinner than one pixel's noise, taken out or put down, changes few pixels
    /// beyond `sigmas` σ, but moves most of them one way (noise alone gives 0 ± 0.04 over a
    /// tile of 256 pixels, a shift of one σ 0.48, of two σ 0.84).
    pub shift_share: f64,
}

impl Default for ChangeParams {
    fn default() -> Self {
        Self {
            tile_px: 16,
            sigmas: 4.0,
            min_m: 0.01,
            tile_fraction: 0.25,
            min_pixels: 32,
            shift_share: 0.5,
        }
    }
}

impl ChangeParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(4..=256).contains(&self.tile_px) {
            return Err((
                "tile_px".into(),
                format!("must be between 4 and 256, got {}", self.tile_px),
            ));
        }
        for (key, v, lo, hi) in [
            ("sigmas", self.sigmas, 0.5, 100.0),
            ("min_m", self.min_m, 0.0, 1.0),
            ("tile_fraction", self.tile_fraction, 0.01, 1.0),
            ("shift_share", self.shift_share, 0.05, 1.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err((
                    key.into(),
                    format!("must be between {lo} and {hi}, got {v}"),
                ));
            }
        }
        if self.min_pixels == 0 || self.min_pixels > self.tile_px * self.tile_px {
            return Err((
                "min_pixels".into(),
                format!(
                    "must be between 1 and tile_px² ({}), got {}",
                    self.tile_px * self.tile_px,
                    self.min_pixels
                ),
            ));
        }
        Ok(())
    }
}

/// `[model.region]`: when a change is modelled by perceiving its region again, rather
/// than the whole frame ([`crate::perception::region`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegionParams {
    /// Whether a changed region is perceived again alone.
    pub enabled: bool,
    /// The pixels this close to a changed pixel are in the region, and so is every object
    /// they reach, whole.
    pub margin_px: usize,
    /// A region larger than this share of the image is perceived whole instead.
    pub max_share: f64,
}

impl Default for RegionParams {
    fn default() -> Self {
        Self {
            enabled: true,
            margin_px: 4,
            max_share: 0.5,
        }
    }
}

impl RegionParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        if self.margin_px > 64 {
            return Err((
                "margin_px".into(),
                format!("must be at most 64, got {}", self.margin_px),
            ));
        }
        if !(self.max_share.is_finite() && (0.0..=1.0).contains(&self.max_share)) {
            return Err((
                "max_share".into(),
                format!("must be a share between 0 and 1, got {}", self.max_share),
            ));
        }
        Ok(())
    }
}

/// What changed.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Change {
    /// Tiles judged.
    pub judged: usize,
    /// The changed tiles, as (column, row) of the tile grid.
    pub changed: Vec<(usize, usize)>,
    /// Of them, those that changed only by moving as a whole (`shift_share`; too few of
    /// their pixels differ beyond the noise).
    pub moved: Vec<(usize, usize)>,
}

impl Change {
    /// Whether nothing changed.
    pub fn none(&self) -> bool {
        self.changed.is_empty()
    }
}

/// A frame and the model's depth it is compared with ([`compare`], [`changed_pixels`]).
#[derive(Debug, Clone, Copy)]
pub struct Depths<'a> {
    /// The model's depth, m (NaN = none).
    pub model_m: &'a [f32],
    /// The frame, in raw units of `depth_scale_m` (0 = none).
    pub frame: &'a [u16],
    /// Metres per raw unit.
    pub depth_scale_m: f32,
    /// Both images' width, pixels.
    pub width: usize,
    /// The camera's focal length, pixels.
    pub fx: f64,
}

/// Compares the frame of `depths` with the model's depth, tile by tile.
pub fn compare(depths: &Depths, noise: &NoiseModel, params: &ChangeParams) -> Change {
    let &Depths {
        model_m,
        frame,
        depth_scale_m,
        width,
        fx,
    } = depths;
    let height = frame.len() / width.max(1);
    let t = params.tile_px;
    let (cols, rows) = (width.div_ceil(t), height.div_ceil(t));
    let mut differ = vec![0u32; cols * rows];
    let mut compared = vec![0u32; cols * rows];
    // Per tile, pixels farther than one σ minus pixels nearer than one σ.
    let mut shift = vec![0i32; cols * rows];
    // σ(z) = k z²: one constant per camera.
    let sigma = noise.sigma_m(1.0, fx) as f32;
    let Differs { k, min_m } = Differs::new(noise, fx, params);
    for v in 0..height {
        let row = v / t * cols;
        let line = v * width;
        let (frame_line, model_line) = (&frame[line..line + width], &model_m[line..line + width]);
        // One tile's width of the line at a time, counted locally.
        for (tc, (f, m)) in frame_line.chunks(t).zip(model_line.chunks(t)).enumerate() {
            let (mut n, mut d, mut up, mut down) = (0u32, 0u32, 0i32, 0i32);
            // Branch-free, so that the loop vectorises; NaN (no model depth) compares false.
            for (&raw, &z) in f.iter().zip(m) {
                let valid = (raw != 0) & (z > 0.0);
                let signed = raw as f32 * depth_scale_m - z;
                let z2 = z * z;
                n += u32::from(valid);
                d += u32::from(valid & (signed.abs() > (k * z2).max(min_m)));
                up += i32::from(valid & (signed > sigma * z2));
                down += i32::from(valid & (signed < -sigma * z2));
            }
            compared[row + tc] += n;
            differ[row + tc] += d;
            shift[row + tc] += up - down;
        }
    }
    let mut change = Change::default();
    for (tile, ((&n, &d), &shift)) in compared.iter().zip(&differ).zip(&shift).enumerate() {
        if (n as usize) < params.min_pixels {
            continue;
        }
        change.judged += 1;
        let at = (tile % cols, tile / cols);
        if d as f64 >= params.tile_fraction * n as f64 {
            change.changed.push(at);
        } else if shift.unsigned_abs() as f64 >= params.shift_share * n as f64 {
            change.moved.push(at);
            change.changed.push(at);
        }
    }
    change
}

/// The pixels (row-major) of `depths`' frame that differ from the model in `change`'s
/// changed tiles or the tiles next to them, as [`compare`] judges a pixel, or that have a depth in one
/// of them only, and every pixel of a tile that moved only as a whole: where the frame shows a
/// change, without the noise pixels that differ here and there far from it.
pub fn changed_pixels(
    depths: &Depths,
    noise: &NoiseModel,
    params: &ChangeParams,
    change: &Change,
) -> Vec<bool> {
    let &Depths {
        model_m,
        frame,
        depth_scale_m,
        width,
        fx,
    } = depths;
    let mut out = vec![false; frame.len()];
    let height = frame.len() / width.max(1);
    let t = params.tile_px;
    let differs = Differs::new(noise, fx, params);
    // The changed tiles and those around them, where a change's edge may differ in too few
    // pixels to change its tile.
    let (cols, rows) = (width.div_ceil(t), height.div_ceil(t));
    let mut near = vec![false; cols * rows];
    for &(tc, tr) in &change.changed {
        for r in tr.saturating_sub(1)..(tr + 2).min(rows) {
            for c in tc.saturating_sub(1)..(tc + 2).min(cols) {
                near[r * cols + c] = true;
            }
        }
    }
    let tiles = near
        .iter()
        .enumerate()
        .filter(|&(_, &n)| n)
        .map(|(k, _)| (k % cols, k / cols));
    for (tc, tr) in tiles {
        for v in tr * t..((tr + 1) * t).min(height) {
            for u in tc * t..((tc + 1) * t).min(width) {
                let i = v * width + u;
                let (raw, z) = (frame[i], model_m[i]);
                // A pixel that gained or lost its depth changed too (what an object hid
                // shows, or a new one shadows it).
                out[i] = match (raw != 0, z > 0.0) {
                    (true, true) => differs.at(raw as f32 * depth_scale_m, z),
                    (now, before) => now != before,
                };
            }
        }
    }
    // A tile that moved only as a whole changed in every pixel with a depth.
    for &(tc, tr) in &change.moved {
        for v in tr * t..((tr + 1) * t).min(height) {
            for u in tc * t..((tc + 1) * t).min(width) {
                let i = v * width + u;
                out[i] |= frame[i] != 0 || model_m[i] > 0.0;
            }
        }
    }
    out
}

/// Whether two depths differ beyond the noise, as [`compare`] judges a pixel.
pub(crate) struct Differs {
    /// σ(z) · sigmas = k z².
    k: f32,
    min_m: f32,
}

impl Differs {
    pub(crate) fn new(noise: &NoiseModel, fx: f64, change: &ChangeParams) -> Self {
        Self {
            k: (noise.sigma_m(1.0, fx) * change.sigmas) as f32,
            min_m: change.min_m as f32,
        }
    }

    pub(crate) fn at(&self, now: f32, model: f32) -> bool {
        (now - model).abs() > (self.k * model * model).max(self.min_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> (Vec<f32>, Vec<u16>) {
        let (w, h) = (64, 48);
        let model: Vec<f32> = (0..w * h).map(|i| 1.5 + 0.001 * (i % w) as f32).collect();
        let frame: Vec<u16> = model.iter().map(|z| (z * 1000.0).round() as u16).collect();
        (model, frame)
    }

    /// The fixture's images, 64 wide, 1 mm per raw unit, seen at fx = 400 px.
    fn depths<'a>(model_m: &'a [f32], frame: &'a [u16]) -> Depths<'a> {
        Depths {
            model_m,
            frame,
            depth_scale_m: 0.001,
            width: 64,
            fx: 400.0,
        }
    }

    /// [`compare`]'s tiles, counted pixel by pixel.
    fn counted_one_by_one(d: &Depths, noise: &NoiseModel, p: &ChangeParams) -> Change {
        let t = p.tile_px;
        let (cols, rows) = (d.width.div_ceil(t), (d.frame.len() / d.width).div_ceil(t));
        let sigma = noise.sigma_m(1.0, d.fx) as f32;
        let k = (noise.sigma_m(1.0, d.fx) * p.sigmas) as f32;
        let mut tiles = vec![(0u32, 0u32, 0i32); cols * rows];
        for (i, (&raw, &z)) in d.frame.iter().zip(d.model_m).enumerate() {
            if raw == 0 || z.is_nan() || z <= 0.0 {
                continue;
            }
            let tile = &mut tiles[(i / d.width) / t * cols + (i % d.width) / t];
            let signed = raw as f32 * d.depth_scale_m - z;
            tile.0 += 1;
            if signed.abs() > (k * (z * z)).max(p.min_m as f32) {
                tile.1 += 1;
            }
            if signed > sigma * (z * z) {
                tile.2 += 1;
            } else if signed < -sigma * (z * z) {
                tile.2 -= 1;
            }
        }
        let mut c = Change::default();
        for (i, &(n, d, shift)) in tiles.iter().enumerate() {
            if (n as usize) < p.min_pixels {
                continue;
            }
            c.judged += 1;
            if d as f64 >= p.tile_fraction * n as f64 {
                c.changed.push((i % cols, i / cols));
            } else if shift.unsigned_abs() as f64 >= p.shift_share * n as f64 {
                c.moved.push((i % cols, i / cols));
                c.changed.push((i % cols, i / cols));
            }
        }
        c
    }

    #[test]
    fn tiles_are_counted_as_pixel_by_pixel_for_any_tile_size() {
        let (model, frame) = fixture();
        // Holes in both images, noise of up to ±3 σ, and objects moved by 2 and 10 cm.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let noise = NoiseModel::default();
        let sigma = noise.sigma_m(1.5, 400.0);
        let model: Vec<f32> = model
            .iter()
            .map(|&z| if next() < 0.05 { f32::NAN } else { z })
            .collect();
        let frame: Vec<u16> = frame
            .iter()
            .enumerate()
            .map(|(i, &raw)| {
                let (u, v) = (i % 64, i / 64);
                let moved = match (u, v) {
                    (5..=20, 3..=17) => 0.1,
                    (33..=58, 25..=40) => -0.02,
                    _ => 0.0,
                };
                let z = raw as f64 / 1000.0 + moved + (next() * 6.0 - 3.0) * sigma;
                if next() < 0.08 {
                    0
                } else {
                    (z * 1000.0).round() as u16
                }
            })
            .collect();
        for tile_px in [4, 7, 8, 13, 16, 24, 64] {
            let p = ChangeParams {
                tile_px,
                min_pixels: (tile_px * tile_px / 8).max(1),
                ..Default::default()
            };
            let c = compare(&depths(&model, &frame), &noise, &p);
            let expected = counted_one_by_one(&depths(&model, &frame), &noise, &p);
            assert_eq!(c, expected, "tile {tile_px}");
            // Small tiles see the moved objects; one tile over the whole image may not.
            if tile_px <= 16 {
                assert!(!c.changed.is_empty(), "tile {tile_px}: {c:?}");
            }
        }
    }

    #[test]
    fn an_unchanged_frame_changes_no_tile_and_a_moved_object_its_own() {
        let (model, mut frame) = fixture();
        let p = ChangeParams::default();
        let noise = NoiseModel::default();
        let c = compare(&depths(&model, &frame), &noise, &p);
        assert!(c.none(), "{c:?}");
        assert_eq!(c.judged, 12);
        // Noise of 1 σ everywhere changes nothing.
        let sigma = noise.sigma_m(1.5, 400.0);
        for (i, v) in frame.iter_mut().enumerate() {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            *v = ((model[i] as f64 + s * sigma) * 1000.0).round() as u16;
        }
        assert!(compare(&depths(&model, &frame), &noise, &p).none());
        // An object 10 cm nearer in pixels 20..30 × 20..30: all inside tile (1, 1), 100 of
        // its 256 pixels.
        for v in 20..30 {
            for u in 20..30 {
                frame[v * 64 + u] = ((model[v * 64 + u] - 0.1) * 1000.0) as u16;
            }
        }
        let c = compare(&depths(&model, &frame), &noise, &p);
        assert_eq!(c.changed, vec![(1, 1)], "{c:?}");
        // Its pixels are the changed ones; the noise elsewhere is not.
        let changed = changed_pixels(&depths(&model, &frame), &noise, &p, &c);
        let expected: Vec<bool> = (0..64 * 48)
            .map(|i| (20..30).contains(&(i % 64)) && (20..30).contains(&(i / 64)))
            .collect();
        assert_eq!(changed, expected);
        // A thin object taken out of tile (2, 1): 2 cm farther, within the noise test of
        // any one pixel (4 σ is 3.6 cm here), but the whole tile moved.
        let mut thin = frame.clone();
        for v in 16..32 {
            for u in 32..48 {
                let s = if (u + v) % 2 == 0 { 1.0 } else { -1.0 };
                let z = model[v * 64 + u] as f64 + 0.02 + s * sigma;
                thin[v * 64 + u] = (z * 1000.0).round() as u16;
            }
        }
        let c = compare(&depths(&model, &thin), &noise, &p);
        assert_eq!(c.moved, vec![(2, 1)], "{c:?}");
        assert_eq!(c.changed, vec![(1, 1), (2, 1)], "{c:?}");
        let changed = changed_pixels(&depths(&model, &thin), &noise, &p, &c);
        assert!((16..32).all(|v| (32..48).all(|u| changed[v * 64 + u])));
        // Holes are neither change nor sameness.
        let holes = vec![0u16; frame.len()];
        let c = compare(&depths(&model, &holes), &noise, &p);
        assert_eq!((c.judged, c.none()), (0, true));
    }
}
