//! Mechanics on the simulator's true geometry: the effort of every object along the 13
//! test directions from the true contacts, masses and centres of mass, next to the
//! hold-test breakaway the physics engine measured.

use stiction_service::mechanics::{self, Body, Contact, Model, Other};
use stiction_sim::truth::Truth;

/// One object and direction, both ways.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compared {
    /// Object id.
    pub object: usize,
    /// Direction.
    pub direction: [f64; 3],
    /// Hold test, N (`None`: not moved by the cap).
    pub truth_n: Option<f64>,
    /// The model, N (`None`: resists the cap; `Err`: could not be computed).
    pub model_n: Result<Option<f64>, ()>,
    /// Whether the model could not stand from the true contacts and was relaxed.
    pub relaxed: bool,
    /// Then, the id of the object that needed the most slack.
    pub unbalanced: Option<usize>,
}

/// The `pile` model of a pile's truth: every object a body, every true contact point a
/// contact (the ground is fixed).
pub fn model_of(truth: &Truth) -> Model {
    let index = |id: usize| truth.objects.iter().position(|o| o.id == id);
    let bodies = truth
        .objects
        .iter()
        .map(|o| Body {
            mass_kg: o.mass_kg,
            centre_of_mass: o.centre_of_mass,
        })
        .collect();
    let mut contacts = Vec::new();
    for c in &truth.contacts {
        let Some(a) = index(c.object) else { continue };
        let b = match c.with.as_u64() {
            Some(id) => match index(id as usize) {
                Some(j) => Other::Body(j),
                None => continue,
            },
            None => Other::Fixed,
        };
        for &p in &c.points {
            contacts.push(Contact {
                a,
                b,
                point: p,
                normal: c.normal,
                mu: c.friction,
                max_normal_n: None,
            });
        }
    }
    Model { bodies, contacts }
}

/// Every breakaway of `truth` next to the model's effort, capped as the truth was.
pub fn compare(truth: &Truth) -> Vec<Compared> {
    let model = model_of(truth);
    truth
        .breakaway
        .iter()
        .map(|b| {
            let i = truth
                .objects
                .iter()
                .position(|o| o.id == b.object)
                .expect("breakaway of a known object");
            let effort = mechanics::effort(&model, i, b.direction, truth.cap_n);
            Compared {
                object: b.object,
                direction: b.direction,
                truth_n: b.newtons,
                relaxed: effort.as_ref().is_ok_and(|e| e.relaxed),
                unbalanced: effort
                    .as_ref()
                    .ok()
                    .and_then(|e| e.unbalanced)
                    .map(|k| truth.objects[k].id),
                model_n: effort.map(|e| e.newtons).map_err(|_| ()),
            }
        })
        .collect()
}
