//! Random piles: objects drawn from the catalogue and dropped, one after another, onto a
//! small patch of ground, so that they stack, lean and touch; then settled.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::Serialize;

use crate::catalogue::Catalogue;
use crate::physics::{Scene, pair_friction};

/// Why no pile came out of a seed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PileError {
    /// A kind could not be drawn within the mass range.
    #[error("kind {0} cannot be drawn within 1..=20 kg")]
    Undrawable(String),
    /// The pile was still moving after the time limit.
    #[error("the pile did not settle within {0} s: the {2} still moves at {1:.2e} m/s")]
    NotSettled(f64, f64, String),
    /// The settled pile overlaps itself more than [`MAX_OVERLAP_M`]: not a state rigid
    /// objects can be in, so not a truth.
    #[error("objects {1} and {2} overlap by {0:.1} mm (at most {max} mm allowed){3}", max = MAX_OVERLAP_M * 1e3)]
    Overlapping(f64, usize, usize, String),
}

/// Radius of the patch objects are dropped over, m: small enough that they pile up.
pub const DROP_RADIUS_M: f64 = 0.25;
/// The longest a pile may take to settle, simulated s.
pub const SETTLE_LIMIT_S: f64 = 30.0;
/// How far a settled pile, woken, may move before it counts as settled, m.
pub const WAKE_TOLERANCE_M: f64 = 0.001;
/// The deepest overlap of two objects (or an object and the ground) a settled pile may
/// have, m; the simulator's contacts keep it under 2.5 mm in practice.
pub const MAX_OVERLAP_M: f64 = 0.005;

/// A settled pile.
#[derive(Debug)]
pub struct Pile {
    /// The seed it came from.
    pub seed: u64,
    /// The world.
    pub scene: Scene,
    /// Simulated seconds it took to settle.
    pub settle_s: f64,
}

/// What a contact touches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(untagged)]
pub enum Other {
    /// Another object, by index.
    Object(usize),
    /// The ground.
    #[serde(serialize_with = "ground")]
    Ground,
}

fn ground<S: serde::Serializer>(s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str("ground")
}

/// A contact between object `a` and `b` (another object or the ground).
#[derive(Debug, Clone, Serialize)]
pub struct Contact {
    /// One object.
    pub a: usize,
    /// What it touches.
    pub b: Other,
    /// Contact points, world frame, m.
    pub points: Vec<[f64; 3]>,
    /// The contact normal, world frame, unit, pointing from `b` into `a`.
    pub normal: [f64; 3],
    /// The friction coefficient of the pair, as the engine combines it.
    pub friction: f64,
}

/// Generates a pile of `objects` objects from `seed`, deterministically on one machine.
pub fn generate(catalogue: &Catalogue, seed: u64, objects: usize) -> Result<Pile, PileError> {
    let mut scene = drop_objects(catalogue, seed, objects)?;
    let settle_s = settle(&mut scene, "")?;
    Ok(Pile {
        seed,
        scene,
        settle_s,
    })
}

/// Settles `scene` within [`SETTLE_LIMIT_S`] and checks it overlaps itself by at most
/// [`MAX_OVERLAP_M`]; returns the simulated seconds it took, or the error naming the object
/// still moving or the two that overlap (`context` is added to the description).
///
/// Settled means it stays put awake: the engine puts slow bodies to sleep, and a sleeping
/// body stays where it is even when what held it moves away. So after it comes to rest the
/// whole pile is woken and settled again, until a round moves nothing more than
/// [`WAKE_TOLERANCE_M`].
pub(crate) fn settle(scene: &mut Scene, context: &str) -> Result<f64, PileError> {
    let not_settled = |scene: &Scene| {
        let (i, speed) = scene.fastest();
        let kind = &scene.bodies[i].item.kind;
        PileError::NotSettled(SETTLE_LIMIT_S, speed, format!("{kind}{context}"))
    };
    let centres = |scene: &Scene| -> Vec<[f64; 3]> {
        (0..scene.bodies.len())
            .map(|i| scene.centre_of_mass(i))
            .collect()
    };
    let mut t = 0.0;
    let mut round = 0;
    loop {
        let before = centres(scene);
        t += scene
            .settle(0.5, SETTLE_LIMIT_S - t)
            .ok_or_else(|| not_settled(scene))?;
        let moved = before
            .iter()
            .zip(centres(scene))
            .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
        if round > 0 && moved <= WAKE_TOLERANCE_M {
            break;
        }
        round += 1;
        scene.world.wake_up_all(true);
    }
    // One more step with every body awake, so every contact carries the impulse the
    // solver needs to hold the pile (a sleeping body's contacts are not solved), which is
    // how the contact graph tells a loaded contact from a near miss.
    scene.world.wake_up_all(true);
    scene.world.step();
    let overlap = scene.deepest_penetration();
    if overlap.depth_m > MAX_OVERLAP_M {
        return Err(PileError::Overlapping(
            overlap.depth_m * 1e3,
            overlap.a,
            overlap.b,
            context.to_owned(),
        ));
    }
    Ok(t)
}

impl Pile {
    /// Takes the object with id `id` out and lets the rest settle; `Ok(false)` when there
    /// is no such object.
    pub fn remove(&mut self, id: usize) -> Result<bool, PileError> {
        if !self.scene.remove(id) {
            return Ok(false);
        }
        self.settle_s = settle(
            &mut self.scene,
            &format!(" (after object {id} was removed)"),
        )?;
        Ok(true)
    }
}

/// Drops the objects of seed `seed` one after another, each allowed to land; the pile is
/// not yet settled.
pub fn drop_objects(catalogue: &Catalogue, seed: u64, objects: usize) -> Result<Scene, PileError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut scene = Scene::new(catalogue.ground.friction);
    let mut top = 0.0f64;
    for _ in 0..objects {
        let kind = &catalogue.kinds[rng.random_range(0..catalogue.kinds.len())];
        let item = catalogue
            .draw(kind, &mut rng)
            .ok_or_else(|| PileError::Undrawable(kind.name.clone()))?;
        let r = DROP_RADIUS_M * rng.random::<f64>().sqrt();
        let phi = rng.random_range(0.0..std::f64::consts::TAU);
        let yaw = rng.random_range(0.0..std::f64::consts::TAU) as f32;
        let tilt = rng.random_range(-0.3..0.3) as f32;
        let reach = item.size.iter().cloned().fold(0.0, f64::max);
        let z = top + reach / 2.0 + 0.05;
        let pose = Pose::from_parts(
            Vector::new((r * phi.cos()) as Real, (r * phi.sin()) as Real, z as Real),
            Rotation::from_rotation_z(yaw) * Rotation::from_rotation_x(tilt),
        );
        scene.add(&item, pose);
        // Let it land before the next one falls.
        scene.settle(0.3, 1.5);
        top = scene
            .bodies
            .iter()
            .map(|b| {
                let c = scene.world.bodies[b.handle].center_of_mass().z as f64;
                c + b.item.size.iter().cloned().fold(0.0, f64::max) / 2.0
            })
            .fold(0.0, f64::max);
    }
    Ok(scene)
}

/// Manifolds of one pair whose normals are closer than this (cosine; 25°) are one contact.
pub const SAME_NORMAL_COS: f64 = 0.9;

/// A contact point with a gap up to this counts as resting on, pushed or not, m: the
/// solver's slop (`normalized_allowed_linear_error`); a leaning block's second ground
/// point can rest at 0.5 mm with no impulse in a given step.
pub const RESTING_GAP_M: f64 = 0.001;

/// The two surface points of a contact point may be this much further apart than its
/// distance says, m.
pub const CONSISTENT_M: f64 = 0.002;

/// Contact points with a gap larger than this never count as touching, m (those the
/// engine pushes on have gaps below a millimetre).
pub const TOUCHING_M: f64 = 0.002;

/// The contact graph of a scene: object–object and object–ground contacts.
pub fn contacts(scene: &Scene) -> Vec<Contact> {
    let object_of = |c: ColliderHandle| -> Option<Other> {
        match scene.id_of(c) {
            0 => Some(Other::Ground),
            id => scene.index_of(id).map(Other::Object),
        }
    };
    let friction_of = |o: Other| match o {
        Other::Ground => scene.ground_friction,
        Other::Object(i) => scene.bodies[i].item.friction,
    };
    let mut out: Vec<Contact> = Vec::new();
    for pair in scene.world.narrow_phase.contact_pairs() {
        let PairContacts::Rigid(rigid) = &pair.contacts else {
            continue;
        };
        let (Some(o1), Some(o2)) = (object_of(pair.collider1), object_of(pair.collider2)) else {
            continue;
        };
        // Orient every contact as (object a, other b), the normal pointing into a.
        let (a, b, flip) = match (o1, o2) {
            (Other::Object(i), other) => (i, other, true),
            (Other::Ground, Other::Object(j)) => (j, Other::Ground, false),
            (Other::Ground, Other::Ground) => continue,
        };
        if b == Other::Object(a) {
            continue;
        }
        let pose1 = scene.world.colliders[pair.collider1].position();
        let pose2 = scene.world.colliders[pair.collider2].position();
        for m in &rigid.manifolds {
            // A point is the midpoint of its two surface points. It counts when the engine
            // pushes on it (a nonzero impulse in the last step) or the gap there is within
            // the solver's slop (soft contacts share a resting load between steps), and when its two surface points are as far apart as its
            // distance says (a manifold may carry points whose reported distance says
            // touching while the surface points lie apart).
            let points: Vec<[f64; 3]> = m
                .points
                .iter()
                .filter_map(|p| {
                    let (w1, w2) = (
                        pose1.transform_point(p.local_p1),
                        pose2.transform_point(p.local_p2),
                    );
                    let dist = p.dist as f64;
                    let consistent = ((w1 - w2).length() as f64) <= dist.abs() + CONSISTENT_M;
                    let loaded = p.data.impulse > 0.0 || dist <= RESTING_GAP_M;
                    let touching = consistent && loaded && dist <= TOUCHING_M;
                    let w = (w1 + w2) * 0.5;
                    touching.then_some([w.x as f64, w.y as f64, w.z as f64])
                })
                .collect();
            if points.is_empty() {
                continue;
            }
            // rapier's manifold normal points from collider 1 to collider 2.
            let n = m.data.normal;
            let n = if flip { -n } else { n };
            let contact = Contact {
                a,
                b,
                points,
                normal: [n.x as f64, n.y as f64, n.z as f64],
                friction: pair_friction(friction_of(Other::Object(a)), friction_of(b)),
            };
            // Compound objects touch through several colliders: their manifolds with the
            // same normal make one contact; a pair touching along two faces (a brick on a
            // pallet's deck and against its side) has two.
            let same = |c: &Contact| {
                c.a == contact.a
                    && c.b == contact.b
                    && (0..3).map(|k| c.normal[k] * contact.normal[k]).sum::<f64>()
                        > SAME_NORMAL_COS
            };
            match out.iter_mut().find(|c| same(c)) {
                Some(existing) => existing.points.extend(contact.points),
                None => out.push(contact),
            }
        }
    }
    out
}

/// The 13 test directions: up, the four horizontals, and eight at 45° elevation.
pub fn test_directions() -> Vec<[f64; 3]> {
    let mut d = vec![[0.0, 0.0, 1.0]];
    for k in 0..4 {
        let a = k as f64 * std::f64::consts::FRAC_PI_2;
        d.push([a.cos(), a.sin(), 0.0]);
    }
    let s = std::f64::consts::FRAC_1_SQRT_2;
    for k in 0..8 {
        let a = k as f64 * std::f64::consts::FRAC_PI_4;
        d.push([s * a.cos(), s * a.sin(), s]);
    }
    d
}
