//! The physics of the simulator: a rapier3d world of debris on a ground plane, settling,
//! and the hold test that measures breakaway forces.
//!
//! World frame: z up, metres, newtons (the project's convention); gravity (0, 0, −9.81).
//!
//! **Friction.** rapier combines the coefficients of two touching colliders by the rule
//! each collider carries; where the rules differ the higher-ranked wins
//! (GeometricMean > ClampedSum > Max > Multiply > Min > Average, the default). The simulator
//! gives every collider [`FRICTION_RULE`], `GeometricMean`: a pair of materials with μa and
//! μb slides at √(μa·μb), so a material on itself slides at its own μ, and the truth records
//! the μ of every contact.

use rapier3d::prelude::*;

use crate::catalogue::{Item, ShapeKind, barrier_parts, pallet_parts};

/// The rule every collider combines friction with.
pub const FRICTION_RULE: CoefficientCombineRule = CoefficientCombineRule::GeometricMean;
/// Gravity, m/s².
pub const G: f64 = 9.81;
/// The friction coefficient of a contact between two surfaces, as rapier combines them.
pub fn pair_friction(a: f64, b: f64) -> f64 {
    (a * b).sqrt()
}

/// Angular damping of every body, 1/s: stands in for rolling resistance, without which a log
/// rolls across the whole ground plane. It slows motion but changes no equilibrium, so
/// breakaway forces are unaffected (the analytic validation runs with it).
pub const ANGULAR_DAMPING: Real = 5.0;

/// A pile is settled when no body moves faster than this, m/s.
pub const SETTLED_SPEED_M_S: f64 = 1e-4;
/// Displacement of the target that counts as broken free, m.
pub const BREAKAWAY_DISPLACEMENT_M: f64 = 0.005;
/// How long the hold test holds each force, s.
pub const HOLD_S: f64 = 1.0;
/// The friction model of the hold test: one Coulomb cone at every contact point. rapier's
/// default ("simplified": one friction constraint per contact manifold, with a separate twist
/// limit) gives the analytic cases, but holds an object that must slide and turn at once far
/// harder than Coulomb friction at its points would (`--example friction`: 176 N where the
/// pile model's bound from the same contacts is 54 N). Piles still settle under the default.
pub const HOLD_FRICTION: FrictionModel = FrictionModel::Coulomb;
/// How many times its own inertia about the vertical every body has in the hold test.
/// rapier solves a point's friction as `K⁻¹·v` capped at the cone, K the point's effective
/// mass. Off the centre of mass, turning about the contact's normal couples K's two tangent
/// directions: the friction tilts off the slip, the tilts of a face's points cancel, and the
/// analytic box (MECHANICS.md) slides at 0.86–0.90 μmg under rapier's Coulomb model
/// (`--example friction`). A static limit does not depend on inertia. ×10 about the vertical,
/// the normal of ground and of flat-lying faces, leaves that coupling small: the box slides
/// at μmg to 0.25 %, while tipping, about horizontal axes, is unaffected (the column case of
/// [`crate::validate`]).
///
/// But the hold test is dynamic: a breakaway that turns the body about the vertical reaches
/// [`BREAKAWAY_DISPLACEMENT_M`] within [`HOLD_S`] only under a larger excess force the more
/// inertia it has. ×30 slid the box at μmg to 0.1 %, but over piles 1–20 its breakaways and
/// ×10's differed by 5 % or more in 14 % of 2 600 hold tests, almost all of them higher at
/// ×30 (median −0.9 %, p10 −6.2 % at ×10 against ×30); ×10 balances the two.
pub const HOLD_YAW_INERTIA: f64 = 10.0;

/// How deep two bodies overlap.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Penetration {
    /// Overlap, m (0 when nothing overlaps).
    pub depth_m: f64,
    /// One body's id (0 = the ground).
    pub a: usize,
    /// The other's.
    pub b: usize,
}

/// One object in the world.
#[derive(Debug, Clone)]
pub struct Body {
    /// Its rapier body.
    pub handle: RigidBodyHandle,
    /// What it is.
    pub item: Item,
    /// Its id, from 1 in the order objects were added; never reused after a removal.
    pub id: usize,
}

/// A world of debris on the ground.
pub struct Scene {
    /// The rapier world.
    pub world: PhysicsWorld,
    /// The ground's collider.
    pub ground: ColliderHandle,
    /// The ground's friction coefficient.
    pub ground_friction: f64,
    /// The objects, in insertion order.
    pub bodies: Vec<Body>,
    /// The id the next object gets.
    next_id: usize,
    /// Whether the world has the hold test's physics ([`Scene::for_hold`]).
    hold_physics: bool,
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene")
            .field("bodies", &self.bodies)
            .finish()
    }
}

fn v(x: f64, y: f64, z: f64) -> Vector {
    Vector::new(x as Real, y as Real, z as Real)
}

fn collider(shape: SharedShape, at: Pose, friction: f64) -> ColliderBuilder {
    ColliderBuilder::new(shape)
        .position(at)
        .friction(friction as Real)
        .friction_combine_rule(FRICTION_RULE)
        .restitution(0.0)
}

/// Sides of the prisms that stand in for cylinders.
pub const PRISM_SIDES: usize = 16;

/// A convex prism of [`PRISM_SIDES`] sides along x, of length `l` and circumradius `r`.
fn prism(l: f64, r: f64) -> SharedShape {
    let points: Vec<Vector> = (0..PRISM_SIDES)
        .flat_map(|k| {
            let a = k as f64 * std::f64::consts::TAU / PRISM_SIDES as f64;
            let (y, z) = (r * a.cos(), r * a.sin());
            [v(-l / 2.0, y, z), v(l / 2.0, y, z)]
        })
        .collect();
    SharedShape::convex_hull(&points).expect("a prism is convex")
}

/// The colliders of an item, in its own frame, each with its density (kg/m³).
fn colliders(item: &Item) -> Vec<ColliderBuilder> {
    let [l, b, c] = item.size;
    let mu = item.friction;
    let rho = item.density_kg_m3 as Real;
    let boxes = |parts: Vec<([f64; 3], [f64; 3])>| -> Vec<ColliderBuilder> {
        parts
            .into_iter()
            .map(|(h, o)| {
                collider(
                    SharedShape::cuboid(h[0] as Real, h[1] as Real, h[2] as Real),
                    Pose::from_translation(v(o[0], o[1], o[2])),
                    mu,
                )
                .density(rho)
            })
            .collect()
    };
    match item.shape {
        ShapeKind::Box => boxes(vec![([l / 2.0, b / 2.0, c / 2.0], [0.0; 3])]),
        // Logs and pipes collide as 16-sided prisms: rapier's exact cylinder rolls on a flat
        // ground without end (its contacts feed energy in), and real logs are not round.
        // They weigh what the cylinder (or tube) would.
        ShapeKind::Cylinder | ShapeKind::Tube => {
            vec![collider(prism(l, b), Pose::IDENTITY, mu).mass(item.mass_kg() as Real)]
        }
        ShapeKind::Pallet => boxes(pallet_parts(item.size)),
        ShapeKind::Barrier => boxes(barrier_parts(item.size)),
        ShapeKind::Truss => {
            // Three chords in an equilateral triangle of side b, apex up, each a prism of
            // circumradius c along x.
            let h = b * 3f64.sqrt() / 2.0;
            [
                (-b / 2.0, -h / 3.0),
                (b / 2.0, -h / 3.0),
                (0.0, 2.0 * h / 3.0),
            ]
            .into_iter()
            .map(|(y, z)| {
                // Prisms again: parry's cylinder–cylinder manifolds carry points that lie on
                // neither chord, and the solver would push on them.
                // Each weighs what a round chord would, as logs do.
                collider(prism(l, c), Pose::from_translation(v(0.0, y, z)), mu)
                    .mass((item.mass_kg() / 3.0) as Real)
            })
            .collect()
        }
    }
}

impl Scene {
    /// An empty world: a ground plane at z = 0 with this friction.
    pub fn new(ground_friction: f64) -> Self {
        let mut world = PhysicsWorld {
            gravity: v(0.0, 0.0, -G),
            ..Default::default()
        };
        // rapier by default keeps a pair's contact points while the pair moves less than
        // 5 cm ("recycling"): fine for games, but a loaded pile then sinks into stale
        // contacts, and a 5 mm hold test never sees its contacts change. Truth needs fresh
        // contacts every step.
        world.integration_parameters.contact_recycling = false;
        // rapier's defaults (60 Hz steps, 30 Hz soft contacts) let a loaded pile sink up to
        // 12 mm into itself; at 240 Hz with contacts twice as stiff and a 1 mm slop, the
        // deepest overlap of 40 ten-object piles is 2.4 mm (`--example penetration`).
        let ip = &mut world.integration_parameters;
        ip.dt = 1.0 / 240.0;
        ip.contact_softness.natural_frequency = 60.0;
        ip.static_contact_softness.natural_frequency = 120.0;
        ip.normalized_allowed_linear_error = 0.001;
        let (_, ground) = world.insert(
            RigidBodyBuilder::fixed().translation(v(0.0, 0.0, -0.5)),
            collider(
                SharedShape::cuboid(50.0, 50.0, 0.5),
                Pose::IDENTITY,
                ground_friction,
            ),
        );
        Self {
            world,
            ground,
            ground_friction,
            bodies: Vec::new(),
            next_id: 1,
            hold_physics: false,
        }
    }

    /// Adds an item at `pose` (its bounding box centre); returns its index.
    pub fn add(&mut self, item: &Item, pose: Pose) -> usize {
        let handle = self.world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(pose)
                .angular_damping(ANGULAR_DAMPING)
                .can_sleep(true),
        );
        for c in colliders(item) {
            // Every collider carries its object's id (the ground's carry 0): see `id_of`.
            self.world.colliders.insert_with_parent(
                c.user_data(self.next_id as u128),
                handle,
                &mut self.world.bodies,
            );
        }
        self.bodies.push(Body {
            handle,
            item: item.clone(),
            id: self.next_id,
        });
        self.next_id += 1;
        self.bodies.len() - 1
    }

    /// Takes the object with id `id` out of the world (the others stay where they are until
    /// the world is stepped); returns whether it was there.
    pub fn remove(&mut self, id: usize) -> bool {
        let Some(i) = self.bodies.iter().position(|b| b.id == id) else {
            return false;
        };
        let body = self.bodies.remove(i);
        self.world.remove_body(body.handle);
        self.world.wake_up_all(true);
        true
    }

    /// The deepest interpenetration of any two colliders of different bodies (or a body
    /// and the ground), computed exactly from the colliders' current poses with parry's
    /// contact query, not read from the engine's contact cache. A settled pile of rigid
    /// objects should overlap by no more than the solver's slop (a few millimetres); more
    /// means the soft contacts gave way under load.
    pub fn deepest_penetration(&self) -> Penetration {
        let mut worst = Penetration {
            depth_m: 0.0,
            a: 0,
            b: 0,
        };
        let colliders: Vec<(usize, &Collider, Aabb)> = self
            .world
            .colliders
            .iter()
            .map(|(h, c)| (self.id_of(h), c, c.compute_aabb()))
            .collect();
        for (i, (a, c1, box1)) in colliders.iter().enumerate() {
            for (b, c2, box2) in &colliders[i + 1..] {
                if a == b || !box1.intersects(box2) {
                    continue;
                }
                let contact = rapier3d::parry::query::contact(
                    c1.position(),
                    c1.shape(),
                    c2.position(),
                    c2.shape(),
                    0.0,
                );
                if let Ok(Some(contact)) = contact
                    && -(contact.dist as f64) > worst.depth_m
                {
                    worst = Penetration {
                        depth_m: -(contact.dist as f64),
                        a: *a,
                        b: *b,
                    };
                }
            }
        }
        worst
    }

    /// Brings collision detection and scene queries (ray casts) up to date with the bodies'
    /// poses without moving anything: needed after placing bodies by hand, before
    /// rendering (stepping does it too).
    pub fn refresh(&mut self) {
        self.world.detect_collisions(&(), &());
    }

    /// The id of the object collider `c` belongs to; 0 for the ground.
    pub fn id_of(&self, c: ColliderHandle) -> usize {
        self.world.colliders[c].user_data as usize
    }

    /// The index of the object with id `id`.
    pub fn index_of(&self, id: usize) -> Option<usize> {
        self.bodies.iter().position(|b| b.id == id)
    }

    /// The fastest point speed of any body (linear speed plus angular speed times its
    /// largest extent), m/s.
    pub fn max_speed(&self) -> f64 {
        self.fastest().1
    }

    /// The body with the fastest point speed (see [`Scene::max_speed`]) and that speed.
    pub fn fastest(&self) -> (usize, f64) {
        self.bodies
            .iter()
            .map(|b| {
                let rb = &self.world.bodies[b.handle];
                let reach = b.item.size.iter().cloned().fold(0.0, f64::max);
                rb.linvel().length() as f64 + rb.angvel().length() as f64 * reach
            })
            .enumerate()
            .fold(
                (0, 0.0),
                |best, (i, s)| if s > best.1 { (i, s) } else { best },
            )
    }

    /// Steps until every body is slower than [`SETTLED_SPEED_M_S`] (after at least
    /// `min_s`), or `max_s` passes. Returns the simulated time, or `None` if it never settled.
    pub fn settle(&mut self, min_s: f64, max_s: f64) -> Option<f64> {
        let dt = self.world.integration_parameters.dt as f64;
        let mut t = 0.0;
        while t < max_s {
            self.world.step();
            t += dt;
            if t >= min_s && self.max_speed() < SETTLED_SPEED_M_S {
                return Some(t);
            }
        }
        None
    }

    /// The centre of mass of body `i`, world frame.
    pub fn centre_of_mass(&self, i: usize) -> [f64; 3] {
        let c = self.world.bodies[self.bodies[i].handle].center_of_mass();
        [c.x as f64, c.y as f64, c.z as f64]
    }

    /// The rapier mass of body `i`, kg.
    pub fn mass(&self, i: usize) -> f64 {
        self.world.bodies[self.bodies[i].handle].mass() as f64
    }

    /// A copy of the world in its current state (bodies, contacts, islands), to run a trial
    /// on without disturbing this one.
    pub fn fork(&self) -> Scene {
        let w = &self.world;
        let world = PhysicsWorld {
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            physics_pipeline: PhysicsPipeline::new(),
            collision_pipeline: CollisionPipeline::new(),
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            soft_bodies: w.soft_bodies.clone(),
            ccd_solver: CCDSolver::new(),
        };
        Scene {
            world,
            ground: self.ground,
            ground_friction: self.ground_friction,
            bodies: self.bodies.clone(),
            next_id: self.next_id,
            hold_physics: self.hold_physics,
        }
    }

    /// A copy of the world (see [`Scene::fork`]) with the physics of the hold test: rapier's
    /// Coulomb friction ([`HOLD_FRICTION`]), and every body [`HOLD_YAW_INERTIA`] times as hard
    /// to turn about the vertical as it is.
    /// A world that has them already is only copied.
    pub fn for_hold(&self) -> Scene {
        let mut trial = self.fork();
        if trial.hold_physics {
            return trial;
        }
        trial.hold_physics = true;
        trial.world.integration_parameters.friction_model = HOLD_FRICTION;
        for b in &trial.bodies {
            let rb = &mut trial.world.bodies[b.handle];
            let own = rb.mass_properties().local_mprops;
            // The vertical in the body's frame, and the body's inertia about it.
            let up = rb.rotation().inverse() * Vector::Z;
            let frame = own.principal_inertia_local_frame;
            let along = frame.inverse() * up;
            let inertia: Real = (0..3)
                .map(|i| {
                    let inv = own.inv_principal_inertia[i];
                    if inv > 0.0 {
                        along[i] * along[i] / inv
                    } else {
                        0.0
                    }
                })
                .sum();
            // Massless, at the centre of mass: inertia about the vertical alone, so tipping
            // (about horizontal axes) is as quick as it was.
            rb.set_additional_mass_properties(
                MassProperties::with_principal_inertia_frame(
                    own.local_com,
                    0.0,
                    Vector::new(0.0, 0.0, (HOLD_YAW_INERTIA as Real - 1.0) * inertia),
                    Rotation::from_rotation_arc(Vector::Z, up),
                ),
                true,
            );
        }
        trial
    }

    /// Holds a constant force of `newtons` along `direction` (unit, world) at body
    /// `target`'s centre of mass for [`HOLD_S`], in the hold test's physics
    /// ([`Scene::for_hold`]); returns how far its centre of mass moved.
    pub fn hold(&self, target: usize, direction: [f64; 3], newtons: f64) -> f64 {
        let mut trial = self.for_hold();
        let h = trial.bodies[target].handle;
        let start = trial.world.bodies[h].center_of_mass();
        let force = v(direction[0], direction[1], direction[2]) * newtons as Real;
        let dt = trial.world.integration_parameters.dt as f64;
        let steps = (HOLD_S / dt).round() as usize;
        for _ in 0..steps {
            let rb = &mut trial.world.bodies[h];
            rb.reset_forces(true);
            rb.add_force(force, true);
            trial.world.step();
        }
        (trial.world.bodies[h].center_of_mass() - start).length() as f64
    }

    /// How far each body's centre of mass moves in [`HOLD_S`] with no force applied, in the
    /// hold test's physics, m.
    pub fn drift(&self) -> Vec<f64> {
        let mut trial = self.for_hold();
        // Sleeping bodies do not move at all: wake them all, so creep shows.
        trial.world.wake_up_all(true);
        let start: Vec<Vector> = trial
            .bodies
            .iter()
            .map(|b| trial.world.bodies[b.handle].center_of_mass())
            .collect();
        let dt = trial.world.integration_parameters.dt as f64;
        for _ in 0..(HOLD_S / dt).round() as usize {
            trial.world.step();
        }
        trial
            .bodies
            .iter()
            .zip(start)
            .map(|(b, s)| (trial.world.bodies[b.handle].center_of_mass() - s).length() as f64)
            .collect()
    }

    /// The breakaway force along `direction`: the smallest constant force, held for
    /// [`HOLD_S`], that moves the target's centre of mass more than
    /// [`BREAKAWAY_DISPLACEMENT_M`], found by bisection to `tolerance_n`. `None` when even
    /// `cap_n` does not move it.
    pub fn breakaway(
        &self,
        target: usize,
        direction: [f64; 3],
        cap_n: f64,
        tolerance_n: f64,
    ) -> Option<f64> {
        if self.hold(target, direction, cap_n) <= BREAKAWAY_DISPLACEMENT_M {
            return None;
        }
        let (mut lo, mut hi) = (0.0, cap_n);
        while hi - lo > tolerance_n {
            let mid = 0.5 * (lo + hi);
            if self.hold(target, direction, mid) > BREAKAWAY_DISPLACEMENT_M {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(0.5 * (lo + hi))
    }
}
