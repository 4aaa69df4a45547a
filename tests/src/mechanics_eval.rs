//! Mechanics on the simulator's true geometry: the effort of every object along the 13
//! test directions from the true contacts, masses and centres of mass, next to the
//! hold-test breakaway the physics engine measured.

use stiction_service::mechanics::{Body, Contact, Local, MechanicsParams, Model, Other};
use stiction_service::perception::contacts::Kind;
use stiction_sim::truth::{ContactTruth, Truth};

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

/// What an object's true contacts with other objects are, of perception's contact kinds
/// ([`Kind::of_normal_z`]: a normal within 60° of the vertical supports or loads): what the
/// effort of the `pile` model rests on besides the object's own weight and supports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Situation {
    /// Nothing rests on it and nothing is beside it: only its supports.
    Alone,
    /// Nothing rests on it, but something touches its side.
    Beside,
    /// Something rests on it.
    Loaded,
}

impl Situation {
    /// Every situation, in order.
    pub const ALL: [Situation; 3] = [Situation::Alone, Situation::Beside, Situation::Loaded];

    /// Its name in the eval's table.
    pub fn name(self) -> &'static str {
        match self {
            Situation::Alone => "alone on its supports",
            Situation::Beside => "something beside it",
            Situation::Loaded => "something on it",
        }
    }
}

/// The situation of object `id` among a pile's true `contacts`.
pub fn situation(contacts: &[ContactTruth], id: usize) -> Situation {
    let mut beside = false;
    for c in contacts {
        // The normal into this object, when the contact is with another object.
        let into = if c.object == id && c.with.as_u64().is_some() {
            c.normal[2]
        } else if c.with.as_u64() == Some(id as u64) {
            -c.normal[2]
        } else {
            continue;
        };
        match Kind::of_normal_z(into) {
            Kind::Load => return Situation::Loaded,
            Kind::Side => beside = true,
            Kind::Support => {}
        }
    }
    if beside {
        Situation::Beside
    } else {
        Situation::Alone
    }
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

/// Every breakaway of `truth` next to the model's effort (`params.model`, its
/// neighbourhood), capped as the truth was. Each object's problem is built once and aimed
/// along each of its test directions.
pub fn compare(truth: &Truth, params: &MechanicsParams) -> Vec<Compared> {
    let model = model_of(truth);
    let index = |id: usize| {
        truth
            .objects
            .iter()
            .position(|o| o.id == id)
            .expect("breakaway of a known object")
    };
    let mut problems: Vec<Option<Built>> = (0..model.bodies.len()).map(|_| None).collect();
    truth
        .breakaway
        .iter()
        .map(|b| {
            let i = index(b.object);
            let built = problems[i].get_or_insert_with(|| problem(&model, i, params, truth.cap_n));
            let effort = match built {
                Ok(local) => (local.problem)
                    .along(b.direction)
                    .map(|h| h.effort)
                    .map_err(|_| ()),
                Err(()) => Err(()),
            };
            Compared {
                object: b.object,
                direction: b.direction,
                truth_n: b.newtons,
                relaxed: effort.as_ref().is_ok_and(|e| e.relaxed),
                unbalanced: effort
                    .as_ref()
                    .ok()
                    .and_then(|e| e.unbalanced)
                    .zip(built.as_ref().ok())
                    .map(|(k, local)| truth.objects[local.body(k)].id),
                model_n: effort.map(|e| e.newtons),
            }
        })
        .collect()
}

/// What the daemon would pull first from a pile's true geometry (true contacts, masses and
/// centres of mass, every object seen whole), against the hold tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// The first ranked object, if it is feasible: its id and its true least effort over
    /// its test directions (`None` for either when nothing is feasible or it has no hold
    /// test that moved it).
    pub chosen: Option<(usize, f64)>,
    /// The least effort the model claims for it, N.
    pub claimed: Option<f64>,
    /// The truly cheapest object and its least effort over the test directions.
    pub cheapest: Option<(usize, f64)>,
}

impl Choice {
    /// Whether the chosen object's true effort is within `tolerance` (relative) of the
    /// cheapest's.
    pub fn chose_well(&self, tolerance: f64) -> bool {
        near_the_cheapest(self.chosen, self.cheapest, tolerance)
    }
}

/// Whether the `chosen` object's true effort is within `tolerance` (relative) of the
/// `cheapest` one's (each an id and a true least effort, N).
fn near_the_cheapest<I>(
    chosen: Option<(I, f64)>,
    cheapest: Option<(I, f64)>,
    tolerance: f64,
) -> bool {
    match (chosen, cheapest) {
        (Some((_, c)), Some((_, best))) => c <= best * (1.0 + tolerance),
        _ => false,
    }
}

/// The object of `least` (true least efforts by id) with the least effort, and that effort.
fn cheapest_of<I: Copy>(least: &std::collections::BTreeMap<I, f64>) -> Option<(I, f64)> {
    least
        .iter()
        .map(|(&id, &n)| (id, n))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Every object's least true effort over its test directions, N, by id (objects that no
/// direction moved within the cap are left out).
pub fn true_least(truth: &Truth) -> std::collections::BTreeMap<usize, f64> {
    let mut least: std::collections::BTreeMap<usize, f64> = Default::default();
    for b in &truth.breakaway {
        if let Some(n) = b.newtons {
            let e = least.entry(b.object).or_insert(f64::INFINITY);
            *e = e.min(n);
        }
    }
    least
}

/// The daemon's choice on `truth`'s geometry (`stiction_service::pile::assess_model`, with
/// `params` and its limits, capped as the truth was): how well the mechanics alone picks.
pub fn choice(truth: &Truth, params: &MechanicsParams) -> Choice {
    use stiction_service::mechanics::MassIntervals;
    use stiction_service::pile;
    let model = model_of(truth);
    let masses = MassIntervals::exact(&model);
    let labels: Vec<u32> = truth.objects.iter().map(|o| o.id as u32).collect();
    let params = MechanicsParams {
        cap_n: truth.cap_n,
        ..*params
    };
    let assessed = pile::assess_model(model, &masses, labels, &[], &params, &params.limits, &[]);
    let least = true_least(truth);
    let best = best_of(&assessed);
    Choice {
        chosen: best.and_then(|(id, ..)| least.get(&(id as usize)).map(|&n| (id as usize, n))),
        claimed: best.map(|b| b.1),
        cheapest: cheapest_of(&least),
    }
}

/// An object's problem as `assess` builds it, or `Err` when it cannot be built.
type Built = Result<Local, ()>;

/// Object `target`'s problem under `params`, capped at `cap_n`.
fn problem(model: &Model, target: usize, params: &MechanicsParams, cap_n: f64) -> Built {
    let masses: Vec<f64> = model.bodies.iter().map(|b| b.mass_kg).collect();
    let params = MechanicsParams { cap_n, ..*params };
    Local::new(model, target, &masses, None, &params).map_err(|_| ())
}

/// The four corners of a horizontal rectangle centred at (x, y) at height z, half sizes
/// hx, hy, as contacts of `a` against `b` with an upward normal.
fn rectangle(a: usize, b: Other, [x, y, z]: [f64; 3], hx: f64, hy: f64) -> Vec<Contact> {
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|(sx, sy)| Contact {
            a,
            b,
            point: [x + sx * hx, y + sy * hy, z],
            normal: [0.0, 0.0, 1.0],
            mu: 0.5,
            max_normal_n: None,
        })
        .collect()
}

/// Four contacts on the vertical face x = `x` (y within ±`hy`, z from `z0` to `z1`) of `a`
/// against `b`, the normal `+x` into `a`.
fn side(a: usize, b: Other, x: f64, hy: f64, z0: f64, z1: f64) -> Vec<Contact> {
    [(-hy, z0), (hy, z0), (hy, z1), (-hy, z1)]
        .iter()
        .map(|&(y, z)| Contact {
            a,
            b,
            point: [x, y, z],
            normal: [1.0, 0.0, 0.0],
            mu: 0.5,
            max_normal_n: None,
        })
        .collect()
}

fn body(mass_kg: f64, centre_of_mass: [f64; 3]) -> Body {
    Body {
        mass_kg,
        centre_of_mass,
    }
}

/// The benchmark's single objects: body 0, a 10 kg box 0.4 × 0.4 × 0.2 m on the ground,
/// touching things at 3, 6 and 12 contact points: a tripod; four corners and a box beside
/// it; four corners, a box on top and a box beside it.
pub fn bench_models() -> Vec<(usize, Model)> {
    let ground = Other::Fixed;
    let tripod = Model {
        bodies: vec![body(10.0, [0.0, 0.0, 0.1])],
        contacts: [[0.15, 0.0], [-0.1, 0.12], [-0.1, -0.12]]
            .iter()
            .map(|&[x, y]| Contact {
                a: 0,
                b: ground,
                point: [x, y, 0.0],
                normal: [0.0, 0.0, 1.0],
                mu: 0.5,
                max_normal_n: None,
            })
            .collect(),
    };
    let mut beside = Model {
        bodies: vec![body(10.0, [0.0, 0.0, 0.1]), body(6.0, [0.35, 0.0, 0.1])],
        contacts: rectangle(0, ground, [0.0, 0.0, 0.0], 0.2, 0.2),
    };
    beside
        .contacts
        .extend(rectangle(1, ground, [0.35, 0.0, 0.0], 0.15, 0.15));
    // The face they share, at two heights: body 1's normal +x is into it.
    beside.contacts.extend(
        side(1, Other::Body(0), 0.2, 0.15, 0.05, 0.15)
            .into_iter()
            .take(2),
    );
    let mut surrounded = Model {
        bodies: vec![
            body(10.0, [0.0, 0.0, 0.1]),
            body(6.0, [0.35, 0.0, 0.1]),
            body(5.0, [0.0, 0.0, 0.275]),
        ],
        contacts: rectangle(0, ground, [0.0, 0.0, 0.0], 0.2, 0.2),
    };
    surrounded
        .contacts
        .extend(rectangle(1, ground, [0.35, 0.0, 0.0], 0.15, 0.15));
    surrounded
        .contacts
        .extend(side(1, Other::Body(0), 0.2, 0.15, 0.05, 0.15));
    surrounded
        .contacts
        .extend(rectangle(2, Other::Body(0), [0.0, 0.0, 0.2], 0.15, 0.15));
    vec![(3, tripod), (6, beside), (12, surrounded)]
}

/// The bench's 12-contact model with its top box's centre moved to x = 0.3, beyond where it
/// rests on the box below (x within ±0.15): it cannot stand as modelled.
pub fn overhanging() -> Model {
    let (_, mut model) = bench_models().pop().expect("three models");
    model.bodies[2].centre_of_mass[0] = 0.3;
    model
}

/// A dry-stone wall of `layers` × `per_layer` 8 kg boxes, 0.3 × 0.3 × 0.2 m, each layer
/// shifted 0.1 m from the one below, every box touching its neighbours in the row (four
/// points on the shared face) and resting on the boxes below it (four points per
/// overlap), the bottom layer on the ground.
pub fn wall(layers: usize, per_layer: usize) -> Model {
    let (w, h) = (0.3, 0.2);
    let mut model = Model::default();
    let index = |layer: usize, i: usize| layer * per_layer + i;
    let x0 = |layer: usize, i: usize| i as f64 * w + if layer % 2 == 1 { 0.1 } else { 0.0 };
    for layer in 0..layers {
        for i in 0..per_layer {
            let x = x0(layer, i);
            let z = layer as f64 * h;
            model
                .bodies
                .push(body(8.0, [x + w / 2.0, 0.0, z + h / 2.0]));
            let me = index(layer, i);
            if i > 0 {
                model.contacts.extend(side(
                    me,
                    Other::Body(me - 1),
                    x,
                    w / 2.0,
                    z + 0.02,
                    z + h - 0.02,
                ));
            }
            if layer == 0 {
                model.contacts.extend(rectangle(
                    me,
                    Other::Fixed,
                    [x + w / 2.0, 0.0, 0.0],
                    w / 2.0,
                    w / 2.0,
                ));
                continue;
            }
            for j in 0..per_layer {
                let (lo, hi) = (x.max(x0(layer - 1, j)), (x + w).min(x0(layer - 1, j) + w));
                if hi - lo > 1e-9 {
                    let below = index(layer - 1, j);
                    model.contacts.extend(rectangle(
                        me,
                        Other::Body(below),
                        [(lo + hi) / 2.0, 0.0, z],
                        (hi - lo) / 2.0,
                        w / 2.0,
                    ));
                }
            }
        }
    }
    model
}

/// One of the first few of an end-to-end ranking.
#[derive(Debug, Clone)]
pub struct Ranked {
    /// The true object it matches.
    pub truth: Option<u16>,
    /// Its expected mass, kg.
    pub kg: f64,
    /// Its least expected effort, N.
    pub newtons: Option<f64>,
    /// The share of its outline hidden ([`stiction_service::perception::objects::Object::hidden`]).
    pub hidden: f64,
    /// The area of its top seen, m².
    pub seen_m2: f64,
    /// Its pixels and box size, m.
    pub size: (usize, [f64; 3]),
    /// Whether it was relaxed...
    pub relaxed: bool,
    /// ...and feasible.
    pub feasible: bool,
    /// Where its least expected effort points.
    pub direction: [f64; 3],
    /// Its contacts, seen from it (normals into it).
    pub contacts: Vec<stiction_service::perception::contacts::ObjectContact>,
}

/// Perception and mechanics together against the hold tests, on one pile.
#[derive(Debug, Clone, Default)]
pub struct EndToEnd {
    /// (hold test, model) newtons for every test direction of every matched object
    /// (`None`: held beyond the cap), with whether the model was relaxed.
    pub compared: Vec<(Option<f64>, Option<f64>, bool)>,
    /// What each comparison was: true id, perceived expected mass (kg), direction.
    pub what: Vec<(u16, f64, [f64; 3])>,
    /// True objects with a hold test that perception did not match.
    pub unmatched: usize,
    /// The best extraction (the first ranked, if feasible), as the true object most of its
    /// pixels show (what a gripper sent there would take), and that object's true least
    /// effort over the test directions; `None` when nothing is feasible or it shows no
    /// hold-tested object.
    pub chosen: Option<(u16, f64)>,
    /// The least effort the model claims for the object ranked best, N...
    pub claimed: Option<f64>,
    /// ...and at its high masses (what its feasibility was checked against), N.
    pub claimed_high: Option<f64>,
    /// The truly cheapest object and its least effort over the test directions.
    pub cheapest: Option<(u16, f64)>,
    /// The first few of the ranking, best first: the true object it matches (if any),
    /// its expected mass (kg), least expected effort (N), and whether it was relaxed and
    /// feasible.
    pub top: Vec<Ranked>,
    /// Every hold-tested object's least true effort over its test directions, N.
    pub least: std::collections::BTreeMap<u16, f64>,
    /// The hidden share of the perceived object each matched true object has.
    pub hidden: std::collections::BTreeMap<u16, f64>,
}

impl EndToEnd {
    /// Whether the chosen object's true effort is within `tolerance` (relative) of the
    /// cheapest's.
    pub fn chose_well(&self, tolerance: f64) -> bool {
        near_the_cheapest(self.chosen, self.cheapest, tolerance)
    }
}

/// The true object a gripper sent to segment `label` of `e`'s fused analysis would take:
/// the one most of its pixels show (a fragment's parent as well as a matched object).
pub fn gripped(e: &crate::eval::Evaluated, label: u32) -> Option<u16> {
    let mut votes: std::collections::BTreeMap<u16, usize> = Default::default();
    for (&l, &t) in e.fused.segmentation.labels.iter().zip(&e.labels) {
        if l == label && t != 0 {
            *votes.entry(t).or_default() += 1;
        }
    }
    votes.into_iter().max_by_key(|&(_, n)| n).map(|(t, _)| t)
}

/// What the daemon answers `best` with from `assessed`: the first ranked, if it is
/// feasible, as its label and its least effort at the expected and at the high masses, N
/// (the latter is what its feasibility was checked with).
pub fn best_of(assessed: &stiction_service::pile::PileMechanics) -> Option<(u32, f64, f64)> {
    let k = *assessed.ranking.first()?;
    let a = assessed.assessments[k].as_ref().ok()?;
    a.feasible(&assessed.limits)
        .then_some((assessed.labels[k], a.newtons[1]?, a.newtons[2]?))
}

/// Compares the mechanics of `e`'s fused analysis with `truth`'s hold tests. With
/// `true_density` (the density prior `[min, expected, max]` perception weighed with), each
/// matched object's mass interval is the one it reported, rescaled from the prior to its
/// true material's density (the expected mass its perceived volume times that density:
/// the geometry alone is then tested, as the perception eval's mass check does); else the
/// prior's.
pub fn end_to_end(
    e: &crate::eval::Evaluated,
    truth: &Truth,
    params: &MechanicsParams,
    true_density: Option<[f64; 3]>,
) -> EndToEnd {
    use stiction_service::pile;
    let analysis = &e.fused;
    let score = &e.score.fused;
    let mut objects = analysis.objects.clone();
    let true_of = |label: u32| score.matches.iter().find(|m| m.1 == label).map(|m| m.0);
    if let Some([d0, _, d2]) = true_density {
        for o in &mut objects {
            if let Some((_, density)) = true_of(o.label).and_then(|t| e.masses.get(&t)) {
                let [low, _, high] = o.mass_kg;
                o.mass_kg = [
                    low / d0 * density,
                    o.volume_m3 * density,
                    high / d2 * density,
                ];
            }
        }
    }
    let (model, masses, labels) = pile::model_of(&objects, &analysis.contacts, params.friction);
    // The truth's least effort per object over its test directions.
    let least: std::collections::BTreeMap<u16, f64> = true_least(truth)
        .into_iter()
        .map(|(id, n)| (id as u16, n))
        .collect();
    let mut out = EndToEnd {
        cheapest: cheapest_of(&least),
        ..Default::default()
    };
    for &id in least.keys() {
        let Some(k) = score
            .matches
            .iter()
            .find(|m| m.0 == id)
            .and_then(|m| labels.iter().position(|&l| l == m.1))
        else {
            out.unmatched += 1;
            continue;
        };
        out.hidden.insert(id, objects[k].hidden);
        let mut built = problem(&model, k, params, truth.cap_n);
        for b in truth.breakaway.iter().filter(|b| b.object as u16 == id) {
            let got = match &mut built {
                Ok(local) => (local.problem)
                    .along(b.direction)
                    .ok()
                    .map(|h| (h.effort.newtons, h.effort.relaxed)),
                Err(()) => None,
            };
            if let Some((n, relaxed)) = got {
                out.compared.push((b.newtons, n, relaxed));
                out.what.push((id, masses.expected[k], b.direction));
            }
        }
    }
    let seen = pile::Seen::of(&objects);
    let assessed = pile::assess_model(model, &masses, labels, &seen, params, &params.limits, &[]);
    out.top = assessed
        .ranking
        .iter()
        .take(3)
        .map(|&k| {
            let a = assessed.assessments[k].as_ref().ok();
            // Body k is object k (`pile::model_of`).
            let o = &objects[k];
            Ranked {
                truth: true_of(assessed.labels[k]),
                kg: masses.expected[k],
                newtons: a.and_then(|a| a.newtons[1]),
                hidden: o.hidden,
                seen_m2: o.seen_m2,
                size: (o.pixels, o.box_size),
                relaxed: a.is_some_and(|a| a.relaxed),
                feasible: a.is_some_and(|a| a.feasible(&params.limits)),
                direction: a.map_or([f64::NAN; 3], |a| a.direction),
                contacts: stiction_service::perception::contacts::seen_from(
                    &analysis.contacts,
                    o.label,
                )
                .collect(),
            }
        })
        .collect();
    let best = best_of(&assessed);
    out.claimed = best.map(|b| b.1);
    out.claimed_high = best.map(|b| b.2);
    out.chosen = best
        .and_then(|b| gripped(e, b.0))
        .and_then(|t| least.get(&t).map(|&n| (t, n)));
    out.least = least;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contact(object: usize, with: Option<usize>, normal: [f64; 3]) -> ContactTruth {
        ContactTruth {
            object,
            with: with.map_or_else(|| "ground".into(), |id| id.into()),
            points: vec![[0.0; 3]],
            normal,
            friction: 0.5,
        }
    }

    /// Box 1 on the ground with box 2 on it; box 3 on the ground leaning on box 1's side;
    /// box 4 on the ground alone. The normal is into `object`, whichever way round the
    /// contact is named.
    #[test]
    fn an_object_is_loaded_beside_something_or_alone_by_its_contacts_with_other_objects() {
        let up = [0.0, 0.0, 1.0];
        let contacts = [
            contact(1, None, up),
            contact(2, Some(1), up),
            contact(3, None, up),
            contact(1, Some(3), [0.95, 0.0, 0.3]),
            contact(4, None, up),
        ];
        assert_eq!(situation(&contacts, 1), Situation::Loaded);
        assert_eq!(situation(&contacts, 2), Situation::Alone);
        assert_eq!(situation(&contacts, 3), Situation::Beside);
        assert_eq!(situation(&contacts, 4), Situation::Alone);
        // Named the other way round, with the normal into the lower object: still a load.
        let flipped = [contact(1, None, up), contact(1, Some(2), [0.0, 0.0, -1.0])];
        assert_eq!(situation(&flipped, 1), Situation::Loaded);
        assert_eq!(situation(&flipped, 2), Situation::Alone);
    }
}
