//! `stiction`: the command line of the stiction service.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use stiction_client::analyze::{self, AnalyzeError, AnalyzeOptions};
use stiction_client::cli::{self, ClientConfig, EXIT_FAILURE, EXIT_RECORDING, EXIT_USAGE};
use stiction_client::record::{self, Limit};
use stiction_client::recording::RecordingError;
use stiction_client::replay::{self, Pacing, ReplayError, ReplayOptions};
use stiction_client::{FramePublisher, QueryClient, QueryError};
use stiction_service::mechanics::MechanicsParams;
use stiction_shared::{Pose, PoseSetting, ServiceNames, StatusReport};

/// The recording `stiction demo` replays: a small pile, 424×240, six frames, written by
/// librealsense (tests/fixtures/make_recordings.py --demo).
const DEMO_RECORDING: &[u8] = include_bytes!("../../assets/demo.bag");

/// Talk to stictiond, replay and record depth frames.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// stictiond config, for the prefix and the iceoryx2 config [default:
    /// /etc/stiction/stictiond.toml if it exists, else built-in defaults].
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Service prefix of the daemon [default: from the config, else "stiction"].
    #[arg(long, global = true, value_name = "NAME")]
    prefix: Option<String>,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Show the daemon's health and counters.
    Status {
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        /// How long to wait for the answer.
        #[arg(long, default_value_t = 1000, value_name = "MS")]
        timeout_ms: u64,
    },
    /// Ask the running daemon: the best extraction, every object, or one object.
    Query {
        /// best, objects or object.
        what: QueryWhat,
        /// The object's id (for `object`).
        id: Option<u64>,
        /// The end effector's force limit for this question, N [default: the daemon's].
        #[arg(long, value_name = "N", requires = "max_torque")]
        max_force: Option<f64>,
        /// The end effector's torque limit for this question, N·m [default: the daemon's].
        #[arg(long, value_name = "NM", requires = "max_force")]
        max_torque: Option<f64>,
        /// Machine-readable output (the shapes of `stiction analyze --json`).
        #[arg(long)]
        json: bool,
        /// How long to wait for the answer.
        #[arg(long, default_value_t = 1000, value_name = "MS")]
        timeout_ms: u64,
    },
    /// Report an extraction to the daemon, which journals it.
    Extracted {
        /// The object's id.
        id: u64,
        /// It did not come out.
        #[arg(long)]
        failed: bool,
        /// The wrench measured at the wrist while holding it, "fx,fy,fz,tx,ty,tz" (N, N·m,
        /// world frame).
        #[arg(long, value_name = "WRENCH", allow_hyphen_values = true)]
        wrench: Option<String>,
        /// The peak force the gripper applied as the object came free, "fx,fy,fz" (N, world
        /// frame): refines the friction prior of the models to come.
        #[arg(long, value_name = "FORCE", allow_hyphen_values = true)]
        breakaway: Option<String>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        /// How long to wait for the answer.
        #[arg(long, default_value_t = 2000, value_name = "MS")]
        timeout_ms: u64,
    },
    /// Wait until the daemon's model is newer than a version, then print the new version.
    Wait {
        /// Wait for a model newer than this version [default: the current one, i.e. the
        /// next model change].
        #[arg(long, value_name = "VERSION")]
        after: Option<u64>,
        /// Give up after this long (at most 600 s); the exit code is then 1.
        #[arg(long, default_value_t = 30.0, value_name = "S")]
        timeout_s: f64,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Print each change of the daemon's model as it happens (the latest first).
    Watch {
        /// Stop after this many changes [default: run until interrupted].
        #[arg(long, value_name = "N")]
        count: Option<u64>,
        /// Give up after this long without a change [default: never].
        #[arg(long, value_name = "S")]
        timeout_s: Option<f64>,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
    },
    /// Publish a recording (.bag, .db3 or .stcap) as if it were the camera.
    Replay {
        /// The recording.
        recording: PathBuf,
        /// Speed relative to the recorded timing (2 = twice as fast).
        #[arg(
            long,
            value_name = "R",
            default_value_t = 1.0,
            conflicts_with = "as_fast_as_possible"
        )]
        rate: f64,
        /// No pauses between frames.
        #[arg(long)]
        as_fast_as_possible: bool,
        /// Start over at the end, until interrupted.
        #[arg(long = "loop")]
        looped: bool,
        /// Camera pose "tx ty tz qx qy qz qw" (metres, unit quaternion) stamped on every
        /// frame, replacing the recording's.
        #[arg(long, value_name = "POSE", allow_hyphen_values = true)]
        world_from_camera: Option<String>,
        /// Seconds to stay after the last frame: frames a subscriber has not taken in when
        /// the publisher goes are lost with it.
        #[arg(long, value_name = "S", default_value_t = 1.0)]
        linger: f64,
    },
    /// Write the frames the daemon receives to a stiction capture (.stcap).
    Record {
        /// The capture to write.
        out: PathBuf,
        /// Stop after this many frames.
        #[arg(long, value_name = "N", conflicts_with = "seconds")]
        frames: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_name = "S")]
        seconds: Option<f64>,
    },
    /// Start a daemon, replay a small bundled recording through it, and show its status.
    Demo,
    /// Find the objects in a recording, offline, with the daemon's perception: a table, or
    /// the stiction.model/1 JSON.
    Analyze {
        /// The recording (.bag, .db3 or .stcap).
        recording: PathBuf,
        /// Fuse the first N frames (1..=32).
        #[arg(long, value_name = "N", default_value_t = 1)]
        frames: usize,
        /// Camera pose "tx ty tz qx qy qz qw" (metres, unit quaternion) or "auto" (from
        /// the support plane) [default: the frames' pose, else the config's].
        #[arg(long, value_name = "POSE", allow_hyphen_values = true)]
        world_from_camera: Option<String>,
        /// Write the object labels here: a 16-bit PNG the size of the depth image,
        /// pixel = object id, 0 = none.
        #[arg(long, value_name = "FILE.png")]
        labels: Option<PathBuf>,
        /// Machine output (stiction.model/1 JSON) on stdout.
        #[arg(long)]
        json: bool,
        /// The mechanics model: pile or paper [default: the config's].
        #[arg(long, value_name = "MODEL")]
        model: Option<stiction_service::mechanics::ModelKind>,
        /// The end effector's force limit, N [default: the config's].
        #[arg(long, value_name = "N")]
        max_force: Option<f64>,
        /// The end effector's torque limit, N·m [default: the config's].
        #[arg(long, value_name = "NM")]
        max_torque: Option<f64>,
        /// Also report the effort along these world directions, "x,y,z;x,y,z;..." (each
        /// normalised).
        #[arg(long, value_name = "DIRECTIONS", allow_hyphen_values = true)]
        along: Option<String>,
    },
}

/// What `stiction query` asks.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum QueryWhat {
    /// The best extraction.
    Best,
    /// Every object.
    Objects,
    /// One object, by id.
    Object,
}

/// `best` as `stiction analyze --json` prints it.
fn best_json(best: Option<&stiction_shared::query::BestReport>) -> serde_json::Value {
    match best {
        None => serde_json::Value::Null,
        Some(b) => serde_json::json!({
            "object": b.object,
            "direction": b.direction,
            "newtons": b.newtons,
            "max_newtons": b.max_newtons,
            "torque_nm": b.torque_nm,
            "force_margin_n": b.force_margin_n,
            "limits": {"max_force_n": b.limits[0], "max_torque_nm": b.limits[1]},
        }),
    }
}

/// An object as `stiction analyze --json` prints it.
fn report_json(o: &stiction_shared::query::ObjectReport) -> serde_json::Value {
    let effort = o.effort.as_ref().map(|e| {
        serde_json::json!({
            "newtons": e.newtons[1],
            "min": e.newtons[0],
            "max": e.newtons[2],
            "direction": e.direction,
            "model": e.model,
            "torque_nm": e.torque_nm,
            "relaxed": e.relaxed,
            "partly_seen": e.partly_seen,
            "held": e.held,
            "marginal": e.marginal,
            "assessed_in": e.assessed_in,
        })
    });
    let contacts: Vec<serde_json::Value> = o
        .contacts
        .iter()
        .map(|c| {
            let point = analyze::mean(&c.points);
            serde_json::json!({
                "with": c.with.map_or(serde_json::json!("ground"), |w| serde_json::json!(w)),
                "kind": c.kind,
                "point": point,
                "points": c.points,
                "normal": c.normal,
            })
        })
        .collect();
    serde_json::json!({
        "id": o.id,
        "shape": o.shape,
        "centre_of_mass": o.centre_of_mass,
        "extent": o.extent,
        "volume_m3": o.volume_m3,
        "mass_kg": {"min": o.mass_kg[0], "expected": o.mass_kg[1], "max": o.mass_kg[2]},
        "hidden": o.hidden,
        "seen_m2": o.seen_m2,
        "effort": effort,
        "effort_reason": o.effort_error,
        "contacts": contacts,
        "feasible": o.feasible,
    })
}

/// Parses `--along`: directions "x,y,z" separated by `;`, each normalised.
fn parse_along(text: &str) -> anyhow::Result<Vec<[f64; 3]>> {
    text.split(';')
        .filter(|s| !s.trim().is_empty())
        .map(|item| {
            let [x, y, z] = numbers::<3>(item, "--along", "x,y,z")?;
            let n = (x * x + y * y + z * z).sqrt();
            if !(n.is_finite() && n > 1e-9) {
                anyhow::bail!("--along: {item:?}: not a direction");
            }
            Ok([x / n, y / n, z / n])
        })
        .collect()
}

/// `N` comma-separated numbers, for option `flag` (whose fields are `names`).
fn numbers<const N: usize>(text: &str, flag: &str, names: &str) -> Result<[f64; N]> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{flag} {text:?}: {e}"))?;
    <[f64; N]>::try_from(v.as_slice())
        .map_err(|_| anyhow::anyhow!("{flag} {text:?}: {N} numbers {names}"))
}

/// An error with the exit code it maps to.
struct Failure(u8, anyhow::Error);

impl<E: Into<anyhow::Error>> From<E> for Failure {
    fn from(e: E) -> Self {
        let e = e.into();
        let code = if e.downcast_ref::<RecordingError>().is_some()
            || matches!(
                e.downcast_ref::<ReplayError>(),
                Some(ReplayError::Recording(_))
            ) {
            EXIT_RECORDING
        } else {
            EXIT_FAILURE
        };
        Failure(code, e)
    }
}

fn usage(e: impl Into<anyhow::Error>) -> Failure {
    Failure(EXIT_USAGE, e.into())
}

fn main() -> ExitCode {
    let args = Args::parse();
    cli::init_logging();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure(code, e)) => {
            eprintln!("stiction: {e:#}");
            ExitCode::from(code)
        }
    }
}

fn run(args: Args) -> Result<(), Failure> {
    let config = ClientConfig::load(args.config.as_deref()).map_err(usage)?;
    let names = config.names(args.prefix.as_deref()).map_err(usage)?;
    let ipc_config = config.daemon.iceoryx2_config();
    match args.command {
        Cmd::Status { json, timeout_ms } => {
            let client = QueryClient::connect(&names, ipc_config)?;
            let status = client.status(Duration::from_millis(timeout_ms))?.body;
            if json {
                println!("{}", serde_json::to_string_pretty(&status)?);
            } else {
                print_status(&status);
            }
        }
        Cmd::Query {
            what,
            id,
            max_force,
            max_torque,
            json,
            timeout_ms,
        } => {
            let timeout = Duration::from_millis(timeout_ms);
            let client = QueryClient::connect(&names, ipc_config)?;
            let limits = max_force.zip(max_torque).map(|(f, t)| [f, t]);
            let (version, sequence, out) = match what {
                QueryWhat::Best => {
                    let a = client.best(limits, timeout)?;
                    (
                        a.header.model_version,
                        a.header.frame_sequence,
                        best_json(a.body.as_ref()),
                    )
                }
                QueryWhat::Objects => {
                    let a = client.objects(timeout)?;
                    let objects: Vec<serde_json::Value> = a.body.iter().map(report_json).collect();
                    (
                        a.header.model_version,
                        a.header.frame_sequence,
                        serde_json::json!(objects),
                    )
                }
                QueryWhat::Object => {
                    let Some(id) = id else {
                        return Err(usage(anyhow::anyhow!("query object needs the object's ID")));
                    };
                    let a = client.object(id, timeout)?;
                    let mut o = report_json(&a.body);
                    o["manifold"] = serde_json::json!(
                        a.body
                            .manifold
                            .iter()
                            .map(|(d, n)| serde_json::json!({"direction": d, "newtons": n}))
                            .collect::<Vec<_>>()
                    );
                    (a.header.model_version, a.header.frame_sequence, o)
                }
            };
            if json {
                let doc = serde_json::json!({"model_version": version, "frame_sequence": sequence, "answer": out});
                println!("{}", serde_json::to_string_pretty(&doc)?);
            } else {
                println!("model {version} (from frame {sequence}):");
                println!("{}", serde_json::to_string_pretty(&out)?);
            }
        }
        Cmd::Extracted {
            id,
            failed,
            wrench,
            breakaway,
            json,
            timeout_ms,
        } => {
            let wrench = wrench
                .map(|w| numbers::<6>(&w, "--wrench", "fx,fy,fz,tx,ty,tz"))
                .transpose()
                .map_err(usage)?;
            let breakaway = breakaway
                .map(|b| numbers::<3>(&b, "--breakaway", "fx,fy,fz"))
                .transpose()
                .map_err(usage)?;
            let client = QueryClient::connect(&names, ipc_config)?;
            let r = client
                .extracted(
                    id,
                    !failed,
                    wrench,
                    breakaway,
                    Duration::from_millis(timeout_ms),
                )?
                .body;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "journal entry {}: object {} {} (model {}); predicted mass {:.1}/{:.1}/{:.1} kg{}",
                    r.entry,
                    r.object,
                    if r.succeeded {
                        "taken out"
                    } else {
                        "not taken out"
                    },
                    r.model_version,
                    r.predicted_mass_kg[0],
                    r.predicted_mass_kg[1],
                    r.predicted_mass_kg[2],
                    r.measured_mass_kg.map_or(String::new(), |m| format!(
                        ", measured {m:.1} kg ({} the interval)",
                        if r.inside_interval == Some(true) {
                            "inside"
                        } else {
                            "outside"
                        }
                    ))
                );
                let f = &r.refinement;
                println!(
                    "priors: density scale {:.3} → {:.3}{}, friction scale {:.3}{}",
                    f.density_scale[0],
                    f.density_scale[1],
                    f.density_observed
                        .map_or(String::new(), |o| format!(" (observed {o:.3})")),
                    f.friction_scale,
                    if f.friction_pending {
                        " (the breakaway's fit is running)"
                    } else {
                        ""
                    },
                );
                for note in &f.notes {
                    println!("note: {note}");
                }
            }
        }
        Cmd::Wait {
            after,
            timeout_s,
            json,
        } => {
            if !(timeout_s.is_finite() && timeout_s > 0.0 && timeout_s <= 600.0) {
                return Err(usage(anyhow::anyhow!(
                    "--timeout-s must be more than 0 and at most 600, got {timeout_s}"
                )));
            }
            let client = QueryClient::connect(&names, ipc_config)?;
            let after = match after {
                Some(v) => v,
                None => {
                    client
                        .status(Duration::from_millis(1000))?
                        .body
                        .model_version
                }
            };
            let answer = client.wait_for_version(after, Duration::from_secs_f64(timeout_s))?;
            if json {
                println!(
                    "{}",
                    serde_json::json!({
                        "model_version": answer.body,
                        "frame_sequence": answer.header.frame_sequence,
                    })
                );
            } else {
                println!(
                    "model {} from frame {}",
                    answer.body, answer.header.frame_sequence
                );
            }
        }
        Cmd::Watch {
            count,
            timeout_s,
            json,
        } => {
            let watcher = stiction_client::ModelWatcher::connect(&names, ipc_config)?;
            let stop = stiction_client::cli::stop_flag()?;
            let mut seen = 0u64;
            let mut quiet = Instant::now();
            while count.is_none_or(|c| seen < c) && !stop.load(Ordering::Relaxed) {
                if let Some(limit) = timeout_s
                    && quiet.elapsed().as_secs_f64() >= limit
                {
                    return Err(Failure(
                        EXIT_FAILURE,
                        anyhow::anyhow!("no model change within {limit} s"),
                    ));
                }
                let Some(m) = watcher.next(Duration::from_millis(200))? else {
                    continue;
                };
                seen += 1;
                quiet = Instant::now();
                let best = (m.best_object != 0).then_some((m.best_object, m.best_newtons));
                if json {
                    println!(
                        "{}",
                        serde_json::json!({
                            "model_version": m.model_version,
                            "frame_sequence": m.frame_sequence,
                            "objects": m.objects,
                            "best": best.map(|(o, n)| serde_json::json!({"object": o, "newtons": n})),
                        })
                    );
                } else {
                    println!(
                        "model {} from frame {}: {} object(s), best {}",
                        m.model_version,
                        m.frame_sequence,
                        m.objects,
                        best.map_or("none within the limits".to_string(), |(o, n)| format!(
                            "object {o} at {n:.1} N"
                        ))
                    );
                }
            }
        }
        Cmd::Replay {
            recording,
            rate,
            as_fast_as_possible,
            looped,
            world_from_camera,
            linger,
        } => {
            let pose = world_from_camera
                .map(|p| Pose::parse(&p).map_err(|e| anyhow::anyhow!("--world-from-camera: {e}")))
                .transpose()
                .map_err(usage)?;
            if !(rate.is_finite() && rate > 0.0) {
                return Err(usage(anyhow::anyhow!(
                    "--rate must be a positive number, got {rate}"
                )));
            }
            let pacing = if as_fast_as_possible {
                Pacing::AsFastAsPossible
            } else {
                Pacing::Rate(rate)
            };
            let options = ReplayOptions {
                pacing,
                looped,
                world_from_camera: pose,
            };
            if !(linger.is_finite() && (0.0..=3600.0).contains(&linger)) {
                return Err(usage(anyhow::anyhow!(
                    "--linger must be between 0 and 3600 seconds, got {linger}"
                )));
            }
            let stop = cli::stop_flag()?;
            // The last frames stay readable for `linger` (or until interrupted).
            let (report, ()) =
                replay_file(&names, ipc_config, &recording, &options, &stop, |_| {
                    let until = Instant::now() + Duration::from_secs_f64(linger);
                    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    Ok(())
                })?;
            for w in &report.warnings {
                eprintln!("stiction: warning: {w}");
            }
            println!(
                "published {} frame(s) from {}",
                report.frames,
                recording.display()
            );
        }
        Cmd::Record {
            out,
            frames,
            seconds,
        } => {
            let limit = match (frames, seconds) {
                (Some(n), _) => Limit::Frames(n),
                (None, Some(s)) if s.is_finite() && s > 0.0 => {
                    Limit::Duration(Duration::from_secs_f64(s))
                }
                (None, Some(s)) => {
                    return Err(usage(anyhow::anyhow!(
                        "--seconds must be positive, got {s}"
                    )));
                }
                (None, None) => Limit::Unlimited,
            };
            let stop = cli::stop_flag()?;
            let report = record::record(&names, ipc_config, &out, limit, &stop)?;
            println!(
                "recorded {} frame(s) to {} ({} missed)",
                report.frames,
                out.display(),
                report.missed
            );
        }
        Cmd::Demo => demo(ipc_config)?,
        Cmd::Analyze {
            recording,
            frames,
            world_from_camera,
            labels,
            json,
            model,
            max_force,
            max_torque,
            along,
        } => {
            if !(1..=32).contains(&frames) {
                return Err(usage(anyhow::anyhow!(
                    "--frames must be between 1 and 32, got {frames}"
                )));
            }
            let pose = world_from_camera
                .map(|p| {
                    PoseSetting::parse(&p).map_err(|e| anyhow::anyhow!("--world-from-camera: {e}"))
                })
                .transpose()
                .map_err(usage)?;
            let mut mechanics = config.mechanics;
            if let Some(model) = model {
                mechanics.model = model;
            }
            let mut limits = mechanics.limits;
            limits.max_force_n = max_force.unwrap_or(limits.max_force_n);
            limits.max_torque_nm = max_torque.unwrap_or(limits.max_torque_nm);
            let checked = MechanicsParams {
                limits,
                ..mechanics
            };
            checked.check().map_err(|(key, reason)| {
                let flag = match key.as_str() {
                    "limits.max_force_n" | "cap_n" => "--max-force",
                    "limits.max_torque_nm" => "--max-torque",
                    _ => "the config's [mechanics]",
                };
                usage(anyhow::anyhow!("{flag}: {key}: {reason}"))
            })?;
            let along = along
                .as_deref()
                .map(parse_along)
                .transpose()
                .map_err(usage)?
                .unwrap_or_default();
            let options = AnalyzeOptions {
                recording,
                frames,
                pose,
                config_pose: config.camera.world_from_camera,
                params: config.perception,
                mechanics,
                limits,
                along,
            };
            let report = analyze::analyze(&options).map_err(|e| {
                let code = match e {
                    AnalyzeError::Perception { .. } => EXIT_FAILURE,
                    _ => EXIT_RECORDING,
                };
                Failure(code, e.into())
            })?;
            if let Some(path) = &labels {
                report.write_labels(path).map_err(|e| {
                    anyhow::anyhow!("{}: cannot write the labels: {e}", path.display())
                })?;
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&report.json())?);
            } else {
                print!("{}", report.table());
            }
        }
    }
    Ok(())
}

/// Replays `recording`, then runs `then` with the report before the publisher goes.
/// iceoryx2 drops what a subscriber has not yet taken in from a publisher that is gone (its
/// connection, queue and all): a daemon busy when a short recording ends would never see
/// its last frames, so the publisher stays until `then` returns.
fn replay_file<T>(
    names: &ServiceNames,
    ipc_config: Option<&Path>,
    recording: &Path,
    options: &ReplayOptions,
    stop: &AtomicBool,
    then: impl FnOnce(&replay::ReplayReport) -> Result<T, Failure>,
) -> Result<(replay::ReplayReport, T), Failure> {
    // Open the recording first: a bad file is reported before anything is published.
    let first = stiction_client::recording::open(recording)?
        .next()
        .transpose()?
        .ok_or_else(|| RecordingError::file(recording, "no frames"))?;
    let mut publisher = FramePublisher::new(names, ipc_config, first.header.pixel_count())?;
    let report = replay::replay(recording, &mut publisher, options, stop)?;
    let after = then(&report)?;
    drop(publisher);
    Ok((report, after))
}

fn print_status(s: &StatusReport) {
    println!(
        "stictiond {} at prefix '{}' (pid {}), up {:.1} s, protocol {}",
        s.daemon_version, s.prefix, s.pid, s.uptime_s, s.protocol_version
    );
    let camera = match (s.publisher_connected, s.camera_stalled) {
        (false, _) => "no publisher connected",
        (true, true) => "STALLED (publisher connected, no frames)",
        (true, false) => "streaming",
    };
    println!("camera:     {camera}");
    println!(
        "frames:     {} received, {} accepted, {} dropped (superseded), {} rejected",
        s.frames_received,
        s.frames_accepted,
        s.frames_dropped,
        s.rejected_total()
    );
    for (reason, n) in s.frames_rejected.iter().filter(|(_, n)| *n > 0) {
        println!("  rejected  {reason}: {n}");
    }
    println!(
        "  modelled  {} taken by the model ({} showing it unchanged), {} while it was busy",
        s.frames_modelled,
        s.frames_unchanged,
        s.frames_accepted.saturating_sub(s.frames_modelled)
    );
    match &s.last_frame {
        Some(f) => println!(
            "last frame: #{} {}x{}, {} ms ago, {} m/unit{}",
            f.sequence,
            f.width,
            f.height,
            f.age_ms,
            f.depth_scale_m,
            f.payload_crc32
                .map(|c| format!(", crc32 {c:08x}"))
                .unwrap_or_default()
        ),
        None => println!("last frame: none yet"),
    }
    println!(
        "latency:    {:<20} {:>9} {:>9} {:>9} {:>7}",
        "stage (µs)", "p50", "p99", "max", "n"
    );
    for l in &s.latency {
        println!(
            "            {:<20} {:>9.1} {:>9.1} {:>9.1} {:>7}",
            l.stage, l.p50_us, l.p99_us, l.max_us, l.count
        );
    }
    println!(
        "queries:    {} answered, {} bad",
        s.queries_answered, s.bad_requests
    );
    if s.model_version == 0 {
        println!("model:      none yet");
    } else {
        println!(
            "model:      version {} ({} frame(s) fused; {} removal(s) modelled without perception, \
             {} change(s) by perceiving their region only)",
            s.model_version, s.model_frames, s.removals_modelled, s.regions_modelled
        );
    }
    println!(
        "priors:     density × {:.3} ({} measured masses), friction × {:.3} ({} breakaways)",
        s.density_scale, s.observations[0], s.friction_scale, s.observations[1]
    );
}

/// Where `stictiond` is: `$STICTIOND`, else beside this executable.
fn stictiond_path() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("STICTIOND") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let path = exe.with_file_name("stictiond");
    if path.exists() {
        Ok(path)
    } else {
        anyhow::bail!(
            "stictiond is not beside {} (build the whole workspace: cargo build --release), \
             nor named by $STICTIOND",
            exe.display()
        )
    }
}

/// Stops the daemon when the demo ends, however it ends.
struct DaemonGuard(Child);

impl Drop for DaemonGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let pid = rustix::process::Pid::from_raw(self.0.id() as i32);
            if let Some(pid) = pid {
                let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
            }
            let deadline = Instant::now() + Duration::from_secs(5);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.0.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn demo(ipc_config: Option<&Path>) -> Result<(), Failure> {
    let dir = tempfile::tempdir().context("cannot make a temporary directory")?;
    let recording = dir.path().join("demo.bag");
    std::fs::write(&recording, DEMO_RECORDING).context("cannot write the demo recording")?;
    let config = dir.path().join("stictiond.toml");
    std::fs::write(&config, "# stiction demo: built-in defaults\n")?;
    let prefix = format!("stiction-demo-{}", std::process::id());
    let names = ServiceNames::new(&prefix).map_err(anyhow::Error::from)?;

    let stictiond = stictiond_path()?;
    println!("== starting {} --prefix {prefix}", stictiond.display());
    let mut command = Command::new(&stictiond);
    command
        .arg("--config")
        .arg(&config)
        .arg("--prefix")
        .arg(&prefix)
        .arg("--state-dir")
        .arg(dir.path().join("state"));
    if std::env::var_os("STICTION_LOG").is_none() {
        command.env("STICTION_LOG", "warn");
    }
    let daemon = DaemonGuard(
        command
            .spawn()
            .with_context(|| format!("cannot start {}", stictiond.display()))?,
    );

    let client = wait_for_daemon(&names, ipc_config, Duration::from_secs(10))?;
    println!(
        "== replaying the bundled recording (librealsense .bag, 424x240, 6 frames), at a quarter \
         of its rate: the daemon drops the frames that come while it builds a model, and the \
         first build of a new daemon is its slowest"
    );
    let options = ReplayOptions {
        pacing: Pacing::Rate(DEMO_RATE),
        looped: false,
        world_from_camera: Some(Pose {
            translation: [0.0, 0.0, 1.6],
            rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
        }),
    };
    // The publisher stays until the daemon has taken what was sent (it keeps only the
    // newest, so some may be counted as dropped rather than accepted).
    let (report, status) = replay_file(
        &names,
        ipc_config,
        &recording,
        &options,
        &AtomicBool::new(false),
        |report| {
            let deadline = Instant::now() + Duration::from_secs(5);
            Ok(loop {
                let s = client.status(Duration::from_secs(1))?.body;
                if s.frames_received >= report.frames || Instant::now() > deadline {
                    break s;
                }
                std::thread::sleep(Duration::from_millis(20));
            })
        },
    )?;
    let status = if status.frames_received >= report.frames {
        settled(&client, Duration::from_secs(10))?
    } else {
        status
    };
    println!(
        "== published {} frame(s); the daemon reports:\n",
        report.frames
    );
    print_status(&status);
    if status.frames_received < report.frames {
        return Err(Failure(
            EXIT_FAILURE,
            anyhow::anyhow!(
                "the daemon received {} of {} frames",
                status.frames_received,
                report.frames
            ),
        ));
    }
    // The controller's cycle: ask, take it out, report it.
    println!("\n== the controller asks for the cheapest object (stiction query best)");
    let model = client.wait_for_version(0, Duration::from_secs(30))?.body;
    let best = client.best(None, Duration::from_secs(2))?.body;
    let Some(best) = best else {
        return Err(Failure(
            EXIT_FAILURE,
            anyhow::anyhow!("model {model}: no object is extractable within the limits"),
        ));
    };
    let [dx, dy, dz] = best.direction;
    println!(
        "model {model}: object {} at {:.1} N along ({dx:.2}, {dy:.2}, {dz:.2}), wrist torque \
         {:.1} N·m, {:.1} N under the force limit",
        best.object, best.newtons, best.torque_nm, best.force_margin_n
    );
    println!(
        "== the robot pulls it out and reports it (stiction extracted {}; no wrist sensor in \
         the demo, so no measurements)",
        best.object
    );
    let r = client
        .extracted(best.object, true, None, None, Duration::from_secs(2))?
        .body;
    println!(
        "journal entry {}: object {} taken out (model {}); ids of objects taken out are never \
         given again",
        r.entry, r.object, r.model_version
    );
    drop(client);
    drop(daemon);
    // The daemon's model fuses the last frames it took; offline, the first as many.
    let frames = (status.model_frames as usize).clamp(1, report.frames as usize);
    println!(
        "\n== the objects in the recording, and the best extraction (stiction analyze --frames \
         {frames}, as many frames as the daemon's model fused: the daemon's perception and \
         mechanics, offline; other frames, other noise)\n"
    );
    let options = AnalyzeOptions {
        recording: recording.clone(),
        frames,
        pose: Some(PoseSetting::Fixed(Pose {
            translation: [0.0, 0.0, 1.6],
            rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
        })),
        config_pose: PoseSetting::Auto,
        params: Default::default(),
        mechanics: MechanicsParams::default(),
        limits: MechanicsParams::default().limits,
        along: Vec::new(),
    };
    let analysis = analyze::analyze(&options).map_err(|e| Failure(EXIT_FAILURE, e.into()))?;
    print!("{}", analysis.table());
    if analysis.mechanics.best().is_none() {
        return Err(Failure(
            EXIT_FAILURE,
            anyhow::anyhow!("no object of the demo recording can be extracted"),
        ));
    }
    println!("\n== demo complete: daemon stopped");
    Ok(())
}

/// The pace of the demo's replay, against the recording's own.
const DEMO_RATE: f64 = 0.25;

/// The daemon's status once its model has settled: it has a model, and neither a new model
/// came nor a frame was taken for three times the daemon's pause before it models the
/// frames it has gathered ([`stiction_service::model::QUIET`]); or at `timeout`.
fn settled(client: &QueryClient, timeout: Duration) -> Result<StatusReport, Failure> {
    let deadline = Instant::now() + timeout;
    let calm = 3 * stiction_service::model::QUIET;
    let mut last = client.status(Duration::from_secs(1))?.body;
    let mut since = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(50));
        let s = client.status(Duration::from_secs(1))?.body;
        if (s.model_version, s.frames_modelled) != (last.model_version, last.frames_modelled) {
            since = Instant::now();
        }
        last = s;
        if (last.model_version > 0 && since.elapsed() >= calm) || Instant::now() > deadline {
            return Ok(last);
        }
    }
}

fn wait_for_daemon(
    names: &ServiceNames,
    ipc_config: Option<&Path>,
    timeout: Duration,
) -> Result<QueryClient, Failure> {
    let deadline = Instant::now() + timeout;
    loop {
        match QueryClient::connect(names, ipc_config) {
            Ok(c) => {
                if c.status(Duration::from_millis(500)).is_ok() {
                    return Ok(c);
                }
            }
            Err(QueryError::NoDaemon { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        if Instant::now() > deadline {
            return Err(Failure(
                EXIT_FAILURE,
                anyhow::anyhow!("stictiond did not come up within {} s", timeout.as_secs()),
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
