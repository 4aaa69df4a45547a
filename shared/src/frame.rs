//! The depth frame as it crosses shared memory.
//!
//! A frame is an iceoryx2 sample whose payload is the `[u16]` depth image (row-major,
//! `width × height` elements, z16 units; 0 = no data) and whose user header is a
//! [`FrameHeader`]. Publishers write the pixels straight into the loaned sample; the daemon
//! reads them in place. Nothing here allocates.

use iceoryx2::prelude::ZeroCopySend;

use crate::PROTOCOL_VERSION;

/// A lens distortion model, numbered exactly as librealsense's `rs2_distortion`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum DistortionModel {
    /// Rectilinear images, no distortion (`RS2_DISTORTION_NONE`).
    None = 0,
    /// Brown-Conrady with tangential terms applied to the radially distorted point
    /// (`RS2_DISTORTION_MODIFIED_BROWN_CONRADY`).
    ModifiedBrownConrady = 1,
    /// Inverse Brown-Conrady: undistortion coefficients (`RS2_DISTORTION_INVERSE_BROWN_CONRADY`).
    InverseBrownConrady = 2,
    /// F-Theta fish-eye (`RS2_DISTORTION_FTHETA`).
    FTheta = 3,
    /// Standard Brown-Conrady (`RS2_DISTORTION_BROWN_CONRADY`).
    BrownConrady = 4,
    /// Kannala-Brandt with four coefficients (`RS2_DISTORTION_KANNALA_BRANDT4`).
    KannalaBrandt4 = 5,
}

impl DistortionModel {
    /// All models, in `rs2_distortion` order.
    pub const ALL: [DistortionModel; 6] = [
        Self::None,
        Self::ModifiedBrownConrady,
        Self::InverseBrownConrady,
        Self::FTheta,
        Self::BrownConrady,
        Self::KannalaBrandt4,
    ];

    /// The model with this `rs2_distortion` number.
    pub fn from_rs2(value: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|m| *m as u32 == value)
    }

    /// The name librealsense gives the model (`rs2_distortion_to_string`), as written in
    /// recordings.
    pub fn rs2_name(self) -> &'static str {
        match self {
            Self::None => "None",
            Self::ModifiedBrownConrady => "Modified Brown Conrady",
            Self::InverseBrownConrady => "Inverse Brown Conrady",
            Self::FTheta => "Ftheta",
            Self::BrownConrady => "Brown Conrady",
            Self::KannalaBrandt4 => "Kannala Brandt4",
        }
    }

    /// The model with this librealsense name (case-insensitive).
    pub fn from_rs2_name(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.rs2_name().eq_ignore_ascii_case(name.trim()))
    }
}

/// Camera intrinsics, field for field librealsense's `rs2_intrinsics` (without the image size,
/// which the [`FrameHeader`] carries).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stiction::Intrinsics")]
#[repr(C)]
pub struct Intrinsics {
    /// Focal length along x, in pixels.
    pub fx: f32,
    /// Focal length along y, in pixels.
    pub fy: f32,
    /// Principal point x, in pixels from the left edge.
    pub ppx: f32,
    /// Principal point y, in pixels from the top edge.
    pub ppy: f32,
    /// The `rs2_distortion` number of the model; see [`Intrinsics::distortion`].
    pub model: u32,
    /// The five distortion coefficients, in librealsense's order.
    pub coeffs: [f32; 5],
}

impl Intrinsics {
    /// Distortion-free intrinsics.
    pub fn pinhole(fx: f32, fy: f32, ppx: f32, ppy: f32) -> Self {
        Self {
            fx,
            fy,
            ppx,
            ppy,
            model: DistortionModel::None as u32,
            coeffs: [0.0; 5],
        }
    }

    /// The distortion model, or `None` when [`Intrinsics::model`] is not an `rs2_distortion`.
    pub fn distortion(&self) -> Option<DistortionModel> {
        DistortionModel::from_rs2(self.model)
    }
}

/// A rigid transform: `world_from_camera * point_in_camera = point_in_world`.
///
/// The camera frame is librealsense's optical frame (x right, y down, z forward); the world
/// frame is z up, metres (REP-103).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stiction::Pose")]
#[repr(C)]
pub struct Pose {
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation as a unit quaternion, `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };

    /// How far the quaternion's norm may be from 1 for the pose to count as a rotation.
    ///
    /// Poses typed by hand with six decimals are unit to about 1e-6; 1e-4 accepts those and
    /// rejects anything that is not meant to be a rotation.
    pub const UNIT_TOLERANCE: f64 = 1e-4;

    /// Parses `"tx ty tz qx qy qz qw"` (metres, unit quaternion), separated by spaces or commas.
    pub fn parse(text: &str) -> Result<Pose, String> {
        let values: Vec<f64> = text
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.parse::<f64>()
                    .map_err(|_| format!("'{s}' is not a number"))
            })
            .collect::<Result<_, _>>()?;
        let [tx, ty, tz, qx, qy, qz, qw] = values[..] else {
            return Err(format!(
                "expected 7 numbers \"tx ty tz qx qy qz qw\", got {}",
                values.len()
            ));
        };
        let pose = Pose {
            translation: [tx, ty, tz],
            rotation_xyzw: [qx, qy, qz, qw],
        };
        if !pose.is_valid() {
            return Err(format!(
                "the quaternion ({qx}, {qy}, {qz}, {qw}) is not a unit quaternion (norm {:.6})",
                pose.rotation_norm()
            ));
        }
        Ok(pose)
    }

    /// The norm of the rotation quaternion.
    pub fn rotation_norm(&self) -> f64 {
        self.rotation_xyzw.iter().map(|q| q * q).sum::<f64>().sqrt()
    }

    /// Whether every value is finite and the quaternion is unit within [`Pose::UNIT_TOLERANCE`].
    pub fn is_valid(&self) -> bool {
        self.translation.iter().all(|t| t.is_finite())
            && self.rotation_xyzw.iter().all(|q| q.is_finite())
            && (self.rotation_norm() - 1.0).abs() <= Self::UNIT_TOLERANCE
    }
}

/// The user header of every depth frame sample.
///
/// Every field is a plain number (no `bool`, no enum) so that no byte pattern another process
/// writes into shared memory can be undefined behaviour here; [`FrameHeader::check`] decides
/// what is valid.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stiction::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// [`PROTOCOL_VERSION`] of the publisher.
    pub protocol_version: u32,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// 1 when [`FrameHeader::world_from_camera`] is known, 0 when the daemon must use its
    /// configured or estimated pose.
    pub pose_known: u32,
    /// Frame sequence number; strictly increasing per publisher.
    pub sequence: u64,
    /// When the camera captured the frame, nanoseconds in the camera's (or recording's) clock.
    pub capture_time_ns: u64,
    /// When the frame was published, `CLOCK_MONOTONIC` nanoseconds ([`monotonic_now_ns`]):
    /// comparable across the processes of one machine.
    pub publish_time_ns: u64,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// The depth sensor's intrinsics.
    pub intrinsics: Intrinsics,
    /// Where the camera is, when [`FrameHeader::pose_known`] is 1.
    pub world_from_camera: Pose,
}

/// Why a frame is not acceptable. The daemon counts rejected frames by this reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, thiserror::Error)]
pub enum FrameDefect {
    /// The publisher speaks another protocol version.
    #[error("protocol version {found} (this build speaks {PROTOCOL_VERSION})")]
    ProtocolVersion {
        /// The version in the frame.
        found: u32,
    },
    /// The payload does not hold exactly `width × height` pixels.
    #[error("payload of {found} pixels, but {width}x{height} needs {expected}")]
    PayloadSize {
        /// Pixels in the payload.
        found: usize,
        /// `width × height`.
        expected: usize,
        /// Header width.
        width: u32,
        /// Header height.
        height: u32,
    },
    /// A focal length or principal point is not finite and positive, a coefficient is not
    /// finite, or the distortion model is unknown.
    #[error("intrinsics are not finite and positive, or the distortion model is unknown")]
    Intrinsics,
    /// The depth scale is outside (0, 1] metres per unit.
    #[error("depth scale outside (0, 1] m per unit")]
    DepthScale,
    /// The pose is flagged known but is not finite or its quaternion is not unit.
    #[error("world_from_camera is not finite or its quaternion is not unit")]
    Pose,
    /// The sequence number did not increase.
    #[error("sequence {found} does not follow {previous}")]
    Sequence {
        /// The sequence in the frame.
        found: u64,
        /// The last accepted sequence.
        previous: u64,
    },
}

impl FrameDefect {
    /// Every reason, in the order status reports them.
    pub const REASONS: [&'static str; 6] = [
        "protocol_version",
        "payload_size",
        "intrinsics",
        "depth_scale",
        "pose",
        "sequence",
    ];

    /// The short name of the reason, one of [`FrameDefect::REASONS`].
    pub fn reason(&self) -> &'static str {
        Self::REASONS[self.index()]
    }

    /// The position of the reason in [`FrameDefect::REASONS`].
    pub fn index(&self) -> usize {
        match self {
            Self::ProtocolVersion { .. } => 0,
            Self::PayloadSize { .. } => 1,
            Self::Intrinsics => 2,
            Self::DepthScale => 3,
            Self::Pose => 4,
            Self::Sequence { .. } => 5,
        }
    }
}

impl Default for FrameHeader {
    /// An empty 0×0 frame of this protocol version (iceoryx2 initialises loaned samples'
    /// headers with it; it never passes [`FrameHeader::check`]).
    fn default() -> Self {
        Self::new(0, 0, 0, 0.0, Intrinsics::pinhole(0.0, 0.0, 0.0, 0.0), None)
    }
}

impl FrameHeader {
    /// A header for a frame published now, of this publisher's protocol version.
    pub fn new(
        sequence: u64,
        width: u32,
        height: u32,
        depth_scale_m: f32,
        intrinsics: Intrinsics,
        world_from_camera: Option<Pose>,
    ) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            width,
            height,
            pose_known: u32::from(world_from_camera.is_some()),
            sequence,
            capture_time_ns: 0,
            publish_time_ns: 0,
            depth_scale_m,
            intrinsics,
            world_from_camera: world_from_camera.unwrap_or(Pose::IDENTITY),
        }
    }

    /// Number of pixels the payload must have.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The pose, when one is known.
    pub fn pose(&self) -> Option<Pose> {
        (self.pose_known != 0).then_some(self.world_from_camera)
    }

    /// Checks everything about a frame that needs no history: version, payload size against
    /// `width × height`, intrinsics, depth scale and pose. (Sequence order needs the previous
    /// frame; the daemon checks it.)
    pub fn check(&self, payload_len: usize) -> Result<(), FrameDefect> {
        if self.protocol_version != PROTOCOL_VERSION {
            return Err(FrameDefect::ProtocolVersion {
                found: self.protocol_version,
            });
        }
        let expected = self.pixel_count();
        if payload_len != expected || expected == 0 {
            return Err(FrameDefect::PayloadSize {
                found: payload_len,
                expected,
                width: self.width,
                height: self.height,
            });
        }
        let i = &self.intrinsics;
        let positive = |v: f32| v.is_finite() && v > 0.0;
        let finite_positive =
            positive(i.fx) && positive(i.fy) && positive(i.ppx) && positive(i.ppy);
        if !finite_positive || i.coeffs.iter().any(|c| !c.is_finite()) || i.distortion().is_none() {
            return Err(FrameDefect::Intrinsics);
        }
        if !(self.depth_scale_m.is_finite()
            && self.depth_scale_m > 0.0
            && self.depth_scale_m <= 1.0)
        {
            return Err(FrameDefect::DepthScale);
        }
        if self.pose_known != 0 && !self.world_from_camera.is_valid() {
            return Err(FrameDefect::Pose);
        }
        Ok(())
    }
}

/// `CLOCK_MONOTONIC` now, in nanoseconds: the clock of [`FrameHeader::publish_time_ns`].
///
/// Linux's monotonic clock is one clock for the whole machine, so publish and receive times
/// taken in different processes can be subtracted.
pub fn monotonic_now_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    // tv_sec and tv_nsec of CLOCK_MONOTONIC are never negative.
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> FrameHeader {
        FrameHeader::new(
            1,
            4,
            3,
            0.001,
            Intrinsics::pinhole(2.0, 2.0, 2.0, 1.5),
            Some(Pose::IDENTITY),
        )
    }

    #[test]
    fn a_good_header_passes() {
        assert_eq!(good().check(12), Ok(()));
    }

    #[test]
    fn each_defect_is_named() {
        let mut h = good();
        h.protocol_version = 99;
        assert_eq!(h.check(12), Err(FrameDefect::ProtocolVersion { found: 99 }));

        assert!(matches!(
            good().check(11),
            Err(FrameDefect::PayloadSize {
                found: 11,
                expected: 12,
                ..
            })
        ));

        let mut h = good();
        h.intrinsics.fx = f32::NAN;
        assert_eq!(h.check(12), Err(FrameDefect::Intrinsics));
        let mut h = good();
        h.intrinsics.ppy = -1.0;
        assert_eq!(h.check(12), Err(FrameDefect::Intrinsics));
        let mut h = good();
        h.intrinsics.model = 17;
        assert_eq!(h.check(12), Err(FrameDefect::Intrinsics));

        for scale in [0.0, -0.001, 1.5, f32::INFINITY] {
            let mut h = good();
            h.depth_scale_m = scale;
            assert_eq!(h.check(12), Err(FrameDefect::DepthScale), "scale {scale}");
        }
        let mut h = good();
        h.depth_scale_m = 1.0;
        assert_eq!(h.check(12), Ok(()));

        let mut h = good();
        h.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 2.0];
        assert_eq!(h.check(12), Err(FrameDefect::Pose));
        // An unknown pose is not checked.
        h.pose_known = 0;
        assert_eq!(h.check(12), Ok(()));
    }

    #[test]
    fn poses_parse_and_reject_non_unit_quaternions() {
        let p = Pose::parse("0 0 1.6 1 0 0 0").unwrap();
        assert_eq!(p.translation, [0.0, 0.0, 1.6]);
        assert_eq!(p.rotation_xyzw, [1.0, 0.0, 0.0, 0.0]);
        assert!(Pose::parse("0,0,1.6, 0.7071068,0,0,0.7071068").is_ok());
        assert!(Pose::parse("0 0 1.6 1 0 0 1").unwrap_err().contains("unit"));
        assert!(
            Pose::parse("0 0 1.6 1 0 0")
                .unwrap_err()
                .contains("7 numbers")
        );
        assert!(Pose::parse("0 0 x 1 0 0 0").unwrap_err().contains("'x'"));
    }

    #[test]
    fn distortion_names_round_trip() {
        for m in DistortionModel::ALL {
            assert_eq!(DistortionModel::from_rs2_name(m.rs2_name()), Some(m));
            assert_eq!(DistortionModel::from_rs2(m as u32), Some(m));
        }
        assert_eq!(DistortionModel::from_rs2(6), None);
    }
}
