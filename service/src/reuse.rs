//! Which objects' mechanics a new model takes over from the one before.
//!
//! The pile model assesses an object on its neighbourhood: the bodies within `hops`
//! contacts, their contacts, and the farther bodies that touch them, each of those standing
//! in as a fixed support or as a load of at most the weight it carries
//! ([`crate::mechanics::Model::neighbourhood`]). When that whole neighbourhood is the same
//! as in the previous model, so is the assessment, and solving it again would only add
//! perception noise to an effort the controller has already planned with. An object keeps
//! its previous assessment when every body within `hops + 1` contacts of it:
//!
//! * was in the previous model (the same id);
//! * has moved its centre of mass by at most `move_m` and changed its expected mass by at
//!   most `mass_share`;
//! * within `hops` contacts: touches exactly the same objects (and the ground or not);
//! * at `hops + 1` (a stand-in): carries a weight within `mass_share` of before.
//!
//! Taking an object out changes its neighbours' contacts, and the weight every object
//! below it carries: those are assessed again, the rest of the pile is not.

use serde::Deserialize;

use crate::mechanics::Model;
use crate::mechanics::Other;

/// `[model.reuse]`: when an object keeps its previous assessment.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReuseParams {
    /// Whether it ever does (false: every model assesses every object).
    pub enabled: bool,
    /// The most a body of the neighbourhood may have moved, m.
    pub move_m: f64,
    /// The most its expected mass, or the weight a stand-in carries, may have changed, as a
    /// share of before.
    pub mass_share: f64,
}

impl Default for ReuseParams {
    fn default() -> Self {
        Self {
            enabled: true,
            move_m: 0.02,
            mass_share: 0.1,
        }
    }
}

impl ReuseParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(0.0..=1.0).contains(&self.move_m) {
            return Err((
                "move_m".into(),
                format!("must be between 0 and 1 m, got {}", self.move_m),
            ));
        }
        if !(0.0..=1.0).contains(&self.mass_share) {
            return Err((
                "mass_share".into(),
                format!("must be between 0 and 1, got {}", self.mass_share),
            ));
        }
        Ok(())
    }
}

/// What the neighbourhood test compares of one body, model to model.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyState {
    /// The object's id.
    pub id: u64,
    /// Centre of mass, world frame, m.
    pub centre_of_mass: [f64; 3],
    /// Expected mass, kg.
    pub mass_kg: f64,
    /// The ids of what it touches (`None`: the ground), sorted, each once.
    pub touches: Vec<Option<u64>>,
    /// The weight it carries, N ([`crate::mechanics::paper::carried_weights`]).
    pub carried_n: f64,
}

/// The state of every body of `model`, whose body `i` has id `ids[i]`.
pub fn states(model: &Model, ids: &[u64]) -> Vec<BodyState> {
    let carried = crate::mechanics::paper::carried_weights(model);
    let mut touches: Vec<Vec<Option<u64>>> = vec![Vec::new(); model.bodies.len()];
    for c in &model.contacts {
        let (a, b) = match c.b {
            Other::Fixed => (c.a, None),
            Other::Body(j) => (c.a, Some(j)),
        };
        if a >= ids.len() || b.is_some_and(|j| j >= ids.len()) {
            continue;
        }
        touches[a].push(b.map(|j| ids[j]));
        if let Some(j) = b {
            touches[j].push(Some(ids[a]));
        }
    }
    model
        .bodies
        .iter()
        .enumerate()
        .map(|(i, body)| {
            let mut t = std::mem::take(&mut touches[i]);
            t.sort_unstable();
            t.dedup();
            BodyState {
                id: ids[i],
                centre_of_mass: body.centre_of_mass,
                mass_kg: body.mass_kg,
                touches: t,
                carried_n: carried[i],
            }
        })
        .collect()
}

/// Whether body `target` of the new model (`model`, its bodies' states `now`) may keep its
/// assessment from the previous model, whose bodies' states were `before`.
pub fn unchanged(
    model: &Model,
    now: &[BodyState],
    before: &[BodyState],
    target: usize,
    hops: usize,
    params: &ReuseParams,
) -> bool {
    if !params.enabled || target >= now.len() {
        return false;
    }
    let depth = hops_from(model, target, hops + 1);
    let share = |a: f64, b: f64| (a - b).abs() <= params.mass_share * b.abs().max(1e-9);
    depth.iter().enumerate().all(|(i, &d)| {
        let Some(d) = d else { return true };
        let Some(old) = before.iter().find(|b| b.id == now[i].id) else {
            return false;
        };
        let new = &now[i];
        let moved = (0..3)
            .map(|k| (new.centre_of_mass[k] - old.centre_of_mass[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        moved <= params.move_m
            && share(new.mass_kg, old.mass_kg)
            && if d <= hops {
                new.touches == old.touches
            } else {
                share(new.carried_n, old.carried_n)
            }
    })
}

/// Each body's distance in contacts from `target`, up to `limit` (`None`: farther).
fn hops_from(model: &Model, target: usize, limit: usize) -> Vec<Option<usize>> {
    let nb = model.bodies.len();
    let mut depth = vec![None; nb];
    depth[target] = Some(0);
    for round in 0..limit {
        for c in &model.contacts {
            let Other::Body(j) = c.b else { continue };
            if c.a >= nb || j >= nb {
                continue;
            }
            for (from, to) in [(c.a, j), (j, c.a)] {
                if depth[from] == Some(round) && depth[to].is_none() {
                    depth[to] = Some(round + 1);
                }
            }
        }
    }
    depth
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mechanics::{Body, Contact};

    fn body(x: f64, z: f64, mass_kg: f64) -> Body {
        Body {
            mass_kg,
            centre_of_mass: [x, 0.0, z],
        }
    }

    fn touch(a: usize, b: Other, x: f64, z: f64) -> Contact {
        Contact {
            a,
            b,
            point: [x, 0.0, z],
            normal: [0.0, 0.0, 1.0],
            mu: 0.5,
            max_normal_n: None,
        }
    }

    /// A stack of three boxes (0 at the bottom) and a box of its own at x = 2 m; ids
    /// 10, 11, 12 and 20.
    fn pile() -> (Model, Vec<u64>) {
        let model = Model {
            bodies: vec![
                body(0.0, 0.1, 10.0),
                body(0.0, 0.3, 8.0),
                body(0.0, 0.5, 6.0),
                body(2.0, 0.1, 5.0),
            ],
            contacts: vec![
                touch(0, Other::Fixed, 0.0, 0.0),
                touch(1, Other::Body(0), 0.0, 0.2),
                touch(2, Other::Body(1), 0.0, 0.4),
                touch(3, Other::Fixed, 2.0, 0.0),
            ],
        };
        (model, vec![10, 11, 12, 20])
    }

    /// The pile after the top box (id 12) was taken out.
    fn without_top() -> (Model, Vec<u64>) {
        let (mut m, mut ids) = pile();
        m.bodies.remove(2);
        m.contacts.remove(2);
        for c in &mut m.contacts {
            if c.a == 3 {
                c.a = 2;
            }
        }
        ids.remove(2);
        (m, ids)
    }

    #[test]
    fn an_unchanged_pile_keeps_every_assessment() {
        let (m, ids) = pile();
        let s = states(&m, &ids);
        for t in 0..4 {
            assert!(unchanged(&m, &s, &s, t, 2, &ReuseParams::default()));
        }
    }

    #[test]
    fn taking_the_top_out_reassesses_the_stack_and_keeps_the_box_apart() {
        let (before_model, before_ids) = pile();
        let before = states(&before_model, &before_ids);
        let (m, ids) = without_top();
        let now = states(&m, &ids);
        let p = ReuseParams::default();
        // The middle box touched the top one; the bottom one carries less.
        assert!(!unchanged(&m, &now, &before, 1, 2, &p));
        assert!(!unchanged(&m, &now, &before, 0, 2, &p));
        assert!(unchanged(&m, &now, &before, 2, 2, &p));
    }

    #[test]
    fn a_stand_in_that_carries_more_reassesses_what_it_stands_on() {
        // With one hop, the bottom box's neighbourhood is itself and the middle box, and the
        // top box stands in for everything above: a fifth box landing on the top one makes
        // that stand-in heavier, though the fifth box is beyond the neighbourhood.
        let (m, ids) = pile();
        let before = states(&m, &ids);
        let mut more = m.clone();
        more.bodies.push(body(0.0, 0.7, 4.0));
        more.contacts.push(touch(4, Other::Body(2), 0.0, 0.6));
        let more_ids = vec![10, 11, 12, 20, 30];
        let now = states(&more, &more_ids);
        let p = ReuseParams::default();
        assert!(!unchanged(&more, &now, &before, 0, 1, &p));
        assert!(unchanged(&more, &now, &before, 3, 1, &p));
    }

    #[test]
    fn a_body_that_moved_or_is_new_reassesses_its_neighbours() {
        let (m, ids) = pile();
        let before = states(&m, &ids);
        let mut moved = m.clone();
        moved.bodies[3].centre_of_mass[0] += 0.05;
        let now = states(&moved, &ids);
        let p = ReuseParams::default();
        assert!(!unchanged(&moved, &now, &before, 3, 2, &p));
        assert!(unchanged(&moved, &now, &before, 2, 2, &p));
        let renamed: Vec<u64> = vec![10, 11, 12, 21];
        let now = states(&m, &renamed);
        assert!(!unchanged(&m, &now, &before, 3, 2, &p));
        let off = ReuseParams {
            enabled: false,
            ..p
        };
        assert!(!unchanged(&m, &before, &before, 2, 2, &off));
    }
}
