//! Prints the deepest interpenetration of each settled pile of seeds 1..=N.
//!
//!     cargo run --release -p stiction-sim --example penetration -- 20

fn main() {
    let n: u64 = std::env::args().nth(1).map_or(20, |a| a.parse().unwrap());
    let catalogue = stiction_sim::catalogue::Catalogue::builtin();
    for seed in 1..=n {
        match stiction_sim::pile::generate(&catalogue, seed, 10) {
            Ok(p) => {
                let d = p.scene.deepest_penetration();
                println!(
                    "seed {seed:>3}: deepest penetration {:>6.1} mm ({} into {})",
                    d.depth_m * 1e3,
                    d.a,
                    d.b
                );
            }
            Err(e) => println!("seed {seed:>3}: {e}"),
        }
    }
}
