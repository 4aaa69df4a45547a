//! Perception on simulated scenes with full D435 noise: a small, fast subset of
//! `stiction-eval perception`.

use stiction_service::perception::PerceptionParams;
use stiction_sim::catalogue::{Item, ShapeKind};
use stiction_sim::physics::Scene;
use stiction_sim::validate::block;
use stiction_tests::eval;

fn at(x: f32, y: f32, z: f32) -> rapier3d::prelude::Pose {
    rapier3d::prelude::Pose::from_translation(rapier3d::prelude::Vector::new(x, y, z))
}

/// A pine log 0.8 m long, 14 cm across.
fn log() -> Item {
    Item {
        kind: "log".into(),
        shape: ShapeKind::Cylinder,
        material: "pine".into(),
        size: [0.8, 0.07, 0.0],
        density_kg_m3: 500.0,
        friction: 0.5,
    }
}

/// A box with a smaller box resting on it, and a log on the ground beside them.
fn stack_and_log() -> Scene {
    let mut scene = Scene::new(0.5);
    scene.add(&block(12.0, [0.45, 0.35, 0.2]), at(0.0, 0.0, 0.101));
    scene.add(&block(4.0, [0.25, 0.2, 0.12]), at(0.03, 0.02, 0.262));
    scene.add(&log(), at(0.0, 0.4, 0.071));
    scene.settle(0.5, 5.0).expect("the scene settles");
    scene
}

#[test]
fn a_stack_and_a_log_are_three_objects_in_one_noisy_frame_and_in_fused_frames() {
    let scene = stack_and_log();
    let e = eval::scene(&scene, 7, 5, &PerceptionParams::default()).unwrap();
    for (name, score) in [("single", &e.score.single), ("fused", &e.score.fused)] {
        assert_eq!(score.truth, 3, "{name}: {score:?}");
        assert_eq!(score.predicted, 3, "{name}: {score:?}");
        assert_eq!(score.true_positives(), 3, "{name}: {score:?}");
        for &(id, _, iou) in &score.matches {
            assert!(iou >= 0.85, "{name}: object {id} at IoU {iou:.3}");
        }
        println!("{name}: IoU {:?}", score.matches);
    }
}

/// Two blocks on the ground 0.4 m apart, and a plank across the middle of their tops.
fn plank_across_blocks() -> Scene {
    let mut scene = Scene::new(0.5);
    for x in [-0.35, 0.35] {
        scene.add(&block(25.0, [0.3, 0.45, 0.15]), at(x, 0.0, 0.076));
    }
    scene.add(&block(2.5, [0.9, 0.15, 0.025]), at(0.0, 0.0, 0.1635));
    scene.settle(0.5, 5.0).expect("the scene settles");
    scene
}

#[test]
fn a_plank_across_two_blocks_is_three_objects_though_its_far_edge_is_a_step_over_two_pixels() {
    // Seen from the default camera, the plank's far edge is a 2.5 cm step down to the
    // blocks' tops with no crease (it looks convex from beyond), spread over two pixels by
    // a mixed pixel, each under the one-pixel jump.
    let e = eval::scene(&plank_across_blocks(), 7, 5, &PerceptionParams::default()).unwrap();
    for (name, score) in [("single", &e.score.single), ("fused", &e.score.fused)] {
        assert_eq!(score.true_positives(), 3, "{name}: {score:?}");
        println!("{name}: IoU {:?}", score.matches);
    }
}

#[test]
fn a_plank_across_two_blocks_weighs_as_a_plank_not_as_the_space_under_it() {
    let scene = plank_across_blocks();
    let params = PerceptionParams::default();
    let e = eval::scene(&scene, 7, 5, &params).unwrap();
    assert_eq!(e.score.fused.true_positives(), 3, "{:?}", e.score.fused);
    let masses = e.masses(&e.score.fused, &e.fused, &params);
    assert_eq!(masses.len(), 3);
    for m in &masses {
        let error = (m.estimated_kg - m.true_kg) / m.true_kg;
        println!(
            "{} kg: estimated {:.2} kg ({:+.0} %)",
            m.true_kg,
            m.estimated_kg,
            100.0 * error
        );
        assert!(error.abs() <= 0.25, "{m:?}");
    }
    // Solid down to the ground between the blocks, the plank weighs several times itself.
    let mut solid = params;
    solid.objects.slab_percentile = 100.0;
    let e = eval::scene(&scene, 7, 5, &solid).unwrap();
    let plank = e
        .masses(&e.score.fused, &e.fused, &solid)
        .into_iter()
        .find(|m| (m.true_kg - 2.5).abs() < 1e-6)
        .expect("the plank is found");
    assert!(plank.estimated_kg > 2.0 * plank.true_kg, "{plank:?}");
}

/// A log lying on the ground parallel to a board of its length, a hand apart.
fn log_beside_board() -> Scene {
    let mut scene = Scene::new(0.5);
    scene.add(&log(), at(0.0, -0.15, 0.071));
    scene.add(&block(6.0, [0.8, 0.16, 0.05]), at(0.0, 0.1, 0.026));
    scene.settle(0.5, 5.0).expect("the scene settles");
    scene
}

#[test]
fn a_log_lying_parallel_beside_a_board_is_two_objects() {
    // Parallel, equally long, side by side: a compound's parts to every rule but one, that
    // the parts of a compound are all round or all flat.
    let scene = log_beside_board();
    let e = eval::scene(&scene, 7, 5, &PerceptionParams::default()).unwrap();
    for (name, score) in [("single", &e.score.single), ("fused", &e.score.fused)] {
        assert_eq!(score.truth, 2, "{name}: {score:?}");
        assert_eq!(score.predicted, 2, "{name}: {score:?}");
        assert_eq!(score.true_positives(), 2, "{name}: {score:?}");
    }
    // Without that rule they are one.
    let mut off = PerceptionParams::default();
    off.segment.parts_round_share = 1.0;
    let e = eval::scene(&scene, 7, 5, &off).unwrap();
    for (name, score) in [("single", &e.score.single), ("fused", &e.score.fused)] {
        assert_eq!(score.predicted, 1, "{name}, the rule off: {score:?}");
    }
}

/// A log lying on the ground at 45° under a plank that spans two blocks over it: the plank
/// hides the log's middle, and the camera sees it either side.
fn log_under_plank() -> Scene {
    let mut scene = Scene::new(0.5);
    let turned = rapier3d::prelude::Rotation::from_rotation_z(45f32.to_radians());
    let log = Item {
        size: [0.9, 0.07, 0.0],
        ..log()
    };
    scene.add(
        &log,
        rapier3d::prelude::Pose::from_parts(
            rapier3d::prelude::Vector::new(0.0, 0.0, 0.071),
            turned,
        ),
    );
    for y in [-0.45, 0.45] {
        scene.add(&block(20.0, [0.3, 0.3, 0.2]), at(0.0, y, 0.101));
    }
    scene.add(&block(2.5, [0.12, 1.1, 0.025]), at(0.0, 0.0, 0.2135));
    scene.settle(0.5, 5.0).expect("the scene settles");
    scene
}

#[test]
fn a_log_seen_either_side_of_a_plank_over_it_is_one_object() {
    // Its curved surface has no plane that continues across the plank: the pieces are
    // bridged as round, coaxial and as wide as each other.
    let scene = log_under_plank();
    let log_iou = |params: &PerceptionParams| {
        let e = eval::scene(&scene, 7, 5, params).unwrap();
        let log = |s: &stiction_tests::score::SegmentationScore| {
            s.matches.iter().find(|m| m.0 == 1).map_or(0.0, |m| m.2)
        };
        [log(&e.score.single), log(&e.score.fused)]
    };
    for (name, iou) in ["single", "fused"]
        .iter()
        .zip(log_iou(&PerceptionParams::default()))
    {
        assert!(iou >= 0.9, "{name}: the log at IoU {iou:.3}");
    }
    // Without the roundness test the pieces stay apart, the larger matched at half the log.
    let mut off = PerceptionParams::default();
    off.segment.parts_round_share = 1.0;
    for (name, iou) in ["single", "fused"].iter().zip(log_iou(&off)) {
        assert!(iou < 0.6, "{name}, the rule off: the log at IoU {iou:.3}");
    }
}

#[test]
fn the_bundled_recording_shows_its_four_objects_the_brick_apart_from_the_lumber_it_lies_on() {
    use std::time::Duration;
    use stiction_tests::run_ok;

    // The demo's librealsense recording: a block and a log on the ground, a length of
    // lumber, and a brick lying on the lumber.
    let dir = tempfile::tempdir().unwrap();
    let recording =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../client/assets/demo.bag");
    let objects = |segment: &str| -> Vec<serde_json::Value> {
        let config = dir.path().join("stictiond.toml");
        std::fs::write(&config, format!("[perception.segment]\n{segment}\n")).unwrap();
        let out = run_ok(
            "stiction",
            &[
                "--config",
                config.to_str().unwrap(),
                "analyze",
                recording.to_str().unwrap(),
                "--frames",
                "5",
                "--json",
            ],
            Duration::from_secs(60),
        );
        let model: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        model["objects"].as_array().unwrap().clone()
    };
    let kind = |o: &serde_json::Value| o["shape"]["kind"].as_str().unwrap().to_string();
    let all = objects("");
    assert_eq!(all.len(), 4, "{all:#?}");
    assert_eq!(all.iter().filter(|o| kind(o) == "cylinder").count(), 1);
    // The brick rests on another object, and on nothing else.
    let on_object = |o: &serde_json::Value| {
        let c = o["contacts"].as_array().unwrap();
        c.iter()
            .all(|c| c["with"].is_u64() && c["kind"] == "support")
            && !c.is_empty()
    };
    assert_eq!(all.iter().filter(|o| on_object(o)).count(), 1, "{all:#?}");
    // Its boundary with the lumber is a step down to a parallel surface, no concave crease:
    // without the rise test the two merge.
    let merged = objects("merge_rise = 1.0");
    assert_eq!(merged.len(), 3, "{merged:#?}");
    assert!(!merged.iter().any(on_object), "{merged:#?}");
    // The log lies exactly parallel to the lumber: without the round/flat rule it becomes
    // one of the lumber's parts, and no cylinder is left.
    let merged = objects("parts_round_share = 1.0");
    assert_eq!(merged.len(), 3, "{merged:#?}");
    assert!(!merged.iter().any(|o| kind(o) == "cylinder"), "{merged:#?}");
}

#[test]
fn analyze_prints_the_model_and_writes_the_labels_of_a_simulated_capture() {
    use std::time::Duration;
    use stiction_tests::run_ok;

    let dir = tempfile::tempdir().unwrap();
    let capture = stiction_tests::simulated_capture(dir.path(), 3, 4, 3);
    let labels = dir.path().join("predicted.png");
    let out = run_ok(
        "stiction",
        &[
            "analyze",
            capture.to_str().unwrap(),
            "--frames",
            "3",
            "--json",
            "--labels",
            labels.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    let model: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(model["schema"], "stiction.model/1");
    assert_eq!(model["source"]["frames_used"], 3);
    assert_eq!(model["source"]["width"], 848);
    let normal = model["support_plane"]["normal"].as_array().unwrap();
    assert!(normal[2].as_f64().unwrap() > 0.999, "{normal:?}");
    let objects = model["objects"].as_array().unwrap();
    assert!(!objects.is_empty());
    for o in objects {
        let m = &o["mass_kg"];
        let (lo, mid, hi) = (
            m["min"].as_f64().unwrap(),
            m["expected"].as_f64().unwrap(),
            m["max"].as_f64().unwrap(),
        );
        assert!(0.0 < lo && lo <= mid && mid <= hi, "{o}");
        // Every object has its least effort (or says why not), its direction, and the
        // effort bounds from its mass interval, in order.
        let e = &o["effort"];
        assert_eq!(e["model"], "pile", "{o}");
        match e["newtons"].as_f64() {
            Some(n) => {
                // The highest mass may be held beyond the 1000 N cap (`null`).
                let lo = e["min"].as_f64().unwrap_or_else(|| panic!("{o}"));
                let hi = e["max"].as_f64().unwrap_or(1000.0);
                // To the solver's precision (1 mN).
                assert!(0.0 <= lo && lo <= n + 1e-3 && n <= hi + 1e-3, "{o}");
                let d: Vec<f64> = e["direction"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                assert!(
                    (d.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-6,
                    "{o}"
                );
            }
            None => assert!(o["effort_reason"].is_string(), "{o}"),
        }
        assert!(o["feasible"].is_boolean(), "{o}");
        // Everything rests on something.
        assert!(!o["contacts"].as_array().unwrap().is_empty(), "{o}");
    }
    // The best extraction, if any, is one of the objects, and feasible.
    if !model["best"].is_null() {
        let best = model["best"]["object"].as_u64().unwrap();
        let o = objects
            .iter()
            .find(|o| o["id"].as_u64() == Some(best))
            .unwrap();
        assert_eq!(o["feasible"], true);
    }
    // The labels are the objects', the size of the depth image.
    let (w, h, pixels) = stiction_sim::render::read_labels(&labels).unwrap();
    assert_eq!((w, h), (848, 480));
    let ids: Vec<u64> = objects.iter().map(|o| o["id"].as_u64().unwrap()).collect();
    for &p in &pixels {
        assert!(
            p == 0 || ids.contains(&(p as u64)),
            "label {p} is no object"
        );
    }
    for o in objects {
        let id = o["id"].as_u64().unwrap() as u16;
        let count = pixels.iter().filter(|&&p| p == id).count();
        assert_eq!(count as u64, o["pixels"].as_u64().unwrap(), "object {id}");
    }
}

#[test]
fn analyze_names_what_is_wrong_with_its_arguments_and_recordings() {
    use std::time::Duration;
    use stiction_tests::run;

    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.bag");
    let out = run(
        "stiction",
        &["analyze", missing.to_str().unwrap()],
        Duration::from_secs(10),
    );
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.bag"));
    let out = run(
        "stiction",
        &["analyze", missing.to_str().unwrap(), "--frames", "0"],
        Duration::from_secs(10),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--frames"));
    let out = run(
        "stiction",
        &[
            "analyze",
            missing.to_str().unwrap(),
            "--world-from-camera",
            "0 0 1 2 0 0 0",
        ],
        Duration::from_secs(10),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--world-from-camera"));
}

#[test]
fn on_a_stack_and_a_log_perception_finds_every_contact_and_the_mechanics_the_efforts() {
    use stiction_service::mechanics::MechanicsParams;
    use stiction_sim::pile::Pile;
    use stiction_tests::mechanics_eval;

    let scene = stack_and_log();
    let e = eval::scene(&scene, 7, 5, &PerceptionParams::default()).unwrap();
    // The contact graph: the big box and the log on the ground, the small box on the big.
    let g = &e.score.fused_graph;
    assert_eq!(
        (g.truth, g.predicted, g.correct),
        (3, 3, 3),
        "{g:?}: {:?}",
        e.edge_errors(&e.score.fused, &e.fused)
    );
    let pile = Pile {
        seed: 0,
        scene,
        settle_s: 0.0,
    };
    let truth = stiction_sim::truth::truth(&pile, Some(400.0), 0.05);
    let params = MechanicsParams {
        cap_n: 400.0,
        ..Default::default()
    };
    let prior = PerceptionParams::default().objects.density_kg_m3;
    let r = mechanics_eval::end_to_end(&e, &truth, &params, Some(prior));
    let mut errors: Vec<f64> = r
        .compared
        .iter()
        .map(|&(t, m, relaxed)| {
            assert!(!relaxed, "the perceived stack stands");
            let (t, m) = (
                t.expect("a hold test under the cap"),
                m.expect("an effort under the cap"),
            );
            (m - t).abs() / t
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    println!(
        "{} comparisons, median error {:.1} %, worst {:.1} %",
        errors.len(),
        100.0 * median,
        100.0 * errors[errors.len() - 1]
    );
    assert_eq!(errors.len(), 39);
    assert!(
        median <= 0.20,
        "median effort error {:.1} %",
        100.0 * median
    );
    assert!(
        r.chose_well(0.10),
        "chose {:?}, cheapest {:?}",
        r.chosen,
        r.cheapest
    );
}

/// Over simulated piles `seeds`, the best extraction under `unguard(defaults)` is an object
/// whose true least effort is more than ten times the claim (the same threshold as
/// `stiction-eval end-to-end`'s "more than ten times"), and under the defaults it is not
/// (both capped at 500 N, as the eval's hold tests are).
fn guard_keeps_the_best_within_ten_times_its_claim(
    seeds: &[u64],
    unguard: impl Fn(
        stiction_service::mechanics::MechanicsParams,
    ) -> stiction_service::mechanics::MechanicsParams,
) {
    use stiction_service::mechanics::MechanicsParams;
    use stiction_service::pile;
    use stiction_sim::catalogue::Catalogue;
    use stiction_tests::mechanics_eval::{best_of, gripped};

    let guarded = MechanicsParams {
        cap_n: 500.0,
        ..Default::default()
    };
    let unguarded = unguard(guarded);
    let catalogue = Catalogue::builtin();
    for &seed in seeds {
        let generated = stiction_sim::pile::generate(&catalogue, seed, 10).unwrap();
        let e = eval::scene(&generated.scene, seed, 5, &PerceptionParams::default()).unwrap();
        // The true least effort over the test directions of the object a gripper sent to
        // the best segment would take, and what the model claimed for it.
        let best = |params: &MechanicsParams| {
            let assessed = pile::assess(&e.fused, params, &params.limits, &[]);
            let (label, claimed, _) = best_of(&assessed).expect("a feasible object");
            let id = gripped(&e, label).expect("the best shows a true object");
            let s = &generated.scene;
            let body = s.bodies.iter().position(|b| b.id as u16 == id).unwrap();
            let truth = stiction_sim::pile::test_directions()
                .into_iter()
                .filter_map(|d| s.breakaway(body, d, params.cap_n, 0.5))
                .fold(f64::INFINITY, f64::min);
            (claimed, truth)
        };
        let (claimed, truth) = best(&unguarded);
        println!("pile {seed} unguarded: claimed {claimed:.1} N, true {truth:.1} N");
        assert!(
            truth > 10.0 * claimed,
            "pile {seed} unguarded: claimed {claimed:.1} N, true {truth:.1} N (the case this \
             test is about is gone)"
        );
        let (claimed, truth) = best(&guarded);
        println!("pile {seed}: claimed {claimed:.1} N, true {truth:.1} N");
        assert!(
            truth <= 10.0 * claimed,
            "pile {seed}: the best was claimed at {claimed:.1} N and takes {truth:.1} N"
        );
    }
}

#[test]
fn the_best_extraction_is_never_a_sliver_whose_true_effort_dwarfs_the_claim() {
    // In simulated piles 9 and 24 the object the model finds cheapest when objects only
    // partly seen are not kept from the best is a sliver of an object the hold tests find
    // far harder to pull (claimed at 6.3 and 1.0 N, taking 103 and 78 N). Found by a scan of
    // piles 1-40 once the segmentation's larger min_area_m2 had removed the slivers of
    // piles 3 and 4 that this test used before. `max_grown` keeps pile 9's sliver from the
    // best as well (it goes on under what hides it), and `min_effort_share` at 0.1 pile 24's
    // (under 10 % of its perceived weight), so both are off here too (the latter back at
    // 0.05, where the case was found).
    guard_keeps_the_best_within_ten_times_its_claim(&[9, 24], |p| {
        stiction_service::mechanics::MechanicsParams {
            max_hidden: 1.0,
            min_seen_m2: 0.0,
            max_grown: 10.0,
            min_effort_share: 0.05,
            ..p
        }
    });
}

#[test]
fn the_best_extraction_is_never_an_object_on_a_knife_edge_as_perceived() {
    // In simulated pile 21, without `min_effort_share`, the best is a sliver of a truss
    // claimed at 0.3 N (true 77 N), under 5 % of its perceived weight (`stiction-eval
    // end-to-end --min-effort-share 0 --max-grown 10`, piles 1-40). `max_grown` keeps it from
    // the best as well, so it is off here too. Pile 10's case, one wall of a barrier perceived
    // alone, 4 cm thick, tipping at 2.2 N (true 40 N), went when a barrier's walls became
    // parts of one object (`segment.parts_slender`).
    guard_keeps_the_best_within_ten_times_its_claim(&[21], |p| {
        stiction_service::mechanics::MechanicsParams {
            min_effort_share: 0.0,
            max_grown: 10.0,
            ..p
        }
    });
}

#[test]
fn the_best_extraction_is_never_a_board_seen_only_where_it_sticks_out_from_under_a_block() {
    // In simulated pile 5, without `max_grown`, the best is a plank whose far end lies under
    // a 13 kg concrete block: perceived where it sticks out, 0.36 of its 0.91 m, with no
    // load on it, claimed at 4.6 N, taking 118 N. Its end goes on under the block by more
    // than half its seen length (`stiction-eval end-to-end --max-grown 10`, piles 1-40).
    guard_keeps_the_best_within_ten_times_its_claim(&[5], |p| {
        stiction_service::mechanics::MechanicsParams {
            max_grown: 10.0,
            ..p
        }
    });
}

#[test]
fn a_changed_region_perceived_again_finds_the_objects_the_whole_frame_does_and_keeps_the_rest() {
    // Piles 1 and 2, 6 objects each, taken out one by one: the first frame after each
    // removal perceived whole and, in the model of the frames before, in its changed
    // region only (`stiction-eval region` over more piles).
    let params = PerceptionParams::default();
    let model = stiction_service::model::ModelParams::default();
    let mechanics = stiction_service::mechanics::MechanicsParams::default();
    let (mut whole, mut regional) = (
        stiction_tests::score::SegmentationScore::default(),
        stiction_tests::score::SegmentationScore::default(),
    );
    let (mut outside, mut same, mut regions) = (0, 0, 0);
    for seed in [1, 2] {
        let steps = stiction_tests::region_eval::removal_sequence(
            seed, 6, 5, &params, &model, &mechanics, None,
        )
        .expect("the pile and its removals");
        for s in steps {
            println!(
                "pile {seed} removal {}: region {:?}, F1 whole {:.3}, regional {:.3}, {} of {} \
                 outside as before",
                s.step,
                s.share,
                s.whole.f1(),
                s.regional.f1(),
                s.same,
                s.outside
            );
            whole.add(&s.whole);
            regional.add(&s.regional);
            outside += s.outside;
            same += s.same;
            regions += usize::from(s.share.is_some_and(|x| x < 0.3));
        }
    }
    // Every removal here changes less than 30 % of the image, and is perceived in its
    // region.
    assert_eq!(regions, 12, "regions perceived");
    // As good as perceiving the whole frame: within 0.05 of its object F1.
    assert!(
        regional.f1() >= whole.f1() - 0.05,
        "regional F1 {:.3}, whole {:.3}",
        regional.f1(),
        whole.f1()
    );
    // The objects outside the region stand: most are described exactly as before (the
    // others rest on, or are hidden by, an object that changed).
    assert!(
        outside >= 4 && 2 * same >= outside,
        "{same} of {outside} outside the region described as before"
    );
}

/// PCL's supervoxels + LCCP (the perception bench's and `stiction-eval lccp`'s comparison)
/// on the stack and the log. Only where the command is built (`tests/lccp/build`, which needs
/// libpcl-dev; `tests/run` builds it when PCL is installed): without it there is nothing to
/// run, and the test says so and passes.
#[test]
fn lccp_segments_the_same_cloud_and_its_labels_come_back_to_the_pixels() {
    let Some(lccp) = stiction_tests::lccp::Lccp::find() else {
        eprintln!("the LCCP command is not built (tests/lccp/build): not run");
        return;
    };
    let params = PerceptionParams::default();
    let e = eval::scene(&stack_and_log(), 7, 1, &params).unwrap();
    let run = lccp.segment(&e.single, &params.workspace).unwrap();
    let ours = &e.single.segmentation.labels;
    assert_eq!(run.labels.len(), ours.len());
    use stiction_service::perception::segment::{GROUND, NONE, is_object};
    // The ground stays the analysis's; every point LCCP was given is back in its pixel.
    let candidates = stiction_tests::lccp::candidates(&e.single, &params.workspace).len();
    assert_eq!(run.points, candidates);
    for (i, (&theirs, &mine)) in run.labels.iter().zip(ours).enumerate() {
        assert_eq!(theirs == GROUND, mine == GROUND, "pixel {i}");
    }
    let labelled = run.labels.iter().filter(|&&l| is_object(l)).count();
    assert!(
        labelled > candidates / 2,
        "{labelled} of {candidates} labelled"
    );
    let report = (
        run.segments,
        run.supervoxels,
        run.supervoxels_ms,
        run.lccp_ms,
    );
    assert!(
        run.segments > 0 && run.supervoxels >= run.segments,
        "{report:?}"
    );
    assert!(run.supervoxels_ms > 0.0 && run.lccp_ms > 0.0, "{report:?}");
    // Dropping LCCP's fragments leaves only segments of at least the area, and NONE.
    let kept = run.without_fragments(&e.single.depth_m, 400.0, 1e9);
    assert!(kept.iter().all(|&l| l == GROUND || l == NONE));
}

#[test]
fn a_plank_on_a_pallet_is_not_bridged_onto_the_pallet_in_steps() {
    // Simulated pile 14: plank 7 lies across pallet 2 and plank 4, and other things lie
    // across them. With five fused frames each bridged pair continues the next, and the
    // chain steps from the plank onto the pallet's deck below: all three become one.
    // Joined, their points lie thicker about their common plane than apart, which the
    // flatness test (`bridge_flat_m`) refuses. (Plank 4 and the pallet still end up one
    // object, by other rules.)
    use stiction_sim::catalogue::Catalogue;
    let generated = stiction_sim::pile::generate(&Catalogue::builtin(), 14, 10).unwrap();
    let plank = |params: &PerceptionParams| {
        let e = eval::scene(&generated.scene, 14, 5, params).unwrap();
        let s = &e.score.fused;
        println!("fused: {} predicted, matches {:?}", s.predicted, s.matches);
        s.matches.iter().find(|m| m.0 == 7).map_or(0.0, |m| m.2)
    };
    // Found, at the IoU the scoring matches objects at.
    let iou = plank(&PerceptionParams::default());
    assert!(iou >= 0.5, "the plank at IoU {iou:.3}");
    // The default merge rule keeps a link of the chain apart by itself (`merge_rise`
    // 0.25); at 0.35, as it was, only the flatness test stops the chain.
    let mut looser = PerceptionParams::default();
    looser.segment.merge_rise = 0.35;
    let iou = plank(&looser);
    assert!(iou >= 0.5, "merge_rise 0.35: the plank at IoU {iou:.3}");
    looser.segment.bridge_flat_m = 10.0;
    let iou = plank(&looser);
    assert!(
        iou < 0.5,
        "merge_rise 0.35 and the test off: the plank at IoU {iou:.3} (the case is gone)"
    );
}
