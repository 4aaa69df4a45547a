//! What the controller asks: per object, the least effort over all directions with its
//! interval from the mass interval, the wrist torque, the effort along given directions
//! and whether the end effector can do it; over the pile, the candidates ranked.

use nalgebra::Vector3;
use serde::Deserialize;

use super::manifold::{self, Manifold, Sample, SearchParams};
use super::{MechanicsError, Model, Problem, Rows, paper};

/// Which model of MECHANICS.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// Every body of the pile in equilibrium, contact patches, force and torque rows.
    #[default]
    Pile,
    /// The seed paper's: the target alone, normals between centres, force only.
    Paper,
}

impl ModelKind {
    /// Its name in the config, the CLI and the JSON.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Pile => "pile",
            ModelKind::Paper => "paper",
        }
    }
}

/// Which solver answers the per-direction problems (`[mechanics] solver`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Solver {
    /// The interior-point method specialised to these problems where it applies (a
    /// neighbourhood of at most 24 bodies, every contact with friction, standing or relaxed),
    /// clarabel elsewhere and wherever it does not converge. The efforts agree with
    /// clarabel's to 3e-5 (relaxed, to 1e-4 or a millinewton).
    Structured,
    /// clarabel for every problem.
    Clarabel,
}

impl Solver {
    /// Its name in the config and the CLI.
    pub fn name(self) -> &'static str {
        match self {
            Solver::Structured => "structured",
            Solver::Clarabel => "clarabel",
        }
    }
}

impl std::str::FromStr for Solver {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        named(
            s,
            [Solver::Structured, Solver::Clarabel],
            Solver::name,
            "solver",
        )
    }
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        named(
            s,
            [ModelKind::Pile, ModelKind::Paper],
            ModelKind::name,
            "model",
        )
    }
}

/// The one of `all` whose `name` is `s`, or an error naming the choices.
pub(crate) fn named<T: Copy, const N: usize>(
    s: &str,
    all: [T; N],
    name: fn(T) -> &'static str,
    what: &str,
) -> Result<T, String> {
    all.into_iter().find(|&t| name(t) == s).ok_or_else(|| {
        let names: Vec<&str> = all.into_iter().map(name).collect();
        format!("unknown {what} {s:?} ({})", names.join(" or "))
    })
}

/// The end effector's limits.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// The most force it can pull with, N.
    pub max_force_n: f64,
    /// The most torque its wrist can carry, N·m.
    pub max_torque_nm: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_force_n: 200.0,
            max_torque_nm: 20.0,
        }
    }
}

/// Mechanics parameters (`[mechanics]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MechanicsParams {
    /// The model.
    pub model: ModelKind,
    /// Efforts are searched up to this force, N; beyond it an object counts as held. Must
    /// be at least the end effector's force limit.
    pub cap_n: f64,
    /// The end effector's limits (a query may give its own).
    pub limits: Limits,
    /// Sampling and refinement of the minimum.
    pub search: SearchParams,
    /// The `pile` model keeps the equilibrium of the bodies within this many contacts of
    /// the target and replaces the rest by what they do to them.
    pub hops: usize,
    /// The friction coefficient of every perceived contact (the camera cannot see it).
    pub friction: f64,
    /// An object with more than this share of its outline out of view (under nearer
    /// objects or off the image) is only partly seen: its size and what rests on it are
    /// unknown, so it is never feasible, and it ranks after every object seen whole.
    pub max_hidden: f64,
    /// So is one whose top is seen over less than this area, m²: a sliver of something
    /// larger, or too little to grasp.
    pub min_seen_m2: f64,
    /// So is one whose ends go on under nearer objects by more than this share of its seen
    /// length (a board under a block, seen only where it sticks out): what rests on it
    /// there is unseen.
    pub max_grown: f64,
    /// Threads a pile's objects are assessed on (0: one per core). Each object's solve is
    /// independent; the answers do not depend on it.
    pub threads: usize,
    /// The solver.
    pub solver: Solver,
    /// A neighbour of the target that cannot stand as perceived (perception missed what
    /// holds it) is held in place, and the target assessed against it, instead of relaxing
    /// the whole neighbourhood; the assessment names it ([`Assessment::held`]).
    pub hold_unbalanced: bool,
    /// An object whose least expected effort is below this share of its own weight stands,
    /// as perceived, on a knife edge (a stack whose weight falls on the edge of its support,
    /// a tall slab on a base perception saw too thin): it ranks after every object that does
    /// not ([`Assessment::marginal`]). Hold tests of 60 simulated piles found one true
    /// object in twenty below 10 % of its weight (the default), one in fifty below 5 %.
    pub min_effort_share: f64,
}

impl Default for MechanicsParams {
    fn default() -> Self {
        Self {
            model: ModelKind::Pile,
            cap_n: 1000.0,
            limits: Limits::default(),
            search: SearchParams::default(),
            hops: 2,
            friction: 0.5,
            max_hidden: 0.35,
            min_seen_m2: 0.015,
            max_grown: 0.5,
            threads: 0,
            solver: Solver::Structured,
            hold_unbalanced: true,
            min_effort_share: 0.1,
        }
    }
}

impl MechanicsParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        let l = &self.limits;
        if !(l.max_force_n.is_finite() && l.max_force_n > 0.0) {
            return Err((
                "limits.max_force_n".into(),
                format!("must be a positive force, got {}", l.max_force_n),
            ));
        }
        if !(l.max_torque_nm.is_finite() && l.max_torque_nm > 0.0) {
            return Err((
                "limits.max_torque_nm".into(),
                format!("must be a positive torque, got {}", l.max_torque_nm),
            ));
        }
        if !(self.cap_n.is_finite() && self.cap_n >= l.max_force_n) {
            return Err((
                "cap_n".into(),
                format!(
                    "must be at least limits.max_force_n ({}), got {}",
                    l.max_force_n, self.cap_n
                ),
            ));
        }
        if !(self.friction.is_finite() && (0.0..=2.0).contains(&self.friction)) {
            return Err((
                "friction".into(),
                format!("must be between 0 and 2, got {}", self.friction),
            ));
        }
        // `key`'s value `v` is `what` between `lo` and `hi` (in `unit`).
        let within = |key: &str, v: f64, what: &str, [lo, hi]: [f64; 2], unit: &str| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((
                    key.to_string(),
                    format!("must be {what} between {lo} and {hi}{unit}, got {v}"),
                ))
            }
        };
        within("max_hidden", self.max_hidden, "a share", [0.0, 1.0], "")?;
        within(
            "min_effort_share",
            self.min_effort_share,
            "a share",
            [0.0, 1.0],
            "",
        )?;
        within(
            "min_seen_m2",
            self.min_seen_m2,
            "an area",
            [0.0, 1.0],
            " m²",
        )?;
        within(
            "max_grown",
            self.max_grown,
            "a share of the seen length",
            [0.0, 10.0],
            "",
        )?;
        if self.threads > 256 {
            return Err((
                "threads".into(),
                format!(
                    "must be at most 256 (0: one per core), got {}",
                    self.threads
                ),
            ));
        }
        if self.hops > 64 {
            return Err((
                "hops".into(),
                format!("must be at most 64, got {}", self.hops),
            ));
        }
        self.search
            .check()
            .map_err(|(key, reason)| (format!("search.{key}"), reason))
    }
}

/// Every body's mass three ways, kg, in model order.
#[derive(Debug, Clone, PartialEq)]
pub struct MassIntervals {
    /// Lowest.
    pub low: Vec<f64>,
    /// Expected (the model's own masses).
    pub expected: Vec<f64>,
    /// Highest.
    pub high: Vec<f64>,
}

impl MassIntervals {
    /// Exact masses: the model's own, three times.
    pub fn exact(model: &Model) -> Self {
        let m: Vec<f64> = model.bodies.iter().map(|b| b.mass_kg).collect();
        Self {
            low: m.clone(),
            expected: m.clone(),
            high: m,
        }
    }
}

/// One object's extraction.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    /// The body.
    pub target: usize,
    /// The model used.
    pub model: ModelKind,
    /// The manifold at the expected masses, with its minimum.
    pub manifold: Manifold,
    /// The least effort at the low, expected and high masses, N (`None`: held beyond the
    /// cap every way).
    pub newtons: [Option<f64>; 3],
    /// Where the least effort at the expected masses points.
    pub direction: [f64; 3],
    /// The wrist torque at the high-mass effort, λ·‖(r − c) × d‖, N·m (0 at the centre of
    /// mass).
    pub torque_nm: f64,
    /// The effort along the asked directions, at the expected masses.
    pub along: Vec<Sample>,
    /// The pile could not stand as modelled and was relaxed: the figures are estimates.
    pub relaxed: bool,
    /// Then, the body that needed the most slack.
    pub unbalanced: Option<usize>,
    /// Neighbours that could not stand as perceived and were held in place instead
    /// ([`MechanicsParams::hold_unbalanced`]), in the order they were found.
    pub held: Vec<usize>,
    /// Too little of the object is in view to trust its size and what rests on it
    /// ([`MechanicsParams::max_hidden`], [`MechanicsParams::min_seen_m2`],
    /// [`MechanicsParams::max_grown`]); set by whoever
    /// knows what was seen ([`crate::pile`]), false otherwise.
    pub partly_seen: bool,
    /// Its least expected effort is below [`MechanicsParams::min_effort_share`] of its own
    /// weight: as perceived it stands on a knife edge, which says more about what perception
    /// got wrong than about the pile. Set by whoever knows its mass ([`crate::pile`]).
    pub marginal: bool,
}

impl Assessment {
    /// Whether an end effector with `limits` can pull it out along its direction: the
    /// high-mass effort and its torque within the limits (an unstable model, or an object
    /// only partly seen, never is).
    pub fn feasible(&self, limits: &Limits) -> bool {
        match self.newtons[2] {
            Some(high) => {
                !self.relaxed
                    && !self.partly_seen
                    && high <= limits.max_force_n
                    && self.torque_nm <= limits.max_torque_nm
            }
            None => false,
        }
    }
}

fn problem(
    model: &Model,
    target: usize,
    params: &MechanicsParams,
    masses: &[f64],
    at: Option<[f64; 3]>,
) -> Result<Problem, MechanicsError> {
    let mut m = model.clone();
    for (b, &mass) in m.bodies.iter_mut().zip(masses) {
        b.mass_kg = mass;
    }
    let cap_n = params.cap_n;
    let mut p = match params.model {
        ModelKind::Pile => Problem::new(&m, target, Rows::ForceTorque, at, cap_n),
        ModelKind::Paper => Problem::new(&paper::model(&m, target)?, 0, Rows::Force, None, cap_n),
    }?;
    if params.solver == Solver::Clarabel {
        p.clarabel_only();
    }
    Ok(p)
}

/// Body `target`'s problem as [`assess`] solves it. The pile model keeps the target's
/// neighbourhood ([`Model::neighbourhood`]); a neighbour there that cannot stand as
/// perceived is held by something perception missed, so with
/// [`MechanicsParams::hold_unbalanced`] it is held in place ([`Model::holding`]), one at a
/// time while the target itself stands, instead of relaxing the whole neighbourhood.
#[derive(Debug)]
pub struct Local {
    /// The problem, at the expected masses.
    pub problem: Problem,
    /// The bodies kept, in their new order (the whole model for the paper model).
    pub model: Model,
    /// The target's index in `model`.
    pub target: usize,
    /// Each of `model`'s bodies' index in the whole model.
    pub kept: Vec<usize>,
    /// The neighbours held in place, as indices in the whole model, in the order found.
    pub held: Vec<usize>,
}

impl Local {
    /// Builds it, with every body's `expected` mass (whole-model order).
    pub fn new(
        whole: &Model,
        target: usize,
        expected: &[f64],
        at: Option<[f64; 3]>,
        params: &MechanicsParams,
    ) -> Result<Self, MechanicsError> {
        let (mut model, mut target, mut kept) = match params.model {
            ModelKind::Pile => whole.neighbourhood(target, params.hops),
            ModelKind::Paper => (whole.clone(), target, (0..whole.bodies.len()).collect()),
        };
        let mut held = Vec::new();
        loop {
            let masses: Vec<f64> = kept.iter().map(|&i| expected[i]).collect();
            let problem = problem(&model, target, params, &masses, at)?;
            match problem.unbalanced_at_rest() {
                Some(u)
                    if params.hold_unbalanced && params.model == ModelKind::Pile && u != target =>
                {
                    held.push(kept.remove(u));
                    model = model.holding(u);
                    if u < target {
                        target -= 1;
                    }
                }
                _ => {
                    return Ok(Self {
                        problem,
                        model,
                        target,
                        kept,
                        held,
                    });
                }
            }
        }
    }

    /// The whole model's index of the problem's body `i` (the paper model's problem has the
    /// target alone).
    pub fn body(&self, i: usize) -> usize {
        if self.problem.bodies() == self.kept.len() {
            self.kept[i]
        } else {
            self.kept[self.target]
        }
    }
}

/// Assesses body `target` of `model`, pulled at `at` (its centre of mass when `None`;
/// the paper model always pulls there), with `masses`, along `along` as well as at its
/// minimum.
pub fn assess(
    model: &Model,
    target: usize,
    masses: &MassIntervals,
    at: Option<[f64; 3]>,
    along: &[[f64; 3]],
    params: &MechanicsParams,
) -> Result<Assessment, MechanicsError> {
    let nb = model.bodies.len();
    if [&masses.low, &masses.expected, &masses.high]
        .iter()
        .any(|m| m.len() != nb)
    {
        return Err(MechanicsError::Invalid(format!(
            "mass intervals for {} bodies, the model has {nb}",
            masses.expected.len()
        )));
    }
    let at = if params.model == ModelKind::Paper {
        None
    } else {
        at
    };
    let whole = target;
    let Local {
        problem: mut expected,
        model: local,
        target,
        kept,
        held,
    } = Local::new(model, target, &masses.expected, at, params)?;
    let pick = |m: &[f64]| -> Vec<f64> { kept.iter().map(|&i| m[i]).collect() };
    let masses = MassIntervals {
        low: pick(&masses.low),
        expected: pick(&masses.expected),
        high: pick(&masses.high),
    };
    let model = &local;
    let manifold = manifold::search(&mut expected, &params.search)?;
    let direction = manifold.minimum.direction;
    let mut along_samples = Vec::with_capacity(along.len());
    for &d in along {
        along_samples.push(Sample {
            direction: d,
            newtons: expected.along(d)?.effort.newtons,
        });
    }
    // The low and high masses: refined again from the expected minimum (their least
    // direction may move a little when the bodies' masses change unevenly).
    let mut at_mass = |m: &[f64]| -> Result<Option<f64>, MechanicsError> {
        let mut p = match params.model {
            ModelKind::Pile => {
                expected.set_masses(m)?;
                None
            }
            ModelKind::Paper => Some(problem(model, target, params, m, None)?),
        };
        let p = p.as_mut().unwrap_or(&mut expected);
        let hit = p.along(direction)?;
        Ok(manifold::refine(p, direction, hit, params.search.steps)?
            .0
            .newtons)
    };
    // When the interval scales every body's mass by one factor (one density prior for the
    // whole pile), so does the least effort: equilibrium, friction cones and the pull are
    // homogeneous in the forces. Only a minimum beyond the cap has to be solved again.
    let mut scaled = |m: &[f64]| -> Result<Option<f64>, MechanicsError> {
        match (common_factor(m, &masses.expected), manifold.minimum.newtons) {
            (Some(k), Some(n)) => Ok(Some(n * k).filter(|&f| f <= params.cap_n)),
            (Some(k), None) if k >= 1.0 => Ok(None),
            _ => at_mass(m),
        }
    };
    let low = scaled(&masses.low)?;
    let high = scaled(&masses.high)?;
    let arm = expected.arm();
    let lever = Vector3::from(arm).cross(&Vector3::from(direction)).norm();
    let effort = manifold.effort;
    Ok(Assessment {
        target: whole,
        model: params.model,
        newtons: [low, manifold.minimum.newtons, high],
        direction,
        torque_nm: high.unwrap_or(params.cap_n) * lever,
        along: along_samples,
        relaxed: effort.relaxed,
        unbalanced: effort.unbalanced.map(|i| kept[i]),
        held,
        partly_seen: false,
        marginal: false,
        manifold,
    })
}

/// The factor `k` with `m[i] = k · expected[i]` for every body (to 1e-9), if there is one.
fn common_factor(m: &[f64], expected: &[f64]) -> Option<f64> {
    let (&m0, &e0) = m.first().zip(expected.first())?;
    if e0 <= 0.0 {
        return None;
    }
    let k = m0 / e0;
    m.iter()
        .zip(expected)
        .all(|(&mi, &ei)| (mi - k * ei).abs() <= 1e-9 * mi.abs().max(ei.abs()).max(1e-12))
        .then_some(k)
}

/// The `candidates` (each with its index) ranked for extraction, as their indices: feasible
/// ones first, then those not relaxed, then those with no neighbour held
/// ([`Assessment::held`]), then those not on a knife edge ([`Assessment::marginal`]), then
/// those seen whole, each by least expected effort; objects held beyond the cap last. Equal
/// ones keep their order.
pub fn rank<'a>(
    candidates: impl IntoIterator<Item = (usize, &'a Assessment)>,
    limits: &Limits,
) -> Vec<usize> {
    // Doubts first (false before true), then the least expected effort.
    let mut keyed: Vec<(usize, [bool; 5], f64)> = candidates
        .into_iter()
        .map(|(i, a)| {
            let doubts = [
                !a.feasible(limits),
                a.relaxed,
                !a.held.is_empty(),
                a.marginal,
                a.partly_seen,
            ];
            (i, doubts, a.newtons[1].unwrap_or(f64::INFINITY))
        })
        .collect();
    keyed.sort_by(|a, b| a.1.cmp(&b.1).then(a.2.total_cmp(&b.2)));
    keyed.into_iter().map(|(i, ..)| i).collect()
}
