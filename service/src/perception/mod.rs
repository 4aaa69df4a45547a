//! Perception: from a depth frame to objects with mass and contacts, as a sequence of plain
//! stages over plain data, each with its parameters in one `…Params` struct of the config.
//!
//! Built so far:
//! * [`deproject`]: pixels to points, exactly as librealsense does it, every distortion model.
//! * [`world`]: the camera frame to the world frame, from a known pose or found from the
//!   ground (`auto`).
//! * [`fuse`]: temporal fusion of frames of a still scene.
//! * [`plane`]: the support plane.
//!
//! Not built yet (issue 4): cropping, normals, segmentation, per-object
//! fits, contacts.

use serde::Deserialize;

pub mod deproject;
pub mod fuse;
pub mod plane;
pub mod world;

/// The depth camera's noise, which sets the tolerances of every stage (`[perception.noise]`).
///
/// A stereo camera's depth error grows with the square of the range:
/// σ(z) = z² · subpixel / (fx · baseline). The defaults are a D435's.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseModel {
    /// Subpixel disparity error of the stereo match.
    pub subpixel: f64,
    /// Distance between the stereo imagers, m.
    pub baseline_m: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            subpixel: 0.08,
            baseline_m: 0.05,
        }
    }
}

impl NoiseModel {
    /// σ of the depth at range `z_m` for a camera of focal length `fx` pixels, m.
    pub fn sigma_m(&self, z_m: f64, fx: f64) -> f64 {
        z_m * z_m * self.subpixel / (fx * self.baseline_m)
    }
}
