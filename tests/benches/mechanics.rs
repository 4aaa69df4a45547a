//! Mechanics benchmark: the exact least effort of one object (Fibonacci samples plus
//! refinement, the mass interval and nothing else) with 3, 6 and 12 contact points (and
//! with 12 when a neighbour cannot stand, relaxed or held), and of every object of a
//! 30-object pile, on one core.
//!
//!     cargo bench -p stiction-tests --bench mechanics
//!     (options after `--`: --repeat R timed runs per case, default 5)
//!
//! Each case is solved once untimed, then R times; the table gives the median and the
//! fastest and slowest run, the median with clarabel alone (`[mechanics] solver =
//! "clarabel"`) in the same run and the ratio, the solves each run needed, and the least
//! effort found (of the first object, for the pile). The models are synthetic
//! boxes (see `stiction_tests::mechanics_eval::bench_models`, and a three-layer wall), so
//! every run does the same work. The pile is timed with the default neighbourhood (2 hops)
//! and with 1, 3 and 64 (the whole pile).
//!
//! Then the search's trade-off: on the same pile, the least effort found by the refined
//! search with fewer sampled directions and by the certified one at a few tolerances,
//! against a dense search (512 directions, 6 refinements of 16 steps),
//! as the excess over it (median and worst over the 30 objects) next to the time per
//! object. Then the whole pile as the daemon assesses it, on one thread and on every core.
//! Last, the friction fit a reported breakaway costs (`stiction_service::refine`).

use std::time::Instant;

use stiction_service::mechanics::{
    self, MassIntervals, MechanicsParams, Method, SearchParams, Solver,
};
use stiction_service::pile;
use stiction_tests::mechanics_eval::{bench_models, overhanging, wall};

/// `run` timed `repeat` times, ms, fastest first.
fn timed(repeat: usize, mut run: impl FnMut()) -> Vec<f64> {
    let mut ms: Vec<f64> = (0..repeat)
        .map(|_| {
            let t0 = Instant::now();
            run();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms
}

fn main() {
    let mut repeat = 5usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--repeat" => {
                repeat = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .expect("--repeat R (a count)")
            }
            "--bench" => {}
            other => panic!("unknown option {other} (--repeat R)"),
        }
    }
    let params = MechanicsParams::default();
    println!(
        "least effort (pile model, {} search, {} samples, mass interval), {repeat} runs; ms, \
         with the structured solver (the default) and with clarabel alone",
        params.search.method.name(),
        params.search.samples
    );
    println!(
        "{:>34} | {:>6} {:>8} | {:>8} {:>8} {:>8} | {:>8} {:>6} | {:>7} {:>8}",
        "case",
        "bodies",
        "contacts",
        "median",
        "min",
        "max",
        "clarabel",
        "ratio",
        "solves",
        "least N"
    );
    let time = |label: &str,
                model: &mechanics::Model,
                targets: &[usize],
                contacts: usize,
                params: &MechanicsParams| {
        let masses = MassIntervals::exact(model);
        // The solves, and the first target's least effort.
        let run = |params: &MechanicsParams| {
            let (mut solves, mut least) = (0, None);
            for (k, &t) in targets.iter().enumerate() {
                let a = mechanics::assess(model, t, &masses, None, &[], params)
                    .expect("the bench models are valid");
                solves += a.manifold.solves;
                if k == 0 {
                    least = a.manifold.minimum.newtons;
                }
            }
            (solves, least)
        };
        let clarabel = MechanicsParams {
            solver: Solver::Clarabel,
            ..*params
        };
        let (solves, least) = run(params);
        run(&clarabel);
        let ms = timed(repeat, || {
            run(params);
        });
        let base = timed(repeat, || {
            run(&clarabel);
        });
        let (median, base_median) = (ms[ms.len() / 2], base[base.len() / 2]);
        println!(
            "{label:>34} | {:>6} {:>8} | {:>8.3} {:>8.3} {:>8.3} | {:>8.3} {:>6.2} | {:>7} {:>8}",
            model.bodies.len(),
            contacts,
            median,
            ms[0],
            ms[ms.len() - 1],
            base_median,
            median / base_median,
            solves,
            least.map_or("-".into(), |n| format!("{n:.3}"))
        );
    };
    for (contacts, model) in bench_models() {
        time(
            &format!("one object, {contacts} contacts"),
            &model,
            &[0],
            contacts,
            &params,
        );
    }
    // A neighbour that cannot stand: the neighbourhood relaxed, or the neighbour held.
    let overhanging = overhanging();
    for hold_unbalanced in [false, true] {
        let label = if hold_unbalanced { "held" } else { "relaxed" };
        let p = MechanicsParams {
            hold_unbalanced,
            ..params
        };
        let a = mechanics::assess(
            &overhanging,
            0,
            &MassIntervals::exact(&overhanging),
            None,
            &[],
            &p,
        )
        .expect("the bench models are valid");
        assert_eq!(
            (a.relaxed, a.held.is_empty()),
            (!hold_unbalanced, !hold_unbalanced),
            "the {label} case: {a:?}"
        );
        time(
            &format!("one object, 12 contacts, {label}"),
            &overhanging,
            &[0],
            12,
            &p,
        );
    }
    let pile = wall(3, 10);
    let all: Vec<usize> = (0..pile.bodies.len()).collect();
    for hops in [1, 2, 3, 64] {
        time(
            &format!("30-object pile, hops {hops}"),
            &pile,
            &all,
            pile.contacts.len(),
            &MechanicsParams { hops, ..params },
        );
    }
    let masses = MassIntervals::exact(&pile);
    // The daemon assesses a pile's objects on several threads ([mechanics] threads): the
    // whole pile through `pile::assess_model`, on 1 thread and on every core, same run.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!();
    println!("30-object pile, hops 2, through pile::assess_model, {repeat} runs; ms");
    println!(
        "{:>8} | {:>9} {:>9} {:>9} | {:>7}",
        "threads", "median", "min", "max", "speedup"
    );
    let mut one_thread = f64::NAN;
    for threads in [1, cores] {
        let p = MechanicsParams { threads, ..params };
        let labels: Vec<u32> = (0..pile.bodies.len() as u32).collect();
        let run = || {
            let a = pile::assess_model(
                pile.clone(),
                &masses,
                labels.clone(),
                &[],
                &p,
                &p.limits,
                &[],
            );
            std::hint::black_box(a.ranking.len())
        };
        run();
        let ms = timed(repeat, || {
            run();
        });
        let median = ms[ms.len() / 2];
        if threads == 1 {
            one_thread = median;
        }
        println!(
            "{threads:>8} | {median:>9.1} {:>9.1} {:>9.1} | {:>7.2}",
            ms[0],
            ms[ms.len() - 1],
            one_thread / median
        );
        if cores == 1 {
            break;
        }
    }
    let least = |search: SearchParams| -> (Vec<f64>, f64) {
        let p = MechanicsParams { search, ..params };
        let t0 = Instant::now();
        let n = all
            .iter()
            .map(|&t| {
                let a = mechanics::assess(&pile, t, &masses, None, &[], &p).expect("it stands");
                a.newtons[1].unwrap_or(f64::INFINITY)
            })
            .collect();
        (n, t0.elapsed().as_secs_f64() * 1e3 / all.len() as f64)
    };
    let (dense, _) = least(SearchParams {
        method: Method::Refined,
        samples: 512,
        starts: 6,
        steps: 16,
        ..SearchParams::default()
    });
    println!();
    println!(
        "the search on the 30-object pile against a dense one (512 directions, 6 × 16 refinements)"
    );
    println!(
        "{:>9} {:>8} {:>7} {:>9} | {:>12} {:>11} | {:>11}",
        "method", "samples", "starts", "tolerance", "excess med %", "excess max %", "ms / object"
    );
    let refined = |samples, starts| SearchParams {
        method: Method::Refined,
        samples,
        starts,
        ..SearchParams::default()
    };
    let certified = |samples, tolerance| SearchParams {
        method: Method::Certified,
        samples,
        tolerance,
        ..SearchParams::default()
    };
    for search in [
        refined(64, 3),
        refined(32, 2),
        refined(16, 2),
        refined(8, 1),
        certified(16, 0.002),
        certified(16, 0.01),
        certified(16, 0.02),
        certified(8, 0.01),
    ] {
        let (n, ms) = least(search);
        let mut excess: Vec<f64> = n
            .iter()
            .zip(&dense)
            .map(|(a, d)| 100.0 * (a - d) / d)
            .collect();
        excess.sort_by(f64::total_cmp);
        let (starts, tolerance) = match search.method {
            Method::Refined => (search.starts.to_string(), "-".to_string()),
            Method::Certified => ("-".to_string(), search.tolerance.to_string()),
        };
        println!(
            "{:>9} {:>8} {starts:>7} {tolerance:>9} | {:>12.2} {:>11.2} | {ms:>11.2}",
            search.method.name(),
            search.samples,
            excess[excess.len() / 2],
            excess[excess.len() - 1]
        );
    }
    // What a reported breakaway costs the daemon: the friction fit of `refine`, for a
    // breakaway 1.5 times the least effort along its direction.
    println!();
    println!(
        "friction fit from a breakaway (1.5 × the least effort), {repeat} runs; ms on the query thread"
    );
    println!(
        "{:>28} | {:>8} {:>8} {:>8} | {:>6} {:>7}",
        "case", "median", "min", "max", "solves", "factor"
    );
    let mut cases: Vec<(String, mechanics::Model, usize)> = bench_models()
        .into_iter()
        .map(|(c, m)| (format!("one object, {c} contacts"), m, 0))
        .collect();
    cases.push(("30-object pile, middle".into(), pile.clone(), 15));
    for (label, model, target) in cases {
        let masses = MassIntervals::exact(&model);
        let a = mechanics::assess(&model, target, &masses, None, &[], &params).expect("it stands");
        let least = a.newtons[1].expect("below the cap");
        let breakaway = a.direction.map(|v| 1.5 * least * v);
        let fit = || {
            stiction_service::refine::fit_friction(
                &model,
                target,
                breakaway,
                None,
                params.hops,
                params.cap_n,
                [0.25, 4.0],
            )
            .expect("a fit")
        };
        let f = fit();
        let ms = timed(repeat, || {
            std::hint::black_box(fit());
        });
        println!(
            "{label:>28} | {:>8.3} {:>8.3} {:>8.3} | {:>6} {:>7.3}",
            ms[ms.len() / 2],
            ms[0],
            ms[ms.len() - 1],
            f.solves,
            f.factor
        );
    }
}
