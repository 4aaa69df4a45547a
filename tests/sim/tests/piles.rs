//! Settled piles are physical: nothing overlaps, every object rests on something, and every
//! point of the contact graph lies on the surfaces of both objects it joins; their truth is
//! of a pile that stands under the hold tests' physics.

use rapier3d::prelude::*;
use stiction_sim::catalogue::Catalogue;
use stiction_sim::physics::Scene;
use stiction_sim::pile::{self, MAX_OVERLAP_M, Other, TOUCHING_M};

/// The distance from `p` to the nearest collider of object `id` (0: the ground), m.
fn distance_to(scene: &Scene, id: usize, p: [f64; 3]) -> f64 {
    let p = Vector::new(p[0] as Real, p[1] as Real, p[2] as Real);
    scene
        .world
        .colliders
        .iter()
        .filter(|(h, _)| scene.id_of(*h) == id)
        .map(|(_, c)| c.shape().distance_to_point(c.position(), p, true) as f64)
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn settled_piles_rest_on_real_contacts_without_overlapping() {
    let catalogue = Catalogue::builtin();
    let mut stacked_piles = 0;
    for seed in 1..=8 {
        let pile = pile::generate(&catalogue, seed, 10).unwrap();
        let scene = &pile.scene;
        let overlap = scene.deepest_penetration();
        assert!(overlap.depth_m <= MAX_OVERLAP_M, "seed {seed}: {overlap:?}");
        let contacts = pile::contacts(scene);
        for (i, body) in scene.bodies.iter().enumerate() {
            // Resting under gravity needs something below: a contact whose normal (into
            // this object) points up.
            let supported = contacts.iter().any(|c| {
                (c.a == i && c.normal[2] > 0.1) || (c.b == Other::Object(i) && c.normal[2] < -0.1)
            });
            assert!(
                supported,
                "seed {seed}: object {} rests on nothing",
                body.id
            );
        }
        for c in &contacts {
            let a = scene.bodies[c.a].id;
            let b = match c.b {
                Other::Ground => 0,
                Other::Object(j) => scene.bodies[j].id,
            };
            for &p in &c.points {
                for (id, d) in [(a, distance_to(scene, a, p)), (b, distance_to(scene, b, p))] {
                    assert!(
                        d <= TOUCHING_M + 1e-4,
                        "seed {seed}: contact {a}-{b} point {p:?} is {:.1} mm from object {id}",
                        d * 1e3
                    );
                }
            }
        }
        stacked_piles += usize::from(
            contacts
                .iter()
                .any(|c| matches!(c.b, Other::Object(_)) && c.normal[2].abs() > 0.7),
        );
    }
    assert!(stacked_piles >= 6, "only {stacked_piles} of 8 piles stack");
}

#[test]
fn a_truth_is_of_a_pile_that_stands_under_the_hold_tests_physics() {
    // Pile 17 settled under rapier's default friction has a brick that the hold tests'
    // Coulomb friction lets slide away (40 mm in a second): its hold tests would measure
    // that creep. The truth settles the pile again under the hold physics first.
    let pile = pile::generate(&Catalogue::builtin(), 17, 10).unwrap();
    let creep = pile.scene.drift().into_iter().fold(0.0, f64::max);
    assert!(
        creep > 0.01,
        "the case is gone: the most creep is {creep} m"
    );
    let truth = stiction_sim::truth::truth(&pile, None, 0.05);
    assert!(truth.resettle_s.is_some(), "the pile did not settle again");
    for o in &truth.objects {
        assert!(
            o.drift_m < 0.001,
            "object {} ({}) creeps {} m",
            o.id,
            o.kind,
            o.drift_m
        );
    }
}
