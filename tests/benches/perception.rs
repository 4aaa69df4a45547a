//! Perception benchmark: per-stage times of one frame → objects + contacts, at 848×480 and
//! 1280×720, on one core, against the 33 ms a 30 fps camera allows (and the 11 ms of 90 fps).
//!
//!     cargo bench -p stiction-tests --bench perception
//!     (options after `--`: --piles P simulated piles per size, default 3; --repeat R timed
//!     runs per pile, default 9; --no-pin, leave scheduling to the kernel)
//!
//! The piles are simulated (seeds 1..=P, 10 objects, one frame with full D435 noise, the
//! default camera's pose). 1280×720 is the same camera with the same field of view: the
//! focal length and principal point scale with the width. Each stage's figure is the median
//! over every run of every pile; the total is the median of the runs' totals.
//!
//! Then, when it is built (`tests/lccp/build`, which needs cmake and Debian's `libpcl-dev`),
//! PCL's supervoxels + LCCP, the seed paper's segmentation, at its example's parameters on
//! the same 848×480 clouds (the object candidates), in the same run: its time against
//! stiction's whole analysis and against the stages it stands for (normals, segmentation).

use rand::SeedableRng;
use stiction_service::perception::deproject::RayTable;
use stiction_service::perception::{self, PerceptionParams};
use stiction_shared::FrameHeader;
use stiction_sim::catalogue::Catalogue;
use stiction_sim::render::{self, Camera, Noise};
use stiction_tests::eval::stages_ms;

/// Perception allocates image-sized buffers for every frame. glibc hands them back to the
/// kernel and page-faults them in again (a quarter of a frame's analysis at 848×480,
/// measured by the perception bench); mimalloc keeps freed memory for a second before returning it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The budget of one frame at 30 fps and at 90 fps, ms.
const BUDGET_30_MS: f64 = 33.0;
const BUDGET_90_MS: f64 = 11.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The default camera at `width` × `height` (the same field of view).
fn camera(width: u32, height: u32) -> Camera {
    let mut c = stiction_sim::output::default_camera();
    let scale = width as f64 / c.width as f64;
    c.fx *= scale;
    c.fy *= scale;
    c.ppx = (width as f64 - 1.0) / 2.0;
    c.ppy = (height as f64 - 1.0) / 2.0;
    c.width = width;
    c.height = height;
    c
}

/// Per stage (in pipeline order) the times of every run, and the totals, ms.
struct Times {
    stages: Vec<(&'static str, Vec<f64>)>,
    totals: Vec<f64>,
    objects: Vec<usize>,
    /// Per pile: its seed, the median total and the median of normals + segmentation (the
    /// stages LCCP stands for), ms, and its last analysis.
    piles: Vec<(u64, f64, f64, perception::Analysis)>,
}

fn measure(width: u32, height: u32, piles: u64, repeat: usize) -> Times {
    let catalogue = Catalogue::builtin();
    let params = PerceptionParams::default();
    let camera = camera(width, height);
    let mut times = Times {
        stages: Vec::new(),
        totals: Vec::new(),
        objects: Vec::new(),
        piles: Vec::new(),
    };
    for seed in 1..=piles {
        let pile = stiction_sim::pile::generate(&catalogue, seed, 10).expect("the pile settles");
        let clean = render::render(&pile.scene, &camera, Noise::D435.baseline_m);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let depth = Noise::D435.apply(&clean, &camera, &mut rng);
        let header = FrameHeader::new(
            1,
            width,
            height,
            camera.depth_unit_m as f32,
            camera.intrinsics(),
            Some(camera.world_from_camera),
        );
        let rays = RayTable::new(&header.intrinsics, width, height).expect("pinhole rays");
        let run = || perception::analyze(&[&depth], &header, &rays, &params).expect("analysis");
        let mut last = run();
        let (mut totals, mut segmenting) = (Vec::new(), Vec::new());
        for _ in 0..repeat {
            let a = run();
            let total = stages_ms(&a.timings, |_| true);
            times.totals.push(total);
            totals.push(total);
            segmenting.push(stages_ms(&a.timings, |name| {
                matches!(name, "normals" | "segment")
            }));
            times.objects.push(a.objects.len());
            for (name, d) in &a.timings {
                match times.stages.iter_mut().find(|s| s.0 == *name) {
                    Some(s) => s.1.push(d.as_secs_f64() * 1e3),
                    None => times.stages.push((name, vec![d.as_secs_f64() * 1e3])),
                }
            }
            last = a;
        }
        times
            .piles
            .push((seed, median(totals), median(segmenting), last));
    }
    times
}

/// PCL's supervoxels + LCCP on the cloud of each pile's last analysis (its object
/// candidates), `repeat` times, against stiction's times of the same piles.
fn against_lccp(times: &Times, repeat: usize) {
    let Some(lccp) = stiction_tests::lccp::Lccp::find() else {
        println!(
            "PCL's supervoxels + LCCP: not built (tests/lccp/build, with cmake and libpcl-dev; \
             or STICTION_LCCP=path): not compared"
        );
        return;
    };
    let workspace = PerceptionParams::default().workspace;
    println!(
        "PCL's supervoxels + LCCP (its example's parameters) on the same clouds, {repeat} runs; ms"
    );
    println!(
        "{:>5} {:>7} {:>8} | {:>11} {:>8} | {:>9} {:>9} | {:>10} {:>10}",
        "seed",
        "points",
        "segments",
        "supervoxels",
        "LCCP",
        "stiction",
        "its seg",
        "LCCP/all",
        "LCCP/seg"
    );
    let (mut to_all, mut to_seg) = (Vec::new(), Vec::new());
    for (seed, total, seg, analysis) in &times.piles {
        let runs: Vec<_> = (0..repeat)
            .map(|_| lccp.segment(analysis, &workspace).expect("LCCP runs"))
            .collect();
        let sv = median(runs.iter().map(|r| r.supervoxels_ms).collect());
        let lc = median(runs.iter().map(|r| r.lccp_ms).collect());
        let both = median(runs.iter().map(|r| r.total_ms()).collect());
        println!(
            "{seed:>5} {:>7} {:>8} | {sv:>11.1} {lc:>8.1} | {total:>9.1} {seg:>9.1} | {:>10.1} {:>10.1}",
            runs[0].points,
            runs[0].segments,
            both / total,
            both / seg
        );
        to_all.push(both / total);
        to_seg.push(both / seg);
    }
    println!(
        "LCCP takes {:.1} times stiction's whole analysis and {:.1} times its normals and \
         segmentation (medians over the piles)",
        median(to_all),
        median(to_seg)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str, default: u64| {
        args.iter()
            .position(|a| a == flag)
            .map_or(default, |i| args[i + 1].parse().expect("a number"))
    };
    let piles = value("--piles", 3);
    let repeat = value("--repeat", 9) as usize;
    if !args.iter().any(|a| a == "--no-pin") {
        let mut set = rustix::thread::CpuSet::new();
        set.set(0);
        if let Err(e) = rustix::thread::sched_setaffinity(None, &set) {
            eprintln!("cannot pin to CPU 0: {e}");
        }
    }
    let sizes = [(848u32, 480u32), (1280, 720)];
    let results: Vec<Times> = sizes
        .iter()
        .map(|&(w, h)| measure(w, h, piles, repeat))
        .collect();
    println!(
        "perception of one frame, one core; median ms over {piles} simulated piles × {repeat} runs"
    );
    println!();
    print!("{:>10}", "stage");
    for (w, h) in sizes {
        print!(" | {:>9}", format!("{w}x{h}"));
    }
    println!();
    for (k, (name, _)) in results[0].stages.iter().enumerate() {
        print!("{name:>10}");
        for r in &results {
            print!(" | {:>9.2}", median(r.stages[k].1.clone()));
        }
        println!();
    }
    print!("{:>10}", "total");
    for r in &results {
        print!(" | {:>9.2}", median(r.totals.clone()));
    }
    println!();
    print!("{:>10}", "objects");
    for r in &results {
        print!(
            " | {:>9.1}",
            median(r.objects.iter().map(|&n| n as f64).collect())
        );
    }
    println!();
    let total = median(results[0].totals.clone());
    println!();
    println!(
        "848x480: {total:.1} ms per frame = {:.2} of the 30 fps budget ({BUDGET_30_MS} ms), {:.2} of the 90 fps budget ({BUDGET_90_MS} ms)",
        total / BUDGET_30_MS,
        total / BUDGET_90_MS
    );
    println!();
    against_lccp(&results[0], repeat.min(3));
}
