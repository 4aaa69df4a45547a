//! Recording the frames a daemon receives into a stiction capture.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stiction_shared::ServiceNames;
use stiction_shared::services::{self, Access};

use crate::recording::capture::CaptureWriter;

/// When to stop recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Limit {
    /// After this many frames.
    Frames(u64),
    /// After this long.
    Duration(Duration),
    /// When stopped.
    Unlimited,
}

/// What a recording session did.
#[derive(Debug, Clone, Default)]
pub struct RecordReport {
    /// Frames written.
    pub frames: u64,
    /// Frames the publisher numbered but the recorder never saw (it fell behind; the queue
    /// keeps only the newest).
    pub missed: u64,
}

/// Subscribes to the frames under `names` and writes them to `out` until `limit` or `stop`.
pub fn record(
    names: &ServiceNames,
    iceoryx2_config: Option<&Path>,
    out: &Path,
    limit: Limit,
    stop: &AtomicBool,
) -> anyhow::Result<RecordReport> {
    let node = services::create_node("stiction-record", iceoryx2_config, false)?;
    let frames = services::frames(&node, names, Access::OpenOrCreate)?;
    let subscriber = frames
        .subscriber_builder()
        .buffer_size(services::FRAME_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e:?}", names.frames()))?;
    let listener = services::event(&node, &names.frames(), Access::OpenOrCreate)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e:?}", names.frames()))?;
    let mut writer = CaptureWriter::create(out)
        .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", out.display()))?;
    let started = Instant::now();
    let mut report = RecordReport::default();
    let mut last_sequence: Option<u64> = None;
    let done = |report: &RecordReport| match limit {
        Limit::Frames(n) => report.frames >= n,
        Limit::Duration(d) => started.elapsed() >= d,
        Limit::Unlimited => false,
    };
    while !stop.load(Ordering::Relaxed) && !done(&report) {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("cannot receive frames: {e:?}"))?
        {
            let header = *sample.user_header();
            if let Some(previous) = last_sequence
                && header.sequence > previous + 1
            {
                report.missed += header.sequence - previous - 1;
            }
            last_sequence = Some(header.sequence);
            writer
                .write(&header, sample.payload())
                .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", out.display()))?;
            report.frames += 1;
            if done(&report) {
                break;
            }
        }
    }
    writer
        .finish()
        .map_err(|e| anyhow::anyhow!("{}: cannot finish: {e}", out.display()))?;
    Ok(report)
}
