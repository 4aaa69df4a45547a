//! Publishing depth frames into shared memory.

use std::path::Path;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use stiction_shared::services::{self, Access, EVENT_FRAME};
use stiction_shared::{FrameDefect, FrameHeader, ServiceNames, monotonic_now_ns};

/// Why a frame could not be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The frame fails the contract's checks; the daemon would reject it.
    #[error("invalid frame {sequence}: {defect}")]
    Invalid {
        /// The frame's sequence number.
        sequence: u64,
        /// What is wrong with it.
        defect: FrameDefect,
    },
    /// iceoryx2 failed (no free sample, shared memory exhausted, …).
    #[error("cannot publish: {0}")]
    Ipc(String),
}

/// Publishes depth frames on a daemon's frame service.
///
/// Each frame is written straight into a loaned shared-memory sample: the only copy is the
/// one from the source (camera buffer, decoded recording) into that sample.
///
/// ```no_run
/// use stiction_client::FramePublisher;
/// use stiction_shared::{FrameHeader, Intrinsics, ServiceNames};
///
/// let mut publisher = FramePublisher::new(&ServiceNames::default(), None, 848 * 480)?;
/// let header = FrameHeader::new(1, 848, 480, 0.001, Intrinsics::pinhole(421.0, 421.0, 424.0, 240.0), None);
/// publisher.publish(header, &vec![1600u16; 848 * 480])?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct FramePublisher {
    publisher: Publisher<ipc::Service, [u16], FrameHeader>,
    notifier: Notifier<ipc::Service>,
    // Ports must be dropped before the node that owns them.
    _node: Node<ipc::Service>,
}

impl FramePublisher {
    /// Connects to the frame service under `names` (creating it if no daemon has yet), sized
    /// for frames of `max_pixels` (larger ones still work, at the cost of a reallocation).
    pub fn new(
        names: &ServiceNames,
        iceoryx2_config: Option<&Path>,
        max_pixels: usize,
    ) -> Result<Self, PublishError> {
        let ipc = |e: String| PublishError::Ipc(e);
        let node = services::create_node("stiction-publisher", iceoryx2_config, false)
            .map_err(|e| ipc(e.to_string()))?;
        let pause = std::time::Duration::from_millis(100);
        let frames = services::with_retries(
            || services::frames(&node, names, Access::OpenOrCreate),
            10,
            pause,
        )
        .map_err(|e| ipc(e.to_string()))?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(max_pixels.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .create()
            .map_err(|e| {
                ipc(format!(
                    "cannot create a publisher on {}: {e:?}",
                    names.frames()
                ))
            })?;
        let notifier = services::with_retries(
            || services::event(&node, &names.frames(), Access::OpenOrCreate),
            10,
            pause,
        )
        .map_err(|e| ipc(e.to_string()))?
        .notifier_builder()
        .default_event_id(EVENT_FRAME)
        .create()
        .map_err(|e| ipc(format!("cannot notify on {}: {e:?}", names.frames())))?;
        Ok(Self {
            publisher,
            notifier,
            _node: node,
        })
    }

    /// Checks `header` against `depth`, then publishes the frame with `publish_time_ns`
    /// stamped now.
    pub fn publish(&mut self, header: FrameHeader, depth: &[u16]) -> Result<(), PublishError> {
        header
            .check(depth.len())
            .map_err(|defect| PublishError::Invalid {
                sequence: header.sequence,
                defect,
            })?;
        self.publish_unchecked(header, depth)
    }

    /// Publishes `header` and `depth` exactly as given, without checks: the daemon's own
    /// validation judges the frame (tests use this to send bad frames).
    pub fn publish_unchecked(
        &mut self,
        mut header: FrameHeader,
        depth: &[u16],
    ) -> Result<(), PublishError> {
        let sample = self
            .publisher
            .loan_slice_uninit(depth.len())
            .map_err(|e| PublishError::Ipc(format!("cannot loan a sample: {e:?}")))?;
        // One copy, straight into shared memory; the publish time is taken after it, so the
        // publish-to-receive latency is the transport's alone.
        let mut sample = sample.write_from_slice(depth);
        header.publish_time_ns = monotonic_now_ns();
        *sample.user_header_mut() = header;
        sample
            .send()
            .map_err(|e| PublishError::Ipc(format!("cannot send: {e:?}")))?;
        self.notifier
            .notify()
            .map_err(|e| PublishError::Ipc(format!("cannot notify: {e:?}")))?;
        Ok(())
    }
}
