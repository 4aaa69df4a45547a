//! Recordings of every format, through a real `stiction replay` process, into a real
//! `stictiond`, crossing shared memory bit-exactly.

use std::time::Duration;

use iceoryx2::prelude::PortFactory;
use stiction_client::recording;
use stiction_shared::StatusReport;
use stiction_shared::services::{self, Access};
use stiction_tests::{Daemon, crc32_of, realsense_fixture, run, spawn, wait_for};

const POSE: &str = "0.1 -0.2 1.6 1 0 0 0";

/// The replay speed of the round trips. The fixtures' frames are a few tens of ms apart,
/// and a daemon's queue holds two (`services::FRAME_BUFFER`): a daemon not scheduled for
/// two frame periods (two cores shared by the whole test suite) loses the oldest, as the
/// frame contract allows, but that is not what these tests check (a clean-clone CI run
/// received 3 of 4 frames). A fifth of the speed gives it five times as long.
const RATE: &str = "0.2";

fn replay(daemon: &Daemon, file: &std::path::Path) -> std::process::Output {
    let out = run(
        "stiction",
        &[
            "--prefix",
            &daemon.prefix,
            "replay",
            file.to_str().unwrap(),
            "--rate",
            RATE,
            "--world-from-camera",
            POSE,
        ],
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn check_daemon_saw(status: &StatusReport, meta: &serde_json::Value, frames: &[Vec<u16>]) {
    let n = frames.len() as u64;
    assert_eq!(status.frames_received, n, "{status:?}");
    assert_eq!(status.rejected_total(), 0, "{status:?}");
    assert_eq!(
        status.frames_accepted + status.frames_dropped,
        n,
        "{status:?}"
    );
    let last = status.last_frame.as_ref().expect("a last frame");
    assert_eq!(last.sequence, n, "replay numbers frames from 1");
    assert_eq!(
        last.payload_crc32,
        Some(crc32_of(frames.last().unwrap())),
        "the daemon saw the last frame's exact pixels"
    );
    assert_eq!(u64::from(last.width), meta["width"].as_u64().unwrap());
    assert_eq!(u64::from(last.height), meta["height"].as_u64().unwrap());
    assert_eq!(
        u64::from(last.depth_scale_m.to_bits()),
        meta["depth_scale_f32_bits"].as_u64().unwrap()
    );
    let bits: Vec<u64> = last
        .intrinsics
        .iter()
        .map(|v| u64::from(v.to_bits()))
        .collect();
    let want: Vec<u64> = meta["intrinsics_f32_bits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(bits, want, "intrinsics crossed bit-exactly");
    assert_eq!(
        u64::from(last.distortion.0),
        meta["model"].as_u64().unwrap()
    );
}

/// Replays a librealsense recording into one daemon while `stiction record` captures what
/// crosses shared memory; then replays that capture into a second daemon.
fn round_trip(ext: &str) {
    let (path, meta, frames) = realsense_fixture(ext);
    let n = frames.len() as u64;

    let first = Daemon::start("pipe", "");
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("captured.stcap");
    let recorder = spawn(
        "stiction",
        &[
            "--prefix",
            &first.prefix,
            "record",
            capture.to_str().unwrap(),
            "--frames",
            &n.to_string(),
        ],
    );
    // The recorder must be subscribed before frames flow.
    let node = services::create_node("probe", None, false).unwrap();
    let frame_service = services::frames(&node, &first.names, Access::Open).unwrap();
    let subscribed = wait_for(Duration::from_secs(10), || {
        (frame_service.dynamic_config().number_of_subscribers() >= 2).then_some(())
    });
    assert!(subscribed.is_some(), "the recorder did not subscribe");
    replay(&first, &path);
    let status = first.status_when(Duration::from_secs(5), |s| s.frames_received >= n);
    check_daemon_saw(&status, &meta, &frames);
    let out = recorder.wait(Duration::from_secs(10));
    assert!(
        out.status.success(),
        "record failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Every frame the recorder took from shared memory is the librealsense frame, with the
    // replayed pose stamped on it.
    let captured: Vec<_> = recording::open(&capture)
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(captured.len(), frames.len());
    for (i, (got, want)) in captured.iter().zip(&frames).enumerate() {
        assert!(got.depth == *want, "captured frame {i} differs");
        assert_eq!(got.header.sequence, i as u64 + 1);
        let pose = got.header.pose().expect("a pose");
        assert_eq!(pose.translation, [0.1, -0.2, 1.6]);
        assert_eq!(pose.rotation_xyzw, [1.0, 0.0, 0.0, 0.0]);
    }

    // The capture replays like the original.
    let second = Daemon::start("pipe", "");
    let out = run(
        "stiction",
        &[
            "--prefix",
            &second.prefix,
            "replay",
            capture.to_str().unwrap(),
            "--rate",
            RATE,
        ],
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "replay of the capture failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let status = second.status_when(Duration::from_secs(5), |s| s.frames_received >= n);
    check_daemon_saw(&status, &meta, &frames);
}

#[test]
fn a_ros1_bag_crosses_to_the_daemon_and_back_through_a_capture() {
    round_trip("bag");
}

#[test]
fn a_ros2_db3_crosses_to_the_daemon_and_back_through_a_capture() {
    round_trip("db3");
}

#[test]
fn the_demo_runs_end_to_end() {
    let out = run("stiction", &["demo"], Duration::from_secs(60));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "demo failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("6 received"), "{stdout}");
    // The cycle through the daemon: asked (of the model it settled on, once it had taken
    // every frame), taken out, journaled.
    assert!(stdout.contains("while it was busy"), "{stdout}");
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("model ") && l.contains(": object ")),
        "{stdout}"
    );
    assert!(stdout.contains("journal entry 1: object "), "{stdout}");
    // The objects of the bundled pile (a block, a log, a lumber and the brick on it) and the
    // best extraction.
    assert!(stdout.contains("4 object(s)"), "{stdout}");
    assert!(stdout.contains("cylinder"), "{stdout}");
    assert!(stdout.contains("best: object"), "{stdout}");
    assert!(stdout.contains("demo complete"), "{stdout}");
}

#[test]
fn a_replay_stays_until_a_paused_daemon_has_taken_its_last_frames() {
    // iceoryx2 drops what a subscriber has not taken in from a publisher that has gone. A
    // daemon paused (SIGSTOP) while a recording is replayed as fast as possible: with
    // `--linger 0` the replay is gone when the daemon resumes, and so are its frames; with a
    // linger the daemon, resumed within it, takes the newest (its queue holds two).
    use rustix::process::{Pid, Signal, kill_process};

    let (path, _meta, frames) = realsense_fixture("db3");
    for linger in ["0", "3"] {
        let lingers = linger != "0";
        let daemon = Daemon::start("linger", "");
        let pid = Pid::from_child(&daemon.process.child);
        kill_process(pid, Signal::STOP).unwrap();
        let args = [
            "--prefix",
            &daemon.prefix,
            "replay",
            path.to_str().unwrap(),
            "--as-fast-as-possible",
            "--world-from-camera",
            POSE,
            "--linger",
            linger,
        ];
        let replay = spawn("stiction", &args);
        let out = if lingers {
            // Published within the first second; the daemon resumes while the replay stays.
            std::thread::sleep(Duration::from_millis(1500));
            kill_process(pid, Signal::CONT).unwrap();
            replay.wait(Duration::from_secs(30))
        } else {
            let out = replay.wait(Duration::from_secs(30));
            kill_process(pid, Signal::CONT).unwrap();
            out
        };
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s = daemon.status_when(Duration::from_secs(2), |s| s.frames_received >= 1);
        if lingers {
            assert!(s.frames_received >= 1, "--linger {linger}: {s:?}");
            let last = s.last_frame.as_ref().expect("a last frame");
            assert_eq!(last.sequence, frames.len() as u64, "{s:?}");
        } else {
            assert_eq!(s.frames_received, 0, "--linger 0: {s:?}");
        }
    }
}
