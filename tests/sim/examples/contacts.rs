//! Prints every narrow-phase contact manifold of one object of a pile, with its point
//! distances, to check the contact graph's filter.
//!
//!     cargo run --release -p stiction-sim --example contacts -- SEED OBJECT_ID

use rapier3d::prelude::*;

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let (seed, id) = (args[0], args[1] as usize);
    let catalogue = stiction_sim::catalogue::Catalogue::builtin();
    let pile = stiction_sim::pile::generate(&catalogue, seed, 10).unwrap();
    let s = &pile.scene;
    let i = s.index_of(id).unwrap();
    let h = s.bodies[i].handle;
    let name = |c: ColliderHandle| -> String {
        match s.index_of(s.id_of(c)) {
            Some(i) => format!("{} {}", s.bodies[i].id, s.bodies[i].item.kind),
            None => "ground".into(),
        }
    };
    for pair in s.world.narrow_phase.contact_pairs() {
        let (p1, p2) = (
            s.world.colliders[pair.collider1].parent(),
            s.world.colliders[pair.collider2].parent(),
        );
        if p1 != Some(h) && p2 != Some(h) {
            continue;
        }
        let PairContacts::Rigid(rigid) = &pair.contacts else {
            continue;
        };
        for m in &rigid.manifolds {
            let d: Vec<String> = m.points.iter().map(|p| format!("{:.4}", p.dist)).collect();
            println!(
                "{} - {}: normal {:?}, active {}, dists [{}], solver contacts {}",
                name(pair.collider1),
                name(pair.collider2),
                m.data.normal,
                rigid.has_any_active_contact(),
                d.join(", "),
                m.data.solver_contacts.len()
            );
        }
    }
}
