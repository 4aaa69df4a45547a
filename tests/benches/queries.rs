//! Query benchmark: the round trip of `best` and `object ID` to a real `stictiond` holding a
//! model, next to a raw iceoryx2 request-response server answering the same request with a
//! body of the same size, measured in the same run with the same client.
//!
//!     cargo build --release --workspace && cargo bench -p stiction-tests --bench queries
//!     (options after `--`: --count N round trips per run, default 2000; --repeat R
//!     alternating runs per case, default 3; --no-pin, leave scheduling to the kernel)
//!
//! The client runs on CPU 0 and the server (the daemon's main thread, or the raw child) on
//! CPU 1: on this 2-core machine a client and server sharing a core answer in about 8 µs,
//! on two cores in about 80 µs, and which one the kernel picks changes from run to run.
//!
//! The raw server is a child process of this bench doing nothing but receive the request,
//! loan a response of the given size, write it and wake the client, on the same services
//! (types and QoS) as the daemon. The daemon's model comes from a simulated pile replayed
//! into it. Both sides are event-driven (WaitSet), as a controller would use them.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use stiction_client::QueryClient;
use stiction_shared::services::{self, Access};
use stiction_shared::{
    PROTOCOL_VERSION, QueryKind, QueryRequest, ResponseHeader, ResponseStatus, ServiceNames,
};
use stiction_tests::{Daemon, unique_prefix, wait_for};

/// Restricts process `pid` (or, for `None`, the calling thread) to CPU `cpu`; best effort.
fn pin(pid: Option<u32>, cpu: usize) {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    let pid = pid.and_then(|p| rustix::process::Pid::from_raw(p as i32));
    if let Err(e) = rustix::thread::sched_setaffinity(pid, &set) {
        eprintln!("cannot pin to CPU {cpu}: {e}");
    }
}

fn percentile(samples: &mut [f64], p: f64) -> f64 {
    samples.sort_by(f64::total_cmp);
    samples[((samples.len() - 1) as f64 * p).round() as usize]
}

/// The raw server: answers every request with `len` bytes until killed.
fn raw_server(prefix: &str, len: usize) {
    let names = ServiceNames::new(prefix).unwrap();
    let node = services::create_node("raw-server", None, true).unwrap();
    let query = services::query(&node, &names, Access::OpenOrCreate).unwrap();
    let server = query
        .server_builder()
        .initial_max_slice_len(len.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .unwrap();
    let listener = services::event(&node, &names.query(), Access::OpenOrCreate)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let notifier = services::event(&node, &names.query_responses(), Access::OpenOrCreate)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let body = vec![0x5au8; len];
    let waitset = WaitSetBuilder::new().create::<ipc::Service>().unwrap();
    let guard = waitset.attach_notification(&listener).unwrap();
    let mut on_event = |id: WaitSetAttachmentId<ipc::Service>| {
        if id.has_event_from(&guard) {
            let _ = listener.try_wait(|_| {});
            let mut sent = false;
            while let Ok(Some(active)) = server.receive() {
                let request = *active.payload();
                let mut response = active.loan_slice_uninit(body.len()).unwrap();
                *response.user_header_mut() = ResponseHeader {
                    protocol_version: PROTOCOL_VERSION,
                    kind: request.kind,
                    status: ResponseStatus::Ok as u32,
                    reserved: 0,
                    model_version: 1,
                    frame_sequence: 1,
                };
                response.write_from_slice(&body).send().unwrap();
                sent = true;
            }
            if sent {
                notifier.notify().unwrap();
            }
        }
        CallbackProgression::Continue
    };
    loop {
        if waitset.wait_and_process_once(&mut on_event).is_err() {
            return;
        }
    }
}

/// Round trips of `request` to whatever serves `names`, µs, and the body size answered.
fn round_trips(names: &ServiceNames, request: &QueryRequest, count: usize) -> (Vec<f64>, usize) {
    let client = wait_for(Duration::from_secs(10), || {
        QueryClient::connect(names, None).ok()
    })
    .expect("a server to connect to");
    let mut size = 0;
    for _ in 0..100 {
        size = client
            .call(request, Duration::from_secs(2))
            .unwrap()
            .1
            .len();
    }
    let times = (0..count)
        .map(|_| {
            let t0 = Instant::now();
            let (header, body) = client.call(request, Duration::from_secs(2)).unwrap();
            let us = t0.elapsed().as_secs_f64() * 1e6;
            assert_eq!(header.status, ResponseStatus::Ok as u32);
            std::hint::black_box(body);
            us
        })
        .collect();
    (times, size)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--raw-server") {
        raw_server(&args[i + 1], args[i + 2].parse().unwrap());
        return;
    }
    // The client on CPU 0, the server (daemon or raw) on CPU 1, the same for both sides:
    // whether the two share a core moves the round trip by 10× on this machine.
    let pinned = !args.iter().any(|a| a == "--no-pin")
        && std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2;
    let option = |name: &str, default: usize| {
        args.iter()
            .position(|a| a == name)
            .map_or(default, |i| args[i + 1].parse().expect("a count"))
    };
    let count = option("--count", 2000);
    let repeat = option("--repeat", 3);

    // A daemon with a model of a simulated pile.
    let dir = tempfile::tempdir().unwrap();
    let capture = stiction_tests::simulated_capture(dir.path(), 3, 6, 2);
    let daemon = Daemon::start("bench-q", "[model]\nfuse_frames = 2\nquick_frames = 2\n");
    daemon.replay(&capture);
    let status = daemon.status_when(Duration::from_secs(120), |s| s.model_version >= 1);
    assert!(status.model_version >= 1, "the daemon built no model");
    if pinned {
        pin(None, 0);
        pin(Some(daemon.process.child.id()), 1);
    }
    let client = daemon.client();
    let objects = client.objects(Duration::from_secs(2)).unwrap().body;
    let best = client.best(None, Duration::from_secs(2)).unwrap().body;
    let id = best.map_or(objects[0].id, |b| b.object);
    drop(client);
    let mut object = QueryRequest::new(QueryKind::Object);
    object.object_id = id;
    let cases = [
        ("best", QueryRequest::new(QueryKind::Best)),
        ("object", object),
    ];

    println!(
        "query round trip (send, wake, answer, wake, receive), µs; {count} per run, {repeat} \
         alternating runs; the model has {} objects; ratio = daemon / raw, median [min-max] of \
         the runs",
        objects.len()
    );
    println!(
        "{:>7} {:>6} | {:>9} {:>9} | {:>9} {:>9} | {:>18} {:>18}",
        "query", "bytes", "raw p50", "raw p99", "dmn p50", "dmn p99", "ratio p50", "ratio p99"
    );
    for (name, request) in cases {
        let mut ratios = (Vec::new(), Vec::new());
        let (mut raw_all, mut daemon_all) = (Vec::new(), Vec::new());
        let mut bytes = 0;
        for _ in 0..repeat {
            let (mut d, size) = round_trips(&daemon.names, &request, count);
            bytes = size;
            let prefix = unique_prefix("bench-raw");
            let mut child = Command::new(std::env::current_exe().unwrap())
                .args(["--raw-server", &prefix, &size.to_string()])
                .stdout(Stdio::null())
                .spawn()
                .unwrap();
            if pinned {
                pin(Some(child.id()), 1);
            }
            let names = ServiceNames::new(&prefix).unwrap();
            let (mut r, _) = round_trips(&names, &request, count);
            let _ = child.kill();
            let _ = child.wait();
            let (dp50, dp99) = (percentile(&mut d, 0.5), percentile(&mut d, 0.99));
            let (rp50, rp99) = (percentile(&mut r, 0.5), percentile(&mut r, 0.99));
            ratios.0.push(dp50 / rp50);
            ratios.1.push(dp99 / rp99);
            daemon_all.extend(d);
            raw_all.extend(r);
        }
        let spread = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            format!("{:.2} [{:.2}-{:.2}]", v[v.len() / 2], v[0], v[v.len() - 1])
        };
        println!(
            "{name:>7} {bytes:>6} | {:>9.1} {:>9.1} | {:>9.1} {:>9.1} | {:>18} {:>18}",
            percentile(&mut raw_all, 0.5),
            percentile(&mut raw_all, 0.99),
            percentile(&mut daemon_all, 0.5),
            percentile(&mut daemon_all, 0.99),
            spread(&mut ratios.0),
            spread(&mut ratios.1),
        );
    }
}
