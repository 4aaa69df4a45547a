//! `stiction-eval`: evaluations over many simulated piles, printed as tables anyone can
//! rerun. CI runs a small subset of the same with the same thresholds
//! (tests/tests/it/perception.rs).
//!
//!     cargo run --release -p stiction-tests --bin stiction-eval -- perception --piles 20

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use stiction_service::perception::PerceptionParams;
use stiction_sim::catalogue::Catalogue;
use stiction_tests::eval;
use stiction_tests::score::SegmentationScore;

#[derive(Parser)]
#[command(about = "Evaluations of stiction over simulated piles")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Segmentation against the simulator's labels, single frames and fused frames.
    Perception {
        /// Piles (seeds first-seed, first-seed + 1, ...).
        #[arg(long, default_value_t = 20)]
        piles: u64,
        /// The first seed.
        #[arg(long, default_value_t = 1)]
        first_seed: u64,
        /// Objects per pile.
        #[arg(long, default_value_t = 10)]
        objects: usize,
        /// Frames fused.
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Write each pile's true and predicted labels side by side here
        /// (seed-S-single.png, seed-S-fused.png).
        #[arg(long)]
        images: Option<std::path::PathBuf>,
        /// Perception parameters as in the daemon config's [perception] table, TOML, e.g.
        /// "segment.step = 4; segment.crease_deg = 40" (`;` for newlines).
        #[arg(long, default_value = "")]
        params: String,
        /// Say why each missed object of the fused analysis was missed.
        #[arg(long)]
        verbose: bool,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Perception {
            piles,
            first_seed,
            objects,
            frames,
            images,
            params,
            verbose,
        } => {
            let params: PerceptionParams = match toml::from_str(&params.replace(';', "\n")) {
                Ok(p) => p,
                Err(e) => {
                    eprintln!("--params: {e}");
                    return ExitCode::from(2);
                }
            };
            perception(first_seed, piles, objects, frames, images, &params, verbose)
        }
    }
}

fn perception(
    first: u64,
    piles: u64,
    objects: usize,
    frames: usize,
    images: Option<std::path::PathBuf>,
    params: &PerceptionParams,
    verbose: bool,
) -> ExitCode {
    let catalogue = Catalogue::builtin();
    println!(
        "perception on simulated piles ({objects} objects, D435 noise, default camera); \
         objects matched by label IoU >= 0.5\n"
    );
    println!(
        "{:>5} | {:>5} {:>5} {:>4} {:>6} {:>5} | {:>5} {:>4} {:>6} {:>5} | {:>8}",
        "seed", "true", "pred1", "tp1", "F1", "IoU", "predF", "tpF", "F1", "IoU", "ms 1fr"
    );
    let (mut single, mut fused) = (SegmentationScore::default(), SegmentationScore::default());
    let mut rejected = 0;
    let mut times = Vec::new();
    let (mut mass_errors, mut mass_signed, mut inside) = (Vec::new(), Vec::new(), 0usize);
    let mut stages: Vec<(&'static str, Vec<f64>)> = Vec::new();
    for seed in first..first + piles {
        let e = match eval::pile(&catalogue, seed, objects, frames, params) {
            Ok(e) => e,
            Err(err) => {
                println!("{seed:>5} | rejected: {err}");
                rejected += 1;
                continue;
            }
        };
        if let Some(dir) = &images {
            let width = stiction_sim::output::default_camera().width as usize;
            for (name, a) in [("single", &e.single), ("fused", &e.fused)] {
                let path = dir.join(format!("seed-{seed}-{name}.png"));
                if let Err(err) = std::fs::create_dir_all(dir).and_then(|_| {
                    eval::write_comparison(
                        &path,
                        width,
                        &e.labels,
                        &a.segmentation.labels,
                        &a.segmentation.creases,
                    )
                }) {
                    eprintln!("cannot write {}: {err}", path.display());
                    return ExitCode::FAILURE;
                }
            }
        }
        let (s, f) = (&e.score.single, &e.score.fused);
        let ms: f64 = e
            .score
            .timings
            .iter()
            .map(|(_, d)| d.as_secs_f64() * 1e3)
            .sum();
        times.push(ms);
        for &(name, d) in &e.score.timings {
            match stages.iter_mut().find(|(n, _)| *n == name) {
                Some((_, v)) => v.push(d.as_secs_f64() * 1e3),
                None => stages.push((name, vec![d.as_secs_f64() * 1e3])),
            }
        }
        println!(
            "{seed:>5} | {:>5} {:>5} {:>4} {:>6.3} {:>5.3} | {:>5} {:>4} {:>6.3} {:>5.3} | {ms:>8.1}",
            s.truth,
            s.predicted,
            s.true_positives(),
            s.f1(),
            s.mean_iou(),
            f.predicted,
            f.true_positives(),
            f.f1(),
            f.mean_iou(),
        );
        if verbose {
            for line in e.misses(f, &e.fused) {
                println!("        missed (fused): {line}");
            }
            for line in e.false_positives(f, &e.fused) {
                println!("        extra (fused): {line}");
            }
        }
        let m = e.masses(f, &e.fused, params);
        for c in &m {
            if verbose {
                println!(
                    "        mass (fused): {} true {:.2} kg, estimated {:.2} kg",
                    c.kind, c.true_kg, c.estimated_kg
                );
            }
            mass_errors.push((c.estimated_kg - c.true_kg).abs() / c.true_kg);
            mass_signed.push((c.estimated_kg - c.true_kg) / c.true_kg);
            inside += usize::from(c.inside);
        }
        single.add(s);
        fused.add(f);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "\n{} piles, {rejected} rejected; single frame: F1 {:.3}, mean IoU {:.3}; \
         {frames} fused: F1 {:.3}, mean IoU {:.3}; median analysis {:.1} ms",
        piles,
        single.f1(),
        single.mean_iou(),
        fused.f1(),
        fused.mean_iou(),
        times.get(times.len() / 2).copied().unwrap_or(f64::NAN)
    );
    let medians: Vec<String> = stages
        .iter_mut()
        .map(|(name, v)| {
            v.sort_by(f64::total_cmp);
            format!("{name} {:.1}", v[v.len() / 2])
        })
        .collect();
    println!("median ms per stage, single frame: {}", medians.join(", "));
    let checked = mass_errors.len();
    mass_errors.sort_by(f64::total_cmp);
    mass_signed.sort_by(f64::total_cmp);
    let at = |v: &[f64], q: f64| {
        v.get((q * (v.len().max(1) - 1) as f64) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    println!(
        "mass of {checked} matched objects (fused, true material density): median |error| {:.1} %, \
         signed error p10/p50/p90 {:+.0}/{:+.0}/{:+.0} %, true mass inside the interval for {:.0} %",
        100.0 * at(&mass_errors, 0.5),
        100.0 * at(&mass_signed, 0.1),
        100.0 * at(&mass_signed, 0.5),
        100.0 * at(&mass_signed, 0.9),
        100.0 * inside as f64 / checked.max(1) as f64
    );
    ExitCode::SUCCESS
}
