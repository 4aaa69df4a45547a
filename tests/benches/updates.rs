//! Model update benchmark at 848×480, on one core: checking an unchanged frame against the
//! model, checking a frame after one object was taken out (which finds the change), and the
//! rebuild that follows a change: perception of 5 fused frames, then the mechanics of every
//! object, or (as the daemon does) only of those whose neighbourhood changed, the others
//! keeping their assessment ([`stiction_service::reuse`]). Then the quick model the daemon
//! builds from the first frame after the removal (`[model] quick_frames = 1`): perception of
//! that frame, ids against the model before, and mechanics where the neighbourhood changed;
//! the same with only the region that changed perceived again ([model.region]); and the
//! model without the object, no perception ([model.removal]); along the sequence, that
//! whole update (the difference judged, the model without the object, its mechanics) on one
//! core and on a thread per core, the daemon's default ([mechanics] threads = 0).
//!
//!     cargo bench -p stiction-tests --bench updates
//!     (options after `--`: --repeat R timed runs per case, default 7; --seed S, default 4;
//!     --removal K, the K-th removal of the sequence, default 2)
//!
//! The pile is simulated (6 objects, D435 noise), with its objects taken out topmost first
//! and the pile rendered again after each (the simulator's removal sequence).

use std::time::{Duration, Instant};

use stiction_service::change::{self, ChangeParams};
use stiction_service::mechanics::MechanicsParams;
use stiction_service::model::{self, ModelParams, Next, Perceived, Snapshot};
use stiction_service::perception::deproject::RayTable;
use stiction_service::perception::{self, PerceptionParams};
use stiction_service::pile;
use stiction_service::reuse::ReuseParams;

/// Perception allocates image-sized buffers for every frame. glibc hands them back to the
/// kernel and page-faults them in again (a quarter of a frame's analysis at 848×480,
/// measured by the perception bench); mimalloc keeps freed memory for a second before returning it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn median_ms(repeat: usize, mut f: impl FnMut()) -> (f64, f64, f64) {
    f();
    let mut t: Vec<f64> = (0..repeat)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[t.len() / 2], t[0], t[t.len() - 1])
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeat = args
        .iter()
        .position(|a| a == "--repeat")
        .map_or(7, |i| args[i + 1].parse().expect("--repeat R"));
    let option = |flag: &str, default: u64| {
        args.iter()
            .position(|a| a == flag)
            .map_or(default, |i| args[i + 1].parse().expect("a number"))
    };
    let (seed, removal) = (option("--seed", 4), option("--removal", 2).max(1) as usize);
    let dir = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let seq =
        stiction_tests::simulated_sequence(dir.path(), seed, 6, 5, true).expect("the simulator");
    eprintln!(
        "simulated the pile and its removal sequence in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let frames: Vec<_> = stiction_client::recording::open(&dir.path().join(&seq.capture))
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    let of_step = |k: usize| -> Vec<&stiction_client::recording::RecordedFrame> {
        let wanted = &seq.steps[k].frames;
        frames
            .iter()
            .filter(|f| wanted.contains(&f.header.sequence))
            .collect()
    };
    let (before, after) = (of_step(removal - 1), of_step(removal));
    let header = before[0].header;
    let rays = RayTable::new(&header.intrinsics, header.width, header.height).unwrap();
    let params = PerceptionParams::default();
    // On one core, like every figure of this bench ([mechanics] threads).
    let mechanics = MechanicsParams {
        threads: 1,
        ..Default::default()
    };
    let depth: Vec<&[u16]> = before.iter().map(|f| f.depth.as_slice()).collect();
    let analysis = perception::analyze(&depth, &header, &rays, &params).unwrap();
    let fx = header.intrinsics.fx as f64;
    let change_params = ChangeParams::default();
    let check = |frame: &[u16]| {
        let depths = change::Depths {
            model_m: &analysis.depth_m,
            frame,
            depth_scale_m: header.depth_scale_m,
            width: header.width as usize,
            fx,
        };
        change::compare(&depths, &params.noise, &change_params)
    };
    // The frames of the same state never change the model; the first after the removal does.
    let unchanged = &before[before.len() - 1].depth;
    let removed = &after[0].depth;
    let (c0, c1) = (check(unchanged), check(removed));
    assert!(
        c0.none(),
        "an unchanged frame changed {} tiles",
        c0.changed.len()
    );
    assert!(!c1.none(), "the removal went unseen");

    println!(
        "model updates at {}x{}, pile {seed} before removal {removal}, {} objects, {repeat} runs, ms (median, min, max)",
        header.width,
        header.height,
        analysis.objects.len()
    );
    let row = |name: &str, (m, lo, hi): (f64, f64, f64)| {
        println!("{name:>40} | {m:>9.3} {lo:>9.3} {hi:>9.3}");
    };
    row(
        "unchanged frame: change check",
        median_ms(repeat, || {
            std::hint::black_box(check(unchanged));
        }),
    );
    row(
        &format!("object removed: change check ({} tiles)", c1.changed.len()),
        median_ms(repeat, || {
            std::hint::black_box(check(removed));
        }),
    );
    let after_depth: Vec<&[u16]> = after.iter().map(|f| f.depth.as_slice()).collect();
    let mut perception_ms = Duration::ZERO;
    row(
        "full rebuild: perception + mechanics",
        median_ms(repeat.min(3), || {
            let t0 = Instant::now();
            let a = perception::analyze(&after_depth, &header, &rays, &params).unwrap();
            perception_ms = t0.elapsed();
            std::hint::black_box(pile::assess(&a, &mechanics, &mechanics.limits, &[]));
        }),
    );
    println!(
        "{:>40} | {:>9.3}",
        "  of which perception (last run)",
        perception_ms.as_secs_f64() * 1e3
    );
    // What the daemon does on the removal's first frame (`[model] quick_frames = 1`):
    // perception of that frame, ids, and mechanics only where the neighbourhood changed.
    let defaults = ModelParams::default();
    let before_model = {
        let perceived = Perceived::of(&analysis);
        let built = model::build(&perceived, &Next::first(), &mechanics, &defaults);
        let frames = before.len();
        Snapshot::new(
            1,
            header,
            frames,
            analysis.depth_m.clone(),
            perceived,
            built,
            Duration::ZERO,
        )
    };
    let known = before_model.known();
    let next = Next {
        version: 2,
        first_new_id: 100,
        known: &known,
        previous: Some(&before_model),
        scales: Default::default(),
    };
    let mut quick_perception = Duration::ZERO;
    let mut taken_over = (0, 0);
    row(
        "object removed: quick model of 1 frame",
        median_ms(repeat.min(5), || {
            let t0 = Instant::now();
            let a = perception::analyze(&[removed.as_slice()], &header, &rays, &params).unwrap();
            quick_perception = t0.elapsed();
            let built = model::build(&Perceived::of(&a), &next, &mechanics, &defaults);
            taken_over = (built.reused, built.objects.len());
            std::hint::black_box(built);
        }),
    );
    println!(
        "{:>40} | {:>9.3}   ({} of {} efforts taken over)",
        "  of which perception (last run)",
        quick_perception.as_secs_f64() * 1e3,
        taken_over.0,
        taken_over.1
    );
    // What the daemon does when the frame is not a removal alone ([model.region]): the
    // region that changed perceived again, the rest of the model standing.
    let removed_frame = model::Frame {
        header: after[0].header,
        depth: removed.clone(),
    };
    let mut region_perception = Duration::ZERO;
    let mut share = 0.0;
    row(
        "object removed: its region perceived again",
        median_ms(repeat.min(5), || {
            let t0 = Instant::now();
            let change = model::change_of(&before_model, &removed_frame, &params, &defaults);
            let since = model::Since::Changed(&change);
            let region =
                model::region_to_perceive(&before_model, &removed_frame, since, &params, &defaults)
                    .expect("a region, not the whole frame");
            share = region.iter().filter(|&&r| r).count() as f64 / region.len() as f64;
            let prior = before_model
                .perceived
                .prior(&before_model.depth_m)
                .expect("a pose and plane");
            let a = perception::region::reanalyze(
                &[removed.as_slice()],
                &header,
                &rays,
                &params,
                &prior,
                &region,
            )
            .unwrap();
            region_perception = t0.elapsed();
            let built = model::build(&Perceived::of(&a), &next, &mechanics, &defaults);
            taken_over = (built.reused, built.objects.len());
            std::hint::black_box(built);
        }),
    );
    println!(
        "{:>40} | {:>9.3}   (region {:.1} % of the image; {} of {} efforts taken over)",
        "  of which perception (last run)",
        region_perception.as_secs_f64() * 1e3,
        100.0 * share,
        taken_over.0,
        taken_over.1
    );
    // What the daemon does instead when the frame shows one object taken out and nothing
    // else ([model.removal]): the model without it, no perception.
    // How `frame` differs from the model `m` ([model.removal] at its defaults).
    let judge_of = |m: &Snapshot, frame: &[u16]| {
        let depths = change::Depths {
            model_m: &m.depth_m,
            frame,
            depth_scale_m: header.depth_scale_m,
            width: header.width as usize,
            fx,
        };
        stiction_service::removal::differences(
            &depths,
            &m.perceived.labels,
            &m.perceived.objects,
            &params.noise,
            &change_params,
            &defaults.removal,
        )
    };
    let judge = || judge_of(&before_model, removed);
    match judge().removal(&defaults.removal) {
        Some(_) => {
            let mut build_ms = Duration::ZERO;
            let mut solved = (0, 0);
            row(
                "object removed: model without it",
                median_ms(repeat, || {
                    let judged = judge();
                    let gone = judged.removal(&defaults.removal).expect("found before");
                    let edited = before_model.perceived.without(&gone);
                    let t0 = Instant::now();
                    let built = model::build(&edited, &next, &mechanics, &defaults);
                    build_ms = t0.elapsed();
                    solved = (built.objects.len() - built.reused, built.objects.len());
                    std::hint::black_box(judged.depth_after(
                        &before_model.depth_m,
                        removed,
                        header.depth_scale_m,
                    ));
                    std::hint::black_box(built);
                }),
            );
            println!(
                "{:>40} | {:>9.3}   ({} of {} objects solved again)",
                "  of which build: ids, mechanics (last)",
                build_ms.as_secs_f64() * 1e3,
                solved.0,
                solved.1
            );
        }
        None => {
            let d = judge();
            println!(
                "{:>40} | not a removal alone ({} of {} differing pixels on or beside objects \
                 gone, {} nearer): perception models it",
                "object removed: model without it",
                d.on + d.beside,
                d.total(),
                d.nearer
            )
        }
    }
    // The daemon's models along the whole removal sequence: each rebuilt against the one
    // before, solving every object or only those whose neighbourhood changed.
    let reuse = defaults;
    let off = ModelParams {
        reuse: ReuseParams {
            enabled: false,
            ..reuse.reuse
        },
        ..reuse
    };
    let every_core = MechanicsParams {
        threads: 0,
        ..mechanics
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let analyse = |k: usize| {
        let depth: Vec<&[u16]> = of_step(k).iter().map(|f| f.depth.as_slice()).collect();
        perception::analyze(&depth, &header, &rays, &params).unwrap()
    };
    let a0 = analyse(0);
    let p0 = Perceived::of(&a0);
    let built = model::build(&p0, &Next::first(), &mechanics, &reuse);
    let mut next_id = built.next_id;
    let frames = of_step(0).len();
    let mut current = Snapshot::new(
        1,
        header,
        frames,
        a0.depth_m.clone(),
        p0,
        built,
        Duration::ZERO,
    );
    println!();
    println!(
        "rebuild's mechanics along the removal sequence, ms (median of {} runs)",
        repeat.min(3)
    );
    println!(
        "{:>8} {:>8} | {:>12} {:>13} | {:>10} | {:>39} | {:>26}",
        "removal",
        "objects",
        "every object",
        "changed only",
        "taken over",
        format!("without it, whole: ms ({cores} cores), solved"),
        "1st frame perceived: whole, region ms (share)"
    );
    let (mut all_ms, mut changed_ms, mut taken, mut total) = (0.0, 0.0, 0, 0);
    for k in 1..seq.steps.len() {
        let a = analyse(k);
        if a.objects.is_empty() {
            break;
        }
        let p = Perceived::of(&a);
        let known = current.known();
        let next = Next {
            version: k as u64 + 1,
            first_new_id: next_id,
            known: &known,
            previous: Some(&current),
            scales: Default::default(),
        };
        let every = median_ms(repeat.min(3), || {
            std::hint::black_box(model::build(&p, &next, &mechanics, &off));
        });
        let changed = median_ms(repeat.min(3), || {
            std::hint::black_box(model::build(&p, &next, &mechanics, &reuse));
        });
        let built = model::build(&p, &next, &mechanics, &reuse);
        // The model without the object taken out, from the first frame after it.
        let first = &of_step(k)[0].depth;
        let judge = || judge_of(&current, first);
        let judged = judge();
        let without = match judged.removal(&reuse.removal) {
            Some(_) => {
                // The whole update, as the daemon's worker makes it: the difference judged,
                // the model without the object, its mechanics, the depth after.
                let mut solved = (0, 0);
                let update = |mechanics: &MechanicsParams, solved: &mut (usize, usize)| {
                    let judged = judge();
                    let gone = judged.removal(&reuse.removal).expect("found above");
                    let edited = current.perceived.without(&gone);
                    let b = model::build(&edited, &next, mechanics, &reuse);
                    *solved = (b.objects.len() - b.reused, b.objects.len());
                    std::hint::black_box(judged.depth_after(
                        &current.depth_m,
                        first,
                        header.depth_scale_m,
                    ));
                    std::hint::black_box(b);
                };
                let (ms, _, _) = median_ms(repeat.min(3), || update(&mechanics, &mut solved));
                // The daemon's default: a thread per core.
                let (all_cores, _, _) =
                    median_ms(repeat.min(3), || update(&every_core, &mut solved));
                format!("{ms:.1} ({all_cores:.1}), {}/{}", solved.0, solved.1)
            }
            None => format!(
                "no ({} of {} differ on it)",
                judged.on + judged.beside,
                judged.total()
            ),
        };
        // Perception of that first frame: whole, and only where it changed.
        let frame = model::Frame {
            header: of_step(k)[0].header,
            depth: first.clone(),
        };
        let whole = median_ms(repeat.min(3), || {
            std::hint::black_box(
                perception::analyze(&[first.as_slice()], &header, &rays, &params).unwrap(),
            );
        });
        let mut share = None;
        let regional = median_ms(repeat.min(3), || {
            let change = model::change_of(&current, &frame, &params, &reuse);
            let since = model::Since::Changed(&change);
            let region = model::region_to_perceive(&current, &frame, since, &params, &reuse);
            share = region
                .as_ref()
                .map(|r| r.iter().filter(|&&x| x).count() as f64 / r.len() as f64);
            let prior = current.perceived.prior(&current.depth_m).expect("a pose");
            std::hint::black_box(match &region {
                Some(r) => perception::region::reanalyze(
                    &[first.as_slice()],
                    &header,
                    &rays,
                    &params,
                    &prior,
                    r,
                ),
                None => perception::analyze(&[first.as_slice()], &header, &rays, &params),
            })
            .unwrap();
        });
        let perceived = format!(
            "{:.1}, {:.1} ({})",
            whole.0,
            regional.0,
            share.map_or("whole".into(), |x| format!("{:.1} %", 100.0 * x))
        );
        println!(
            "{k:>8} {:>8} | {:>12.1} {:>13.1} | {:>10} | {without:>39} | {perceived:>26}",
            a.objects.len(),
            every.0,
            changed.0,
            format!("{}/{}", built.reused, built.objects.len())
        );
        all_ms += every.0;
        changed_ms += changed.0;
        taken += built.reused;
        total += built.objects.len();
        next_id = built.next_id;
        current = Snapshot::new(
            k as u64 + 1,
            header,
            of_step(k).len(),
            a.depth_m.clone(),
            p,
            built,
            Duration::ZERO,
        );
    }
    println!(
        "{:>17} | {all_ms:>12.1} {changed_ms:>13.1} | {:>10}   ratio {:.2}",
        "total",
        format!("{taken}/{total}"),
        changed_ms / all_ms
    );
}
