//! `stiction-sim`: the pile simulator's command line.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// The stiction pile simulator.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Measure the analytic cases by hold test and print the validation table.
    Validate,
    /// Generate a pile and write its truth (truth.json) to DIR.
    Generate {
        /// Seed: the same seed gives the same pile on one machine.
        #[arg(long)]
        seed: u64,
        /// Objects in the pile.
        #[arg(long, default_value_t = 10)]
        objects: usize,
        /// Hold-test force cap, N.
        #[arg(long, default_value_t = 500.0)]
        cap_n: f64,
        /// Output directory.
        #[arg(long)]
        out: std::path::PathBuf,
    },
    /// Generate piles for seeds 1..=N and print a summary table.
    Summary {
        /// Piles.
        #[arg(long, default_value_t = 20)]
        piles: u64,
        /// Objects per pile.
        #[arg(long, default_value_t = 10)]
        objects: usize,
        /// Hold-test force cap, N.
        #[arg(long, default_value_t = 500.0)]
        cap_n: f64,
    },
}

/// Bisection tolerance of the hold tests, N.
const TOLERANCE_N: f64 = 0.05;

fn main() -> ExitCode {
    match Args::parse().command {
        Cmd::Validate => {
            let checks = stiction_sim::validate::run();
            println!(
                "{:<68} {:>10} {:>10} {:>8}",
                "case", "expected N", "measured N", "error"
            );
            let mut ok = true;
            for c in &checks {
                let measured = c
                    .measured_n
                    .map_or("capped".to_owned(), |m| format!("{m:.3}"));
                println!(
                    "{:<68} {:>10.3} {:>10} {:>7.3}%",
                    c.name,
                    c.expected_n,
                    measured,
                    c.error() * 100.0
                );
                ok &= c.error() <= stiction_sim::validate::TOLERANCE;
            }
            if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Cmd::Generate {
            seed,
            objects,
            cap_n,
            out,
        } => generate(seed, objects, cap_n, &out),
        Cmd::Summary {
            piles,
            objects,
            cap_n,
        } => summary(piles, objects, cap_n),
    }
}

fn generate(seed: u64, objects: usize, cap_n: f64, out: &std::path::Path) -> ExitCode {
    let catalogue = stiction_sim::catalogue::Catalogue::builtin();
    let started = std::time::Instant::now();
    let pile = match stiction_sim::pile::generate(&catalogue, seed, objects) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("stiction-sim: seed {seed}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let truth = stiction_sim::truth::truth(&pile, Some(cap_n), TOLERANCE_N);
    let json = serde_json::to_vec_pretty(&truth).expect("plain data");
    if let Err(e) =
        std::fs::create_dir_all(out).and_then(|()| std::fs::write(out.join("truth.json"), json))
    {
        eprintln!("stiction-sim: {}: {e}", out.display());
        return ExitCode::FAILURE;
    }
    println!(
        "seed {seed}: {} objects, {} contacts, settled in {:.2} s simulated; truth in {:.1} s -> {}",
        truth.objects.len(),
        truth.contacts.len(),
        truth.settle_s,
        started.elapsed().as_secs_f64(),
        out.join("truth.json").display()
    );
    ExitCode::SUCCESS
}

fn summary(piles: u64, objects: usize, cap_n: f64) -> ExitCode {
    let catalogue = stiction_sim::catalogue::Catalogue::builtin();
    println!(
        "{:>5} {:>7} {:>8} {:>8} {:>8} {:>13} {:>17} {:>7} {:>7}",
        "seed",
        "objects",
        "contacts",
        "obj-obj",
        "stacked",
        "mass kg",
        "effort N",
        "capped",
        "time s"
    );
    let mut rejected = 0;
    for seed in 1..=piles {
        let started = std::time::Instant::now();
        let pile = match stiction_sim::pile::generate(&catalogue, seed, objects) {
            Ok(p) => p,
            Err(e) => {
                println!("{seed:>5} rejected: {e}");
                rejected += 1;
                continue;
            }
        };
        let t = stiction_sim::truth::truth(&pile, Some(cap_n), TOLERANCE_N);
        let obj_obj = t.contacts.iter().filter(|c| c.with.is_u64()).count();
        // Stacked: object-object contacts whose normal is mostly vertical.
        let stacked = t
            .contacts
            .iter()
            .filter(|c| c.with.is_u64() && c.normal[2].abs() > 0.7)
            .count();
        let masses: Vec<f64> = t.objects.iter().map(|o| o.mass_kg).collect();
        let efforts: Vec<f64> = t.breakaway.iter().filter_map(|b| b.newtons).collect();
        let capped = t.breakaway.iter().filter(|b| b.newtons.is_none()).count();
        let range = |v: &[f64]| {
            let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = v.iter().cloned().fold(0.0, f64::max);
            format!("{lo:.1}-{hi:.1}")
        };
        println!(
            "{seed:>5} {:>7} {:>8} {obj_obj:>8} {stacked:>8} {:>13} {:>17} {capped:>7} {:>7.1}",
            t.objects.len(),
            t.contacts.len(),
            range(&masses),
            range(&efforts),
            started.elapsed().as_secs_f64()
        );
    }
    println!("{rejected} of {piles} seeds rejected (never settled)");
    ExitCode::SUCCESS
}
