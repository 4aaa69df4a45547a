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

/// A box with a smaller box resting on it, and a log on the ground beside them.
fn stack_and_log() -> Scene {
    let mut scene = Scene::new(0.5);
    scene.add(&block(12.0, [0.45, 0.35, 0.2]), at(0.0, 0.0, 0.101));
    scene.add(&block(4.0, [0.25, 0.2, 0.12]), at(0.03, 0.02, 0.262));
    let log = Item {
        kind: "log".into(),
        shape: ShapeKind::Cylinder,
        material: "pine".into(),
        size: [0.8, 0.07, 0.0],
        density_kg_m3: 500.0,
        friction: 0.5,
    };
    scene.add(&log, at(0.0, 0.4, 0.071));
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
