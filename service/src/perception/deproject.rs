//! Deprojection: depth pixels to 3-D points in the camera's optical frame, exactly as
//! librealsense's `rs2_deproject_pixel_to_point` computes them, for every `rs2_distortion`
//! model.
//!
//! The distortion only depends on the pixel, not on the depth, so [`RayTable`] computes each
//! pixel's normalised ray (x, y, 1) once per set of intrinsics with librealsense's own f32
//! arithmetic, and a point is then `depth · (x, y, 1)`: the same single multiplication
//! librealsense ends with, so the results agree to the last bit of f32 rounding.
//!
//! ```
//! use stiction_service::perception::deproject::{RayTable, deproject_pixel};
//! use stiction_shared::Intrinsics;
//!
//! let k = Intrinsics::pinhole(420.0, 420.0, 424.0, 240.0);
//! let p = deproject_pixel(&k, [424.0, 240.0], 1.5);
//! assert_eq!(p, [0.0, 0.0, 1.5]);
//! let table = RayTable::new(&k, 848, 480).unwrap();
//! assert_eq!(table.point(424, 240, 1.5), p);
//! // A daemon keeps the table while frames keep these intrinsics.
//! assert!(table.matches(&k, 848, 480) && !table.matches(&k, 1280, 720));
//! ```

use stiction_shared::{DistortionModel, Intrinsics};

/// One pixel deprojected at `depth_m`, as `rs2_deproject_pixel_to_point` does it.
///
/// Modified Brown-Conrady is a forward model that librealsense cannot invert: its
/// `rs2_deproject_pixel_to_point` asserts in debug builds and, in the release builds that
/// ship, applies no correction. This does what the shipped library does: treats it as
/// pinhole. An `rs2_distortion` number this crate does not know is treated the same way
/// (the frame header check rejects such frames before they get here).
pub fn deproject_pixel(k: &Intrinsics, pixel: [f32; 2], depth_m: f32) -> [f32; 3] {
    let [x, y] = normalised_ray(k, pixel);
    [depth_m * x, depth_m * y, depth_m]
}

/// The (x, y) of the ray (x, y, 1) through `pixel`, librealsense's arithmetic step for step.
fn normalised_ray(k: &Intrinsics, pixel: [f32; 2]) -> [f32; 2] {
    let c = k.coeffs;
    let mut x = (pixel[0] - k.ppx) / k.fx;
    let mut y = (pixel[1] - k.ppy) / k.fy;
    let (xo, yo) = (x, y);
    match k.distortion() {
        Some(DistortionModel::InverseBrownConrady) => {
            // librealsense iterates 10 times ("determined empirically").
            for _ in 0..10 {
                let r2 = x * x + y * y;
                let icdist = 1.0f32 / (1.0f32 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2);
                let xq = x / icdist;
                let yq = y / icdist;
                let delta_x = 2.0 * c[2] * xq * yq + c[3] * (r2 + 2.0 * xq * xq);
                let delta_y = 2.0 * c[3] * xq * yq + c[2] * (r2 + 2.0 * yq * yq);
                x = (xo - delta_x) * icdist;
                y = (yo - delta_y) * icdist;
            }
        }
        Some(DistortionModel::BrownConrady) => {
            for _ in 0..10 {
                let r2 = x * x + y * y;
                let icdist = 1.0f32 / (1.0f32 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2);
                let delta_x = 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
                let delta_y = 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
                x = (xo - delta_x) * icdist;
                y = (yo - delta_y) * icdist;
            }
        }
        Some(DistortionModel::KannalaBrandt4) => {
            let mut rd = (x * x + y * y).sqrt();
            if rd < f32::EPSILON {
                rd = f32::EPSILON;
            }
            let mut theta = rd;
            let mut theta2 = rd * rd;
            for _ in 0..4 {
                let f = theta
                    * (1.0 + theta2 * (c[0] + theta2 * (c[1] + theta2 * (c[2] + theta2 * c[3]))))
                    - rd;
                if f.abs() < f32::EPSILON {
                    break;
                }
                let df = 1.0
                    + theta2
                        * (3.0 * c[0]
                            + theta2 * (5.0 * c[1] + theta2 * (7.0 * c[2] + 9.0 * theta2 * c[3])));
                theta -= f / df;
                theta2 = theta * theta;
            }
            // C's tan() is the double one: the float is promoted, the result rounded back.
            let r = (theta as f64).tan() as f32;
            x *= r / rd;
            y *= r / rd;
        }
        Some(DistortionModel::FTheta) => {
            let mut rd = (x * x + y * y).sqrt();
            if rd < f32::EPSILON {
                rd = f32::EPSILON;
            }
            // As in C: the float products promoted to double for tan/atan, rounded at the end.
            let r =
                (((c[0] * rd) as f64).tan() / (2.0 * ((c[0] / 2.0) as f64).tan()).atan()) as f32;
            x *= r / rd;
            y *= r / rd;
        }
        Some(DistortionModel::None | DistortionModel::ModifiedBrownConrady) | None => {}
    }
    [x, y]
}

/// Why no ray table can be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RayTableError {
    /// The image is empty or too large.
    #[error("image size {0}x{1} is empty or larger than 16384x16384")]
    Size(u32, u32),
    /// The intrinsics are not usable.
    #[error("intrinsics fx {fx}, fy {fy}, ppx {ppx}, ppy {ppy} are not finite and positive")]
    Intrinsics {
        /// Focal length x.
        fx: f32,
        /// Focal length y.
        fy: f32,
        /// Principal point x.
        ppx: f32,
        /// Principal point y.
        ppy: f32,
    },
}

/// Every pixel's normalised ray for one camera: deprojection is then one multiply per
/// coordinate.
#[derive(Debug, Clone, PartialEq)]
pub struct RayTable {
    intrinsics: Intrinsics,
    width: u32,
    height: u32,
    /// (x, y) per pixel, row-major.
    rays: Vec<[f32; 2]>,
}

impl RayTable {
    /// The table of a `width` × `height` image with intrinsics `k`.
    pub fn new(k: &Intrinsics, width: u32, height: u32) -> Result<Self, RayTableError> {
        if width == 0 || height == 0 || width > 16384 || height > 16384 {
            return Err(RayTableError::Size(width, height));
        }
        let finite = [k.fx, k.fy, k.ppx, k.ppy].iter().all(|v| v.is_finite());
        if !finite || k.fx <= 0.0 || k.fy <= 0.0 {
            return Err(RayTableError::Intrinsics {
                fx: k.fx,
                fy: k.fy,
                ppx: k.ppx,
                ppy: k.ppy,
            });
        }
        let mut rays = Vec::with_capacity(width as usize * height as usize);
        for v in 0..height {
            for u in 0..width {
                rays.push(normalised_ray(k, [u as f32, v as f32]));
            }
        }
        Ok(Self {
            intrinsics: *k,
            width,
            height,
            rays,
        })
    }

    /// Whether this table is the one for these intrinsics and size.
    pub fn matches(&self, k: &Intrinsics, width: u32, height: u32) -> bool {
        self.width == width && self.height == height && self.intrinsics == *k
    }

    /// Pixel (u, v) deprojected at `depth_m`.
    pub fn point(&self, u: u32, v: u32, depth_m: f32) -> [f32; 3] {
        let [x, y] = self.rays[(v * self.width + u) as usize];
        [depth_m * x, depth_m * y, depth_m]
    }

    /// Every pixel of `depth` (z16 units of `depth_scale_m`) deprojected into `out`: NaN
    /// where the depth is 0 (no data).
    pub fn deproject(&self, depth: &[u16], depth_scale_m: f32, out: &mut Vec<[f32; 3]>) {
        out.clear();
        out.extend(depth.iter().zip(&self.rays).map(|(&d, &[x, y])| {
            if d == 0 {
                [f32::NAN; 3]
            } else {
                // librealsense: depth in metres = units × scale, then depth · (x, y, 1).
                let z = d as f32 * depth_scale_m;
                [z * x, z * y, z]
            }
        }));
    }

    /// Every pixel of `depth_m` (metres, NaN = no data, e.g. a fused or smoothed image)
    /// deprojected into `out`.
    pub fn deproject_m(&self, depth_m: &[f32], out: &mut Vec<[f32; 3]>) {
        out.clear();
        out.extend(
            depth_m
                .iter()
                .zip(&self.rays)
                .map(|(&z, &[x, y])| [z * x, z * y, z]),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(model: DistortionModel, coeffs: [f32; 5]) -> Intrinsics {
        Intrinsics {
            model: model as u32,
            coeffs,
            ..Intrinsics::pinhole(640.0, 635.0, 321.5, 238.25)
        }
    }

    /// librealsense's forward model for Brown-Conrady (rs2_project_point_to_pixel): the
    /// deprojection must invert it.
    fn project_brown(k: &Intrinsics, p: [f32; 3]) -> [f32; 2] {
        let c = k.coeffs;
        let (x, y) = (p[0] / p[2], p[1] / p[2]);
        let r2 = x * x + y * y;
        let f = 1.0 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2;
        let xf = x * f;
        let yf = y * f;
        let dx = xf + 2.0 * c[2] * x * y + c[3] * (r2 + 2.0 * x * x);
        let dy = yf + 2.0 * c[3] * x * y + c[2] * (r2 + 2.0 * y * y);
        [dx * k.fx + k.ppx, dy * k.fy + k.ppy]
    }

    #[test]
    fn pinhole_deprojection_is_the_pinhole_formula() {
        let k = with(DistortionModel::None, [0.0; 5]);
        let p = deproject_pixel(&k, [100.0, 400.0], 2.0);
        assert_eq!(p[2], 2.0);
        assert!((p[0] - 2.0 * (100.0 - 321.5) / 640.0).abs() < 1e-6);
        assert!((p[1] - 2.0 * (400.0 - 238.25) / 635.0).abs() < 1e-6);
    }

    #[test]
    fn brown_conrady_deprojection_inverts_librealsense_projection() {
        let k = with(
            DistortionModel::BrownConrady,
            [0.08, -0.12, 0.001, -0.0015, 0.02],
        );
        for p in [[0.3f32, -0.2, 1.0], [-0.4, 0.25, 1.2], [0.01, 0.02, 0.8]] {
            let px = project_brown(&k, p);
            let q = deproject_pixel(&k, px, p[2]);
            for i in 0..3 {
                assert!((q[i] - p[i]).abs() < 2e-5, "{p:?} -> {px:?} -> {q:?}");
            }
        }
    }

    #[test]
    fn the_table_gives_what_the_function_gives_for_every_model() {
        let coeffs = [0.1, -0.05, 0.002, 0.001, 0.01];
        for model in DistortionModel::ALL {
            let k = with(model, coeffs);
            let table = RayTable::new(&k, 64, 48).unwrap();
            let depth: Vec<u16> = (0..64 * 48).map(|i| (i % 7) as u16 * 300).collect();
            let mut cloud = Vec::new();
            table.deproject(&depth, 0.001, &mut cloud);
            for (i, (&d, p)) in depth.iter().zip(&cloud).enumerate() {
                let (u, v) = ((i % 64) as f32, (i / 64) as f32);
                if d == 0 {
                    assert!(p.iter().all(|c| c.is_nan()));
                } else {
                    let q = deproject_pixel(&k, [u, v], d as f32 * 0.001);
                    assert_eq!(*p, q, "{model:?} pixel {i}");
                }
            }
        }
    }

    #[test]
    fn unusable_intrinsics_are_refused() {
        let k = Intrinsics::pinhole(0.0, 1.0, 1.0, 1.0);
        assert!(matches!(
            RayTable::new(&k, 10, 10),
            Err(RayTableError::Intrinsics { .. })
        ));
        let k = Intrinsics::pinhole(1.0, 1.0, 1.0, 1.0);
        assert_eq!(RayTable::new(&k, 0, 10), Err(RayTableError::Size(0, 10)));
    }
}
