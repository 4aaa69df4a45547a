//! The RealSense camera as a frame source (feature `realsense`): opens the depth stream
//! configured in `[camera]`, and publishes each frame through the same [`Framer`] and
//! [`FramePublisher::publish`] path `stiction replay` uses.

use std::ffi::CString;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context as _, Result};
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{DepthFrame, FrameEx, PixelKind};
use realsense_rust::kind::{Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::InactivePipeline;
use stiction_shared::{CameraConfig, Intrinsics};
use tracing::{info, warn};

use crate::publisher::FramePublisher;
use crate::replay::Framer;

/// How long to wait for a frame before deciding the camera is gone.
const FRAME_TIMEOUT: Duration = Duration::from_secs(2);
/// Pause between attempts to open a camera that is not there.
const RETRY: Duration = Duration::from_secs(1);

/// Streams depth frames from the camera until `stop`; a camera that is missing or
/// unplugged is retried every second.
pub fn run(camera: &CameraConfig, publisher: &mut FramePublisher, stop: &AtomicBool) -> Result<()> {
    let mut framer = Framer::new(camera.world_from_camera.fixed());
    let mut pixels: Vec<u16> = Vec::new();
    let mut failures = 0u64;
    while !stop.load(Ordering::Relaxed) {
        match stream(camera, publisher, &mut framer, &mut pixels, stop) {
            Ok(()) => break,
            Err(e) => {
                // Logged on the first failure of a run and then once a minute.
                if failures.is_multiple_of(60) {
                    warn!(
                        "camera unavailable ({e:#}); retrying every {} s",
                        RETRY.as_secs()
                    );
                }
                failures += 1;
                std::thread::sleep(RETRY);
            }
        }
    }
    Ok(())
}

fn stream(
    camera: &CameraConfig,
    publisher: &mut FramePublisher,
    framer: &mut Framer,
    pixels: &mut Vec<u16>,
    stop: &AtomicBool,
) -> Result<()> {
    let context = Context::new().context("cannot create a librealsense context")?;
    let pipeline = InactivePipeline::try_from(&context).context("cannot create a pipeline")?;
    let mut config = Config::new();
    if !camera.serial.is_empty() {
        let serial = CString::new(camera.serial.as_str()).context("serial number")?;
        config
            .enable_device_from_serial(&serial)
            .context("no camera with that serial number")?;
    }
    config
        .disable_all_streams()?
        .enable_stream(
            Rs2StreamKind::Depth,
            None,
            camera.width as usize,
            camera.height as usize,
            Rs2Format::Z16,
            camera.fps as usize,
        )
        .context("the camera does not offer that depth mode")?;
    let mut pipeline = pipeline
        .start(Some(config))
        .context("cannot start streaming")?;
    info!(
        "streaming depth {}x{} at {} fps",
        camera.width, camera.height, camera.fps
    );
    while !stop.load(Ordering::Relaxed) {
        let frames = pipeline
            .wait(Some(FRAME_TIMEOUT))
            .context("no frame from the camera")?;
        for frame in frames.frames_of_type::<DepthFrame>() {
            let intr = frame.stream_profile().intrinsics().context("intrinsics")?;
            let distortion = intr.distortion();
            let intrinsics = Intrinsics {
                fx: intr.fx(),
                fy: intr.fy(),
                ppx: intr.ppx(),
                ppy: intr.ppy(),
                model: distortion.model as i32 as u32,
                coeffs: distortion.coeffs,
            };
            let depth_scale = frame.depth_units().context("depth units")?;
            pixels.clear();
            pixels.extend(frame.iter().map(|p| match p {
                PixelKind::Z16 { depth } => *depth,
                _ => 0,
            }));
            let capture_ns = (frame.timestamp() * 1e6) as u64; // librealsense: milliseconds
            let header = framer.next(
                frame.width() as u32,
                frame.height() as u32,
                depth_scale,
                intrinsics,
                capture_ns,
                None,
            );
            if let Err(e) = publisher.publish(header, pixels) {
                warn!("dropped a camera frame: {e}");
            }
        }
    }
    pipeline.stop();
    Ok(())
}
