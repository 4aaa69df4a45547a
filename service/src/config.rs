//! `stictiond.toml`: parsed once at start-up into typed, checked structs.
//!
//! Unknown keys and out-of-range values are errors that name the key's path
//! (`frames.stall_timeout_ms`) and the reason. After [`DaemonConfig::load`] returns, no code
//! checks whether a value is sane.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use stiction_shared::{CameraConfig, DaemonSection, ServiceNames};

/// Why the configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not TOML, has an unknown key, or a value of the wrong type.
    #[error("{file}: {key}: {reason}")]
    Invalid {
        /// The file (or `<built-in>`).
        file: PathBuf,
        /// The key's path, `table.key`.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

/// The whole daemon configuration.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    /// `[daemon]`
    pub daemon: DaemonSection,
    /// `[frames]`
    pub frames: FramesParams,
    /// `[status]`
    pub status: StatusParams,
    /// `[camera]`
    pub camera: CameraConfig,
    /// `[perception]`
    pub perception: crate::perception::PerceptionParams,
    /// `[mechanics]`
    pub mechanics: crate::mechanics::MechanicsParams,
    /// `[model]`
    pub model: crate::model::ModelParams,
}

/// `[frames]`: intake of depth frames.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FramesParams {
    /// A connected publisher that sends nothing for this long is reported as stalled.
    pub stall_timeout_ms: u64,
    /// Compute a CRC-32 of every accepted payload, reported in status.
    pub payload_digest: bool,
    /// Rejected frames are logged once per burst: at most once per this interval per reason.
    pub reject_log_interval_ms: u64,
}

impl Default for FramesParams {
    fn default() -> Self {
        Self {
            stall_timeout_ms: 1000,
            payload_digest: true,
            reject_log_interval_ms: 5000,
        }
    }
}

/// `[status]`: what status reports.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatusParams {
    /// Latency summaries cover the most recent this many frames.
    pub latency_window: usize,
}

impl Default for StatusParams {
    fn default() -> Self {
        Self {
            latency_window: 1024,
        }
    }
}

impl DaemonConfig {
    /// Loads and checks a config file.
    pub fn load(file: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(file).map_err(|source| ConfigError::Read {
            file: file.to_owned(),
            source,
        })?;
        Self::parse(&text, file)
    }

    /// Parses and checks config text; `file` names it in errors.
    pub fn parse(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let invalid = |key: String, reason: String| ConfigError::Invalid {
            file: file.to_owned(),
            key,
            reason,
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| invalid("(syntax)".into(), e.message().to_owned()))?;
        let config: DaemonConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            invalid(key, e.into_inner().message().to_owned())
        })?;
        config
            .check()
            .map_err(|(key, reason)| invalid(key, reason))?;
        Ok(config)
    }

    fn check(&self) -> Result<(), (String, String)> {
        fn range(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), (String, String)> {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((
                    key.into(),
                    format!("must be between {lo} and {hi}, got {v}"),
                ))
            }
        }
        self.daemon
            .check()
            .map_err(|(key, reason)| (format!("daemon.{key}"), reason))?;
        range(
            "frames.stall_timeout_ms",
            self.frames.stall_timeout_ms,
            10,
            600_000,
        )?;
        range(
            "frames.reject_log_interval_ms",
            self.frames.reject_log_interval_ms,
            0,
            3_600_000,
        )?;
        range(
            "status.latency_window",
            self.status.latency_window as u64,
            16,
            1_000_000,
        )?;
        self.camera
            .check()
            .map_err(|(key, reason)| (format!("camera.{key}"), reason))?;
        self.perception
            .check()
            .map_err(|(key, reason)| (format!("perception.{key}"), reason))?;
        self.mechanics
            .check()
            .map_err(|(key, reason)| (format!("mechanics.{key}"), reason))?;
        self.model
            .check()
            .map_err(|(key, reason)| (format!("model.{key}"), reason))?;
        Ok(())
    }

    /// The service names of this daemon.
    pub fn names(&self) -> ServiceNames {
        ServiceNames::new(&self.daemon.prefix).expect("checked at load")
    }

    /// The housekeeping tick.
    pub fn tick(&self) -> Duration {
        Duration::from_millis(self.daemon.tick_ms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<DaemonConfig, String> {
        DaemonConfig::parse(text, Path::new("test.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn the_shipped_config_loads() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/stictiond.toml");
        let c = DaemonConfig::load(&path).unwrap();
        assert_eq!(c.daemon.prefix, "stiction");
        assert_eq!(c.frames.stall_timeout_ms, 1000);
    }

    #[test]
    fn an_empty_config_is_all_defaults() {
        let c = parse("").unwrap();
        assert_eq!(c.status.latency_window, 1024);
        assert_eq!(c.camera.fps, 30);
    }

    #[test]
    fn unknown_keys_are_named_with_their_path() {
        let e = parse("[frames]\nstall_timeout = 5\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: frames.stall_timeout: unknown field"),
            "{e}"
        );
        let e = parse("[nope]\n").unwrap_err();
        assert!(e.contains("nope"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_named() {
        let e = parse("[frames]\nstall_timeout_ms = 5\n").unwrap_err();
        assert_eq!(
            e,
            "test.toml: frames.stall_timeout_ms: must be between 10 and 600000, got 5"
        );
        let e = parse("[camera]\nfps = 31\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: camera.fps: must be one of"),
            "{e}"
        );
        let e = parse("[daemon]\nprefix = \"a b\"\n").unwrap_err();
        assert!(e.starts_with("test.toml: daemon.prefix:"), "{e}");
        let e = parse("[perception.segment]\nstep = 0\n").unwrap_err();
        assert_eq!(
            e,
            "test.toml: perception.segment.step: must be between 1 and 20, got 0"
        );
        for (key, bad) in [("merge_rise", "1.5"), ("parts_round_share", "-0.1")] {
            let e = parse(&format!("[perception.segment]\n{key} = {bad}\n")).unwrap_err();
            assert_eq!(
                e,
                format!("test.toml: perception.segment.{key}: must be between 0 and 1, got {bad}")
            );
        }
        let e = parse("[perception.objects]\ndensity_kg_m3 = [700.0, 400.0, 900.0]\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: perception.objects.density_kg_m3: must be"),
            "{e}"
        );
        let e = parse("[perception.segment]\nstepp = 3\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: perception.segment.stepp: unknown field"),
            "{e}"
        );
    }

    #[test]
    fn the_shipped_config_has_the_built_in_perception_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/stictiond.toml");
        let c = DaemonConfig::load(&path).unwrap();
        assert_eq!(c.perception, crate::perception::PerceptionParams::default());
        assert_eq!(c.mechanics, crate::mechanics::MechanicsParams::default());
        assert_eq!(c.model, crate::model::ModelParams::default());
    }

    #[test]
    fn bad_mechanics_settings_are_named() {
        let e = parse("[mechanics]\nmodel = \"pilee\"\n").unwrap_err();
        assert!(e.contains("mechanics") && e.contains("pilee"), "{e}");
        let e =
            parse("[mechanics.limits]\nmax_force_n = 2000.0\nmax_torque_nm = 5.0\n").unwrap_err();
        assert!(e.starts_with("test.toml: mechanics.cap_n: must be"), "{e}");
        let e = parse("[mechanics.search]\nsamples = 2\n").unwrap_err();
        assert!(e.starts_with("test.toml: mechanics.search.samples"), "{e}");
        let e = parse("[mechanics.search]\nmethod = \"exact\"\n").unwrap_err();
        assert!(e.contains("mechanics.search") && e.contains("exact"), "{e}");
        let e = parse("[mechanics.search]\ntolerance = 0.0\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: mechanics.search.tolerance"),
            "{e}"
        );
        let e = parse("[mechanics.search]\nmax_solves = 4\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: mechanics.search.max_solves: must be between samples (8)"),
            "{e}"
        );
        let e = parse("[perception.contacts]\nmax_points = 2\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: perception.contacts.max_points"),
            "{e}"
        );
    }

    #[test]
    fn wrong_types_and_bad_poses_are_named() {
        let e = parse("[status]\nlatency_window = \"big\"\n").unwrap_err();
        assert!(
            e.starts_with("test.toml: status.latency_window: invalid type"),
            "{e}"
        );
        let e = parse("[camera]\nworld_from_camera = \"0 0 1 1 0 0 1\"\n").unwrap_err();
        assert!(e.starts_with("test.toml: camera.world_from_camera:"), "{e}");
        assert!(e.contains("unit quaternion"), "{e}");
        assert!(parse("[camera]\nworld_from_camera = \"auto\"\n").is_ok());
    }
}
