//! The command lines, as a user meets them: no daemon, bad configs, bad recordings.

use std::time::{Duration, Instant};

use stiction_client::recording::capture::CaptureWriter;
use stiction_shared::{FrameHeader, Intrinsics};
use stiction_tests::{realsense_fixture, run, unique_prefix};

/// A finished capture of three 4×4 frames; returns the file's bytes.
fn three_frame_capture(path: &std::path::Path, finish: bool) -> Vec<u8> {
    let mut w = CaptureWriter::create(path).unwrap();
    let header = FrameHeader::new(
        1,
        4,
        4,
        0.001,
        Intrinsics::pinhole(4.0, 4.0, 2.0, 2.0),
        None,
    );
    for s in 1..=3 {
        w.write(
            &FrameHeader {
                sequence: s,
                ..header
            },
            &[1000u16; 16],
        )
        .unwrap();
    }
    if finish {
        w.finish().unwrap();
    }
    std::fs::read(path).unwrap()
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn status_without_a_daemon_fails_fast_naming_the_prefix() {
    let prefix = unique_prefix("nobody");
    let started = Instant::now();
    let out = run(
        "stiction",
        &["--prefix", &prefix, "status"],
        Duration::from_secs(10),
    );
    let took = started.elapsed();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(&format!("no stictiond is running at prefix '{prefix}'")),
        "{}",
        stderr(&out)
    );
    assert!(took < Duration::from_secs(1), "took {took:?}");
}

#[test]
fn the_daemon_refuses_a_bad_config_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    for (text, expected) in [
        (
            "[frames]\nstall_timeout = 100\n",
            "frames.stall_timeout: unknown field",
        ),
        (
            "[frames]\nstall_timeout_ms = 1\n",
            "frames.stall_timeout_ms: must be between 10 and 600000, got 1",
        ),
        (
            "[camera]\nworld_from_camera = \"0 0 1 2 0 0 0\"\n",
            "camera.world_from_camera",
        ),
        (
            "[model]\nfuse_frames = 3\nquick_frames = 4\n",
            "model.quick_frames: must be between 1 and fuse_frames (3), got 4",
        ),
        ("[model.refine]\nrange = [2.0, 4.0]\n", "model.refine.range"),
        (
            "[model.identity]\noverlap = 0.0\n",
            "model.identity.overlap",
        ),
    ] {
        std::fs::write(&config, text).unwrap();
        let out = run(
            "stictiond",
            &[
                "--config",
                config.to_str().unwrap(),
                "--prefix",
                &unique_prefix("cfg"),
            ],
            Duration::from_secs(10),
        );
        assert_eq!(out.status.code(), Some(2), "{text}: {}", stderr(&out));
        assert!(stderr(&out).contains(expected), "{text}: {}", stderr(&out));
        assert!(
            stderr(&out).contains("bad.toml"),
            "names the file: {}",
            stderr(&out)
        );
    }
}

#[test]
fn replaying_a_broken_recording_exits_3_naming_file_and_frame() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("broken");
    let replay = |path: &std::path::Path| {
        run(
            "stiction",
            &[
                "--prefix",
                &prefix,
                "replay",
                path.to_str().unwrap(),
                "--as-fast-as-possible",
            ],
            Duration::from_secs(30),
        )
    };

    // Missing, and not a recording at all.
    let missing = dir.path().join("missing.bag");
    let out = replay(&missing);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("missing.bag: cannot open"),
        "{}",
        stderr(&out)
    );
    let junk = dir.path().join("junk.bag");
    std::fs::write(&junk, b"not a bag at all").unwrap();
    let out = replay(&junk);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("junk.bag: not a recording"),
        "{}",
        stderr(&out)
    );

    // A librealsense bag cut in half.
    let (bag, _, _) = realsense_fixture("bag");
    let bytes = std::fs::read(&bag).unwrap();
    let cut = dir.path().join("cut.bag");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = replay(&cut);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("cut.bag: frame 0: the bag is cut short"),
        "{}",
        stderr(&out)
    );

    // A capture with a flipped bit in its second frame.
    let capture = dir.path().join("flipped.stcap");
    let mut bytes = three_frame_capture(&capture, true);
    let offsets = stiction_client::recording::capture::read_index(&capture)
        .unwrap()
        .unwrap();
    bytes[offsets[1] as usize + 40] ^= 1;
    std::fs::write(&capture, &bytes).unwrap();
    let out = replay(&capture);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("flipped.stcap: frame 1: checksum mismatch"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_capture_cut_by_a_crash_replays_its_complete_frames_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let capture = dir.path().join("crashed.stcap");
    let bytes = three_frame_capture(&capture, false);
    std::fs::write(&capture, &bytes[..bytes.len() - 7]).unwrap();
    let out = run(
        "stiction",
        &[
            "--prefix",
            &unique_prefix("crash"),
            "replay",
            capture.to_str().unwrap(),
            "--as-fast-as-possible",
        ],
        Duration::from_secs(30),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("published 2 frame(s)"));
    assert!(
        stderr(&out).contains("ends inside frame 2"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn bad_arguments_exit_2() {
    let out = run(
        "stiction",
        &["replay", "x.bag", "--world-from-camera", "0 0 1 1 0 0 1"],
        Duration::from_secs(10),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("--world-from-camera"),
        "{}",
        stderr(&out)
    );
    let out = run(
        "stiction",
        &["--prefix", "bad prefix", "status"],
        Duration::from_secs(10),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let out = run(
        "stiction",
        &["wait", "--timeout-s", "0"],
        Duration::from_secs(10),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--timeout-s"), "{}", stderr(&out));
}
