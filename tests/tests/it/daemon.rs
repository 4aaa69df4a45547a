//! The daemon as systemd and an operator see it: notifications, clean stops, a stalled
//! camera.

use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use stiction_client::FramePublisher;
use stiction_shared::{FrameHeader, Intrinsics};
use stiction_tests::{Daemon, Process, bin, unique_prefix};

/// Reads notify datagrams until one contains `want` or `timeout` passes.
fn expect_notify(
    socket: &UnixDatagram,
    want: &str,
    timeout: Duration,
    seen: &mut Vec<String>,
) -> bool {
    let deadline = Instant::now() + timeout;
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline {
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        if let Ok(n) = socket.recv(&mut buf) {
            let text = String::from_utf8_lossy(&buf[..n]).into_owned();
            let hit = text.lines().any(|l| l == want || l.starts_with(want));
            seen.push(text);
            if hit {
                return true;
            }
        }
    }
    false
}

#[test]
fn systemd_sees_ready_watchdog_status_and_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    let prefix = unique_prefix("systemd");
    let child = Command::new(bin("stictiond"))
        .args([
            "--prefix",
            &prefix,
            "--state-dir",
            dir.path().join("state").to_str().unwrap(),
        ])
        .env("NOTIFY_SOCKET", &socket_path)
        // A 400 ms watchdog: the daemon must feed it at least every 200 ms.
        .env("WATCHDOG_USEC", "400000")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut daemon = Process { child };
    let mut seen = Vec::new();
    assert!(
        expect_notify(&socket, "READY=1", Duration::from_secs(10), &mut seen),
        "{seen:?}"
    );
    let fed_at = Instant::now();
    for _ in 0..3 {
        assert!(
            expect_notify(&socket, "WATCHDOG=1", Duration::from_millis(400), &mut seen),
            "{seen:?}"
        );
    }
    assert!(
        fed_at.elapsed() < Duration::from_millis(1200),
        "fed at half the period"
    );
    assert!(
        seen.iter().any(|m| m.contains("STATUS=no camera")),
        "{seen:?}"
    );
    // SIGTERM: STOPPING, and a clean exit.
    let code = {
        let stopping = std::thread::scope(|s| {
            let waiter = s.spawn(|| {
                let mut more = Vec::new();
                let ok = expect_notify(&socket, "STOPPING=1", Duration::from_secs(5), &mut more);
                (ok, more)
            });
            std::thread::sleep(Duration::from_millis(50));
            let code = daemon.terminate(Duration::from_secs(5));
            (waiter.join().unwrap(), code)
        });
        let ((ok, more), code) = stopping;
        assert!(ok, "no STOPPING=1: {more:?}");
        code
    };
    assert_eq!(code, Some(0), "stictiond exits 0 on SIGTERM");
}

#[test]
fn sigint_stops_the_daemon_cleanly() {
    let mut daemon = Daemon::start("sigint", "");
    let pid = rustix::process::Pid::from_raw(daemon.process.child.id() as i32).unwrap();
    rustix::process::kill_process(pid, rustix::process::Signal::INT).unwrap();
    let status = stiction_tests::wait_for(Duration::from_secs(5), || {
        daemon.process.child.try_wait().ok().flatten()
    });
    assert_eq!(status.and_then(|s| s.code()), Some(0));
}

#[test]
fn a_connected_publisher_that_goes_quiet_is_reported_stalled() {
    let daemon = Daemon::start(
        "stall",
        "[daemon]\ntick_ms = 20\n[frames]\nstall_timeout_ms = 150\n",
    );
    let mut publisher = FramePublisher::new(&daemon.names, None, 16).unwrap();
    let header = |s| {
        FrameHeader::new(
            s,
            4,
            4,
            0.001,
            Intrinsics::pinhole(4.0, 4.0, 2.0, 2.0),
            None,
        )
    };
    publisher.publish(header(1), &[1000; 16]).unwrap();
    let s = daemon.status_when(Duration::from_secs(5), |s| {
        s.publisher_connected && s.camera_stalled
    });
    assert!(s.publisher_connected && s.camera_stalled, "{s:?}");
    publisher.publish(header(2), &[1000; 16]).unwrap();
    let s = daemon.status_when(Duration::from_secs(5), |s| !s.camera_stalled);
    assert!(!s.camera_stalled && s.frames_accepted == 2, "{s:?}");
    drop(publisher);
    let s = daemon.status_when(Duration::from_secs(5), |s| !s.publisher_connected);
    assert!(
        !s.publisher_connected && !s.camera_stalled,
        "a gone publisher is not a stalled one: {s:?}"
    );
}
