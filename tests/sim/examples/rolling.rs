//! Which object keeps a pile from settling, and what it touches:
//! `cargo run --release -p stiction-sim --example rolling SEED`.
use stiction_sim::pile::{contacts, drop_objects};

fn main() {
    let c = stiction_sim::catalogue::Catalogue::builtin();
    let seed: u64 = std::env::args().nth(1).map_or(1, |s| s.parse().unwrap());
    let mut scene = drop_objects(&c, seed, 10).expect("drawable");
    for t in 0..6 {
        scene.settle(0.0, 5.0);
        let (i, speed) = scene.fastest();
        let rb = &scene.world.bodies[scene.bodies[i].handle];
        println!(
            "t={:>2}s fastest {} #{i} at {speed:.3} m/s: v={:?} w={:?} com={:?}",
            (t + 1) * 5,
            scene.bodies[i].item.kind,
            rb.linvel(),
            rb.angvel(),
            rb.center_of_mass()
        );
        for k in contacts(&scene)
            .iter()
            .filter(|k| k.a == i || k.b == stiction_sim::pile::Other::Object(i))
        {
            println!(
                "    touches {:?}/{:?} normal {:.2?} points {}",
                k.a,
                k.b,
                k.normal,
                k.points.len()
            );
        }
    }
}
