//! The ground truth of a pile, as `truth.json` writes it.

use serde::{Deserialize, Serialize};

use crate::catalogue::ShapeKind;
use crate::physics::{Penetration, Scene};
use crate::pile::{Contact, Pile, contacts, test_directions};

/// The schema name of `truth.json`.
pub const SCHEMA: &str = "stiction.sim/1";

/// One object's truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ObjectTruth {
    /// 1-based id; the label images use it.
    pub id: usize,
    /// Kind name.
    pub kind: String,
    /// Material name.
    pub material: String,
    /// Geometry.
    pub shape: ShapeKind,
    /// Size, m (see the catalogue).
    pub size: [f64; 3],
    /// Mass, kg (as the engine has it).
    pub mass_kg: f64,
    /// Solid volume, m³.
    pub volume_m3: f64,
    /// kg/m³.
    pub density_kg_m3: f64,
    /// Its own friction coefficient.
    pub friction: f64,
    /// Position of the body frame, world, m.
    pub translation: [f64; 3],
    /// Orientation, unit quaternion `[x, y, z, w]`.
    pub rotation_xyzw: [f64; 4],
    /// Centre of mass, world, m.
    pub centre_of_mass: [f64; 3],
    /// How far its centre of mass moves in [`crate::physics::HOLD_S`] with no force applied,
    /// m: a settled pile creeps by micrometres; more means a hold test on it measures creep.
    pub drift_m: f64,
}

/// The breakaway force of one object along one direction.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Breakaway {
    /// Object id (1-based).
    pub object: usize,
    /// Unit direction, world.
    pub direction: [f64; 3],
    /// The hold-test force, N; `None` when the cap did not move it.
    pub newtons: Option<f64>,
}

/// A contact, with 1-based object ids.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ContactTruth {
    /// The object.
    pub object: usize,
    /// The other object's id, or `"ground"`.
    pub with: serde_json::Value,
    /// Points, world, m.
    pub points: Vec<[f64; 3]>,
    /// Unit normal into `object`.
    pub normal: [f64; 3],
    /// The pair's friction coefficient.
    pub friction: f64,
}

/// Everything known about a pile.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Truth {
    /// [`SCHEMA`].
    pub schema: String,
    /// The seed.
    pub seed: u64,
    /// Simulated seconds to settle.
    pub settle_s: f64,
    /// Simulated seconds to settle again under the hold test's physics
    /// ([`crate::physics::Scene::for_hold`]), which every figure below is of; `None` when
    /// it did not (the objects' `drift_m` then show what still moves).
    #[serde(default)]
    pub resettle_s: Option<f64>,
    /// The hold test's friction model.
    #[serde(default)]
    pub hold_friction: String,
    /// How the engine combines friction.
    pub friction_rule: String,
    /// The ground's friction coefficient.
    pub ground_friction: f64,
    /// Objects.
    pub objects: Vec<ObjectTruth>,
    /// Object–object and object–ground contacts.
    pub contacts: Vec<ContactTruth>,
    /// The deepest overlap of two touching bodies. Several millimetres or more means the
    /// engine's soft contacts let an object sink into another under load; such a pile's
    /// contacts and efforts are less trustworthy.
    pub deepest_penetration: Penetration,
    /// The force cap of the hold tests, N.
    pub cap_n: f64,
    /// Breakaway forces along the test directions.
    pub breakaway: Vec<Breakaway>,
}

fn contact_truth(scene: &Scene, c: &Contact) -> ContactTruth {
    ContactTruth {
        object: scene.bodies[c.a].id,
        with: match c.b {
            crate::pile::Other::Ground => serde_json::Value::from("ground"),
            crate::pile::Other::Object(j) => serde_json::Value::from(scene.bodies[j].id),
        },
        points: c.points.clone(),
        normal: c.normal,
        friction: c.friction,
    }
}

/// The truth of a pile; with `cap_n`, also the breakaway forces along the 13 test
/// directions (each to `tolerance_n`), measured on two threads.
///
/// The pile settled under rapier's default friction, whose twist limit holds up some
/// objects that Coulomb friction at their points would not; under the hold test's physics
/// they would creep, and their hold tests measure the creep. So the pile settles again under
/// that physics first, and the positions, contacts and breakaways are all of that state.
pub fn truth(pile: &Pile, cap_n: Option<f64>, tolerance_n: f64) -> Truth {
    let mut held = pile.scene.for_hold();
    let resettle_s = crate::pile::settle(&mut held, " under the hold test's physics").ok();
    let s = &held;
    let drift = s.drift();
    let objects = s
        .bodies
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let rb = &s.world.bodies[b.handle];
            let t = rb.translation();
            let q = rb.rotation();
            ObjectTruth {
                id: b.id,
                kind: b.item.kind.clone(),
                material: b.item.material.clone(),
                shape: b.item.shape,
                size: b.item.size,
                mass_kg: s.mass(i),
                volume_m3: b.item.volume_m3(),
                density_kg_m3: b.item.density_kg_m3,
                friction: b.item.friction,
                translation: [t.x as f64, t.y as f64, t.z as f64],
                rotation_xyzw: [q.x as f64, q.y as f64, q.z as f64, q.w as f64],
                centre_of_mass: s.centre_of_mass(i),
                drift_m: drift[i],
            }
        })
        .collect();
    let mut breakaway = Vec::new();
    if let Some(cap) = cap_n {
        let jobs: Vec<(usize, [f64; 3])> = (0..s.bodies.len())
            .flat_map(|i| test_directions().into_iter().map(move |d| (i, d)))
            .collect();
        let results: Vec<Vec<Breakaway>> = std::thread::scope(|scope| {
            let handles: Vec<_> = jobs
                .chunks(jobs.len().div_ceil(2).max(1))
                .map(|chunk| {
                    scope.spawn(move || {
                        chunk
                            .iter()
                            .map(|&(i, d)| Breakaway {
                                object: s.bodies[i].id,
                                direction: d,
                                newtons: s.breakaway(i, d, cap, tolerance_n),
                            })
                            .collect()
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("a hold-test thread"))
                .collect()
        });
        breakaway = results.into_iter().flatten().collect();
    }
    Truth {
        schema: SCHEMA.into(),
        seed: pile.seed,
        settle_s: pile.settle_s,
        resettle_s,
        hold_friction: format!(
            "{:?}, inertia about the vertical x{}",
            crate::physics::HOLD_FRICTION,
            crate::physics::HOLD_YAW_INERTIA
        ),
        friction_rule: "geometric mean: sqrt(mu_a * mu_b)".into(),
        ground_friction: s.ground_friction,
        objects,
        contacts: contacts(s).iter().map(|c| contact_truth(s, c)).collect(),
        deepest_penetration: s.deepest_penetration(),
        cap_n: cap_n.unwrap_or(0.0),
        breakaway,
    }
}
