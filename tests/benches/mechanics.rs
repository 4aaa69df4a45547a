//! Mechanics benchmark: the exact least effort of one object (Fibonacci samples plus
//! refinement, the mass interval and nothing else) with 3, 6 and 12 contact points, and
//! of every object of a 30-object pile, on one core.
//!
//!     cargo bench -p stiction-tests --bench mechanics
//!     (options after `--`: --repeat R timed runs per case, default 5)
//!
//! Each case is solved once untimed, then R times; the table gives the median and the
//! fastest and slowest run, and the solves each run needed. The models are synthetic
//! boxes (see `stiction_tests::mechanics_eval::bench_models`, and a three-layer wall), so
//! every run does the same work. The pile is timed with the default neighbourhood (2 hops)
//! and with 1, 3 and 64 (the whole pile).

use std::time::Instant;

use stiction_service::mechanics::{self, MassIntervals, MechanicsParams};
use stiction_tests::mechanics_eval::{bench_models, wall};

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
        "least effort (pile model, {} samples, {} starts, mass interval), {repeat} runs; ms",
        params.search.samples, params.search.starts
    );
    println!(
        "{:>28} | {:>6} {:>8} | {:>8} {:>8} {:>8} | {:>7}",
        "case", "bodies", "contacts", "median", "min", "max", "solves"
    );
    let time = |label: &str,
                model: &mechanics::Model,
                targets: &[usize],
                contacts: usize,
                params: &MechanicsParams| {
        let masses = MassIntervals::exact(model);
        let run = || {
            let mut solves = 0;
            for &t in targets {
                let a = mechanics::assess(model, t, &masses, None, &[], params)
                    .expect("the bench models stand");
                solves += a.manifold.solves;
            }
            solves
        };
        let solves = run();
        let mut ms: Vec<f64> = (0..repeat)
            .map(|_| {
                let t0 = Instant::now();
                run();
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ms.sort_by(f64::total_cmp);
        println!(
            "{label:>28} | {:>6} {:>8} | {:>8.3} {:>8.3} {:>8.3} | {:>7}",
            model.bodies.len(),
            contacts,
            ms[ms.len() / 2],
            ms[0],
            ms[ms.len() - 1],
            solves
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
}
