//! The stiction wire contract.
//!
//! Every process of a stiction deployment — the camera driver, `stiction replay`, the daemon
//! `stictiond`, and the manipulation controller — compiles against this crate, so that
//! separately built binaries agree on the layout of what crosses shared memory.
//!
//! * [`frame`]: the zero-copy depth frame header ([`FrameHeader`]) and its checks.
//! * [`query`]: the request/response types of the daemon's query service.
//! * [`names`]: service names under a configurable prefix ([`ServiceNames`]).
//! * [`services`]: the one place where each iceoryx2 service and its QoS are defined.
//!
//! ```
//! use stiction_shared::{FrameHeader, Intrinsics, DistortionModel, Pose, PROTOCOL_VERSION};
//!
//! let intrinsics = Intrinsics::pinhole(421.0, 421.0, 424.0, 240.0);
//! let header = FrameHeader::new(7, 848, 480, 0.001, intrinsics, Some(Pose::IDENTITY));
//! assert_eq!(header.protocol_version, PROTOCOL_VERSION);
//! assert_eq!(header.check(848 * 480), Ok(()));
//! assert!(header.check(848 * 479).is_err());
//! assert_eq!(header.intrinsics.distortion(), Some(DistortionModel::None));
//! ```

pub mod frame;
pub mod names;
pub mod query;
pub mod services;
pub mod settings;

pub use frame::{DistortionModel, FrameDefect, FrameHeader, Intrinsics, Pose, monotonic_now_ns};
pub use names::{NameError, ServiceNames};
pub use query::{
    ErrorBody, ModelSummary, QueryKind, QueryRequest, ResponseHeader, ResponseStatus, StageLatency,
    StatusReport,
};
pub use settings::{CameraConfig, DaemonSection, PoseSetting};

/// The version of the wire protocol: the layout of [`FrameHeader`], [`QueryRequest`] and
/// [`ResponseHeader`], and the encoding of response bodies.
///
/// Both ends check it: the daemon rejects frames and requests of another version, and the
/// client rejects responses of another version, each with an error naming both versions.
/// Bump it on any change to the types in this crate.
pub const PROTOCOL_VERSION: u32 = 7;
