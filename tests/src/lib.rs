//! Helpers for stiction's cross-process tests: the built binaries, unique prefixes, a real
//! daemon under test, the librealsense fixtures; and [`score`], perception against the
//! simulator's truth (the `stiction-eval` command and its CI subset).
//!
//! Anything that could hang is bounded: every wait has a deadline, and every child process
//! is stopped when its handle drops.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

pub mod eval;
pub mod lccp;
pub mod mechanics_eval;
pub mod region_eval;
pub mod score;

use stiction_client::QueryClient;
use stiction_shared::{ServiceNames, StatusReport};

/// The directory of the binaries built with the running test (`target/debug` or
/// `target/release`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable has a path");
    let mut dir = exe.parent().expect("in a directory").to_owned();
    if dir.ends_with("deps") {
        dir.pop();
    }
    dir
}

/// A binary of the workspace; panics with what to do when it has not been built.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --workspace --bins` (tests/run does) before these tests",
        path.display()
    );
    path
}

/// A service prefix no other test, run or process uses.
pub fn unique_prefix(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!(
        "stiction-test-{tag}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// The generated librealsense fixtures (`tests/fixtures/generated`).
pub fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/generated")
}

/// One fixture file; panics with what to do when the fixtures were not generated.
pub fn fixture(name: &str) -> PathBuf {
    let path = fixtures_dir().join(name);
    assert!(
        path.exists(),
        "fixture {} is missing: run tests/run, which writes it with pyrealsense2",
        path.display()
    );
    path
}

/// The generated recording of one format (`bag` or `db3`), with its reference JSON and
/// frames.
pub fn realsense_fixture(ext: &str) -> (PathBuf, serde_json::Value, Vec<Vec<u16>>) {
    let dir = fixtures_dir();
    let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| {
        panic!(
            "{}: {e}: run tests/run, which writes the fixtures with pyrealsense2",
            dir.display()
        )
    });
    let recording = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == ext))
        .unwrap_or_else(|| panic!("no .{ext} fixture in {}: run tests/run", dir.display()));
    // Stems hold dots (rs-2.56.5.9235.bag): build sibling names as strings.
    let stem = recording.to_str().expect("UTF-8 path");
    let stem = &stem[..stem.len() - ext.len() - 1];
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(format!("{stem}.json")).expect("the fixture's JSON"))
            .expect("valid JSON");
    let raw = std::fs::read(format!("{stem}.frames.bin")).expect("the fixture's frames");
    let pixels = (meta["width"].as_u64().unwrap() * meta["height"].as_u64().unwrap()) as usize;
    let frames = raw
        .chunks_exact(pixels * 2)
        .map(|f| {
            f.chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect()
        })
        .collect();
    (recording, meta, frames)
}

/// Polls `check` until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut check: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = check() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A child process stopped (SIGTERM, then SIGKILL) when dropped.
#[derive(Debug)]
pub struct Process {
    /// The child.
    pub child: Child,
}

impl Process {
    /// Sends SIGTERM and waits up to `timeout` for the exit; returns the exit code
    /// (`None` if it had to be killed or died by a signal).
    pub fn terminate(&mut self, timeout: Duration) -> Option<i32> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return status.code();
        }
        signal(&self.child, rustix::process::Signal::TERM);
        let status = wait_for(timeout, || self.child.try_wait().ok().flatten());
        match status {
            Some(s) => s.code(),
            None => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                None
            }
        }
    }

    /// Waits up to `timeout` for the child to exit by itself; kills it otherwise.
    pub fn wait(mut self, timeout: Duration) -> Output {
        let done = wait_for(timeout, || self.child.try_wait().ok().flatten());
        if done.is_none() {
            let _ = self.child.kill();
        }
        let child = std::mem::replace(&mut self.child, Command::new("true").spawn().unwrap());
        let out = child.wait_with_output().expect("the child's output");
        assert!(
            done.is_some(),
            "the child did not exit within {timeout:?}: {out:?}"
        );
        out
    }
}

fn signal(child: &Child, signal: rustix::process::Signal) {
    if let Some(pid) = rustix::process::Pid::from_raw(child.id() as i32) {
        let _ = rustix::process::kill_process(pid, signal);
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        self.terminate(Duration::from_secs(5));
    }
}

/// Spawns a workspace binary with piped output.
pub fn spawn(name: &str, args: &[&str]) -> Process {
    let child = Command::new(bin(name))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
    Process { child }
}

/// Runs a workspace binary to completion (at most `timeout`).
pub fn run(name: &str, args: &[&str], timeout: Duration) -> Output {
    spawn(name, args).wait(timeout)
}

/// [`run`], panicking with its stderr unless it succeeds.
pub fn run_ok(name: &str, args: &[&str], timeout: Duration) -> Output {
    let out = run(name, args, timeout);
    assert!(
        out.status.success(),
        "{name} {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A real `stictiond` on its own prefix, config and state directory.
#[derive(Debug)]
pub struct Daemon {
    /// Its prefix.
    pub prefix: String,
    /// The names of its services.
    pub names: ServiceNames,
    /// The process.
    pub process: Process,
    /// Its config and state live here.
    pub dir: tempfile::TempDir,
}

impl Daemon {
    /// Starts a daemon with `config` (TOML; `daemon.prefix` and `daemon.state_dir` are set
    /// from the command line) and waits until it answers status.
    pub fn start(tag: &str, config: &str) -> Daemon {
        let prefix = unique_prefix(tag);
        let dir = tempfile::tempdir().expect("a temporary directory");
        let config_path = dir.path().join("stictiond.toml");
        std::fs::write(&config_path, config).expect("write the config");
        let state = dir.path().join("state");
        // The log goes to a file, not a pipe nobody reads: a full pipe would block the
        // daemon mid-frame.
        let log = std::fs::File::create(dir.path().join("stictiond.log")).expect("the log file");
        let child = Command::new(bin("stictiond"))
            .args([
                "--config",
                config_path.to_str().unwrap(),
                "--prefix",
                &prefix,
            ])
            .args(["--state-dir", state.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start stictiond");
        let process = Process { child };
        let names = ServiceNames::new(&prefix).unwrap();
        let mut daemon = Daemon {
            prefix,
            names,
            process,
            dir,
        };
        let up = wait_for(Duration::from_secs(10), || {
            QueryClient::connect(&daemon.names, None)
                .ok()
                .and_then(|c| c.status(Duration::from_millis(500)).ok())
        });
        if up.is_none() {
            let code = daemon.process.terminate(Duration::from_secs(2));
            let log = std::fs::read_to_string(daemon.dir.path().join("stictiond.log"));
            panic!(
                "stictiond did not come up (exit {code:?}): {}",
                log.unwrap_or_default()
            );
        }
        daemon
    }

    /// Kills it with SIGKILL (no chance to clean up) and starts it again with the same
    /// prefix, config and state directory; waits until it answers status.
    pub fn kill_and_restart(&mut self) {
        let _ = self.process.child.kill();
        let _ = self.process.child.wait();
        let config_path = self.dir.path().join("stictiond.toml");
        let state = self.dir.path().join("state");
        let log = std::fs::OpenOptions::new()
            .append(true)
            .open(self.dir.path().join("stictiond.log"))
            .expect("the log file");
        let child = Command::new(bin("stictiond"))
            .args([
                "--config",
                config_path.to_str().unwrap(),
                "--prefix",
                &self.prefix,
            ])
            .args(["--state-dir", state.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("restart stictiond");
        self.process = Process { child };
        let up = wait_for(Duration::from_secs(10), || {
            QueryClient::connect(&self.names, None)
                .ok()
                .and_then(|c| c.status(Duration::from_millis(500)).ok())
        });
        assert!(
            up.is_some(),
            "stictiond did not come back: {}",
            std::fs::read_to_string(self.dir.path().join("stictiond.log")).unwrap_or_default()
        );
    }

    /// Replays `recording` into it at a quarter of its recorded pace with `stiction replay`,
    /// so that the model's worker (at a lower priority, on a machine busy with other
    /// tests) takes every frame; panics with its stderr when that fails.
    pub fn replay(&self, recording: &std::path::Path) {
        let out = run(
            "stiction",
            &[
                "--prefix",
                &self.prefix,
                "replay",
                recording.to_str().unwrap(),
                "--rate",
                "0.25",
            ],
            Duration::from_secs(30),
        );
        assert!(
            out.status.success(),
            "stiction replay {}: {}",
            recording.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// Its state directory.
    pub fn state_dir(&self) -> PathBuf {
        self.dir.path().join("state")
    }

    /// A query client for it.
    pub fn client(&self) -> QueryClient {
        QueryClient::connect(&self.names, None).expect("connect to the daemon")
    }

    /// Its status now.
    pub fn status(&self) -> StatusReport {
        self.client()
            .status(Duration::from_secs(2))
            .expect("status")
            .body
    }

    /// Waits until its status satisfies `done`; returns the last status either way.
    pub fn status_when(
        &self,
        timeout: Duration,
        done: impl Fn(&StatusReport) -> bool,
    ) -> StatusReport {
        let client = self.client();
        let mut last = None;
        wait_for(timeout, || {
            let s = client.status(Duration::from_secs(2)).ok()?.body;
            let ok = done(&s);
            last = Some(s);
            ok.then_some(())
        });
        last.expect("at least one status")
    }
}

/// Writes a simulated pile `seed` (`objects` objects, `frames` frames of every state, full
/// D435 noise, the default camera, its pose in the frames, no hold tests) into `dir`; with
/// `remove_sequence`, the objects are then taken out one by one, topmost first.
pub fn simulated_sequence(
    dir: &std::path::Path,
    seed: u64,
    objects: usize,
    frames: usize,
    remove_sequence: bool,
) -> Result<stiction_sim::output::Sequence, stiction_sim::output::OutputError> {
    simulated_view(dir, seed, objects, frames, remove_sequence, None)
}

/// [`simulated_sequence`] seen from `eye` (m, looking at the default target) instead of the
/// default camera: the same seed settles the same pile, so two eyes see one pile from two
/// places.
pub fn simulated_view(
    dir: &std::path::Path,
    seed: u64,
    objects: usize,
    frames: usize,
    remove_sequence: bool,
    eye: Option<[f64; 3]>,
) -> Result<stiction_sim::output::Sequence, stiction_sim::output::OutputError> {
    use stiction_sim::output::{self, Options};
    let mut camera = output::default_camera();
    if let Some(eye) = eye {
        camera.world_from_camera =
            stiction_sim::render::look_at(eye, stiction_sim::render::DEFAULT_TARGET).map_err(
                |e| stiction_sim::output::OutputError::Camera(format!("eye {eye:?}: {e}")),
            )?;
    }
    let options = Options {
        seed,
        objects,
        frames,
        camera,
        noise: stiction_sim::render::Noise::D435,
        pose_known: true,
        remove_sequence,
        cap_n: None,
        tolerance_n: 0.05,
    };
    output::generate(
        &stiction_sim::catalogue::Catalogue::builtin(),
        &options,
        dir,
    )
}

/// The simulator's default eye orbited by `degrees` about the vertical through its
/// default target (for [`simulated_view`]).
pub fn orbit(degrees: f64) -> [f64; 3] {
    let [ex, ey, ez] = stiction_sim::render::DEFAULT_EYE;
    let [tx, ty, _] = stiction_sim::render::DEFAULT_TARGET;
    let (s, c) = degrees.to_radians().sin_cos();
    let (dx, dy) = (ex - tx, ey - ty);
    [tx + c * dx - s * dy, ty + s * dx + c * dy, ez]
}

/// The nearest true object (its id) to centre of mass `com`, within 10 cm.
pub fn nearest_true(truth: &stiction_sim::truth::Truth, com: [f64; 3]) -> Option<usize> {
    truth
        .objects
        .iter()
        .map(|o| {
            let d: f64 = (0..3).map(|i| (o.centre_of_mass[i] - com[i]).powi(2)).sum();
            (d.sqrt(), o.id)
        })
        .filter(|(d, _)| *d <= 0.10)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, id)| id)
}

/// Every frame of the capture of `seq`, written into `dir`.
pub fn sequence_frames(
    dir: &std::path::Path,
    seq: &stiction_sim::output::Sequence,
) -> Vec<stiction_client::recording::RecordedFrame> {
    stiction_client::recording::open(&dir.join(&seq.capture))
        .expect("the simulator's capture opens")
        .map(|f| f.expect("the simulator's frames read"))
        .collect()
}

/// The frames of `frames` that show `step`'s state, in order.
pub fn step_frames<'a>(
    frames: &'a [stiction_client::recording::RecordedFrame],
    step: &stiction_sim::output::Step,
) -> Vec<&'a stiction_client::recording::RecordedFrame> {
    frames
        .iter()
        .filter(|f| step.frames.contains(&f.header.sequence))
        .collect()
}

/// Shows recorded frames to a daemon as its camera would: numbered afresh from 1, and 150
/// ms apart, slowly enough that the model's low-priority worker takes each one on a busy
/// machine.
pub struct Camera {
    publisher: stiction_client::FramePublisher,
    sequence: u64,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

impl Camera {
    /// A camera of `pixels`-pixel frames for `daemon`.
    pub fn new(daemon: &Daemon, pixels: usize) -> Self {
        Self {
            publisher: stiction_client::FramePublisher::new(&daemon.names, None, pixels)
                .expect("a frame publisher"),
            sequence: 0,
        }
    }

    /// The sequence number the last frame shown was published with.
    pub fn sequence(&self) -> u64 {
        self.sequence
    }

    /// Publishes `frame` as the next one, then waits 150 ms.
    pub fn show(&mut self, frame: &stiction_client::recording::RecordedFrame) {
        self.sequence += 1;
        let mut header = frame.header;
        header.sequence = self.sequence;
        self.publisher
            .publish(header, &frame.depth)
            .expect("the frame is published");
        std::thread::sleep(Duration::from_millis(150));
    }
}

/// [`simulated_sequence`] of one state; returns the capture's path.
pub fn simulated_capture(
    dir: &std::path::Path,
    seed: u64,
    objects: usize,
    frames: usize,
) -> PathBuf {
    let seq = simulated_sequence(dir, seed, objects, frames, false)
        .expect("the simulator writes the pile");
    dir.join(&seq.capture)
}

/// CRC-32 of depth pixels as the daemon computes it (little-endian bytes).
pub fn crc32_of(depth: &[u16]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    for v in depth {
        h.update(&v.to_le_bytes());
    }
    h.finalize()
}
