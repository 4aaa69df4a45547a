//! The pile as the mechanics see it: perception's objects as bodies, their contact patches
//! as contact points, and every object's extraction ranked.

use std::time::{Duration, Instant};

use crate::mechanics::{
    self, Assessment, Body, Contact, Limits, MassIntervals, MechanicsError, MechanicsParams, Model,
    Other,
};
use crate::perception::Analysis;
use crate::perception::contacts::{ObjectContact, With};
use crate::perception::objects::Object;

/// The mechanics model of perceived `objects` and `contacts`: a body per object at its
/// column centre of mass with its expected mass, a contact point per patch point with
/// friction `mu`. Returns the model, the mass intervals and each body's label.
pub fn model_of(
    objects: &[Object],
    contacts: &[ObjectContact],
    mu: f64,
) -> (Model, MassIntervals, Vec<u32>) {
    let labels: Vec<u32> = objects.iter().map(|o| o.label).collect();
    let index = |l: u32| labels.iter().position(|&x| x == l);
    let bodies = objects
        .iter()
        .map(|o| Body {
            mass_kg: o.mass_kg[1],
            centre_of_mass: o.centre_of_mass,
        })
        .collect();
    let mut model = Model {
        bodies,
        contacts: Vec::new(),
    };
    for c in contacts {
        let Some(a) = index(c.object) else { continue };
        let b = match c.with {
            With::Ground => Other::Fixed,
            With::Object(m) => match index(m) {
                Some(j) => Other::Body(j),
                None => continue,
            },
        };
        for &point in &c.points {
            model.contacts.push(Contact {
                a,
                b,
                point,
                normal: c.normal,
                mu,
                max_normal_n: None,
            });
        }
    }
    let masses = MassIntervals {
        low: objects.iter().map(|o| o.mass_kg[0]).collect(),
        expected: objects.iter().map(|o| o.mass_kg[1]).collect(),
        high: objects.iter().map(|o| o.mass_kg[2]).collect(),
    };
    (model, masses, labels)
}

/// How much of an object the camera saw ([`Object::hidden`], [`Object::seen_m2`],
/// [`Object::grown`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// The share of its outline out of view.
    pub hidden: f64,
    /// The area of its top seen, m².
    pub area_m2: f64,
    /// How far it goes on under what hides it, as a share of its seen length.
    pub grown: f64,
}

impl Seen {
    /// Of each of `objects`, in order.
    pub fn of(objects: &[Object]) -> Vec<Seen> {
        objects
            .iter()
            .map(|o| Seen {
                hidden: o.hidden,
                area_m2: o.seen_m2,
                grown: o.grown,
            })
            .collect()
    }

    /// Whether too little was seen for `params` to trust its size and load
    /// ([`Assessment::partly_seen`]).
    pub fn partly(&self, params: &MechanicsParams) -> bool {
        self.hidden > params.max_hidden
            || self.area_m2 < params.min_seen_m2
            || self.grown > params.max_grown
    }
}

/// Every object's extraction.
#[derive(Debug)]
pub struct PileMechanics {
    /// Each body's label.
    pub labels: Vec<u32>,
    /// The model solved.
    pub model: Model,
    /// Per object (in `labels` order): its assessment, or why it has none.
    pub assessments: Vec<Result<Assessment, MechanicsError>>,
    /// Per object: whether its assessment was taken over rather than solved.
    pub reused: Vec<bool>,
    /// Assessed objects, best extraction first (indices into `labels`).
    pub ranking: Vec<usize>,
    /// The limits the feasibility and ranking are for.
    pub limits: Limits,
    /// Time spent.
    pub elapsed: Duration,
}

impl PileMechanics {
    /// The best extraction: the first ranked object if it is feasible.
    pub fn best(&self) -> Option<&Assessment> {
        let first = *self.ranking.first()?;
        self.assessments[first]
            .as_ref()
            .ok()
            .filter(|a| a.feasible(&self.limits))
    }
}

/// Assesses every object of `analysis` with `params`, for an end effector with `limits`,
/// with the efforts along `along` too.
pub fn assess(
    analysis: &Analysis,
    params: &MechanicsParams,
    limits: &Limits,
    along: &[[f64; 3]],
) -> PileMechanics {
    let started = Instant::now();
    let (model, masses, labels) = model_of(&analysis.objects, &analysis.contacts, params.friction);
    let seen = Seen::of(&analysis.objects);
    let mut out = assess_model(model, &masses, labels, &seen, params, limits, along);
    out.elapsed = started.elapsed();
    out
}

/// Assesses every body of `model` (labelled `labels`, with `masses`, seen as `seen` says;
/// a body it has nothing for counts as seen whole).
pub fn assess_model(
    model: Model,
    masses: &MassIntervals,
    labels: Vec<u32>,
    seen: &[Seen],
    params: &MechanicsParams,
    limits: &Limits,
    along: &[[f64; 3]],
) -> PileMechanics {
    assess_model_reusing(model, masses, labels, seen, params, limits, along, &|_| {
        None
    })
}

/// [`assess_model`], taking body `i`'s assessment from `reuse(i)` where it gives one (the
/// daemon's model keeps those of objects whose neighbourhood did not change,
/// [`crate::reuse`]).
#[allow(clippy::too_many_arguments)]
pub fn assess_model_reusing(
    model: Model,
    masses: &MassIntervals,
    labels: Vec<u32>,
    seen: &[Seen],
    params: &MechanicsParams,
    limits: &Limits,
    along: &[[f64; 3]],
    reuse: &dyn Fn(usize) -> Option<Assessment>,
) -> PileMechanics {
    let started = Instant::now();
    let taken: Vec<Option<Assessment>> = (0..labels.len()).map(reuse).collect();
    let reused: Vec<bool> = taken.iter().map(Option::is_some).collect();
    let todo: Vec<usize> = (0..labels.len()).filter(|&t| !reused[t]).collect();
    let mut solved = solve(&model, &todo, masses, along, params).into_iter();
    let assessments: Vec<Result<Assessment, MechanicsError>> = taken
        .into_iter()
        .map(|a| match a {
            Some(a) => Ok(a),
            None => solved.next().expect("a solve per object not taken over"),
        })
        .enumerate()
        .map(|(t, a)| {
            a.map(|mut a| {
                a.partly_seen = seen.get(t).is_some_and(|s| s.partly(params));
                let weight = masses.expected.get(t).map_or(0.0, |m| m * mechanics::G);
                a.marginal = a.newtons[1].is_some_and(|n| n < params.min_effort_share * weight);
                a
            })
        })
        .collect();
    let ranking = mechanics::rank(
        assessments
            .iter()
            .enumerate()
            .filter_map(|(i, a)| a.as_ref().ok().map(|a| (i, a))),
        limits,
    );
    PileMechanics {
        labels,
        model,
        assessments,
        reused,
        ranking,
        limits: *limits,
        elapsed: started.elapsed(),
    }
}

/// Assesses each body of `targets` (in that order) on [`MechanicsParams::threads`] threads,
/// each taking the next target when it is done with one (their solve times differ a lot).
/// The calling thread is one of them: it starts at once, and a helper that the scheduler is
/// slow to start (on this project's 2-core machines, one started up to 2 ms late) only
/// takes what is left when it does, so several threads never take longer than one by more
/// than a thread's start.
fn solve(
    model: &Model,
    targets: &[usize],
    masses: &MassIntervals,
    along: &[[f64; 3]],
    params: &MechanicsParams,
) -> Vec<Result<Assessment, MechanicsError>> {
    let threads = match params.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(targets.len());
    let one = |t: usize| mechanics::assess(model, t, masses, None, along, params);
    if threads <= 1 {
        return targets.iter().map(|&t| one(t)).collect();
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let work = || {
        let mut mine = Vec::new();
        loop {
            let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let Some(&t) = targets.get(k) else { break };
            mine.push((k, one(t)));
        }
        mine
    };
    let mut done: Vec<(usize, Result<Assessment, MechanicsError>)> = std::thread::scope(|scope| {
        let helpers: Vec<_> = (1..threads).map(|_| scope.spawn(work)).collect();
        let mut done = work();
        for h in helpers {
            done.extend(h.join().expect("an assessment thread"));
        }
        done
    });
    done.sort_by_key(|d| d.0);
    done.into_iter().map(|d| d.1).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box of `kg` whose centre of mass is at (x, 0, 0.1), on the ground at the corners of
    /// the rectangle x0..x1 × ±0.2.
    fn on_ground(a: usize, kg: f64, x: f64, [x0, x1]: [f64; 2]) -> (Body, Vec<Contact>) {
        let corner = |px: f64, py: f64| Contact {
            a,
            b: Other::Fixed,
            point: [px, py, 0.0],
            normal: [0.0, 0.0, 1.0],
            mu: 0.5,
            max_normal_n: None,
        };
        let body = Body {
            mass_kg: kg,
            centre_of_mass: [x, 0.0, 0.1],
        };
        let contacts = vec![
            corner(x0, -0.2),
            corner(x1, -0.2),
            corner(x1, 0.2),
            corner(x0, 0.2),
        ];
        (body, contacts)
    }

    #[test]
    fn an_object_going_on_under_what_hides_it_by_more_than_max_grown_is_only_partly_seen() {
        let params = MechanicsParams::default();
        let seen = |grown| Seen {
            hidden: 0.0,
            area_m2: 0.16,
            grown,
        };
        assert!(!seen(0.0).partly(&params));
        assert!(!seen(params.max_grown).partly(&params));
        assert!(seen(params.max_grown + 0.01).partly(&params));
        let off = MechanicsParams {
            max_grown: 10.0,
            ..params
        };
        assert!(!seen(2.0).partly(&off));
    }

    #[test]
    fn an_object_on_a_knife_edge_ranks_after_one_that_is_not() {
        // A 10 kg box standing square, and a 2 kg one whose centre of mass is 1 mm inside
        // the edge of its base: it tips at a push of some 0.2 N, 1 % of its weight.
        let (a, mut contacts) = on_ground(0, 10.0, 0.0, [-0.2, 0.2]);
        let (b, more) = on_ground(1, 2.0, 0.999, [0.6, 1.0]);
        contacts.extend(more);
        let model = Model {
            bodies: vec![a, b],
            contacts,
        };
        let masses = MassIntervals::exact(&model);
        let seen = [Seen {
            hidden: 0.0,
            area_m2: 0.16,
            grown: 0.0,
        }; 2];
        let params = MechanicsParams::default();
        let limits = params.limits;
        let assess = |params: &MechanicsParams| {
            let m = model.clone();
            assess_model(m, &masses, vec![1, 2], &seen, params, &limits, &[])
        };
        let pm = assess(&params);
        let least = |k: usize| pm.assessments[k].as_ref().unwrap().newtons[1].unwrap();
        assert!(least(1) < 0.05 * 2.0 * mechanics::G, "{} N", least(1));
        assert!(least(0) > 0.05 * 10.0 * mechanics::G, "{} N", least(0));
        let marginal = |pm: &PileMechanics, k: usize| pm.assessments[k].as_ref().unwrap().marginal;
        assert!(marginal(&pm, 1) && !marginal(&pm, 0));
        assert_eq!(pm.ranking, vec![0, 1]);
        // Both stay feasible; without the rule the cheaper one ranks first.
        let feasible =
            |pm: &PileMechanics, k: usize| pm.assessments[k].as_ref().unwrap().feasible(&pm.limits);
        assert!(feasible(&pm, 0) && feasible(&pm, 1));
        assert!(pm.best().is_some_and(|a| a.target == 0));
        let off = MechanicsParams {
            min_effort_share: 0.0,
            ..params
        };
        let pm = assess(&off);
        assert!(!marginal(&pm, 1));
        assert_eq!(pm.ranking, vec![1, 0]);
        // A share out of range is named.
        let bad = MechanicsParams {
            min_effort_share: 1.5,
            ..params
        };
        assert_eq!(bad.check().unwrap_err().0, "min_effort_share");
    }
}
