//! The contact points of one object of a settled pile: distance, impulse, and how far apart
//! their two surface points are.
//!
//!     cargo run --release -p stiction-sim --example contactdist -- SEED ID
use rapier3d::prelude::*;
fn main() {
    let cat = stiction_sim::catalogue::Catalogue::builtin();
    let mut args = std::env::args().skip(1).map(|a| a.parse::<u64>().unwrap());
    let (seed, id) = (args.next().unwrap_or(1), args.next().unwrap_or(1) as usize);
    let pile = stiction_sim::pile::generate(&cat, seed, 10).unwrap();
    let s = &pile.scene;
    for pair in s.world.narrow_phase.contact_pairs() {
        let (a, b) = (s.id_of(pair.collider1), s.id_of(pair.collider2));
        if a != id && b != id {
            continue;
        }
        let PairContacts::Rigid(r) = &pair.contacts else {
            continue;
        };
        let (c1, c2) = (
            &s.world.colliders[pair.collider1],
            &s.world.colliders[pair.collider2],
        );
        for m in &r.manifolds {
            for p in &m.points {
                let w1 = c1.position().transform_point(p.local_p1);
                let w2 = c2.position().transform_point(p.local_p2);
                println!(
                    "{a}-{b} normal {:?} dist {:+.5} impulse {:.5} |w1-w2| {:.5}",
                    m.data.normal,
                    p.dist,
                    p.data.impulse,
                    (w1 - w2).length()
                );
            }
        }
    }
}
