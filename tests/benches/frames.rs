//! Frame transport benchmark: publish cost and publish→daemon latency of depth frames at
//! 848×480 and 1280×720, 30 and 90 Hz, next to a raw iceoryx2 loan/send/receive of the same
//! payload measured in the same run.
//!
//!     cargo build --release --workspace && cargo bench -p stiction-tests --bench frames
//!     (options after `--`: --seconds S per run, default 4; --repeat R runs per case,
//!     default 3; --daemon-config TOML, extra
//!     daemon config with `\n` for newlines; --raw-waitset, the raw receiver waits on a
//!     WaitSet as the daemon does; --no-pin, leave scheduling to the kernel)
//!
//! By default the publisher runs on CPU 0 and the receiver (raw child or daemon) on CPU 1,
//! the same placement for both sides: otherwise the kernel's choice of core, which differs
//! from run to run, moves the latency more than anything the daemon does.
//!
//! Both sides take their timestamps from the same machine-wide CLOCK_MONOTONIC: the
//! publisher stamps `publish_time_ns` just before `send`, the receiver reads the clock when
//! `receive` hands it the sample. The raw receiver is a child process of this bench doing
//! nothing but that; the daemon is a real `stictiond` whose own status reports its
//! `publish_to_receive` latency (it then reads the pixels in place for the CRC).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use stiction_client::FramePublisher;
use stiction_shared::services::{self, Access};
use stiction_shared::{FrameHeader, Intrinsics, Pose, ServiceNames, monotonic_now_ns};
use stiction_tests::{Daemon, bin, unique_prefix, wait_for};

/// Restricts process `pid` (or, for `None`, the calling thread) to CPU `cpu`; does nothing
/// when `cpu` is `None`. Best effort: a machine with one CPU runs the bench unpinned.
fn pin(pid: Option<u32>, cpu: Option<usize>) {
    let Some(cpu) = cpu else { return };
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    let pid = pid.and_then(|p| rustix::process::Pid::from_raw(p as i32));
    if let Err(e) = rustix::thread::sched_setaffinity(pid, &set) {
        eprintln!("cannot pin to CPU {cpu}: {e}");
    }
}

/// CPUs of the publisher and the receiver (`None`: not pinned).
#[derive(Clone, Copy)]
struct Placement {
    publisher: Option<usize>,
    receiver: Option<usize>,
}

fn percentile(samples: &mut [f64], p: f64) -> f64 {
    samples.sort_by(f64::total_cmp);
    if samples.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * samples.len() as f64).ceil() as usize;
    samples[rank.clamp(1, samples.len()) - 1]
}

fn depth(w: u32, h: u32, seed: u64) -> Vec<u16> {
    (0..w * h)
        .map(|i| 1200 + ((i as u64 * 2_654_435_761 + seed) % 900) as u16)
        .collect()
}

fn header(w: u32, h: u32, sequence: u64) -> FrameHeader {
    FrameHeader::new(
        sequence,
        w,
        h,
        0.001,
        Intrinsics::pinhole(
            w as f32 / 2.0,
            w as f32 / 2.0,
            w as f32 / 2.0,
            h as f32 / 2.0,
        ),
        Some(Pose::IDENTITY),
    )
}

/// Frames published before the measured ones, in every case: the first frames after a
/// publisher connects pay for mapping its segment and faulting in its pages.
const WARMUP: usize = 20;

/// The raw receiver (child process): prints "p50 p99 n" of publish→receive in µs, over the
/// `count` frames after the warm-up.
fn raw_receiver(prefix: &str, count: usize, waitset: bool) {
    let count = count + WARMUP;
    let names = ServiceNames::new(prefix).unwrap();
    let node = services::create_node("bench-raw-rx", None, false).unwrap();
    let frames = services::frames(&node, &names, Access::OpenOrCreate).unwrap();
    let subscriber = frames
        .subscriber_builder()
        .buffer_size(services::FRAME_BUFFER)
        .create()
        .unwrap();
    let listener = services::event(&node, &names.frames(), Access::OpenOrCreate)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let mut latencies = Vec::with_capacity(count);
    let deadline = Instant::now() + Duration::from_secs(60);
    let take = |latencies: &mut Vec<f64>| {
        while let Ok(Some(sample)) = subscriber.receive() {
            let now = monotonic_now_ns();
            let sent = sample.user_header().publish_time_ns;
            std::hint::black_box(sample.payload().len());
            latencies.push(now.saturating_sub(sent) as f64 / 1000.0);
        }
    };
    if waitset {
        // The daemon's way of waiting: a WaitSet with the listener attached.
        let ws = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
        let guard = ws.attach_notification(&listener).unwrap();
        let _tick = ws.attach_interval(Duration::from_millis(100)).unwrap();
        while latencies.len() < count && Instant::now() < deadline {
            let _ = ws.wait_and_process_once(|id| {
                if id.has_event_from(&guard) {
                    take(&mut latencies);
                    let _ = listener.try_wait(|_| {});
                    take(&mut latencies);
                }
                CallbackProgression::Continue
            });
        }
    } else {
        while latencies.len() < count && Instant::now() < deadline {
            let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
            take(&mut latencies);
        }
    }
    let mut latencies = latencies.split_off(WARMUP.min(latencies.len()));
    let n = latencies.len();
    println!(
        "{} {} {}",
        percentile(&mut latencies, 50.0),
        percentile(&mut latencies, 99.0),
        n
    );
}

struct Case {
    w: u32,
    h: u32,
    hz: u32,
    frames: usize,
}

/// Publishes [`WARMUP`] and then `case.frames` frames at `case.hz` with `publish`; returns
/// the publish costs of the measured frames, in µs.
fn paced(case: &Case, mut publish: impl FnMut(u64)) -> Vec<f64> {
    let interval = Duration::from_secs_f64(1.0 / case.hz as f64);
    let mut costs = Vec::with_capacity(case.frames + WARMUP);
    let mut due = Instant::now();
    for i in 0..case.frames + WARMUP {
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let t = Instant::now();
        publish(i as u64 + 1);
        costs.push(t.elapsed().as_secs_f64() * 1e6);
        due += interval;
    }
    costs.split_off(WARMUP)
}

struct Row {
    publish_p50: f64,
    latency_p50: f64,
    latency_p99: f64,
    received: u64,
}

fn raw(case: &Case, waitset: bool, placement: Placement) -> Row {
    let prefix = unique_prefix("bench-raw");
    let names = ServiceNames::new(&prefix).unwrap();
    let child = Command::new(std::env::current_exe().unwrap())
        .args(["--raw-receiver", &prefix, &case.frames.to_string()])
        .args(waitset.then_some("--raw-waitset"))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    pin(Some(child.id()), placement.receiver);
    let node = services::create_node("bench-raw-tx", None, false).unwrap();
    let frames = services::frames(&node, &names, Access::OpenOrCreate).unwrap();
    let publisher = frames
        .publisher_builder()
        .initial_max_slice_len((case.w * case.h) as usize)
        .max_loaned_samples(2)
        .create()
        .unwrap();
    let notifier = services::event(&node, &names.frames(), Access::OpenOrCreate)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    wait_for(Duration::from_secs(10), || {
        (frames.dynamic_config().number_of_subscribers() >= 1).then_some(())
    })
    .expect("the raw receiver subscribed");
    let pixels = depth(case.w, case.h, 1);
    let mut costs = paced(case, |seq| {
        let sample = publisher.loan_slice_uninit(pixels.len()).unwrap();
        let mut sample = sample.write_from_slice(&pixels);
        let mut h = header(case.w, case.h, seq);
        h.publish_time_ns = monotonic_now_ns();
        *sample.user_header_mut() = h;
        sample.send().unwrap();
        notifier.notify().unwrap();
    });
    let out = child.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|s| s.parse().unwrap())
        .collect();
    Row {
        publish_p50: percentile(&mut costs, 50.0),
        latency_p50: v[0],
        latency_p99: v[1],
        received: v[2] as u64,
    }
}

fn daemon(case: &Case, extra_config: &str, placement: Placement) -> (Row, u64) {
    // The window holds exactly the measured frames: the warm-up falls out of it.
    let config = format!("[status]\nlatency_window = {}\n{extra_config}", case.frames);
    let daemon = Daemon::start("bench", &config);
    pin(Some(daemon.process.child.id()), placement.receiver);
    let mut publisher =
        FramePublisher::new(&daemon.names, None, (case.w * case.h) as usize).unwrap();
    let pixels = depth(case.w, case.h, 2);
    let mut costs = paced(case, |seq| {
        publisher
            .publish(header(case.w, case.h, seq), &pixels)
            .unwrap()
    });
    let n = (case.frames + WARMUP) as u64;
    let status = daemon.status_when(Duration::from_secs(10), |s| {
        s.last_frame.as_ref().is_some_and(|f| f.sequence == n)
    });
    let lat = status
        .latency
        .iter()
        .find(|l| l.stage == "publish_to_receive")
        .unwrap()
        .clone();
    (
        Row {
            publish_p50: percentile(&mut costs, 50.0),
            latency_p50: lat.p50_us,
            latency_p99: lat.p99_us,
            received: status.frames_received,
        },
        status.frames_dropped,
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--raw-receiver") {
        raw_receiver(
            &args[i + 1],
            args[i + 2].parse().unwrap(),
            args.iter().any(|a| a == "--raw-waitset"),
        );
        return;
    }
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .map_or(4.0, |i| args[i + 1].parse().expect("--seconds S"));
    // The raw receiver waits as the daemon does, on a WaitSet, instead of on the listener.
    let raw_waitset = args.iter().any(|a| a == "--raw-waitset");
    let repeat: usize = args
        .iter()
        .position(|a| a == "--repeat")
        .map_or(3, |i| args[i + 1].parse().expect("--repeat R"));
    // Extra TOML for the daemon, e.g. "[frames]\npayload_digest = false".
    let extra_config = args
        .iter()
        .position(|a| a == "--daemon-config")
        .map_or(String::new(), |i| args[i + 1].replace("\\n", "\n"));
    let pinned = !args.iter().any(|a| a == "--no-pin")
        && std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2);
    let placement = Placement {
        publisher: pinned.then_some(0),
        receiver: pinned.then_some(1),
    };
    pin(None, placement.publisher);
    bin("stictiond"); // fail early, with what to build, if the daemon is missing
    println!(
        "frame transport, {seconds} s per run, median of {repeat} alternating runs; \
         latency = publish -> receive, µs; ratio = daemon / raw, median [min-max] of \
         the {repeat} pairs; {}\n",
        if pinned {
            "publisher on CPU 0, receiver on CPU 1"
        } else {
            "not pinned"
        }
    );
    println!(
        "{:>9} {:>3} | {:>11} {:>9} {:>9} {:>4} | {:>11} {:>9} {:>9} {:>7} | {:>16} {:>16}",
        "frame",
        "Hz",
        "raw pub p50",
        "raw p50",
        "raw p99",
        "lost",
        "dmn pub p50",
        "dmn p50",
        "dmn p99",
        "dropped",
        "ratio p50",
        "ratio p99"
    );
    for (w, h) in [(848, 480), (1280, 720)] {
        for hz in [30, 90] {
            let case = Case {
                w,
                h,
                hz,
                frames: (seconds * hz as f64) as usize,
            };
            // Alternate raw and daemon runs and take the median of each figure over the
            // repetitions: the machine is shared, and a single run can land on a quiet or a
            // busy moment for one side only.
            let mut raws = Vec::new();
            let mut daemons = Vec::new();
            let mut dropped = 0;
            let mut raw_lost = 0;
            for _ in 0..repeat {
                let r = raw(&case, raw_waitset, placement);
                // Latest wins for the raw receiver too: count what it did not get.
                raw_lost += case.frames as u64 - r.received.min(case.frames as u64);
                raws.push(r);
                let (d, lost) = daemon(&case, &extra_config, placement);
                dropped += lost;
                daemons.push(d);
            }
            let med = |rows: &[Row], f: fn(&Row) -> f64| {
                let mut v: Vec<f64> = rows.iter().map(f).collect();
                percentile(&mut v, 50.0)
            };
            // Each raw run and the daemon run right after it form a pair; the spread of the
            // pairs' ratios shows how much of a difference is the machine's noise.
            let ratios = |f: fn(&Row) -> f64| {
                let mut v: Vec<f64> = raws
                    .iter()
                    .zip(&daemons)
                    .map(|(r, d)| f(d) / f(r))
                    .collect();
                let m = percentile(&mut v, 50.0);
                (m, v[0], v[v.len() - 1])
            };
            let (q50, lo50, hi50) = ratios(|r| r.latency_p50);
            let (q99, lo99, hi99) = ratios(|r| r.latency_p99);
            println!(
                "{:>9} {:>3} | {:>11.1} {:>9.1} {:>9.1} {:>4} | {:>11.1} {:>9.1} {:>9.1} {:>7} | {:>16} {:>16}",
                format!("{w}x{h}"),
                hz,
                med(&raws, |r| r.publish_p50),
                med(&raws, |r| r.latency_p50),
                med(&raws, |r| r.latency_p99),
                raw_lost,
                med(&daemons, |r| r.publish_p50),
                med(&daemons, |r| r.latency_p50),
                med(&daemons, |r| r.latency_p99),
                dropped,
                format!("{q50:.2} [{lo50:.2}-{hi50:.2}]"),
                format!("{q99:.2} [{lo99:.2}-{hi99:.2}]"),
            );
        }
    }
}
