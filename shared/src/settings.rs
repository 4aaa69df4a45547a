//! The tables of `stictiond.toml` that every stiction process reads: `[daemon]` (prefix and
//! iceoryx2 config, which the CLI and the driver need to find the daemon) and `[camera]` (which
//! the driver opens). The daemon parses the whole file; the others parse only these tables,
//! with the same types, so a key means the same thing everywhere.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer};

use crate::{Pose, ServiceNames};

/// `[daemon]`: identity and places.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonSection {
    /// Prefix of every service name.
    pub prefix: String,
    /// Where the daemon keeps its state (journal, object registry).
    pub state_dir: PathBuf,
    /// An explicit iceoryx2 config file; empty uses iceoryx2's built-in defaults.
    pub iceoryx2_config: PathBuf,
    /// Housekeeping period: dead-node cleanup, stall detection, systemd watchdog.
    pub tick_ms: u64,
}

impl Default for DaemonSection {
    fn default() -> Self {
        Self {
            prefix: ServiceNames::DEFAULT_PREFIX.to_owned(),
            state_dir: PathBuf::from("/var/lib/stiction"),
            iceoryx2_config: PathBuf::new(),
            tick_ms: 250,
        }
    }
}

impl DaemonSection {
    /// Checks ranges; returns the key and the reason of the first violation.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        ServiceNames::new(&self.prefix).map_err(|e| ("prefix", e.to_string()))?;
        if self.state_dir.as_os_str().is_empty() {
            return Err(("state_dir", "must not be empty".into()));
        }
        if !(10..=10_000).contains(&self.tick_ms) {
            return Err((
                "tick_ms",
                format!("must be between 10 and 10000, got {}", self.tick_ms),
            ));
        }
        Ok(())
    }

    /// The explicit iceoryx2 config, if one is set.
    pub fn iceoryx2_config(&self) -> Option<&std::path::Path> {
        (!self.iceoryx2_config.as_os_str().is_empty()).then_some(self.iceoryx2_config.as_path())
    }
}

/// Where the camera is: a fixed pose, or `auto` (the dominant support plane defines "up").
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseSetting {
    /// A fixed `world_from_camera`.
    Fixed(Pose),
    /// Estimate it from the scene.
    Auto,
}

impl PoseSetting {
    /// Parses `"auto"` or `"tx ty tz qx qy qz qw"`.
    pub fn parse(text: &str) -> Result<Self, String> {
        if text.trim().eq_ignore_ascii_case("auto") {
            Ok(Self::Auto)
        } else {
            Pose::parse(text).map(Self::Fixed)
        }
    }

    /// The fixed pose, if any.
    pub fn fixed(&self) -> Option<Pose> {
        match self {
            Self::Fixed(p) => Some(*p),
            Self::Auto => None,
        }
    }
}

impl<'de> Deserialize<'de> for PoseSetting {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        PoseSetting::parse(&text).map_err(serde::de::Error::custom)
    }
}

/// The live camera, as the driver opens it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Serial number of the camera to open; empty opens the first one found.
    pub serial: String,
    /// Depth stream width, pixels.
    pub width: u32,
    /// Depth stream height, pixels.
    pub height: u32,
    /// Frames per second.
    pub fps: u32,
    /// `world_from_camera` as `"tx ty tz qx qy qz qw"`, or `"auto"`.
    pub world_from_camera: PoseSetting,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            serial: String::new(),
            width: 848,
            height: 480,
            fps: 30,
            // 1.6 m above the ground, looking straight down: optical z along world -z,
            // optical x along world x (a half turn about x).
            world_from_camera: PoseSetting::Fixed(Pose {
                translation: [0.0, 0.0, 1.6],
                rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
            }),
        }
    }
}

impl CameraConfig {
    /// Depth stream rates a D400-series camera offers.
    pub const FPS: [u32; 5] = [6, 15, 30, 60, 90];

    /// Checks ranges; returns the key and the reason of the first violation.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if !(1..=4096).contains(&self.width) {
            return Err((
                "width",
                format!("must be 1..=4096 pixels, got {}", self.width),
            ));
        }
        if !(1..=4096).contains(&self.height) {
            return Err((
                "height",
                format!("must be 1..=4096 pixels, got {}", self.height),
            ));
        }
        if !Self::FPS.contains(&self.fps) {
            return Err((
                "fps",
                format!("must be one of {:?}, got {}", Self::FPS, self.fps),
            ));
        }
        Ok(())
    }
}
