//! The hold test under three physics: rapier's default friction (`Simplified`, one friction
//! constraint per contact manifold plus a separate twist limit), under which piles settle;
//! rapier's `Coulomb` model (one cone per contact point); and the hold test's own
//! ([`Scene::for_hold`]: Coulomb, with every body 10 times as hard to turn about the
//! vertical). Prints how far every body's centre of mass moved after holding each force for
//! `HOLD_S`.
//!
//!     cargo run --release -p stiction-sim --example friction -- SEED ID DX,DY,DZ N1,N2,...
//!     cargo run --release -p stiction-sim --example friction -- box
//!
//! `box` is the analytic case of MECHANICS.md: 10 kg on the ground at μ = 0.5, pulled
//! sideways, breaks away at μ m g = 49.05 N. The simplified model and the hold test's
//! physics reproduce it; plain Coulomb lets the box slide from about 45 N, because it tilts
//! each corner's friction off the slip (see [`stiction_sim::physics::HOLD_YAW_INERTIA`]).
//! On a pile the simplified model holds an object that must slide and turn at once far
//! harder than Coulomb friction would (seed 2, object 1 along +x: 176 N; about 35 N under
//! Coulomb), and a pile settled under it creeps under the others (`truth` settles it again).
use rapier3d::prelude::*;
use stiction_sim::physics::{HOLD_S, Scene};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (scene, target, direction, forces) = if args.first().map(String::as_str) == Some("box") {
        let forces = vec![44.0, 45.0, 47.0, 48.5, 49.0, 49.5];
        (
            stiction_sim::validate::box_on_ground(),
            0,
            [1.0, 0.0, 0.0],
            forces,
        )
    } else {
        let usage = "usage: friction SEED ID DX,DY,DZ N1,N2,... | friction box";
        let [seed, id, d, n] = &args[..] else {
            eprintln!("{usage}");
            std::process::exit(2);
        };
        let numbers = |s: &str| -> Vec<f64> {
            s.split(',')
                .map(|x| x.parse().unwrap_or_else(|_| panic!("{usage}: {x}")))
                .collect()
        };
        let catalogue = stiction_sim::catalogue::Catalogue::builtin();
        let seed = seed.parse().expect(usage);
        let pile = stiction_sim::pile::generate(&catalogue, seed, 10).expect("a pile");
        let target = pile
            .scene
            .index_of(id.parse().expect(usage))
            .expect("an object of the pile");
        let d = numbers(d);
        (pile.scene, target, [d[0], d[1], d[2]], numbers(n))
    };
    let mut simplified = scene.fork();
    simplified.world.integration_parameters.friction_model = FrictionModel::Simplified;
    let mut coulomb = scene.fork();
    coulomb.world.integration_parameters.friction_model = FrictionModel::Coulomb;
    for (name, physics) in [
        ("simplified friction", simplified),
        ("Coulomb friction", coulomb),
        ("the hold test's physics", scene.for_hold()),
    ] {
        println!("{name}, moved mm (by id):");
        for &newtons in &forces {
            println!(
                "  {newtons:>7.1} N: {}",
                hold(&physics, target, direction, newtons)
            );
        }
    }
}

/// The hold test of `Scene::hold` in `scene`'s physics: each body's displacement.
fn hold(scene: &Scene, target: usize, d: [f64; 3], newtons: f64) -> String {
    let mut trial = scene.fork();
    let h = trial.bodies[target].handle;
    let start: Vec<_> = trial
        .bodies
        .iter()
        .map(|b| trial.world.bodies[b.handle].center_of_mass())
        .collect();
    let force = Vector::new(d[0] as Real, d[1] as Real, d[2] as Real) * newtons as Real;
    let dt = trial.world.integration_parameters.dt as f64;
    for _ in 0..(HOLD_S / dt).round() as usize {
        let rb = &mut trial.world.bodies[h];
        rb.reset_forces(true);
        rb.add_force(force, true);
        trial.world.step();
    }
    trial
        .bodies
        .iter()
        .zip(start)
        .map(|(b, s)| {
            let moved = (trial.world.bodies[b.handle].center_of_mass() - s).length();
            format!("{}:{:.1}", b.id, moved * 1000.0)
        })
        .collect::<Vec<_>>()
        .join(" ")
}
