//! The daemon's query service: request, response header and response bodies.
//!
//! A request is a fixed-size [`QueryRequest`]. A response is a `[u8]` slice whose user header
//! is a [`ResponseHeader`] (status, model version, frame sequence) and whose bytes are the
//! body, encoded with `postcard`: the body type of the request's [`QueryKind`] when the status
//! is [`ResponseStatus::Ok`], an [`ErrorBody`] otherwise. Bodies vary in size (a pile has any
//! number of objects), which a fixed `#[repr(C)]` type could only cap.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::PROTOCOL_VERSION;

/// What a request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum QueryKind {
    /// Daemon health and counters; body [`StatusReport`].
    Status = 1,
    /// The best extraction under the configured or given limits.
    Best = 2,
    /// Every object of the model.
    Objects = 3,
    /// One object by id, with its manifold samples and contacts.
    Object = 4,
    /// Report an extraction of an object: success, and optionally the wrench at the wrist.
    Extracted = 5,
    /// Answer once the model version exceeds [`QueryRequest::min_version`].
    WaitForVersion = 6,
}

impl QueryKind {
    /// All kinds.
    pub const ALL: [QueryKind; 6] = [
        Self::Status,
        Self::Best,
        Self::Objects,
        Self::Object,
        Self::Extracted,
        Self::WaitForVersion,
    ];

    /// The kind with this number.
    pub fn from_u32(value: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u32 == value)
    }
}

/// A request to the daemon. Plain numbers only: the daemon decides what is valid.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stiction::QueryRequest")]
#[repr(C)]
pub struct QueryRequest {
    /// [`PROTOCOL_VERSION`] of the client.
    pub protocol_version: u32,
    /// A [`QueryKind`] number.
    pub kind: u32,
    /// The object, for [`QueryKind::Object`] and [`QueryKind::Extracted`].
    pub object_id: u64,
    /// For [`QueryKind::WaitForVersion`]: answer once the model version exceeds this.
    pub min_version: u64,
    /// For [`QueryKind::WaitForVersion`]: give up after this long.
    pub timeout_ms: u32,
    /// Bit flags, [`QueryRequest::FLAG_LIMITS`] and the others.
    pub flags: u32,
    /// End-effector force limit, when [`QueryRequest::FLAG_LIMITS`] is set.
    pub max_force_n: f64,
    /// End-effector torque limit, when [`QueryRequest::FLAG_LIMITS`] is set.
    pub max_torque_nm: f64,
    /// Wrench measured at the wrist `[fx, fy, fz, tx, ty, tz]` (N, N·m, world frame), when
    /// [`QueryRequest::FLAG_WRENCH`] is set.
    pub wrench: [f64; 6],
    /// The peak force the gripper applied as the object came free `[fx, fy, fz]` (N, world
    /// frame), when [`QueryRequest::FLAG_BREAKAWAY`] is set.
    pub breakaway: [f64; 3],
}

impl QueryRequest {
    /// [`QueryRequest::max_force_n`] and [`QueryRequest::max_torque_nm`] replace the configured
    /// limits.
    pub const FLAG_LIMITS: u32 = 1;
    /// The reported extraction failed.
    pub const FLAG_FAILED: u32 = 1 << 1;
    /// [`QueryRequest::wrench`] holds a measured wrench.
    pub const FLAG_WRENCH: u32 = 1 << 2;
    /// [`QueryRequest::breakaway`] holds a measured breakaway force.
    pub const FLAG_BREAKAWAY: u32 = 1 << 3;

    /// A request of this kind with no options.
    pub fn new(kind: QueryKind) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            kind: kind as u32,
            object_id: 0,
            min_version: 0,
            timeout_ms: 0,
            flags: 0,
            max_force_n: 0.0,
            max_torque_nm: 0.0,
            wrench: [0.0; 6],
            breakaway: [0.0; 3],
        }
    }

    /// The kind, when [`QueryRequest::kind`] names one.
    pub fn query_kind(&self) -> Option<QueryKind> {
        QueryKind::from_u32(self.kind)
    }
}

/// How the daemon answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ResponseStatus {
    /// The body is the kind's answer.
    Ok = 0,
    /// The request was malformed (unknown kind, bad limits); see the [`ErrorBody`].
    BadRequest = 1,
    /// The client speaks another protocol version.
    VersionMismatch = 2,
    /// No object has that id.
    UnknownId = 3,
    /// The daemon has no model yet.
    NoModel = 4,
    /// The model is older than the configured staleness limit.
    StaleModel = 5,
    /// This daemon does not answer this kind of query yet.
    NotImplemented = 6,
    /// The daemon failed to answer; see the [`ErrorBody`].
    Internal = 7,
}

impl ResponseStatus {
    /// The status with this number.
    pub fn from_u32(value: u32) -> Option<Self> {
        use ResponseStatus::*;
        [
            Ok,
            BadRequest,
            VersionMismatch,
            UnknownId,
            NoModel,
            StaleModel,
            NotImplemented,
            Internal,
        ]
        .into_iter()
        .find(|s| *s as u32 == value)
    }
}

/// The user header of every response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("stiction::ResponseHeader")]
#[repr(C)]
pub struct ResponseHeader {
    /// [`PROTOCOL_VERSION`] of the daemon.
    pub protocol_version: u32,
    /// The [`QueryKind`] number of the request answered.
    pub kind: u32,
    /// A [`ResponseStatus`] number.
    pub status: u32,
    /// Zero.
    pub reserved: u32,
    /// The version of the model the answer was computed from (0: no model yet).
    pub model_version: u64,
    /// The sequence of the frame that model came from (0: none).
    pub frame_sequence: u64,
}

impl Default for ResponseHeader {
    fn default() -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            kind: 0,
            status: ResponseStatus::Internal as u32,
            reserved: 0,
            model_version: 0,
            frame_sequence: 0,
        }
    }
}

/// The body of a response whose status is not [`ResponseStatus::Ok`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// What went wrong, for a person.
    pub message: String,
    /// For [`ResponseStatus::StaleModel`]: the model's age.
    pub age_ms: Option<u64>,
}

/// Latency summary of one processing stage, over the most recent frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageLatency {
    /// The stage (`publish_to_receive`, `validate`, …).
    pub stage: String,
    /// Samples in the summary window.
    pub count: u64,
    /// Median, microseconds.
    pub p50_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// Maximum, microseconds.
    pub max_us: f64,
}

/// The most recent accepted frame, as the daemon saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LastFrame {
    /// Its sequence number.
    pub sequence: u64,
    /// Milliseconds since the daemon received it.
    pub age_ms: u64,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Metres per depth unit.
    pub depth_scale_m: f32,
    /// Capture time in the camera's clock, nanoseconds.
    pub capture_time_ns: u64,
    /// CRC-32 (IEEE) of the depth payload's little-endian bytes, read in shared memory; lets
    /// a publisher check that the daemon saw exactly the pixels it sent. `None` when the
    /// daemon's `frames.payload_digest` is off.
    pub payload_crc32: Option<u32>,
    /// The frame's intrinsics `[fx, fy, ppx, ppy]`.
    pub intrinsics: [f32; 4],
    /// The `rs2_distortion` number and the five coefficients.
    pub distortion: (u32, [f32; 5]),
}

/// The answer to [`QueryKind::Status`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReport {
    /// The daemon's crate version.
    pub daemon_version: String,
    /// The daemon's [`PROTOCOL_VERSION`].
    pub protocol_version: u32,
    /// The service prefix it serves.
    pub prefix: String,
    /// The daemon's process id.
    pub pid: u32,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Frames received (accepted, rejected or dropped).
    pub frames_received: u64,
    /// Frames accepted and processed.
    pub frames_accepted: u64,
    /// Frames skipped because newer ones were waiting (latest wins): superseded in the
    /// daemon's hands, or overwritten in its queue (gaps in a publisher's numbering).
    pub frames_dropped: u64,
    /// Frames rejected, by reason, in [`crate::FrameDefect::REASONS`] order.
    pub frames_rejected: Vec<(String, u64)>,
    /// Accepted frames the model's worker took; the others came while it was busy
    /// building a model, and only their intake counted.
    pub frames_modelled: u64,
    /// Of those, the frames that showed the model's pile unchanged: they confirmed the
    /// model, or refined one of fewer frames.
    pub frames_unchanged: u64,
    /// The most recent accepted frame.
    pub last_frame: Option<LastFrame>,
    /// Whether at least one frame publisher is connected.
    pub publisher_connected: bool,
    /// Whether no frame arrived within the configured stall timeout while a publisher is
    /// connected.
    pub camera_stalled: bool,
    /// Per-stage latency summaries.
    pub latency: Vec<StageLatency>,
    /// Queries answered.
    pub queries_answered: u64,
    /// Requests rejected as malformed (unknown kind, wrong version, bad values).
    pub bad_requests: u64,
    /// The current model version (0: no model yet).
    pub model_version: u64,
    /// Frames fused into the current model (fewer than `model.fuse_frames` right after a
    /// change, until frames of the same scene refine it).
    pub model_frames: u32,
    /// The scale on the density prior the models are built with, from measured masses.
    pub density_scale: f64,
    /// The scale on the friction coefficient the models are built with, from measured
    /// breakaway forces.
    pub friction_scale: f64,
    /// Observations behind the two scales: of mass, of breakaway.
    pub observations: [u64; 2],
    /// Models built without perception, from frames that showed objects of the model taken
    /// out and nothing else (`[model.removal]`).
    pub removals_modelled: u64,
    /// Models built by perceiving only the region of the image that changed, the rest of
    /// the model standing (`[model.region]`).
    pub regions_modelled: u64,
}

impl StatusReport {
    /// The count of frames rejected for this reason (one of [`crate::FrameDefect::REASONS`]).
    pub fn rejected(&self, reason: &str) -> u64 {
        self.frames_rejected
            .iter()
            .find(|(r, _)| r == reason)
            .map_or(0, |(_, n)| *n)
    }

    /// All rejected frames.
    pub fn rejected_total(&self) -> u64 {
        self.frames_rejected.iter().map(|(_, n)| n).sum()
    }
}

/// One contact of an object, as [`QueryKind::Object`] and [`QueryKind::Objects`] report it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContactReport {
    /// The other object's id, or `None` for the ground.
    pub with: Option<u64>,
    /// `support` (it holds this object up), `load` (it rests on this one) or `side`.
    pub kind: String,
    /// The patch's points, world frame, m.
    pub points: Vec<[f64; 3]>,
    /// Unit normal into this object, world frame.
    pub normal: [f64; 3],
}

/// An object's least extraction effort.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EffortReport {
    /// `pile` or `paper`.
    pub model: String,
    /// The least effort over all directions at the lowest, expected and highest mass, N
    /// (`None`: held beyond the cap).
    pub newtons: [Option<f64>; 3],
    /// Where the least effort at the expected mass points, world frame (unit).
    pub direction: [f64; 3],
    /// Wrist torque at the high-mass effort, N·m.
    pub torque_nm: f64,
    /// The pile as perceived cannot stand: an estimate only.
    pub relaxed: bool,
    /// Too little of the object is seen to trust its size and what rests on it (see
    /// [`ObjectReport::hidden`], [`ObjectReport::seen_m2`]): an estimate only, never feasible.
    pub partly_seen: bool,
    /// Neighbours (ids) that could not stand as perceived and were assumed held in place
    /// by something unseen; the effort is computed against them held (an assumption: as
    /// perceived, with them free, the pile could not stand), and ranks after those of
    /// objects with none.
    pub held: Vec<u64>,
    /// Its least effort is below `mechanics.min_effort_share` of its own weight: as
    /// perceived it stands on a knife edge, likely a perception error; it ranks after the
    /// objects that do not.
    pub marginal: bool,
    /// The model version whose mechanics these are: the snapshot's own, or an earlier
    /// one's, taken over because nothing near the object has changed since.
    pub assessed_in: u64,
}

/// One object of the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectReport {
    /// Its id: stable from model to model, never reused.
    pub id: u64,
    /// `cuboid` or `cylinder`.
    pub shape: String,
    /// Centre of mass, world frame, m.
    pub centre_of_mass: [f64; 3],
    /// Extent along its major and minor horizontal axes and its height, m.
    pub extent: [f64; 3],
    /// Its major horizontal axis (unit, world frame).
    pub major_axis: [f64; 3],
    /// Volume, m³.
    pub volume_m3: f64,
    /// Mass: lowest, expected, highest, kg.
    pub mass_kg: [f64; 3],
    /// The share of its outline where it goes out of view (under something nearer the
    /// camera that is not known to rest on it, or off the image), 0 to 1.
    pub hidden: f64,
    /// The area of its top seen from above, m².
    pub seen_m2: f64,
    /// Its extraction effort (`None`: could not be computed, see `effort_error`).
    pub effort: Option<EffortReport>,
    /// Why there is no effort.
    pub effort_error: Option<String>,
    /// Whether the configured end effector can pull it out.
    pub feasible: bool,
    /// What it touches.
    pub contacts: Vec<ContactReport>,
    /// The manifold: the effort along each sampled direction, N (only in answers to
    /// [`QueryKind::Object`]).
    pub manifold: Vec<([f64; 3], Option<f64>)>,
}

/// The best extraction, the answer to [`QueryKind::Best`] (`None`: nothing feasible).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BestReport {
    /// The object.
    pub object: u64,
    /// Pull this way (unit, world frame).
    pub direction: [f64; 3],
    /// Expected effort, N.
    pub newtons: f64,
    /// Effort at the highest mass, N.
    pub max_newtons: f64,
    /// Wrist torque, N·m.
    pub torque_nm: f64,
    /// The limits it was chosen under: force, N, and torque, N·m.
    pub limits: [f64; 2],
    /// Margin to the force limit at the highest mass, N.
    pub force_margin_n: f64,
    /// Objects considered.
    pub candidates: u32,
}

/// The answer to [`QueryKind::Extracted`]: the journal entry written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtractionReport {
    /// Its number in the journal.
    pub entry: u64,
    /// The object.
    pub object: u64,
    /// Whether it came out.
    pub succeeded: bool,
    /// The model it was reported against.
    pub model_version: u64,
    /// The mass the model gave it: lowest, expected, highest, kg.
    pub predicted_mass_kg: [f64; 3],
    /// The mass the measured wrench implies (‖force‖ / g, held still), kg.
    pub measured_mass_kg: Option<f64>,
    /// Whether the measured mass lies inside the predicted interval.
    pub inside_interval: Option<bool>,
    /// What the measurements changed in the priors of the models to come.
    pub refinement: Refinement,
}

/// How an extraction's measurements refine the priors: the density prior's scale (from the
/// measured mass) and the friction coefficient's (from the breakaway force). Each scale is
/// the posterior of every observation so far, starting from 1 (the config's prior).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Refinement {
    /// The density scale this extraction observed: measured mass over the mass the
    /// unscaled density prior gives the perceived volume.
    pub density_observed: Option<f64>,
    /// The density scale before and after this extraction.
    pub density_scale: [f64; 2],
    /// The friction scale the models are built with now.
    pub friction_scale: f64,
    /// The breakaway's friction fit runs in the background (it solves the pile's mechanics
    /// a dozen times): the factor on the friction coefficient at which the model's effort
    /// along the breakaway equals it refines the friction scale when it is done
    /// (`StatusReport::friction_scale`).
    pub friction_pending: bool,
    /// Why a measurement given was not used (the extraction failed, …), that an observation
    /// lay outside the allowed range, or that the friction fit is pending.
    pub notes: Vec<String>,
}

/// Published (publish-subscribe on [`crate::ServiceNames::model_updated`], with an event of
/// the same name) every time the model changes, so a controller can react without polling.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("stiction::ModelSummary")]
#[repr(C)]
pub struct ModelSummary {
    /// [`PROTOCOL_VERSION`] of the daemon.
    pub protocol_version: u32,
    /// Objects in the model.
    pub objects: u32,
    /// The new model version.
    pub model_version: u64,
    /// The frame it was computed from.
    pub frame_sequence: u64,
    /// The object of the best feasible extraction (0: none).
    pub best_object: u64,
    /// Its effort, newtons (NaN: none).
    pub best_newtons: f64,
}

/// Encodes a response body.
pub fn encode_body<T: Serialize>(body: &T) -> Vec<u8> {
    // Serializing plain data into a Vec cannot fail.
    postcard::to_stdvec(body).expect("postcard encodes plain data")
}

/// Decodes a response body.
pub fn decode_body<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, postcard::Error> {
    postcard::from_bytes(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_and_statuses_round_trip() {
        for k in QueryKind::ALL {
            assert_eq!(QueryKind::from_u32(k as u32), Some(k));
        }
        assert_eq!(QueryKind::from_u32(0), None);
        assert_eq!(ResponseStatus::from_u32(4), Some(ResponseStatus::NoModel));
        assert_eq!(ResponseStatus::from_u32(99), None);
    }

    #[test]
    fn bodies_round_trip() {
        let e = ErrorBody {
            message: "no object 7".into(),
            age_ms: Some(3),
        };
        assert_eq!(decode_body::<ErrorBody>(&encode_body(&e)).unwrap(), e);
        assert!(decode_body::<ErrorBody>(&[0xff, 0xff, 0xff]).is_err());
    }
}
