//! The world frame: camera-frame points moved into the world (z up, metres), with the pose a
//! frame carries or the configured one, or, in `auto`, with a pose found from the ground.
//!
//! **The `auto` convention.** The dominant support plane seen by the camera is the ground
//! z = 0, its normal (towards the camera) is +z; the origin is the point of the ground right
//! below the camera, so the camera sits at (0, 0, h); +y is the camera's viewing direction
//! (optical z) laid flat on the ground, or, when the camera looks within 1° of straight
//! down, the image's up direction (optical −y) laid flat; +x = y × z completes a
//! right-handed frame (to the right of the view).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use stiction_shared::Pose;

use super::plane::Plane;

/// `world_from_camera` as a rotation matrix and a translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
}

impl Transform {
    /// The transform of a pose (its quaternion normalised).
    pub fn from_pose(pose: &Pose) -> Self {
        let [x, y, z, w] = pose.rotation_xyzw;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        Self {
            rotation: q.to_rotation_matrix().into_inner(),
            translation: Vector3::from(pose.translation),
        }
    }

    /// As a pose.
    pub fn to_pose(&self) -> Pose {
        let q =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.rotation));
        Pose {
            translation: [self.translation.x, self.translation.y, self.translation.z],
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    /// `self · p`.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.rotation * Vector3::from(p) + self.translation;
        [q.x, q.y, q.z]
    }

    /// The direction `d` rotated (no translation).
    pub fn rotate(&self, d: [f64; 3]) -> [f64; 3] {
        let q = self.rotation * Vector3::from(d);
        [q.x, q.y, q.z]
    }

    /// Moves every point (NaN stays NaN) by this transform, in place.
    pub fn apply_all(&self, points: &mut [[f32; 3]]) {
        let r = self.rotation.map(|c| c as f32);
        let t = self.translation.map(|c| c as f32);
        for p in points.iter_mut() {
            let [x, y, z] = *p;
            *p = [
                r[(0, 0)] * x + r[(0, 1)] * y + r[(0, 2)] * z + t.x,
                r[(1, 0)] * x + r[(1, 1)] * y + r[(1, 2)] * z + t.y,
                r[(2, 0)] * x + r[(2, 1)] * y + r[(2, 2)] * z + t.z,
            ];
        }
    }
}

/// `world_from_camera` by the `auto` convention (module docs), from the ground plane found in
/// the camera frame (normal towards the camera).
pub fn auto_world_from_camera(ground_in_camera: &Plane) -> Transform {
    let up = Vector3::from(ground_in_camera.normal).normalize();
    // The camera centre is the camera frame's origin: its foot on the ground.
    let height = -ground_in_camera.offset; // n·0 − offset: the eye's signed distance
    let foot = -up * height;
    let flat = |d: Vector3<f64>| {
        let f = d - up * up.dot(&d);
        (f.norm() > (1f64).to_radians().sin()).then(|| f.normalize())
    };
    let y = flat(Vector3::z())
        .or_else(|| flat(-Vector3::y()))
        .unwrap_or_else(|| flat(Vector3::x()).expect("some axis is not along the normal"));
    let x = y.cross(&up);
    // Rows: the world axes in camera coordinates.
    let rotation = Matrix3::from_rows(&[x.transpose(), y.transpose(), up.transpose()]);
    Transform {
        rotation,
        translation: -(rotation * foot),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn a_pose_round_trips_and_moves_points() {
        let pose = Pose {
            translation: [0.1, -0.9, 1.4],
            rotation_xyzw: [-0.8, 0.1, -0.05, 0.59],
        };
        let t = Transform::from_pose(&pose);
        let back = Transform::from_pose(&t.to_pose());
        let p = [0.3, -0.2, 1.7];
        assert!(close(t.apply(p), back.apply(p), 1e-12));
        let mut pts = [[p[0] as f32, p[1] as f32, p[2] as f32], [f32::NAN; 3]];
        t.apply_all(&mut pts);
        let q = t.apply(p);
        assert!(close(pts[0].map(|c| c as f64), q, 1e-6));
        assert!(pts[1][0].is_nan());
    }

    #[test]
    fn auto_puts_the_ground_at_z_zero_below_the_camera_and_looks_along_y() {
        // A camera 1.5 m above the ground, tilted 40° down from horizontal: in its optical
        // frame the ground normal (towards the camera) is (0, -cos 40°, -sin 40°).
        let tilt = 40f64.to_radians();
        let n = [0.0, -tilt.cos(), -tilt.sin()];
        let ground = Plane {
            normal: n,
            offset: -1.5,
        };
        let t = auto_world_from_camera(&ground);
        // The camera centre is 1.5 m above the origin.
        assert!(close(t.apply([0.0; 3]), [0.0, 0.0, 1.5], 1e-12));
        // Any ground point lands on z = 0: take a point and project it onto the plane.
        let q = [0.3, 2.0, 1.0];
        let d = n[0] * q[0] + n[1] * q[1] + n[2] * q[2] - ground.offset;
        let p = [q[0] - n[0] * d, q[1] - n[1] * d, q[2] - n[2] * d];
        assert!(t.apply(p)[2].abs() < 1e-12);
        // The view direction points along +y and down; image right is +x.
        let forward = t.rotate([0.0, 0.0, 1.0]);
        assert!(forward[0].abs() < 1e-12 && forward[1] > 0.0 && forward[2] < 0.0);
        let right = t.rotate([1.0, 0.0, 0.0]);
        assert!(close(right, [1.0, 0.0, 0.0], 1e-12));
        // Straight down: the image's up becomes +y.
        let t = auto_world_from_camera(&Plane {
            normal: [0.0, 0.0, -1.0],
            offset: -2.0,
        });
        assert!(close(t.rotate([0.0, -1.0, 0.0]), [0.0, 1.0, 0.0], 1e-12));
        assert!(close(t.apply([0.0; 3]), [0.0, 0.0, 2.0], 1e-12));
    }
}
