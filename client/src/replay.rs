//! Publishing frames as a camera would: [`Framer`] numbers and stamps them (shared by
//! `stiction replay` and `stiction-driver`), [`replay`] paces a recording through a
//! [`FramePublisher`].

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stiction_shared::{FrameHeader, Intrinsics, Pose};

use crate::publisher::{FramePublisher, PublishError};
use crate::recording::{self, RecordingError};

/// Numbers frames and decides their pose, for any source of frames.
///
/// Sequence numbers start at 1 and increase by one per frame for the life of the framer, so
/// a looping replay never repeats one. The pose is the configured one when given, else the
/// source's own (a stiction capture carries one), else unknown.
#[derive(Debug, Clone)]
pub struct Framer {
    next_sequence: u64,
    pose: Option<Pose>,
}

impl Framer {
    /// A framer that stamps `pose` on every frame, when given.
    pub fn new(pose: Option<Pose>) -> Self {
        Self {
            next_sequence: 1,
            pose,
        }
    }

    /// The header of the next frame.
    pub fn next(
        &mut self,
        width: u32,
        height: u32,
        depth_scale_m: f32,
        intrinsics: Intrinsics,
        capture_time_ns: u64,
        source_pose: Option<Pose>,
    ) -> FrameHeader {
        let pose = self.pose.or(source_pose);
        let mut header = FrameHeader::new(
            self.next_sequence,
            width,
            height,
            depth_scale_m,
            intrinsics,
            pose,
        );
        header.capture_time_ns = capture_time_ns;
        self.next_sequence += 1;
        header
    }

    /// The header for a recorded frame.
    pub fn next_recorded(&mut self, recorded: &FrameHeader) -> FrameHeader {
        self.next(
            recorded.width,
            recorded.height,
            recorded.depth_scale_m,
            recorded.intrinsics,
            recorded.capture_time_ns,
            recorded.pose(),
        )
    }
}

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// At the recorded frame intervals divided by this factor (1.0: real time).
    Rate(f64),
    /// Without pauses.
    AsFastAsPossible,
}

/// What to replay, and how.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Pacing.
    pub pacing: Pacing,
    /// Start over at the end, until stopped.
    pub looped: bool,
    /// A `world_from_camera` that replaces the recording's.
    pub world_from_camera: Option<Pose>,
}

/// Why a replay stopped early.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The recording is unreadable.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// A frame could not be published.
    #[error("{file}: frame {frame}: {source}")]
    Publish {
        /// The recording.
        file: String,
        /// The frame.
        frame: usize,
        /// Why.
        source: PublishError,
    },
}

/// What a replay did.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Frames published.
    pub frames: u64,
    /// Passes over the recording begun.
    pub passes: u64,
    /// What the reader noticed but read past (a capture cut short, …).
    pub warnings: Vec<String>,
}

/// The interval used when a recording's timestamps do not give one (not increasing, or
/// more than a second apart): 30 fps.
const FALLBACK_INTERVAL: Duration = Duration::from_nanos(33_333_333);

/// Replays `path` through `publisher` until its end (or, looped, until `stop` is set).
pub fn replay(
    path: &Path,
    publisher: &mut FramePublisher,
    options: &ReplayOptions,
    stop: &AtomicBool,
) -> Result<ReplayReport, ReplayError> {
    let mut framer = Framer::new(options.world_from_camera);
    let mut report = ReplayReport::default();
    let mut due = Instant::now();
    let mut previous_capture: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) {
        let mut frames = recording::open(path)?;
        report.passes += 1;
        for (index, frame) in frames.by_ref().enumerate() {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let frame = frame?;
            if let Pacing::Rate(rate) = options.pacing {
                let interval = previous_capture
                    .and_then(|p| frame.header.capture_time_ns.checked_sub(p))
                    .map(Duration::from_nanos)
                    .filter(|d| !d.is_zero() && *d <= Duration::from_secs(1))
                    .unwrap_or(FALLBACK_INTERVAL);
                if previous_capture.is_some() {
                    due += interval.div_f64(rate);
                    let now = Instant::now();
                    if due > now {
                        std::thread::sleep(due - now);
                    } else {
                        due = now; // fell behind: do not try to catch up in a burst
                    }
                }
                previous_capture = Some(frame.header.capture_time_ns);
            }
            let header = framer.next_recorded(&frame.header);
            publisher
                .publish(header, &frame.depth)
                .map_err(|source| ReplayError::Publish {
                    file: path.display().to_string(),
                    frame: index,
                    source,
                })?;
            report.frames += 1;
        }
        report.warnings.extend(frames.warnings());
        previous_capture = None;
        if !options.looped {
            break;
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_framer_numbers_frames_and_prefers_the_configured_pose() {
        let configured = Pose {
            translation: [0.0, 0.0, 2.0],
            rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
        };
        let recorded_pose = Pose::IDENTITY;
        let i = Intrinsics::pinhole(1.0, 1.0, 1.0, 1.0);
        let mut f = Framer::new(Some(configured));
        let a = f.next(2, 2, 0.001, i, 10, Some(recorded_pose));
        let b = f.next(2, 2, 0.001, i, 20, None);
        assert_eq!((a.sequence, b.sequence), (1, 2));
        assert_eq!(a.pose(), Some(configured));
        assert_eq!(b.capture_time_ns, 20);
        let mut f = Framer::new(None);
        assert_eq!(
            f.next(2, 2, 0.001, i, 0, Some(recorded_pose)).pose(),
            Some(recorded_pose)
        );
        assert_eq!(f.next(2, 2, 0.001, i, 0, None).pose(), None);
    }
}
