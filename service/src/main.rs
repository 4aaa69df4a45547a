//! `stictiond [--config FILE] [--prefix NAME] [--state-dir DIR]`: the stiction daemon.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use stiction_service::config::DaemonConfig;
use stiction_shared::ServiceNames;

/// Perception allocates image-sized buffers for every frame. glibc hands them back to the
/// kernel and page-faults them in again (a quarter of a frame's analysis at 848×480,
/// measured by the perception bench); mimalloc keeps freed memory for a second before returning it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The system-wide config, used when `--config` is not given and the file exists.
const SYSTEM_CONFIG: &str = "/etc/stiction/stictiond.toml";

/// The stiction daemon: takes depth frames over iceoryx2 and answers the manipulation
/// controller's queries.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Config file [default: /etc/stiction/stictiond.toml if it exists, else built-in
    /// defaults].
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Prefix of every service name; overrides `daemon.prefix`.
    #[arg(long, value_name = "NAME")]
    prefix: Option<String>,
    /// State directory; overrides `daemon.state_dir`.
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    init_logging();
    let config = match load_config(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("stictiond: {e:#}");
            return ExitCode::from(2);
        }
    };
    match stiction_service::daemon::run(config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            ExitCode::FAILURE
        }
    }
}

fn load_config(args: &Args) -> anyhow::Result<DaemonConfig> {
    let file = args.config.clone().or_else(|| {
        let system = PathBuf::from(SYSTEM_CONFIG);
        system.exists().then_some(system)
    });
    let mut config = match &file {
        Some(file) => DaemonConfig::load(file)?,
        None => DaemonConfig::default(),
    };
    if let Some(prefix) = &args.prefix {
        ServiceNames::new(prefix).map_err(|e| anyhow::anyhow!("--prefix: {e}"))?;
        config.daemon.prefix = prefix.clone();
    }
    if let Some(dir) = &args.state_dir {
        config.daemon.state_dir = dir.clone();
    }
    std::fs::create_dir_all(&config.daemon.state_dir).map_err(|e| {
        anyhow::anyhow!(
            "daemon.state_dir {}: cannot create: {e}",
            config.daemon.state_dir.display()
        )
    })?;
    Ok(config)
}

fn init_logging() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("STICTION_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
}
