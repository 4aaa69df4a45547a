//! Frame intake: which frames the daemon accepts, and the counters status reports.
//!
//! Plain logic over a frame's header and payload, with no IPC: the daemon hands it every
//! received sample, in order, and processes only what it accepts.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use stiction_shared::{FrameDefect, FrameHeader};

/// Identifies the publisher a frame came from; sequence numbers are checked per publisher, so
/// that a restarted driver, whose numbering starts over, is not rejected.
pub type PublisherKey = u128;

/// What the intake decided about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Valid; process it.
    Accept,
    /// Invalid, for this reason; drop it.
    Reject(FrameDefect),
}

/// A log line the intake wants written: the first rejection of a burst, and how many of the
/// same reason were counted but not logged since the last line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RejectLog {
    /// Why the frame was rejected.
    pub defect: FrameDefect,
    /// The rejected frame's sequence number.
    pub sequence: u64,
    /// Rejections of this reason not logged since the previous line.
    pub suppressed: u64,
}

#[derive(Debug, Clone, Default)]
struct Burst {
    last_logged: Option<Instant>,
    suppressed: u64,
}

/// Frame counters and the per-publisher sequence state.
/// What the intake remembers of one publisher.
#[derive(Debug, Clone, Copy, Default)]
struct PublisherState {
    /// The last accepted sequence.
    accepted: Option<u64>,
    /// The highest sequence received, accepted or not.
    seen: u64,
}

#[derive(Debug, Clone)]
pub struct FrameIntake {
    publishers: HashMap<PublisherKey, PublisherState>,
    /// Frames seen, whatever became of them.
    pub received: u64,
    /// Frames accepted.
    pub accepted: u64,
    /// Frames skipped because newer ones were waiting (latest wins): superseded in the
    /// daemon's hands, or overwritten in its queue (seen as gaps in a publisher's sequence).
    pub dropped: u64,
    /// Rejections, indexed like [`FrameDefect::REASONS`].
    pub rejected: [u64; FrameDefect::REASONS.len()],
    bursts: [Burst; FrameDefect::REASONS.len()],
    log_interval: Duration,
}

impl FrameIntake {
    /// An intake that logs each reason at most once per `log_interval`.
    pub fn new(log_interval: Duration) -> Self {
        Self {
            publishers: HashMap::new(),
            received: 0,
            accepted: 0,
            dropped: 0,
            rejected: [0; FrameDefect::REASONS.len()],
            bursts: Default::default(),
            log_interval,
        }
    }

    /// Judges one frame and counts it; on rejection, may return a line to log.
    ///
    /// Accepting advances the publisher's sequence; a rejected frame leaves it unchanged.
    pub fn judge(
        &mut self,
        publisher: PublisherKey,
        header: &FrameHeader,
        payload_len: usize,
        now: Instant,
    ) -> (Verdict, Option<RejectLog>) {
        self.received += 1;
        let known = self.publishers.contains_key(&publisher);
        let state = self.publishers.entry(publisher).or_default();
        // Publishers number frames consecutively: a gap is frames that were overwritten in
        // the queue before the daemon took them (latest wins).
        if known && header.sequence > state.seen + 1 {
            self.dropped += header.sequence - state.seen - 1;
        }
        state.seen = state.seen.max(header.sequence);
        let in_order = match state.accepted {
            Some(previous) if header.sequence <= previous => Err(FrameDefect::Sequence {
                found: header.sequence,
                previous,
            }),
            _ => Ok(()),
        };
        let checked = header.check(payload_len).and(in_order);
        match checked {
            Ok(()) => {
                state.accepted = Some(header.sequence);
                self.accepted += 1;
                (Verdict::Accept, None)
            }
            Err(defect) => {
                self.rejected[defect.index()] += 1;
                let log = self.burst_log(defect, header.sequence, now);
                (Verdict::Reject(defect), log)
            }
        }
    }

    /// Marks an accepted frame as superseded by a newer one before it was processed.
    pub fn supersede(&mut self) {
        self.accepted -= 1;
        self.dropped += 1;
    }

    /// Forgets the sequence state of publishers that are gone.
    pub fn retain_publishers(&mut self, alive: impl Fn(PublisherKey) -> bool) {
        self.publishers.retain(|k, _| alive(*k));
    }

    /// Rejections by reason, in [`FrameDefect::REASONS`] order.
    pub fn rejected_by_reason(&self) -> Vec<(String, u64)> {
        FrameDefect::REASONS
            .iter()
            .zip(self.rejected)
            .map(|(r, n)| ((*r).to_owned(), n))
            .collect()
    }

    fn burst_log(&mut self, defect: FrameDefect, sequence: u64, now: Instant) -> Option<RejectLog> {
        let burst = &mut self.bursts[defect.index()];
        let due = burst
            .last_logged
            .is_none_or(|t| now.duration_since(t) >= self.log_interval);
        if due {
            let suppressed = std::mem::take(&mut burst.suppressed);
            burst.last_logged = Some(now);
            Some(RejectLog {
                defect,
                sequence,
                suppressed,
            })
        } else {
            burst.suppressed += 1;
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stiction_shared::{Intrinsics, Pose};

    fn frame(seq: u64) -> FrameHeader {
        FrameHeader::new(
            seq,
            4,
            2,
            0.001,
            Intrinsics::pinhole(2.0, 2.0, 2.0, 1.0),
            Some(Pose::IDENTITY),
        )
    }

    #[test]
    fn sequences_must_increase_per_publisher() {
        let mut intake = FrameIntake::new(Duration::ZERO);
        let t = Instant::now();
        assert_eq!(intake.judge(1, &frame(5), 8, t).0, Verdict::Accept);
        assert_eq!(
            intake.judge(1, &frame(5), 8, t).0,
            Verdict::Reject(FrameDefect::Sequence {
                found: 5,
                previous: 5
            })
        );
        assert_eq!(intake.judge(1, &frame(6), 8, t).0, Verdict::Accept);
        // Another publisher numbers on its own.
        assert_eq!(intake.judge(2, &frame(0), 8, t).0, Verdict::Accept);
        assert_eq!(intake.received, 4);
        assert_eq!(intake.accepted, 3);
        assert_eq!(intake.dropped, 0);
        // A gap is frames lost in the queue.
        assert_eq!(intake.judge(1, &frame(9), 8, t).0, Verdict::Accept);
        assert_eq!(intake.dropped, 2);
        assert_eq!(intake.rejected[FrameDefect::REASONS.len() - 1], 1);
    }

    #[test]
    fn a_rejected_frame_does_not_advance_the_sequence() {
        let mut intake = FrameIntake::new(Duration::ZERO);
        let t = Instant::now();
        intake.judge(1, &frame(1), 8, t);
        let mut bad = frame(9);
        bad.depth_scale_m = 0.0;
        assert_eq!(
            intake.judge(1, &bad, 8, t).0,
            Verdict::Reject(FrameDefect::DepthScale)
        );
        assert_eq!(intake.judge(1, &frame(2), 8, t).0, Verdict::Accept);
    }

    #[test]
    fn rejections_are_logged_once_per_burst() {
        let mut intake = FrameIntake::new(Duration::from_secs(5));
        let t0 = Instant::now();
        let bad = frame(1);
        let first = intake.judge(1, &bad, 7, t0).1.unwrap();
        assert_eq!(first.suppressed, 0);
        for i in 0..10 {
            assert!(
                intake
                    .judge(1, &bad, 7, t0 + Duration::from_millis(i))
                    .1
                    .is_none()
            );
        }
        let next = intake
            .judge(1, &bad, 7, t0 + Duration::from_secs(6))
            .1
            .unwrap();
        assert_eq!(next.suppressed, 10);
        assert_eq!(intake.rejected[1], 12);
        assert_eq!(
            intake.rejected_by_reason()[1],
            ("payload_size".to_owned(), 12)
        );
    }
}
