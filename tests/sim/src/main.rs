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
    /// Generate a pile; write its simulated D435 frames (capture.stcap), truth.json and
    /// labels.png to DIR.
    Generate {
        /// Seed: the same seed gives the same pile on one machine.
        #[arg(long)]
        seed: u64,
        /// Objects in the pile.
        #[arg(long, default_value_t = 10)]
        objects: usize,
        /// Frames of every state of the pile, each with independent noise.
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Camera pose: "ex ey ez tx ty tz" (eye and target, m) or "tx ty tz qx qy qz qw"
        /// (world_from_camera of the optical frame). Default: eye 0 -0.9 1.4, target 0 0 0.1.
        #[arg(long, allow_hyphen_values = true)]
        camera: Option<String>,
        /// Intrinsics "W H FX FY PPX PPY" (pinhole). Default: a D435 at 848x480.
        #[arg(long)]
        intrinsics: Option<String>,
        /// Noise model.
        #[arg(long, value_enum, default_value_t = NoiseArg::D435)]
        noise: NoiseArg,
        /// Leave the camera pose out of the frames (the daemon must find the ground itself).
        #[arg(long)]
        pose_unknown: bool,
        /// Take the objects out one by one, topmost first, settling and rendering again
        /// after each removal.
        #[arg(long)]
        remove_sequence: bool,
        /// Hold-test force cap, N.
        #[arg(long, default_value_t = 500.0)]
        cap_n: f64,
        /// Skip the hold tests (no breakaway forces in the truth; much faster).
        #[arg(long)]
        no_efforts: bool,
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
        /// Keep every pile's output in DIR/seed-NNN (default: a temporary directory, removed).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
}

/// The noise models of `generate --noise`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum NoiseArg {
    /// The D435's: depth noise growing with z², dropouts, stereo shadow, flying pixels.
    D435,
    /// None: the geometry, quantised to the depth unit.
    None,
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
            frames,
            camera,
            intrinsics,
            noise,
            pose_unknown,
            remove_sequence,
            cap_n,
            no_efforts,
            out,
        } => {
            let mut cam = stiction_sim::output::default_camera();
            if let Some(text) = camera {
                match stiction_sim::output::parse_camera_pose(&text) {
                    Ok(pose) => cam.world_from_camera = pose,
                    Err(e) => return usage(&format!("--camera \"{text}\": {e}")),
                }
            }
            if let Some(text) = intrinsics {
                match stiction_sim::output::parse_intrinsics(&text, cam) {
                    Ok(c) => cam = c,
                    Err(e) => return usage(&format!("--intrinsics \"{text}\": {e}")),
                }
            }
            if !(cap_n.is_finite() && cap_n > 0.0) {
                return usage(&format!("--cap-n {cap_n}: must be a positive force"));
            }
            let options = stiction_sim::output::Options {
                seed,
                objects,
                frames,
                camera: cam,
                noise: match noise {
                    NoiseArg::D435 => stiction_sim::render::Noise::D435,
                    NoiseArg::None => stiction_sim::render::Noise::NONE,
                },
                pose_known: !pose_unknown,
                remove_sequence,
                cap_n: (!no_efforts).then_some(cap_n),
                tolerance_n: TOLERANCE_N,
            };
            generate(&options, &out)
        }
        Cmd::Summary {
            piles,
            objects,
            cap_n,
            out,
        } => summary(piles, objects, cap_n, out),
    }
}

fn usage(message: &str) -> ExitCode {
    eprintln!("stiction-sim: {message}");
    ExitCode::from(2)
}

fn generate(options: &stiction_sim::output::Options, out: &std::path::Path) -> ExitCode {
    let catalogue = stiction_sim::catalogue::Catalogue::builtin();
    let started = std::time::Instant::now();
    let sequence = match stiction_sim::output::generate(&catalogue, options, out) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("stiction-sim: seed {}: {e}", options.seed);
            return ExitCode::FAILURE;
        }
    };
    for step in &sequence.steps {
        let removed = step
            .removed
            .map_or(String::new(), |id| format!(" after removing object {id}"));
        println!(
            "step {}{removed}: {} objects, frames {}..={} -> {}",
            step.step,
            step.objects.len(),
            step.frames.first().copied().unwrap_or(0),
            step.frames.last().copied().unwrap_or(0),
            out.join(&step.truth).display()
        );
    }
    println!(
        "seed {}: {} frames in {} in {:.1} s",
        options.seed,
        sequence.steps.iter().map(|s| s.frames.len()).sum::<usize>(),
        out.join(&sequence.capture).display(),
        started.elapsed().as_secs_f64()
    );
    ExitCode::SUCCESS
}

/// "lo-hi" of `values`, one decimal.
fn range(values: &[f64]) -> String {
    let lo = values.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = values.iter().cloned().fold(0.0, f64::max);
    format!("{lo:.1}-{hi:.1}")
}

fn summary(piles: u64, objects: usize, cap_n: f64, out: Option<std::path::PathBuf>) -> ExitCode {
    let catalogue = stiction_sim::catalogue::Catalogue::builtin();
    let temporary = out.is_none();
    let root = out.unwrap_or_else(|| {
        std::env::temp_dir().join(format!("stiction-sim-summary-{}", std::process::id()))
    });
    println!(
        "{:>5} {:>7} {:>8} {:>7} {:>7} {:>7} {:>6} {:>11} {:>13} {:>6} {:>6} {:>9} {:>6} {:>6}",
        "seed",
        "objects",
        "contacts",
        "obj-obj",
        "stacked",
        "leaning",
        "side",
        "mass kg",
        "effort N",
        "min/mg",
        "capped",
        "drift um",
        "pen mm",
        "time s"
    );
    let (mut rejected, mut with_stacking, mut all_efforts, mut all_capped, mut total) =
        (0, 0, Vec::new(), 0, 0);
    for seed in 1..=piles {
        let started = std::time::Instant::now();
        let options = stiction_sim::output::Options {
            seed,
            objects,
            frames: 5,
            camera: stiction_sim::output::default_camera(),
            noise: stiction_sim::render::Noise::D435,
            pose_known: true,
            remove_sequence: false,
            cap_n: Some(cap_n),
            tolerance_n: TOLERANCE_N,
        };
        let dir = root.join(format!("seed-{seed:03}"));
        let sequence = match stiction_sim::output::generate(&catalogue, &options, &dir) {
            Ok(s) => s,
            Err(e) => {
                println!("{seed:>5} rejected: {e}");
                rejected += 1;
                continue;
            }
        };
        let elapsed = started.elapsed().as_secs_f64();
        let t = &sequence.steps[0].ground_truth;
        let between: Vec<f64> = t
            .contacts
            .iter()
            .filter(|c| c.with.is_u64())
            .map(|c| c.normal[2].abs())
            .collect();
        // By the normal's vertical part: stacked (resting on), leaning, side by side.
        let stacked = between.iter().filter(|&&nz| nz > 0.7).count();
        let leaning = between
            .iter()
            .filter(|&&nz| (0.3..=0.7).contains(&nz))
            .count();
        let side = between.iter().filter(|&&nz| nz < 0.3).count();
        with_stacking += usize::from(stacked > 0);
        let masses: Vec<f64> = t.objects.iter().map(|o| o.mass_kg).collect();
        let drift = t.objects.iter().map(|o| o.drift_m).fold(0.0, f64::max);
        let efforts: Vec<f64> = t.breakaway.iter().filter_map(|b| b.newtons).collect();
        let capped = t.breakaway.iter().filter(|b| b.newtons.is_none()).count();
        // The smallest effort of any object relative to its weight.
        let min_over_weight = t
            .objects
            .iter()
            .filter_map(|o| {
                let weight = o.mass_kg * stiction_sim::physics::G;
                t.breakaway
                    .iter()
                    .filter(|b| b.object == o.id)
                    .filter_map(|b| b.newtons)
                    .reduce(f64::min)
                    .map(|m| m / weight)
            })
            .fold(f64::INFINITY, f64::min);
        println!(
            "{seed:>5} {:>7} {:>8} {:>7} {stacked:>7} {leaning:>7} {side:>6} {:>11} {:>13} {min_over_weight:>6.2} {capped:>6} {:>9.1} {:>6.1} {elapsed:>6.1}",
            t.objects.len(),
            t.contacts.len(),
            between.len(),
            range(&masses),
            range(&efforts),
            drift * 1e6,
            t.deepest_penetration.depth_m * 1e3,
        );
        all_capped += capped;
        total += t.breakaway.len();
        all_efforts.extend(efforts);
    }
    println!(
        "{} piles, {rejected} rejected; {with_stacking} with objects resting on objects; \
         efforts {} N; {all_capped} of {total} directions hit the {cap_n} N cap",
        piles,
        range(&all_efforts)
    );
    if temporary {
        let _ = std::fs::remove_dir_all(&root);
    }
    ExitCode::SUCCESS
}
