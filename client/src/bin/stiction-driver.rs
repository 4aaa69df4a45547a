//! `stiction-driver [--config FILE] [--prefix NAME] [--serial S] [--width W --height H] [--fps F]`:
//! publishes the RealSense camera's depth frames to stictiond.
//!
//! Needs the `realsense` feature (and librealsense2 on the machine); without it the binary
//! says so and exits 2.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

/// Publish the RealSense camera's depth frames to stictiond.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// stictiond config: `[camera]` and `[daemon]` [default: /etc/stiction/stictiond.toml
    /// if it exists, else built-in defaults].
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Service prefix [default: from the config].
    #[arg(long, value_name = "NAME")]
    prefix: Option<String>,
    /// Camera serial number; overrides `camera.serial`.
    #[arg(long)]
    serial: Option<String>,
    /// Depth width in pixels; overrides `camera.width`.
    #[arg(long)]
    width: Option<u32>,
    /// Depth height in pixels; overrides `camera.height`.
    #[arg(long)]
    height: Option<u32>,
    /// Frames per second; overrides `camera.fps`.
    #[arg(long)]
    fps: Option<u32>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    stiction_client::cli::init_logging();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            eprintln!("stiction-driver: {e:#}");
            ExitCode::from(code)
        }
    }
}

#[cfg(feature = "realsense")]
fn run(args: Args) -> Result<(), (u8, anyhow::Error)> {
    use stiction_client::FramePublisher;
    use stiction_client::cli::{ClientConfig, EXIT_FAILURE, EXIT_USAGE};

    let usage = |e: anyhow::Error| (EXIT_USAGE, e);
    let mut config = ClientConfig::load(args.config.as_deref()).map_err(usage)?;
    let names = config.names(args.prefix.as_deref()).map_err(usage)?;
    let camera = &mut config.camera;
    if let Some(s) = args.serial {
        camera.serial = s;
    }
    camera.width = args.width.unwrap_or(camera.width);
    camera.height = args.height.unwrap_or(camera.height);
    camera.fps = args.fps.unwrap_or(camera.fps);
    camera
        .check()
        .map_err(|(k, r)| usage(anyhow::anyhow!("camera.{k}: {r}")))?;
    let stop = stiction_client::cli::stop_flag().map_err(|e| (EXIT_FAILURE, e))?;
    let pixels = (camera.width * camera.height) as usize;
    let mut publisher = FramePublisher::new(&names, config.daemon.iceoryx2_config(), pixels)
        .map_err(|e| (EXIT_FAILURE, e.into()))?;
    stiction_client::driver::run(&config.camera, &mut publisher, &stop)
        .map_err(|e| (EXIT_FAILURE, e))
}

#[cfg(not(feature = "realsense"))]
fn run(_args: Args) -> Result<(), (u8, anyhow::Error)> {
    Err((
        stiction_client::cli::EXIT_USAGE,
        anyhow::anyhow!(
            "built without the `realsense` feature: rebuild on a machine with librealsense2 \
             with `cargo build --release -p stiction-client --features realsense`"
        ),
    ))
}
