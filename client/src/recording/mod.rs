//! Depth recordings: librealsense ROS1 `.bag`, librealsense ROS2 `.db3`, and stiction's own
//! capture format (`.stcap`, what `stiction record` writes).
//!
//! [`open`] detects the format from the file's first bytes and streams its depth frames, in
//! order, as [`RecordedFrame`]s: a [`FrameHeader`] (intrinsics, depth scale, capture time, and
//! the pose where the format carries one) and the pixels. Every error names the file and,
//! where there is one, the frame.
//!
//! ```no_run
//! let recording = stiction_client::recording::open("pile.bag".as_ref())?;
//! for frame in recording {
//!     let frame = frame?;
//!     println!("{}x{} at {} m/unit", frame.header.width, frame.header.height, frame.header.depth_scale_m);
//! }
//! # Ok::<(), stiction_client::recording::RecordingError>(())
//! ```

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, mpsc};

use stiction_shared::FrameHeader;

pub mod bag;
pub mod capture;
pub mod db3;
mod ros;

/// One depth frame of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// Its header. `sequence` is the frame's index in the recording for librealsense
    /// formats, and the recorded sequence for `.stcap`; `publish_time_ns` is not meaningful.
    pub header: FrameHeader,
    /// `width × height` depth values, row-major, z16 units.
    pub depth: Vec<u16>,
}

/// The formats [`open`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// librealsense ROS1 bag (pyrealsense2 / realsense-viewer up to 2.57).
    Bag,
    /// librealsense ROS2 SQLite bag (2.58 and later).
    Db3,
    /// stiction's own capture format.
    Capture,
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Bag => "librealsense ROS1 bag",
            Self::Db3 => "librealsense ROS2 db3",
            Self::Capture => "stiction capture",
        })
    }
}

/// Why a recording cannot be read, naming the file and (where known) the frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingError {
    /// The recording.
    pub file: PathBuf,
    /// The 0-based index of the frame being read, if the error concerns one.
    pub frame: Option<usize>,
    /// What is wrong.
    pub reason: String,
}

impl RecordingError {
    /// An error about the whole file.
    pub fn file(file: &Path, reason: impl Into<String>) -> Self {
        Self {
            file: file.to_owned(),
            frame: None,
            reason: reason.into(),
        }
    }

    /// An error about frame `index`.
    pub fn frame(file: &Path, index: usize, reason: impl Into<String>) -> Self {
        Self {
            file: file.to_owned(),
            frame: Some(index),
            reason: reason.into(),
        }
    }
}

impl fmt::Display for RecordingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.frame {
            Some(i) => write!(f, "{}: frame {i}: {}", self.file.display(), self.reason),
            None => write!(f, "{}: {}", self.file.display(), self.reason),
        }
    }
}

impl std::error::Error for RecordingError {}

/// An open recording: an iterator over its frames, read on a background thread a couple of
/// frames ahead, so a large recording is streamed rather than loaded.
#[derive(Debug)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// Its format.
    pub format: Format,
    frames: mpsc::Receiver<Result<RecordedFrame, RecordingError>>,
    failed: bool,
    warnings: Arc<Mutex<Vec<String>>>,
}

impl Recording {
    /// What the reader noticed but could read past, so far: for a capture cut short by a
    /// crash, where it ends. Complete once the iterator has ended.
    pub fn warnings(&self) -> Vec<String> {
        self.warnings.lock().map(|w| w.clone()).unwrap_or_default()
    }
}

impl Iterator for Recording {
    type Item = Result<RecordedFrame, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let item = self.frames.recv().ok()?;
        self.failed = item.is_err();
        Some(item)
    }
}

/// Frames read ahead of the consumer.
const READ_AHEAD: usize = 2;

/// Where a reader thread sends frames and warnings.
pub(crate) struct FrameSink {
    frames: mpsc::SyncSender<Result<RecordedFrame, RecordingError>>,
    warnings: Arc<Mutex<Vec<String>>>,
}

impl FrameSink {
    /// Sends a frame or an error; false once the consumer is gone.
    pub(crate) fn send(&self, item: Result<RecordedFrame, RecordingError>) -> bool {
        self.frames.send(item).is_ok()
    }

    /// Notes something the reader could read past.
    pub(crate) fn warn(&self, warning: String) {
        if let Ok(mut w) = self.warnings.lock() {
            w.push(warning);
        }
    }
}

/// The format of a file, from its first bytes.
pub fn detect(path: &Path) -> Result<Format, RecordingError> {
    use std::io::Read;
    let mut magic = [0u8; 16];
    let mut file = std::fs::File::open(path)
        .map_err(|e| RecordingError::file(path, format!("cannot open: {e}")))?;
    let n = file
        .read(&mut magic)
        .map_err(|e| RecordingError::file(path, format!("cannot read: {e}")))?;
    let magic = &magic[..n];
    if magic.starts_with(b"#ROSBAG V2.0\n") {
        Ok(Format::Bag)
    } else if magic.starts_with(b"SQLite format 3\0") {
        Ok(Format::Db3)
    } else if magic.starts_with(capture::MAGIC) {
        Ok(Format::Capture)
    } else if n == 0 {
        Err(RecordingError::file(path, "the file is empty"))
    } else {
        Err(RecordingError::file(
            path,
            "not a recording: neither a librealsense .bag or .db3 nor a stiction capture",
        ))
    }
}

/// Opens a recording of any supported format.
///
/// Errors in the file as a whole (missing, unknown format, no depth stream) are returned
/// here where they can be found up front; errors in a frame come from the iterator, which
/// ends after the first.
pub fn open(path: &Path) -> Result<Recording, RecordingError> {
    let format = detect(path)?;
    // Check what can be checked before the reader thread starts, so the caller gets the
    // error from `open`, not from the first frame.
    match format {
        Format::Bag => bag::check(path)?,
        Format::Db3 => db3::check(path)?,
        Format::Capture => capture::check(path)?,
    }
    let (tx, rx) = mpsc::sync_channel(READ_AHEAD);
    let warnings = Arc::new(Mutex::new(Vec::new()));
    let sink = FrameSink {
        frames: tx,
        warnings: Arc::clone(&warnings),
    };
    let owned = path.to_owned();
    std::thread::Builder::new()
        .name("recording-reader".into())
        .spawn(move || {
            // The decoders of third-party formats are not ours to trust with damaged files:
            // a panic among them becomes an error naming the file, not a silent end.
            let read = std::panic::AssertUnwindSafe(|| match format {
                Format::Bag => bag::read(&owned, &sink),
                Format::Db3 => db3::read(&owned, &sink),
                Format::Capture => capture::read(&owned, &sink),
            });
            if let Err(panic) = std::panic::catch_unwind(read) {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                sink.send(Err(RecordingError::file(
                    &owned,
                    format!("the {format} decoder failed on this file: {what}"),
                )));
            }
        })
        .map_err(|e| RecordingError::file(path, format!("cannot start a reader thread: {e}")))?;
    Ok(Recording {
        path: path.to_owned(),
        format,
        frames: rx,
        failed: false,
        warnings,
    })
}
