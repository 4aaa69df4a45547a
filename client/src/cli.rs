//! Pieces shared by the `stiction` CLI and `stiction-driver`: finding the daemon from the
//! config, exit codes, stop signals.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use stiction_shared::{CameraConfig, DaemonSection, ServiceNames};

/// Exit code: success.
pub const EXIT_OK: u8 = 0;
/// Exit code: the daemon is not running, timed out, or refused.
pub const EXIT_FAILURE: u8 = 1;
/// Exit code: bad arguments or config.
pub const EXIT_USAGE: u8 = 2;
/// Exit code: unreadable or invalid recording.
pub const EXIT_RECORDING: u8 = 3;

/// The system-wide config, read when `--config` is not given and the file exists.
pub const SYSTEM_CONFIG: &str = "/etc/stiction/stictiond.toml";

/// The tables of `stictiond.toml` a client needs.
#[derive(Debug, Clone, Default)]
pub struct ClientConfig {
    /// `[daemon]`.
    pub daemon: DaemonSection,
    /// `[camera]`.
    pub camera: CameraConfig,
    /// `[perception]` (for `stiction analyze`).
    pub perception: stiction_service::perception::PerceptionParams,
    /// `[mechanics]` (for `stiction analyze`).
    pub mechanics: stiction_service::mechanics::MechanicsParams,
}

impl ClientConfig {
    /// Reads `[daemon]`, `[camera]`, `[perception]` and `[mechanics]` of `file` (or of [`SYSTEM_CONFIG`] when `file` is
    /// `None` and it exists; else defaults). Other tables are the daemon's to check.
    pub fn load(file: Option<&Path>) -> anyhow::Result<Self> {
        let file: Option<PathBuf> = file.map(Path::to_owned).or_else(|| {
            let system = PathBuf::from(SYSTEM_CONFIG);
            system.exists().then_some(system)
        });
        let Some(file) = file else {
            return Ok(Self::default());
        };
        let text = std::fs::read_to_string(&file)
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", file.display()))?;
        let table: toml::Table = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", file.display(), e.message()))?;
        let section = |name: &str| {
            table
                .get(name)
                .cloned()
                .unwrap_or(toml::Value::Table(Default::default()))
        };
        let daemon: DaemonSection =
            section("daemon").try_into().map_err(|e: toml::de::Error| {
                anyhow::anyhow!("{}: daemon: {}", file.display(), e.message())
            })?;
        daemon
            .check()
            .map_err(|(k, r)| anyhow::anyhow!("{}: daemon.{k}: {r}", file.display()))?;
        let camera: CameraConfig = section("camera").try_into().map_err(|e: toml::de::Error| {
            anyhow::anyhow!("{}: camera: {}", file.display(), e.message())
        })?;
        camera
            .check()
            .map_err(|(k, r)| anyhow::anyhow!("{}: camera.{k}: {r}", file.display()))?;
        let perception: stiction_service::perception::PerceptionParams = section("perception")
            .try_into()
            .map_err(|e: toml::de::Error| {
                anyhow::anyhow!("{}: perception: {}", file.display(), e.message())
            })?;
        perception
            .check()
            .map_err(|(k, r)| anyhow::anyhow!("{}: perception.{k}: {r}", file.display()))?;
        let mechanics: stiction_service::mechanics::MechanicsParams = section("mechanics")
            .try_into()
            .map_err(|e: toml::de::Error| {
                anyhow::anyhow!("{}: mechanics: {}", file.display(), e.message())
            })?;
        mechanics
            .check()
            .map_err(|(k, r)| anyhow::anyhow!("{}: mechanics.{k}: {r}", file.display()))?;
        Ok(Self {
            daemon,
            camera,
            perception,
            mechanics,
        })
    }

    /// The service names, with `prefix` (from the command line) taking precedence.
    pub fn names(&self, prefix: Option<&str>) -> anyhow::Result<ServiceNames> {
        let prefix = prefix.unwrap_or(&self.daemon.prefix);
        ServiceNames::new(prefix).map_err(|e| anyhow::anyhow!("--prefix: {e}"))
    }
}

/// A flag set by SIGINT or SIGTERM, for loops that should stop cleanly.
pub fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&flag))?;
    }
    Ok(flag)
}

/// Installs the log subscriber: `STICTION_LOG` (default `info`) to stderr.
pub fn init_logging() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("STICTION_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}
