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
use stiction_tests::score::{GraphScore, SegmentationScore};

/// Perception allocates image-sized buffers for every frame. glibc hands them back to the
/// kernel and page-faults them in again (a quarter of a frame's analysis at 848×480,
/// measured by the perception bench); mimalloc keeps freed memory for a second before returning it.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(about = "Evaluations of stiction over simulated piles")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Which simulated piles.
#[derive(clap::Args)]
struct PileSet {
    /// Piles (seeds first-seed, first-seed + 1, ...).
    #[arg(long, default_value_t = 20)]
    piles: u64,
    /// The first seed.
    #[arg(long, default_value_t = 1)]
    first_seed: u64,
    /// Objects per pile.
    #[arg(long, default_value_t = 10)]
    objects: usize,
}

#[derive(Subcommand)]
enum Command {
    /// The mechanics model on the simulator's true geometry against its hold tests.
    Mechanics {
        #[command(flatten)]
        set: PileSet,
        /// Force cap of the hold tests and the model, N.
        #[arg(long, default_value_t = 500.0)]
        cap_n: f64,
        /// List every object-direction the model misses by more than 15 %.
        #[arg(long)]
        verbose: bool,
        /// The model: pile or paper.
        #[arg(long, default_value = "pile")]
        model: stiction_service::mechanics::ModelKind,
        /// The pile model's neighbourhood, in contacts from the target.
        #[arg(long, default_value_t = 2)]
        hops: usize,
        /// Hold in place a neighbour that cannot stand as modelled ([mechanics]
        /// hold_unbalanced), instead of relaxing the neighbourhood.
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        hold_unbalanced: bool,
        /// An object whose least effort is below this share of its weight ranks after the
        /// others in the pick ([mechanics] min_effort_share).
        #[arg(long, default_value_t = stiction_service::mechanics::MechanicsParams::default().min_effort_share)]
        min_effort_share: f64,
        /// Keep each pile's truth here (seed-S-objects-N-cap-C.json) and reuse it: the hold
        /// tests take most of the time, and only the model changes between runs.
        #[arg(long)]
        truth_cache: Option<std::path::PathBuf>,
        /// The manifold search: certified (proven to within --tolerance) or refined.
        #[arg(long, default_value = "certified")]
        search: stiction_service::mechanics::Method,
        /// Directions sampled on the sphere...
        #[arg(long, default_value_t = stiction_service::mechanics::SearchParams::default().samples)]
        samples: usize,
        /// ...with the refined search, the best of which start a refinement each...
        #[arg(long, default_value_t = stiction_service::mechanics::SearchParams::default().starts)]
        starts: usize,
        /// ...of at most this many re-aims.
        #[arg(long, default_value_t = stiction_service::mechanics::SearchParams::default().steps)]
        steps: usize,
        /// The certified search's tolerance: the least effort found is at most this share
        /// above its proven lower bound.
        #[arg(long, default_value_t = stiction_service::mechanics::SearchParams::default().tolerance)]
        tolerance: f64,
        /// The solver: structured or clarabel.
        #[arg(long, default_value = "structured")]
        solver: stiction_service::mechanics::Solver,
    },
    /// Perception and mechanics together (fused frames) against the hold tests.
    EndToEnd {
        #[command(flatten)]
        set: PileSet,
        /// Frames fused.
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Force cap of the hold tests and the model, N.
        #[arg(long, default_value_t = 500.0)]
        cap_n: f64,
        /// The pile model's neighbourhood, in contacts from the target.
        #[arg(long, default_value_t = 2)]
        hops: usize,
        /// Hold in place a neighbour that cannot stand as modelled ([mechanics]
        /// hold_unbalanced), instead of relaxing the neighbourhood.
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        hold_unbalanced: bool,
        /// Give each matched object its true material's density (tests the geometry
        /// alone) instead of the config's density prior: its reported mass interval is
        /// rescaled from the prior's density range to that density.
        #[arg(long)]
        true_density: bool,
        /// As for `mechanics`.
        #[arg(long)]
        truth_cache: Option<std::path::PathBuf>,
        /// Print every comparison.
        #[arg(long)]
        verbose: bool,
        /// An object more hidden than this is only partly seen ([mechanics] max_hidden).
        #[arg(long, default_value_t = stiction_service::mechanics::MechanicsParams::default().max_hidden)]
        max_hidden: f64,
        /// An object whose least effort is below this share of its weight ranks after the
        /// others ([mechanics] min_effort_share).
        #[arg(long, default_value_t = stiction_service::mechanics::MechanicsParams::default().min_effort_share)]
        min_effort_share: f64,
        /// So is one seen over less than this area, m² ([mechanics] min_seen_m2).
        #[arg(long, default_value_t = stiction_service::mechanics::MechanicsParams::default().min_seen_m2)]
        min_seen_m2: f64,
        /// So is one whose ends go on under nearer objects by more than this share of its
        /// seen length ([mechanics] max_grown).
        #[arg(long, default_value_t = stiction_service::mechanics::MechanicsParams::default().max_grown)]
        max_grown: f64,
        /// Perception parameters, as for `perception`.
        #[arg(long, default_value = "")]
        params: String,
    },
    /// A removal sequence through a real daemon (built binaries needed): after each object
    /// is taken out, is it gone, do the others keep their ids, and how much do their
    /// efforts move.
    Removal {
        #[command(flatten)]
        set: PileSet,
        /// Frames of each state (the daemon fuses them all).
        #[arg(long, default_value_t = 2)]
        frames: usize,
        /// More of the daemon's config, TOML, e.g. "[model.identity]; overlap = 0.3" (`;`
        /// for newlines).
        #[arg(long, default_value = "")]
        config: String,
        /// Name every object that lost its id, and what the new model has on its true
        /// object instead.
        #[arg(long)]
        verbose: bool,
    },
    /// Perception of a changed region against perception of the whole frame, along
    /// removal sequences: the first frame after each removal, both ways, scored against the
    /// truth, with the objects outside the region described as before and the efforts
    /// taken over.
    Region {
        #[command(flatten)]
        set: PileSet,
        /// Frames of each state (the model before a removal fuses them all).
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Write each removal's labels, whole and regional, beside the true ones here.
        #[arg(long)]
        images: Option<std::path::PathBuf>,
    },
    /// Camera motion through a real daemon (built binaries needed): one pile seen from the
    /// default camera, then from eyes orbiting it; do the objects keep their ids.
    Motion {
        #[command(flatten)]
        set: PileSet,
        /// The views after the first, each an orbit of the default eye by this many degrees
        /// about the vertical through the target (each view is associated to the one before).
        #[arg(long, value_delimiter = ',', default_value = "15,30,45,0")]
        degrees: Vec<f64>,
        /// Frames of each view (the daemon fuses them all).
        #[arg(long, default_value_t = 2)]
        frames: usize,
        /// As for `removal`.
        #[arg(long, default_value = "")]
        config: String,
    },
    /// The density refinement ([model.refine]) against the simulator's masses: objects are
    /// weighed as they are taken out (topmost first); how far are the others' masses off
    /// with the refined density scale, against the config's prior alone.
    Refine {
        #[command(flatten)]
        set: PileSet,
        /// Frames fused.
        #[arg(long, default_value_t = 5)]
        frames: usize,
        /// Objects weighed per pile.
        #[arg(long, default_value_t = 3)]
        weighed: usize,
    },
    /// PCL's supervoxels + LCCP (the seed paper's segmentation; build it with
    /// tests/lccp/build) against stiction's segmentation, on the same single-frame cloud:
    /// objects found and time.
    Lccp {
        #[command(flatten)]
        set: PileSet,
        /// LCCP's parameters instead of PCL's example's (0.0075,0.03,10,0.1,0,0):
        /// voxel_m,seed_m,concavity_deg,smoothness,min_segment,sanity (the least segment in
        /// supervoxels, the sanity criterion 1 or 0).
        #[arg(long, value_delimiter = ',')]
        lccp: Option<Vec<f64>>,
    },
    /// Segmentation against the simulator's labels, single frames and fused frames.
    Perception {
        #[command(flatten)]
        set: PileSet,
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
        Command::Mechanics {
            set,
            cap_n,
            verbose,
            model,
            hops,
            hold_unbalanced,
            min_effort_share,
            truth_cache,
            search,
            samples,
            starts,
            steps,
            tolerance,
            solver,
        } => {
            let params = stiction_service::mechanics::MechanicsParams {
                model,
                hops,
                hold_unbalanced,
                min_effort_share,
                cap_n,
                solver,
                search: stiction_service::mechanics::SearchParams {
                    method: search,
                    samples,
                    starts,
                    steps,
                    tolerance,
                    ..Default::default()
                },
                ..Default::default()
            };
            if let Err((key, why)) = params.search.check() {
                eprintln!("--{key}: {why}");
                return ExitCode::from(2);
            }
            mechanics(&set, &params, truth_cache.as_deref(), verbose)
        }
        Command::EndToEnd {
            set,
            frames,
            cap_n,
            hops,
            hold_unbalanced,
            true_density,
            truth_cache,
            verbose,
            max_hidden,
            min_seen_m2,
            max_grown,
            min_effort_share,
            params: perception_params,
        } => {
            let Some(perception_params) = perception_params_of(&perception_params) else {
                return ExitCode::from(2);
            };
            let params = stiction_service::mechanics::MechanicsParams {
                hops,
                hold_unbalanced,
                cap_n,
                max_hidden,
                min_seen_m2,
                max_grown,
                min_effort_share,
                ..Default::default()
            };
            end_to_end(
                &set,
                frames,
                &perception_params,
                &params,
                true_density,
                truth_cache.as_deref(),
                verbose,
            )
        }
        Command::Removal {
            set,
            frames,
            config,
            verbose,
        } => removal(&set, frames, &daemon_config(frames, &config), verbose),
        Command::Refine {
            set,
            frames,
            weighed,
        } => refine(&set, frames, weighed),
        Command::Region {
            set,
            frames,
            images,
        } => region(&set, frames, images.as_deref()),
        Command::Motion {
            set,
            degrees,
            frames,
            config,
        } => motion(&set, &degrees, frames, &daemon_config(frames, &config)),
        Command::Lccp { set, lccp } => {
            let Some(mut tool) = stiction_tests::lccp::Lccp::find() else {
                eprintln!(
                    "the LCCP command is not built: run tests/lccp/build (needs cmake and \
                     libpcl-dev), or point STICTION_LCCP at it"
                );
                return ExitCode::from(2);
            };
            tool.params = match lccp.as_deref() {
                None => None,
                Some(&[voxel, seed, concavity, smoothness, min_segment, sanity]) => {
                    Some([voxel, seed, concavity, smoothness, min_segment, sanity])
                }
                Some(other) => {
                    eprintln!(
                        "--lccp: want voxel_m,seed_m,concavity_deg,smoothness,min_segment,sanity, \
                         got {other:?}"
                    );
                    return ExitCode::from(2);
                }
            };
            lccp_against_ours(&set, &tool)
        }
        Command::Perception {
            set,
            frames,
            images,
            params,
            verbose,
        } => {
            let Some(params) = perception_params_of(&params) else {
                return ExitCode::from(2);
            };
            perception(
                set.first_seed,
                set.piles,
                set.objects,
                frames,
                images,
                &params,
                verbose,
            )
        }
    }
}

fn lccp_against_ours(set: &PileSet, tool: &stiction_tests::lccp::Lccp) -> ExitCode {
    let catalogue = Catalogue::builtin();
    let params = PerceptionParams::default();
    let camera = stiction_sim::output::default_camera();
    println!(
        "PCL supervoxels + LCCP ({}) against stiction, one frame of D435 noise, the same cloud \
         (the object candidates); objects matched by label IoU >= 0.5\n",
        tool.params.map_or("PCL's example's parameters".to_string(), |p| format!(
            "voxel {} m, seed {} m, concavity {}°, smoothness {}, least segment {} supervoxels, \
             sanity criterion {}",
            p[0],
            p[1],
            p[2],
            p[3],
            p[4],
            if p[5] == 1.0 { "on" } else { "off" }
        ))
    );
    println!(
        "{:>5} | {:>6} {:>6} {:>6} | {:>5} {:>4} {:>6} | {:>5} {:>4} {:>6} | {:>5} {:>4} {:>6} | {:>8} {:>8} {:>8} | {:>6} {:>6}",
        "",
        "",
        "",
        "",
        "LCCP",
        "",
        "",
        "LCCP",
        "large",
        "",
        "ours",
        "",
        "",
        "LCCP",
        "ours",
        "ours",
        "ratio",
        "ratio"
    );
    println!(
        "{:>5} | {:>6} {:>6} {:>6} | {:>5} {:>4} {:>6} | {:>5} {:>4} {:>6} | {:>5} {:>4} {:>6} | {:>8} {:>8} {:>8} | {:>6} {:>6}",
        "seed",
        "points",
        "svox",
        "segs",
        "pred",
        "tp",
        "F1",
        "pred",
        "tp",
        "F1",
        "pred",
        "tp",
        "F1",
        "ms",
        "seg ms",
        "all ms",
        "seg",
        "all"
    );
    let (mut theirs, mut ours) = (SegmentationScore::default(), SegmentationScore::default());
    let mut theirs_large = SegmentationScore::default();
    let (mut their_ms, mut our_ms, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    let mut seg_ratios = Vec::new();
    for seed in set.first_seed..set.first_seed + set.piles {
        let e = match eval::pile(&catalogue, seed, set.objects, 1, &params) {
            Ok(e) => e,
            Err(err) => {
                println!("{seed:>5} | rejected: {err}");
                continue;
            }
        };
        let run = match tool.segment(&e.single, &params.workspace) {
            Ok(r) => r,
            Err(err) => {
                eprintln!("seed {seed}: {err}");
                return ExitCode::FAILURE;
            }
        };
        let score =
            stiction_tests::score::segmentation(&run.labels, &e.labels, &e.true_depth_m, camera.fx);
        let kept = run.without_fragments(&e.single.depth_m, camera.fx, params.segment.min_area_m2);
        let large =
            stiction_tests::score::segmentation(&kept, &e.labels, &e.true_depth_m, camera.fx);
        let mine = &e.score.single;
        let ms = eval::stages_ms(&e.score.timings, |_| true);
        // The stages that do what LCCP does: normals and segmentation.
        let seg_ms = eval::stages_ms(&e.score.timings, |name| {
            matches!(name, "normals" | "segment")
        });
        println!(
            "{seed:>5} | {:>6} {:>6} {:>6} | {:>5} {:>4} {:>6.3} | {:>5} {:>4} {:>6.3} | {:>5} {:>4} {:>6.3} | {:>8.1} {:>8.1} {:>8.1} | {:>6.1} {:>6.1}",
            run.points,
            run.supervoxels,
            run.segments,
            score.predicted,
            score.true_positives(),
            score.f1(),
            large.predicted,
            large.true_positives(),
            large.f1(),
            mine.predicted,
            mine.true_positives(),
            mine.f1(),
            run.total_ms(),
            seg_ms,
            ms,
            run.total_ms() / seg_ms,
            run.total_ms() / ms
        );
        theirs.add(&score);
        theirs_large.add(&large);
        ours.add(mine);
        their_ms.push(run.total_ms());
        our_ms.push(ms);
        ratios.push(run.total_ms() / ms);
        seg_ratios.push(run.total_ms() / seg_ms);
    }
    if ratios.is_empty() {
        return ExitCode::FAILURE;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "\n{} piles; LCCP: F1 {:.3}, mean IoU {:.3} (its segments of at least {} m²: F1 {:.3}, \
         mean IoU {:.3}), median {:.1} ms (supervoxels and LCCP); \
         stiction: F1 {:.3}, mean IoU {:.3}, median {:.1} ms (the whole analysis); LCCP's \
         time over stiction's normals and segmentation: median {:.1}, over its whole \
         analysis: median {:.1}",
        ratios.len(),
        theirs.f1(),
        theirs.mean_iou(),
        params.segment.min_area_m2,
        theirs_large.f1(),
        theirs_large.mean_iou(),
        median(their_ms),
        ours.f1(),
        ours.mean_iou(),
        median(our_ms),
        median(seg_ratios),
        median(ratios)
    );
    ExitCode::SUCCESS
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
        "{:>5} | {:>5} {:>5} {:>4} {:>6} {:>5} | {:>5} {:>4} {:>6} {:>5} | {:>6} {:>6} | {:>8}",
        "seed",
        "true",
        "pred1",
        "tp1",
        "F1",
        "IoU",
        "predF",
        "tpF",
        "F1",
        "IoU",
        "cF1 F",
        "cF1m F",
        "ms 1fr"
    );
    let (mut single_graph, mut fused_graph) = (GraphScore::default(), GraphScore::default());
    // (right, checked) for true boxes, then true cylinders and tubes.
    let mut shapes = [(0usize, 0usize); 2];
    let (mut single, mut fused) = (SegmentationScore::default(), SegmentationScore::default());
    let mut rejected = 0;
    let mut times = Vec::new();
    let (mut mass_errors, mut mass_signed, mut inside) = (Vec::new(), Vec::new(), 0usize);
    // Per kind: signed relative errors, and how many lay inside their interval.
    let mut by_kind: std::collections::BTreeMap<String, (Vec<f64>, usize)> = Default::default();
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
        let ms = eval::stages_ms(&e.score.timings, |_| true);
        times.push(ms);
        for &(name, d) in &e.score.timings {
            match stages.iter_mut().find(|(n, _)| *n == name) {
                Some((_, v)) => v.push(d.as_secs_f64() * 1e3),
                None => stages.push((name, vec![d.as_secs_f64() * 1e3])),
            }
        }
        let g = &e.score.fused_graph;
        println!(
            "{seed:>5} | {:>5} {:>5} {:>4} {:>6.3} {:>5.3} | {:>5} {:>4} {:>6.3} {:>5.3} | {:>6.3} {:>6.3} | {ms:>8.1}",
            s.truth,
            s.predicted,
            s.true_positives(),
            s.f1(),
            s.mean_iou(),
            f.predicted,
            f.true_positives(),
            f.f1(),
            f.mean_iou(),
            g.f1(),
            g.f1_matched(),
        );
        single_graph.add(&e.score.single_graph);
        fused_graph.add(g);
        if verbose {
            for line in e.misses(f, &e.fused) {
                println!("        missed (fused): {line}");
            }
            for line in e.false_positives(f, &e.fused) {
                println!("        extra (fused): {line}");
            }
            for line in e.edge_errors(f, &e.fused) {
                println!("        contact (fused): {line}");
            }
        }
        for (round, right) in e.shape_checks(f, &e.fused) {
            let k = usize::from(round);
            shapes[k].0 += usize::from(right);
            shapes[k].1 += 1;
        }
        let m = e.masses(f, &e.fused, params);
        for c in &m {
            if verbose {
                println!(
                    "        mass (fused): {} true {:.2} kg, estimated {:.2} kg (object {}, seg {})",
                    c.kind, c.true_kg, c.estimated_kg, c.labels.0, c.labels.1
                );
            }
            mass_errors.push((c.estimated_kg - c.true_kg).abs() / c.true_kg);
            mass_signed.push((c.estimated_kg - c.true_kg) / c.true_kg);
            let k = by_kind.entry(c.kind.clone()).or_default();
            k.0.push((c.estimated_kg - c.true_kg) / c.true_kg);
            k.1 += usize::from(c.inside);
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
    for (name, g) in [("single frame", &single_graph), ("fused", &fused_graph)] {
        println!(
            "contact graph, {name}: edge F1 {:.3} ({} correct of {} predicted, {} true); \
             over matched objects only: F1 {:.3} ({} predicted, {} true)",
            g.f1(),
            g.correct,
            g.predicted,
            g.truth,
            g.f1_matched(),
            g.predicted_matched,
            g.truth_matched
        );
    }
    println!(
        "primitive fits (fused, matched objects): boxes as cuboids {}/{}, cylinders and tubes \
         as cylinders {}/{}",
        shapes[0].0, shapes[0].1, shapes[1].0, shapes[1].1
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
    let at = quantile;
    println!(
        "mass of {checked} matched objects (fused, true material density): median |error| {:.1} %, \
         signed error p10/p50/p90 {:+.0}/{:+.0}/{:+.0} %, true mass inside the interval for {:.0} %",
        100.0 * at(&mass_errors, 0.5),
        100.0 * at(&mass_signed, 0.1),
        100.0 * at(&mass_signed, 0.5),
        100.0 * at(&mass_signed, 0.9),
        100.0 * inside as f64 / checked.max(1) as f64
    );
    println!(
        "mass by kind (signed error: volume x the true density against the true mass; \
         pipes, barriers, pallets and trusses are hollow or open, their columns are not):"
    );
    println!(
        "{:>16} | {:>3} | {:>7} {:>7} {:>7} | {:>9} | {:>6}",
        "kind", "n", "p10 %", "p50 %", "p90 %", "|e|<=25 %", "inside"
    );
    for (kind, (errors, inside)) in &mut by_kind {
        errors.sort_by(f64::total_cmp);
        let within = errors.iter().filter(|e| e.abs() <= 0.25).count();
        println!(
            "{kind:>16} | {:>3} | {:>+7.0} {:>+7.0} {:>+7.0} | {within:>9} | {inside:>6}",
            errors.len(),
            100.0 * at(errors, 0.1),
            100.0 * at(errors, 0.5),
            100.0 * at(errors, 0.9),
        );
    }
    ExitCode::SUCCESS
}

/// The `q` quantile of `sorted` (ascending; NaN when empty): the value at index
/// ⌊q·(n − 1)⌋.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted
        .get(((sorted.len().max(1) - 1) as f64 * q) as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

/// The truth of pile `seed`: from `cache` when it is there, else simulated (and cached).
fn cached_truth(
    catalogue: &Catalogue,
    seed: u64,
    objects: usize,
    cap_n: f64,
    cache: Option<&std::path::Path>,
) -> Result<stiction_sim::truth::Truth, String> {
    let path = cache.map(|dir| dir.join(format!("seed-{seed}-objects-{objects}-cap-{cap_n}.json")));
    if let Some(path) = &path
        && let Ok(text) = std::fs::read_to_string(path)
    {
        return serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()));
    }
    let pile = stiction_sim::pile::generate(catalogue, seed, objects).map_err(|e| e.to_string())?;
    let truth = stiction_sim::truth::truth(&pile, Some(cap_n), 0.05);
    if let Some(path) = &path {
        let write = std::fs::create_dir_all(path.parent().unwrap_or(std::path::Path::new(".")))
            .and_then(|()| std::fs::write(path, serde_json::to_string(&truth).unwrap_or_default()));
        if let Err(e) = write {
            eprintln!("cannot cache {}: {e}", path.display());
        }
    }
    Ok(truth)
}

fn mechanics(
    set: &PileSet,
    params: &stiction_service::mechanics::MechanicsParams,
    cache: Option<&std::path::Path>,
    verbose: bool,
) -> ExitCode {
    use stiction_tests::mechanics_eval;
    let (first, piles, objects, cap_n) = (set.first_seed, set.piles, set.objects, params.cap_n);
    let catalogue = Catalogue::builtin();
    println!(
        "mechanics ({} model, hops {}, {} solver, true geometry) against hold tests, {objects} \
         objects, 13 directions, cap {cap_n} N; relative error |model - truth| / truth\n",
        params.model.name(),
        params.hops,
        params.solver.name()
    );
    println!(
        "{:>5} {:>6} {:>6} {:>7} {:>7} {:>7} {:>8} {:>8} {:>7} {:>6} | {:>8} {:>12} {:>12} {:>3}",
        "seed",
        "pairs",
        "both",
        "med %",
        "p90 %",
        "max %",
        "cap both",
        "failed",
        "relaxed",
        "time s",
        "claim N",
        "chosen id/N",
        "cheapest",
        "ok"
    );
    let (mut all, mut signed) = (Vec::new(), Vec::new());
    // The daemon's choice on each pile's true geometry.
    let mut choices = Vec::new();
    // Signed errors by the object's situation in the pile.
    let mut by_situation: std::collections::BTreeMap<mechanics_eval::Situation, Vec<f64>> =
        Default::default();
    let (mut capped_both, mut mismatched_cap, mut failed, mut relaxed) = (0, 0, 0, 0);
    for seed in first..first + piles {
        let started = std::time::Instant::now();
        let truth = match cached_truth(&catalogue, seed, objects, cap_n, cache) {
            Ok(t) => t,
            Err(e) => {
                println!("{seed:>5} rejected: {e}");
                continue;
            }
        };
        let compared = mechanics_eval::compare(&truth, params);
        let situations: std::collections::HashMap<usize, mechanics_eval::Situation> = truth
            .objects
            .iter()
            .map(|o| (o.id, mechanics_eval::situation(&truth.contacts, o.id)))
            .collect();
        let mut errors = Vec::new();
        let (mut cb, mut f, mut rx) = (0, 0, 0);
        let mut unbalanced: std::collections::BTreeMap<usize, usize> = Default::default();
        for c in &compared {
            if c.relaxed {
                // A pile the model cannot hold up from the true contacts: flagged, counted,
                // not scored.
                rx += 1;
                if let Some(id) = c.unbalanced {
                    *unbalanced.entry(id).or_insert(0) += 1;
                }
                continue;
            }

            match (c.truth_n, c.model_n) {
                (Some(t), Ok(Some(m))) => {
                    let error = (m - t) / t.max(1e-9);
                    errors.push(error.abs());
                    signed.push(error);
                    by_situation
                        .entry(situations[&c.object])
                        .or_default()
                        .push(error);
                    if verbose && (m - t).abs() > 0.15 * t {
                        let o = truth.objects.iter().find(|o| o.id == c.object).unwrap();
                        println!(
                            "        object {} {} ({:.1} kg) along [{:.2} {:.2} {:.2}]: truth {t:.1} N, model {m:.1} N",
                            o.id, o.kind, o.mass_kg, c.direction[0], c.direction[1], c.direction[2]
                        );
                    }
                }
                (None, Ok(None)) => cb += 1,
                (_, Err(())) => f += 1,
                _ => mismatched_cap += 1,
            }
        }
        capped_both += cb;
        failed += f;
        relaxed += rx;
        for (id, n) in &unbalanced {
            let o = truth.objects.iter().find(|o| o.id == *id).unwrap();
            println!(
                "        relaxed {n} times, most slack on object {id} ({}, drift {:.0} um)",
                o.kind,
                o.drift_m * 1e6
            );
        }
        errors.sort_by(f64::total_cmp);
        let at = |q: f64| quantile(&errors, q);
        let choice = mechanics_eval::choice(&truth, params);
        let id_n = |x: Option<(usize, f64)>| x.map_or("-".into(), |(id, n)| format!("{id}/{n:.1}"));
        println!(
            "{seed:>5} {:>6} {:>6} {:>7.1} {:>7.1} {:>7.1} {cb:>8} {f:>8} {rx:>7} {:>6.1} | {:>8} {:>12} {:>12} {:>3}",
            compared.len(),
            errors.len(),
            100.0 * at(0.5),
            100.0 * at(0.9),
            100.0 * at(1.0),
            started.elapsed().as_secs_f64(),
            choice.claimed.map_or("-".into(), |n| format!("{n:.1}")),
            id_n(choice.chosen),
            id_n(choice.cheapest),
            if choice.chose_well(0.1) { "yes" } else { "no" }
        );
        choices.push(choice);
        all.extend(errors);
    }
    all.sort_by(f64::total_cmp);
    let at = |q: f64| quantile(&all, q);
    println!(
        "\n{} object-directions with both finite: median error {:.1} %, p90 {:.1} %; {capped_both} \
         capped in both, {mismatched_cap} capped in one only, {failed} not computed, \
         {relaxed} relaxed (the model could not stand; not scored)",
        all.len(),
        100.0 * at(0.5),
        100.0 * at(0.9)
    );
    signed.sort_by(f64::total_cmp);
    let over = signed.iter().filter(|&&e| e > 0.0).count();
    println!(
        "signed (model - truth) / truth: p10 {:+.1} %, p50 {:+.1} %, p90 {:+.1} %; the model is \
         over the truth in {over} of {} ({:.0} %)",
        100.0 * quantile(&signed, 0.1),
        100.0 * quantile(&signed, 0.5),
        100.0 * quantile(&signed, 0.9),
        signed.len(),
        100.0 * over as f64 / signed.len().max(1) as f64
    );
    let well = choices.iter().filter(|c| c.chose_well(0.1)).count();
    let mut ratios: Vec<f64> = choices
        .iter()
        .filter_map(|c| Some(c.chosen?.1 / c.claimed?))
        .collect();
    ratios.sort_by(f64::total_cmp);
    println!(
        "the pick on the true geometry (the daemon's ranking; {:.0} N, {:.0} N·m limits): within \
         10 % of the truly cheapest object's true least effort in {well} of {} piles; nothing \
         feasible in {}; the chosen object's true least effort over the claim, median {:.2}, \
         more than twice in {}",
        params.limits.max_force_n,
        params.limits.max_torque_nm,
        choices.len(),
        choices.iter().filter(|c| c.claimed.is_none()).count(),
        quantile(&ratios, 0.5),
        ratios.iter().filter(|&&r| r > 2.0).count()
    );
    // Where the error comes from: an object alone on its supports is a determinate problem;
    // with something on it or beside it, the contact forces are not determined by
    // equilibrium, and the model (an upper bound) takes the most favourable ones.
    println!(
        "\nby the object's true contacts with others (support or load: normal within 60° of the vertical)"
    );
    println!(
        "{:>22} | {:>5} | {:>6} {:>6} | {:>6} {:>6} {:>6} | {:>5}",
        "situation", "n", "med %", "p90 %", "p10 %", "p50 %", "p90 %", "over"
    );
    for situation in mechanics_eval::Situation::ALL {
        let Some(errors) = by_situation.get_mut(&situation) else {
            continue;
        };
        errors.sort_by(f64::total_cmp);
        let mut absolute: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
        absolute.sort_by(f64::total_cmp);
        let over = errors.iter().filter(|&&e| e > 0.0).count();
        println!(
            "{:>22} | {:>5} | {:>6.1} {:>6.1} | {:>+6.1} {:>+6.1} {:>+6.1} | {:>4.0}%",
            situation.name(),
            errors.len(),
            100.0 * quantile(&absolute, 0.5),
            100.0 * quantile(&absolute, 0.9),
            100.0 * quantile(errors, 0.1),
            100.0 * quantile(errors, 0.5),
            100.0 * quantile(errors, 0.9),
            100.0 * over as f64 / errors.len().max(1) as f64
        );
    }
    ExitCode::SUCCESS
}

/// `--params`: perception parameters as TOML (`;` for newlines), parsed and checked; the
/// error, named, is printed.
fn perception_params_of(text: &str) -> Option<PerceptionParams> {
    let params: PerceptionParams = match toml::from_str(&text.replace(';', "\n")) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("--params: {e}");
            return None;
        }
    };
    if let Err((key, why)) = params.check() {
        eprintln!("--params: {key}: {why}");
        return None;
    }
    Some(params)
}

fn end_to_end(
    set: &PileSet,
    frames: usize,
    perception: &PerceptionParams,
    params: &stiction_service::mechanics::MechanicsParams,
    true_density: bool,
    cache: Option<&std::path::Path>,
    verbose: bool,
) -> ExitCode {
    use stiction_tests::mechanics_eval;
    let catalogue = Catalogue::builtin();
    println!(
        "perception ({frames} fused frames, D435 noise) + mechanics (pile, hops {}, friction \
         {}) against hold tests; {}; relative error |model - truth| / truth\n",
        params.hops,
        params.friction,
        if true_density {
            "masses from the perceived volume and the true material density (the reported \
             interval rescaled to it)"
        } else {
            "masses from the config's density prior"
        }
    );
    println!(
        "{:>5} {:>9} {:>6} {:>7} {:>7} {:>8} {:>9} {:>7} {:>16} {:>16} {:>6}",
        "seed",
        "unmatched",
        "pairs",
        "med %",
        "p90 %",
        "relaxed",
        "claimed N",
        "high N",
        "chosen id/N",
        "cheapest id/N",
        "ok"
    );
    let (mut all, mut good, mut piles) = (Vec::new(), 0, 0);
    // The chosen object's true least effort over what the model claimed for it.
    let mut surprise = Vec::new();
    // Piles where it is above even the high-mass claim (feasibility's figure).
    let mut over_high = 0;
    let mut unanswered = 0;
    for seed in set.first_seed..set.first_seed + set.piles {
        let truth = match cached_truth(&catalogue, seed, set.objects, params.cap_n, cache) {
            Ok(t) => t,
            Err(e) => {
                println!("{seed:>5} rejected: {e}");
                continue;
            }
        };
        let e = match eval::pile(&catalogue, seed, set.objects, frames, perception) {
            Ok(e) => e,
            Err(err) => {
                println!("{seed:>5} rejected: {err}");
                continue;
            }
        };
        let prior = true_density.then_some(perception.objects.density_kg_m3);
        let r = mechanics_eval::end_to_end(&e, &truth, params, prior);
        if verbose {
            for (c, w) in r.compared.iter().zip(&r.what) {
                let o = truth.objects.iter().find(|o| o.id == w.0 as usize);
                println!(
                    "        {} {} ({:.1} kg, perceived {:.1} kg) along [{:.2} {:.2} {:.2}]: truth {:?} N, model {:?} N{}",
                    w.0,
                    o.map_or("?", |o| o.kind.as_str()),
                    o.map_or(f64::NAN, |o| o.mass_kg),
                    w.1,
                    w.2[0],
                    w.2[1],
                    w.2[2],
                    c.0.map(|v| (v * 10.0).round() / 10.0),
                    c.1.map(|v| (v * 10.0).round() / 10.0),
                    if c.2 { " relaxed" } else { "" }
                );
            }
            for (id, n) in &r.least {
                println!(
                    "        true {id}: least {n:.1} N, {}",
                    r.hidden
                        .get(id)
                        .map_or("unmatched".to_string(), |h| format!(
                            "{:.0} % hidden",
                            100.0 * h
                        ))
                );
            }
            for (rank, top) in r.top.iter().enumerate() {
                let t = top.truth;
                let kind = t
                    .and_then(|t| truth.objects.iter().find(|o| o.id == t as usize))
                    .map_or("unmatched", |o| o.kind.as_str());
                println!(
                    "        ranked {}: true {t:?} {kind}, perceived {:.1} kg, {} px {:.2?} m, {:.0} % hidden, seen {:.4} m², \
                     effort {:?} N, true least {:?} N{}{}",
                    rank + 1,
                    top.kg,
                    top.size.0,
                    top.size.1,
                    100.0 * top.hidden,
                    top.seen_m2,
                    top.newtons.map(|v| (v * 10.0).round() / 10.0),
                    t.and_then(|t| r.least.get(&t)),
                    if top.relaxed { ", relaxed" } else { "" },
                    if top.feasible { ", feasible" } else { "" },
                );
                let [dx, dy, dz] = top.direction;
                println!("          along [{dx:.2} {dy:.2} {dz:.2}]");
                for c in &top.contacts {
                    let [nx, ny, nz] = c.normal;
                    println!(
                        "          {} {:?}: normal [{nx:.2} {ny:.2} {nz:.2}], {} points, first {:.2?}",
                        c.kind().name(),
                        c.with,
                        c.points.len(),
                        c.points.first().copied().unwrap_or_default(),
                    );
                }
            }
            for line in e.edge_errors(&e.score.fused, &e.fused) {
                println!("        contact: {line}");
            }
        }
        let mut errors: Vec<f64> = r
            .compared
            .iter()
            .filter(|c| !c.2)
            .filter_map(|&(t, m, _)| match (t, m) {
                (Some(t), Some(m)) => Some((m - t).abs() / t),
                (Some(_), None) => Some(1.0),
                _ => None,
            })
            .collect();
        errors.sort_by(f64::total_cmp);
        let at = quantile;
        let show =
            |c: Option<(u16, f64)>| c.map_or("-".to_string(), |(id, n)| format!("{id}/{n:.1}"));
        let newtons = |n: Option<f64>| n.map_or("-".to_string(), |n| format!("{n:.1}"));
        let ok = r.chose_well(0.10);
        good += usize::from(ok);
        piles += 1;
        unanswered += usize::from(r.claimed.is_none());
        if let (Some((_, truth)), Some(claimed)) = (r.chosen, r.claimed) {
            surprise.push(truth / claimed.max(0.1));
        }
        if let (Some((_, truth)), Some(high)) = (r.chosen, r.claimed_high) {
            over_high += usize::from(truth > high);
        }
        println!(
            "{seed:>5} {:>9} {:>6} {:>7.1} {:>7.1} {:>8} {:>9} {:>7} {:>16} {:>16} {:>6}",
            r.unmatched,
            errors.len(),
            100.0 * at(&errors, 0.5),
            100.0 * at(&errors, 0.9),
            r.compared.iter().filter(|c| c.2).count(),
            newtons(r.claimed),
            newtons(r.claimed_high),
            show(r.chosen),
            show(r.cheapest),
            if ok { "yes" } else { "no" }
        );
        all.extend(errors);
    }
    all.sort_by(f64::total_cmp);
    let at = |q: f64| quantile(&all, q);
    println!(
        "\n{piles} piles: {} object-directions of matched objects (relaxed ones left out; held \
         by the model but not by the truth counts as 100 %): median error {:.1} %, p90 {:.1} %; \
         the chosen object's true effort within 10 % of the cheapest's in {good} of {piles} piles \
         ({:.0} %)",
        all.len(),
        100.0 * at(0.5),
        100.0 * at(0.9),
        100.0 * good as f64 / piles.max(1) as f64
    );
    surprise.sort_by(f64::total_cmp);
    println!(
        "nothing feasible (no best) in {unanswered} piles; the chosen object's true least \
         effort over the model's claim, in the {} piles where it shows a hold-tested object: \
         median {:.2}, more than twice the claim in {}, more than ten times in {}; above the \
         effort at the high masses (what feasibility is checked against) in {over_high}",
        surprise.len(),
        quantile(&surprise, 0.5),
        surprise.iter().filter(|&&x| x > 2.0).count(),
        surprise.iter().filter(|&&x| x > 10.0).count(),
    );
    ExitCode::SUCCESS
}

/// The daemon's config for `removal` and `motion`: every model from `frames` fused frames
/// (no quick model of the first), then `extra` (`;` for newlines).
fn daemon_config(frames: usize, extra: &str) -> String {
    format!(
        "[model]\nfuse_frames = {frames}\nquick_frames = {frames}\n{}\n",
        extra.replace(';', "\n")
    )
}

fn removal(set: &PileSet, frames: usize, config: &str, verbose: bool) -> ExitCode {
    use std::time::Duration;
    use stiction_client::FramePublisher;
    println!(
        "removal sequences through stictiond ({} objects, {frames} frames per state, fused); \
         model objects are matched to the nearest true object (10 cm)\n",
        set.objects
    );
    println!(
        "{:>5} {:>4} {:>8} {:>7} {:>8} {:>10} {:>8} {:>12} {:>13}",
        "seed",
        "step",
        "removed",
        "version",
        "gone",
        "ids kept",
        "carried",
        "effort med %",
        "frames to see"
    );
    let (mut kept_all, mut total_all, mut gone_all, mut steps_all) = (0, 0, 0, 0);
    let (mut carried_all, mut placed_all) = (0, 0);
    let mut shifts = Vec::new();
    for seed in set.first_seed..set.first_seed + set.piles {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let seq =
            match stiction_tests::simulated_sequence(dir.path(), seed, set.objects, frames, true) {
                Ok(s) => s,
                Err(e) => {
                    println!("{seed:>5} rejected: {e}");
                    continue;
                }
            };
        let recorded: Vec<_> =
            match stiction_client::recording::open(&dir.path().join(&seq.capture)) {
                Ok(r) => r.filter_map(Result::ok).collect(),
                Err(e) => {
                    println!("{seed:>5} cannot read its capture: {e}");
                    continue;
                }
            };
        let daemon = stiction_tests::Daemon::start("eval-removal", config);
        let client = daemon.client();
        let Ok(mut publisher) = FramePublisher::new(&daemon.names, None, recorded[0].depth.len())
        else {
            println!("{seed:>5} cannot publish frames");
            continue;
        };
        let mut previous: Option<Vec<stiction_shared::query::ObjectReport>> = None;
        let mut version = 0;
        let mut sequence = 0;
        for step in &seq.steps {
            let mut seen_after = None;
            let shown = stiction_tests::step_frames(&recorded, step);
            for (k, f) in shown.iter().enumerate() {
                sequence += 1;
                let mut header = f.header;
                header.sequence = sequence;
                let _ = publisher.publish(header, &f.depth);
                std::thread::sleep(Duration::from_millis(60));
                seen_after.get_or_insert(k + 1);
            }
            // The first model of this step's frames: a model newer than the last one read
            // may still be of the step before, when the daemon lags (a loaded machine).
            let first_of_step = sequence + 1 - shown.len() as u64;
            let started = std::time::Instant::now();
            let objects = loop {
                let Some(left) = Duration::from_secs(60).checked_sub(started.elapsed()) else {
                    break None;
                };
                let Ok(answer) = client.wait_for_version(version, left) else {
                    break None;
                };
                version = answer.body;
                match client.objects(Duration::from_secs(2)) {
                    Ok(a) if a.header.frame_sequence >= first_of_step => break Some(a.body),
                    Ok(a) => version = version.max(a.header.model_version),
                    Err(_) => break None,
                }
            };
            let Some(objects) = objects else {
                println!("{seed:>5} {:>4} no model of its frames", step.step);
                break;
            };
            if let (Some(before), Some(removed)) = (&previous, step.removed) {
                steps_all += 1;
                // Gone: no object of the new model sits where the removed one was.
                let removed_at = before
                    .iter()
                    .filter(|b| {
                        seq.steps[step.step - 1]
                            .ground_truth
                            .objects
                            .iter()
                            .any(|o| {
                                o.id == removed && {
                                    let d: f64 = (0..3)
                                        .map(|i| {
                                            (o.centre_of_mass[i] - b.centre_of_mass[i]).powi(2)
                                        })
                                        .sum();
                                    d.sqrt() <= 0.10
                                }
                            })
                    })
                    .map(|b| b.id)
                    .collect::<Vec<_>>();
                // Only a removal the model had placed (an object within 10 cm) is judged.
                let placed = !removed_at.is_empty();
                let gone = placed && !objects.iter().any(|o| removed_at.contains(&o.id));
                if verbose && placed && !gone {
                    for o in objects.iter().filter(|o| removed_at.contains(&o.id)) {
                        println!(
                            "      removed true {removed}'s id {} is at {:.3?} extent {:.3?} \
                             ({:.1} kg), nearest true object {:?}",
                            o.id,
                            o.centre_of_mass,
                            o.extent,
                            o.mass_kg[1],
                            stiction_tests::nearest_true(
                                &seq.steps[step.step].ground_truth,
                                o.centre_of_mass
                            )
                        );
                    }
                }
                gone_all += usize::from(gone);
                placed_all += usize::from(placed);
                // Kept: objects of the old model on untouched true objects keep their ids.
                let (mut kept, mut total, mut carried) = (0, 0, 0);
                let mut moved = Vec::new();
                for b in before.iter().filter(|b| !removed_at.contains(&b.id)) {
                    let Some(t) = stiction_tests::nearest_true(
                        &seq.steps[step.step - 1].ground_truth,
                        b.centre_of_mass,
                    ) else {
                        continue;
                    };
                    if t == removed {
                        continue;
                    }
                    total += 1;
                    if let Some(o) = objects.iter().find(|o| o.id == b.id) {
                        kept += 1;
                        // Its effort taken over from an earlier model (nothing near it
                        // changed).
                        carried +=
                            usize::from(o.effort.as_ref().is_some_and(|e| e.assessed_in < version));
                        let n = |x: &stiction_shared::query::ObjectReport| {
                            x.effort.as_ref().and_then(|e| e.newtons[1])
                        };
                        if let (Some(a), Some(c)) = (n(b), n(o)) {
                            // Relative to at least 1 N: a relaxed object's effort can be ~0.
                            moved.push((c - a).abs() / a.max(1.0));
                        }
                    } else if verbose {
                        let show = |o: &stiction_shared::query::ObjectReport| {
                            format!(
                                "id {} at {:.3?} extent {:.3?} axis {:.2?} ({:.1} kg)",
                                o.id, o.centre_of_mass, o.extent, o.major_axis, o.mass_kg[1]
                            )
                        };
                        println!("      lost {} (true {t})", show(b));
                        for o in objects.iter().filter(|o| {
                            stiction_tests::nearest_true(
                                &seq.steps[step.step].ground_truth,
                                o.centre_of_mass,
                            ) == Some(t)
                        }) {
                            println!("        now {}", show(o));
                        }
                    }
                }
                moved.sort_by(f64::total_cmp);
                kept_all += kept;
                total_all += total;
                carried_all += carried;
                println!(
                    "{seed:>5} {:>4} {removed:>8} {version:>7} {:>8} {:>10} {:>8} {:>12.1} {:>13}",
                    step.step,
                    match (placed, gone) {
                        (false, _) => "unplaced",
                        (true, true) => "yes",
                        (true, false) => "no",
                    },
                    format!("{kept}/{total}"),
                    format!("{carried}/{kept}"),
                    100.0 * quantile(&moved, 0.5),
                    seen_after.unwrap_or(0).max(frames),
                );
                shifts.extend(moved);
            }
            previous = Some(objects);
        }
    }
    shifts.sort_by(f64::total_cmp);
    println!(
        "\n{steps_all} removals, {placed_all} of them of an object the model had within 10 cm: \
         gone in {gone_all} of those; {kept_all} of {total_all} \
         other objects kept their id, {carried_all} of those their effort (nothing near them \
         changed); their efforts moved by a median {:.1} %, p90 {:.1} %",
        100.0 * quantile(&shifts, 0.5),
        100.0 * quantile(&shifts, 0.9)
    );
    ExitCode::SUCCESS
}

fn motion(set: &PileSet, degrees: &[f64], frames: usize, config: &str) -> ExitCode {
    use std::time::Duration;
    use stiction_client::FramePublisher;
    println!(
        "camera motion through stictiond ({} objects, {frames} fused frames per view, the pose \
         in every frame); model objects are matched to the nearest true object (10 cm)\n",
        set.objects
    );
    println!(
        "{:>5} {:>8} {:>7} {:>8} {:>10} {:>8} {:>9}",
        "seed", "from deg", "to deg", "version", "ids kept", "renamed", "new ids"
    );
    let (mut kept_all, mut seen_all, mut renamed_all, mut moves) = (0, 0, 0, 0);
    for seed in set.first_seed..set.first_seed + set.piles {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let views: Vec<f64> = std::iter::once(0.0)
            .chain(degrees.iter().copied())
            .collect();
        let mut captures = Vec::new();
        for (k, &deg) in views.iter().enumerate() {
            let sub = dir.path().join(format!("view-{k}"));
            match stiction_tests::simulated_view(
                &sub,
                seed,
                set.objects,
                frames,
                false,
                Some(stiction_tests::orbit(deg)),
            ) {
                Ok(seq) => captures.push((
                    deg,
                    sub.join(&seq.capture),
                    seq.steps[0].ground_truth.clone(),
                )),
                Err(e) => {
                    println!("{seed:>5} rejected: {e}");
                    break;
                }
            }
        }
        if captures.len() != views.len() {
            continue;
        }
        let daemon = stiction_tests::Daemon::start("eval-motion", config);
        let client = daemon.client();
        let mut publisher = None;
        let mut previous: Option<(f64, Vec<stiction_shared::query::ObjectReport>)> = None;
        let (mut version, mut sequence) = (0, 0);
        for (deg, capture, truth) in &captures {
            let recorded: Vec<_> = match stiction_client::recording::open(capture) {
                Ok(r) => r.filter_map(Result::ok).collect(),
                Err(e) => {
                    println!("{seed:>5} cannot read its capture: {e}");
                    break;
                }
            };
            let publisher = publisher.get_or_insert_with(|| {
                FramePublisher::new(&daemon.names, None, recorded[0].depth.len())
                    .expect("a frame publisher")
            });
            for f in &recorded {
                sequence += 1;
                let mut header = f.header;
                header.sequence = sequence;
                let _ = publisher.publish(header, &f.depth);
                std::thread::sleep(Duration::from_millis(60));
            }
            let Ok(answer) = client.wait_for_version(version, Duration::from_secs(60)) else {
                println!("{seed:>5} {deg:>8} no new model");
                break;
            };
            version = answer.body;
            let Ok(objects) = client.objects(Duration::from_secs(2)).map(|a| a.body) else {
                break;
            };
            if let Some((from, before)) = &previous {
                moves += 1;
                // Seen in both views: an old object and a new one on the same true object.
                let (mut kept, mut seen, mut renamed) = (0, 0, 0);
                for b in before {
                    let Some(t) = stiction_tests::nearest_true(truth, b.centre_of_mass) else {
                        continue;
                    };
                    let now: Vec<_> = objects
                        .iter()
                        .filter(|o| {
                            stiction_tests::nearest_true(truth, o.centre_of_mass) == Some(t)
                        })
                        .collect();
                    if now.is_empty() {
                        continue;
                    }
                    seen += 1;
                    if now.iter().any(|o| o.id == b.id) {
                        kept += 1;
                    } else {
                        renamed += 1;
                    }
                }
                let new_ids = objects
                    .iter()
                    .filter(|o| !before.iter().any(|b| b.id == o.id))
                    .count();
                kept_all += kept;
                seen_all += seen;
                renamed_all += renamed;
                println!(
                    "{seed:>5} {from:>8} {deg:>7} {version:>8} {:>10} {renamed:>8} {new_ids:>9}",
                    format!("{kept}/{seen}")
                );
            }
            previous = Some((*deg, objects));
        }
    }
    println!(
        "\n{moves} camera moves: {kept_all} of {seen_all} objects seen before and after kept \
         their id, {renamed_all} were renamed"
    );
    ExitCode::SUCCESS
}

fn refine(set: &PileSet, frames: usize, weighed: usize) -> ExitCode {
    let catalogue = Catalogue::builtin();
    let params = PerceptionParams::default();
    let refine = stiction_service::refine::RefineParams::default();
    println!(
        "density refinement: matched objects ({frames} fused frames) weighed topmost first; \
         median |mass error| of the objects not yet weighed, with the config's density prior \
         ({:?} kg/m³) times the scale the weighed ones give\n",
        params.objects.density_kg_m3
    );
    let header: Vec<String> = (0..=weighed).map(|k| format!("{k} weighed")).collect();
    println!("{:>5} {:>7} | {}", "seed", "objects", header.join(" | "));
    // Per number weighed: every error, within a pile (the scale starts at 1 per pile) and
    // over a session (observations carried from pile to pile).
    let mut pile_errors: Vec<Vec<f64>> = vec![Vec::new(); weighed + 1];
    let mut session_errors: Vec<f64> = Vec::new();
    let mut session: Vec<f64> = Vec::new();
    // Per number weighed: objects whose highest mass lies below their true mass.
    let mut light = vec![0usize; weighed + 1];
    for seed in set.first_seed..set.first_seed + set.piles {
        let e = match eval::pile(&catalogue, seed, set.objects, frames, &params) {
            Ok(e) => e,
            Err(err) => {
                println!("{seed:>5} rejected: {err}");
                continue;
            }
        };
        // (height, true kg, predicted kg at the prior's expected and highest density)
        let mut objects: Vec<(f64, f64, f64, f64)> = e
            .score
            .fused
            .matches
            .iter()
            .filter_map(|&(id, label, _)| {
                let o = e.fused.objects.iter().find(|o| o.label == label)?;
                Some((
                    o.centre_of_mass[2],
                    e.masses[&id].0,
                    o.mass_kg[1],
                    o.mass_kg[2],
                ))
            })
            .collect();
        objects.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut cells = Vec::new();
        for k in 0..=weighed.min(objects.len()) {
            let observed: Vec<f64> = objects[..k].iter().map(|o| o.1 / o.2).collect();
            let scale = refine.posterior(&observed);
            let top = stiction_service::refine::Scales {
                density: scale,
                friction: 1.0,
            }
            .mass_factors()[2];
            light[k] += objects[k..].iter().filter(|o| top * o.3 < o.1).count();
            let mut errors: Vec<f64> = objects[k..]
                .iter()
                .map(|o| (scale * o.2 - o.1).abs() / o.1)
                .collect();
            errors.sort_by(f64::total_cmp);
            cells.push(format!(
                "{:>5.1} % ×{scale:.2}",
                100.0 * quantile(&errors, 0.5)
            ));
            pile_errors[k].extend(errors);
        }
        // The session: this pile's objects judged with every earlier pile's observations.
        let scale = refine.posterior(&session);
        session_errors.extend(objects.iter().map(|o| (scale * o.2 - o.1).abs() / o.1));
        session.extend(objects.iter().take(weighed).map(|o| o.1 / o.2));
        println!("{seed:>5} {:>7} | {}", objects.len(), cells.join(" | "));
    }
    println!();
    for (k, errors) in pile_errors.iter_mut().enumerate() {
        errors.sort_by(f64::total_cmp);
        println!(
            "{k} weighed in the pile: median |mass error| of the rest {:.1} % (p90 {:.1} %, {} objects); \
             true mass above the interval for {}",
            100.0 * quantile(errors, 0.5),
            100.0 * quantile(errors, 0.9),
            errors.len(),
            light[k]
        );
    }
    session_errors.sort_by(f64::total_cmp);
    println!(
        "a session ({weighed} weighed per pile, carried to the next piles): median |mass error| \
         {:.1} % (p90 {:.1} %), final scale ×{:.2} from {} weighings",
        100.0 * quantile(&session_errors, 0.5),
        100.0 * quantile(&session_errors, 0.9),
        refine.posterior(&session),
        session.len()
    );
    ExitCode::SUCCESS
}

fn region(set: &PileSet, frames: usize, images: Option<&std::path::Path>) -> ExitCode {
    use stiction_tests::region_eval;
    println!(
        "the first frame after each removal ({} objects; the model before from {frames} fused \
         frames), perceived whole and in the changed region only\n",
        set.objects
    );
    println!(
        "{:>5} {:>4} {:>7} | {:>9} {:>9} | {:>8} {:>8} | {:>12} | {:>9} {:>9}",
        "seed",
        "step",
        "region",
        "F1 whole",
        "regional",
        "ms whole",
        "regional",
        "same/outside",
        "kept whole",
        "regional"
    );
    let params = PerceptionParams::default();
    let model = stiction_service::model::ModelParams::default();
    let mechanics = stiction_service::mechanics::MechanicsParams::default();
    let (mut whole, mut regional) = (SegmentationScore::default(), SegmentationScore::default());
    let (mut whole_ms, mut regional_ms) = (Vec::new(), Vec::new());
    let (mut outside, mut same, mut fallbacks, mut steps, mut false_tiles) = (0, 0, 0, 0, 0);
    let (mut kept_whole, mut kept_regional, mut objects) = (0, 0, 0);
    let mut stages: Vec<(&'static str, Vec<f64>)> = Vec::new();
    for seed in set.first_seed..set.first_seed + set.piles {
        let run = match region_eval::removal_sequence(
            seed,
            set.objects,
            frames,
            &params,
            &model,
            &mechanics,
            images,
        ) {
            Ok(r) => r,
            Err(e) => {
                println!("{seed:>5} rejected: {e}");
                continue;
            }
        };
        for s in run {
            let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
            println!(
                "{:>5} {:>4} {:>7} | {:>9.3} {:>9.3} | {:>8.1} {:>8.1} | {:>12} | {:>9} {:>9}",
                s.seed,
                s.step,
                s.share
                    .map_or("whole".to_string(), |x| format!("{:.1} %", 100.0 * x)),
                s.whole.f1(),
                s.regional.f1(),
                ms(s.whole_time),
                ms(s.regional_time),
                format!("{}/{}", s.same, s.outside),
                format!("{}/{}", s.whole_reused.0, s.whole_reused.1),
                format!("{}/{}", s.regional_reused.0, s.regional_reused.1),
            );
            for &(name, t) in &s.regional_stages {
                match stages.iter_mut().find(|(n, _)| *n == name) {
                    Some((_, v)) => v.push(ms(t)),
                    None => stages.push((name, vec![ms(t)])),
                }
            }
            whole.add(&s.whole);
            regional.add(&s.regional);
            whole_ms.push(ms(s.whole_time));
            regional_ms.push(ms(s.regional_time));
            outside += s.outside;
            same += s.same;
            fallbacks += usize::from(s.share.is_none());
            false_tiles += s.false_tiles;
            steps += 1;
            kept_whole += s.whole_reused.0;
            kept_regional += s.regional_reused.0;
            objects += s.regional_reused.1;
        }
    }
    whole_ms.sort_by(f64::total_cmp);
    regional_ms.sort_by(f64::total_cmp);
    println!(
        "\n{steps} removals ({fallbacks} perceived whole: region over max_share)\n\
         object F1: whole {:.3}, regional {:.3}; mean IoU {:.3} / {:.3}\n\
         perception, median ms: whole {:.1}, regional {:.1} (ratio {:.2})\n\
         objects outside the region described as before (to rounding): {same} of {outside}\n\
         tiles a frame of a still scene changed against the model of its other frames: \
         {false_tiles} in {steps} frames\n\
         efforts taken over by the model built: whole {kept_whole}, regional {kept_regional} (of about {objects} objects)",
        whole.f1(),
        regional.f1(),
        whole.mean_iou(),
        regional.mean_iou(),
        quantile(&whole_ms, 0.5),
        quantile(&regional_ms, 0.5),
        quantile(&regional_ms, 0.5) / quantile(&whole_ms, 0.5)
    );
    let stages: Vec<String> = stages
        .into_iter()
        .map(|(name, mut v)| {
            v.sort_by(f64::total_cmp);
            format!("{name} {:.2}", quantile(&v, 0.5))
        })
        .collect();
    println!(
        "regional perception per stage, median ms: {}",
        stages.join(", ")
    );
    ExitCode::SUCCESS
}
