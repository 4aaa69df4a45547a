//! The library a manipulation controller links to talk to `stictiond`, and the pieces of
//! the `stiction` CLI and the camera driver.
//!
//! * [`QueryClient`]: blocking queries with a timeout and typed errors.
//! * [`FramePublisher`]: publish depth frames, written straight into shared memory.
//! * [`recording`]: read librealsense `.bag`/`.db3` and stiction captures; write captures.
//! * [`replay`]: publish a recording as if it were the camera.
//! * [`ModelWatcher`]: the daemon's model changes as they happen.

pub mod analyze;
pub mod cli;
#[cfg(feature = "realsense")]
pub mod driver;
pub mod publisher;
pub mod query;
pub mod record;
pub mod recording;
pub mod replay;
pub mod watch;

pub use publisher::{FramePublisher, PublishError};
pub use query::{Answer, QueryClient, QueryError};
pub use watch::ModelWatcher;
