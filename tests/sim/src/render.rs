//! The simulated D435: depth images of a scene, ray-cast through every pixel, with the
//! camera's noise.
//!
//! Rays follow the librealsense convention: pixel (u, v) looks along
//! ((u − ppx)/fx, (v − ppy)/fy, 1) in the camera's optical frame (x right, y down, z forward),
//! and a depth pixel holds that ray's z, not its length. Intrinsics are pinhole (a D435's
//! depth stream reports Brown-Conrady with zero coefficients, which is the same thing).
//!
//! Rendering happens in two parts: [`render`] casts the rays once per scene (depth, labels,
//! and which pixels the second imager cannot see), and [`Noise::apply`] turns that into a
//! frame with independent noise as often as frames are wanted.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rand::Rng;
use rapier3d::prelude::*;
use stiction_shared::{Intrinsics, Pose};

use crate::physics::Scene;

/// The label of ground pixels.
pub const LABEL_GROUND: u16 = 0;
/// The label of pixels whose ray hits nothing.
pub const LABEL_NONE: u16 = u16::MAX;

/// A pinhole depth camera at a pose.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Camera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub ppx: f64,
    /// Principal point y, pixels.
    pub ppy: f64,
    /// Metres per depth unit.
    pub depth_unit_m: f64,
    /// The optical frame in the world (z up).
    #[serde(serialize_with = "pose_fields")]
    pub world_from_camera: Pose,
}

/// A pose as `{"translation": [..], "rotation_xyzw": [..]}`.
fn pose_fields<S: serde::Serializer>(pose: &Pose, s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeStruct;
    let mut st = s.serialize_struct("Pose", 2)?;
    st.serialize_field("translation", &pose.translation)?;
    st.serialize_field("rotation_xyzw", &pose.rotation_xyzw)?;
    st.end()
}

/// Where [`Camera::d435`] looks from and at, m: 1.4 m up and 0.9 m back from the drop patch.
pub const DEFAULT_EYE: [f64; 3] = [0.0, -0.9, 1.4];
/// See [`DEFAULT_EYE`].
pub const DEFAULT_TARGET: [f64; 3] = [0.0, 0.0, 0.1];

impl Camera {
    /// A D435 depth stream at 848×480 (fx = fy = 426, a 1 mm depth unit) at `world_from_camera`.
    pub fn d435(world_from_camera: Pose) -> Self {
        Self {
            width: 848,
            height: 480,
            fx: 426.0,
            fy: 426.0,
            ppx: 423.5,
            ppy: 239.5,
            depth_unit_m: 0.001,
            world_from_camera,
        }
    }

    /// These intrinsics as the wire contract carries them.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::pinhole(
            self.fx as f32,
            self.fy as f32,
            self.ppx as f32,
            self.ppy as f32,
        )
    }

    /// The optical-frame ray of pixel (u, v), z = 1.
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        [(u - self.ppx) / self.fx, (v - self.ppy) / self.fy, 1.0]
    }

    /// Checks that the camera can take a picture.
    pub fn check(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "image size {}x{} is empty",
                self.width, self.height
            ));
        }
        for (name, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("{name} = {value} must be finite and positive"));
            }
        }
        if !(self.ppx.is_finite() && self.ppy.is_finite()) {
            return Err("the principal point must be finite".into());
        }
        if !(self.depth_unit_m > 0.0 && self.depth_unit_m <= 1.0) {
            return Err(format!(
                "depth unit {} m must be in (0, 1]",
                self.depth_unit_m
            ));
        }
        if !self.world_from_camera.is_valid() {
            return Err("world_from_camera is not a rigid transform".into());
        }
        Ok(())
    }
}

/// The pose of a camera at `eye` looking at `target`, with the image's up as close to world
/// up (+z) as the view allows. Fails when the two points coincide or the view is vertical
/// (then "up" in the image is undefined; tilt it a little).
pub fn look_at(eye: [f64; 3], target: [f64; 3]) -> Result<Pose, String> {
    let forward = (Vector3::from(target) - Vector3::from(eye))
        .try_normalize(1e-9)
        .ok_or("eye and target coincide")?;
    // Optical x (right) = forward × world up; y (down) = forward × right.
    let right = forward
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .ok_or("the view is vertical: image up is undefined; tilt the camera a little")?;
    let down = forward.cross(&right);
    let q = UnitQuaternion::from_basis_unchecked(&[right, down, forward]);
    Ok(Pose {
        translation: eye,
        rotation_xyzw: [q.i, q.j, q.k, q.w],
    })
}

/// The unit quaternion `q` = `[x, y, z, w]` as nalgebra's.
fn unit_quaternion(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]))
}

/// Rotates `p` by the unit quaternion `q` = `[x, y, z, w]`.
pub fn rotate(q: [f64; 4], p: [f64; 3]) -> [f64; 3] {
    (unit_quaternion(q) * Vector3::from(p)).into()
}

/// `pose` applied to the point `p`.
pub fn transform(pose: &Pose, p: [f64; 3]) -> [f64; 3] {
    (Vector3::from(rotate(pose.rotation_xyzw, p)) + Vector3::from(pose.translation)).into()
}

/// One scene as the camera sees it, before noise.
#[derive(Debug, Clone)]
pub struct Clean {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Optical z of what each pixel sees, m; 0 where the ray hits nothing.
    pub depth_m: Vec<f64>,
    /// Object id (1-based) of each pixel, [`LABEL_GROUND`] or [`LABEL_NONE`].
    pub labels: Vec<u16>,
    /// Whether the second imager cannot see the point (stereo shadow).
    pub shadowed: Vec<bool>,
    /// |cos| of the angle between the ray and the surface normal (1 = head on).
    pub incidence: Vec<f32>,
}

/// Farthest a ray is cast, m.
pub const MAX_RANGE_M: f64 = 20.0;

/// Casts a ray through every pixel of `camera` into `scene` (on two threads); also casts,
/// for every hit, a ray from the second imager `baseline_m` to the camera's right, to find
/// the stereo shadow.
pub fn render(scene: &Scene, camera: &Camera, baseline_m: f64) -> Clean {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let pose = camera.world_from_camera;
    let origin = pose.translation;
    let second = transform(&pose, [baseline_m, 0.0, 0.0]);
    // Object ids start at 1, so the ground's 0 is LABEL_GROUND.
    let label_of = |c: ColliderHandle| -> u16 { scene.id_of(c) as u16 };
    let to_vec = |p: [f64; 3]| Vector::new(p[0] as Real, p[1] as Real, p[2] as Real);
    let pixel = |pipeline: &QueryPipeline, u: usize, v: usize| -> (f64, u16, bool, f32) {
        let d_cam = camera.ray(u as f64, v as f64);
        let d = rotate(pose.rotation_xyzw, d_cam);
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let dir = d.map(|c| c / len);
        let ray = Ray::new(to_vec(origin), to_vec(dir));
        let Some((collider, hit)) =
            pipeline.cast_ray_and_get_normal(&ray, MAX_RANGE_M as Real, true)
        else {
            return (0.0, LABEL_NONE, false, 0.0);
        };
        let t = hit.time_of_impact as f64;
        let n = hit.normal;
        let cos = (n.x as f64 * dir[0] + n.y as f64 * dir[1] + n.z as f64 * dir[2]).abs();
        // Optical z of the hit: its distance along the ray over the ray's length per unit z.
        let z = t / len;
        let point = [
            origin[0] + dir[0] * t,
            origin[1] + dir[1] * t,
            origin[2] + dir[2] * t,
        ];
        // The second imager sees the point if nothing lies between them (a little short of
        // the point, so its own surface does not count).
        let to_point = [
            point[0] - second[0],
            point[1] - second[1],
            point[2] - second[2],
        ];
        let dist = Vector3::from(to_point).norm();
        let shadowed = dist > 1e-6 && {
            let back = Ray::new(to_vec(second), to_vec(to_point.map(|c| c / dist)));
            pipeline
                .cast_ray(&back, (dist - 1e-3) as Real, true)
                .is_some()
        };
        (z, label_of(collider), shadowed, cos as f32)
    };
    let rows: Vec<Vec<(f64, u16, bool, f32)>> = std::thread::scope(|s| {
        let per = h.div_ceil(2).max(1);
        let handles: Vec<_> = (0..h)
            .step_by(per)
            .map(|start| {
                let pixel = &pixel;
                s.spawn(move || {
                    // The pipeline borrows a filter closure that is not Sync: one per thread.
                    let pipeline = scene.world.query_pipeline();
                    (start..(start + per).min(h))
                        .map(|v| (0..w).map(|u| pixel(&pipeline, u, v)).collect())
                        .collect::<Vec<Vec<_>>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a render thread"))
            .collect()
    });
    let mut clean = Clean {
        width: camera.width,
        height: camera.height,
        depth_m: Vec::with_capacity(w * h),
        labels: Vec::with_capacity(w * h),
        shadowed: Vec::with_capacity(w * h),
        incidence: Vec::with_capacity(w * h),
    };
    for (z, label, shadowed, cos) in rows.into_iter().flatten() {
        clean.depth_m.push(z);
        clean.labels.push(label);
        clean.shadowed.push(shadowed);
        clean.incidence.push(cos);
    }
    clean
}

/// The D435's error model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Subpixel disparity error of the stereo match (σ of z is z²·subpixel/(fx·baseline)).
    pub subpixel: f64,
    /// Distance between the two imagers, m.
    pub baseline_m: f64,
    /// Chance that a valid pixel drops out (reads 0).
    pub dropout: f64,
    /// Pixels seen at a grazing angle (|cos| of incidence below this) drop out.
    pub grazing_cos: f64,
    /// A depth step between 4-neighbours larger than this is an edge, m.
    pub edge_jump_m: f64,
    /// Chance that a pixel on an edge reads a depth between the two sides (a flying pixel).
    pub flying: f64,
    /// Whether pixels in the stereo shadow read 0.
    pub shadow: bool,
}

impl Noise {
    /// The D435 at its default preset, as this simulator models it.
    pub const D435: Noise = Noise {
        subpixel: 0.08,
        baseline_m: 0.05,
        dropout: 0.005,
        grazing_cos: 0.1,
        edge_jump_m: 0.03,
        flying: 0.5,
        shadow: true,
    };

    /// No noise at all: the depth is the geometry, quantised to the depth unit.
    pub const NONE: Noise = Noise {
        subpixel: 0.0,
        baseline_m: 0.05,
        dropout: 0.0,
        grazing_cos: 0.0,
        edge_jump_m: f64::INFINITY,
        flying: 0.0,
        shadow: false,
    };

    /// σ of the depth noise at depth `z_m`, m.
    pub fn sigma_m(&self, z_m: f64, fx: f64) -> f64 {
        z_m * z_m * self.subpixel / (fx * self.baseline_m)
    }

    /// A depth frame (in depth units of `camera`) of `clean` with independent noise from
    /// `rng`.
    pub fn apply(&self, clean: &Clean, camera: &Camera, rng: &mut impl Rng) -> Vec<u16> {
        let (w, h) = (clean.width as usize, clean.height as usize);
        let mut out = vec![0u16; w * h];
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let mut z = clean.depth_m[i];
                if z <= 0.0
                    || (self.shadow && clean.shadowed[i])
                    || (clean.incidence[i] as f64) < self.grazing_cos
                    || rng.random::<f64>() < self.dropout
                {
                    continue;
                }
                if self.flying > 0.0 {
                    // The farthest 4-neighbour across an edge, if any.
                    let neighbours = [
                        (u > 0).then(|| i - 1),
                        (u + 1 < w).then(|| i + 1),
                        (v > 0).then(|| i - w),
                        (v + 1 < h).then(|| i + w),
                    ];
                    let far = neighbours
                        .into_iter()
                        .flatten()
                        .map(|j| clean.depth_m[j])
                        .filter(|&zj| zj > 0.0 && (zj - z).abs() > self.edge_jump_m)
                        .max_by(|a, b| (a - z).abs().total_cmp(&(b - z).abs()));
                    if let Some(far) = far
                        && rng.random::<f64>() < self.flying
                    {
                        z += (far - z) * rng.random::<f64>();
                    }
                }
                if self.subpixel > 0.0 {
                    z += self.sigma_m(z, camera.fx) * gaussian(rng);
                }
                let units = (z / camera.depth_unit_m).round();
                if units >= 1.0 && units <= u16::MAX as f64 {
                    out[i] = units as u16;
                }
            }
        }
        out
    }
}

/// A standard normal sample (Box–Muller).
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Writes `width` × `height` pixels of `color` at `depth` bits (big-endian samples) as a PNG.
fn write_png(
    path: &std::path::Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> std::io::Result<()> {
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut encoder = png::Encoder::new(file, width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
    writer
        .write_image_data(data)
        .map_err(std::io::Error::other)?;
    writer.finish().map_err(std::io::Error::other)
}

/// Writes `labels` (`width` × `height`) as a 16-bit greyscale PNG.
pub fn write_labels(
    path: &std::path::Path,
    width: u32,
    height: u32,
    labels: &[u16],
) -> std::io::Result<()> {
    let bytes: Vec<u8> = labels.iter().flat_map(|l| l.to_be_bytes()).collect();
    let (color, depth) = (png::ColorType::Grayscale, png::BitDepth::Sixteen);
    write_png(path, width, height, color, depth, &bytes)
}

/// Reads a label PNG written by [`write_labels`]: (width, height, labels).
pub fn read_labels(path: &std::path::Path) -> std::io::Result<(u32, u32, Vec<u16>)> {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path)?));
    let mut reader = decoder.read_info().map_err(std::io::Error::other)?;
    let info = reader.info();
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(std::io::Error::other(format!(
            "{}: not a 16-bit greyscale label image",
            path.display()
        )));
    }
    let (w, h) = (info.width, info.height);
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let frame = reader.next_frame(&mut buf).map_err(std::io::Error::other)?;
    let labels = buf[..frame.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok((w, h, labels))
}

/// Writes a picture for people: the noisy depth frame `depth` (near is bright, no reading is
/// dark red) beside the labels (ground grey, each object its own colour).
pub fn write_preview(path: &std::path::Path, clean: &Clean, depth: &[u16]) -> std::io::Result<()> {
    let (w, h) = (clean.width as usize, clean.height as usize);
    let valid = || depth.iter().copied().filter(|&d| d > 0);
    let (near, far) = (
        valid().min().unwrap_or(0) as f64,
        valid().max().unwrap_or(1) as f64,
    );
    let mut rgb = vec![0u8; 2 * w * h * 3];
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let left = (v * 2 * w + u) * 3;
            let right = (v * 2 * w + w + u) * 3;
            let d = depth[i] as f64;
            let px = if d == 0.0 {
                [90, 0, 0]
            } else {
                let g = (255.0 * (1.0 - (d - near) / (far - near).max(1.0))) as u8;
                [g, g, g]
            };
            rgb[left..left + 3].copy_from_slice(&px);
            let px = match clean.labels[i] {
                LABEL_GROUND => [110, 110, 110],
                LABEL_NONE => [0, 0, 0],
                id => {
                    // A bright colour per id (golden-angle hues).
                    let hue = (id as f64 * 137.508) % 360.0;
                    hsv(hue, 0.75, 0.95)
                }
            };
            rgb[right..right + 3].copy_from_slice(&px);
        }
    }
    let (color, bits) = (png::ColorType::Rgb, png::BitDepth::Eight);
    write_png(path, 2 * clean.width, clean.height, color, bits, &rgb)
}

fn hsv(h: f64, s: f64, v: f64) -> [u8; 3] {
    let c = v * s;
    let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r, g, b].map(|k| ((k + m) * 255.0) as u8)
}
