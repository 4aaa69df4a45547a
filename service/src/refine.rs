//! Refining the priors from measured extractions.
//!
//! The camera cannot see what debris is made of: every object's mass comes from one density
//! prior, and every contact has one friction coefficient (`[perception.objects]`,
//! `[mechanics]`). A reported extraction can say how wrong they were:
//!
//! * **Density**, from the wrench held at the wrist after the lift: its force is the
//!   object's weight, so the measured mass over the mass the *unscaled* prior gives its
//!   perceived volume observes the density scale.
//! * **Friction**, from the breakaway force (the peak the gripper applied as the object came
//!   free): the factor on the friction coefficient at which the model's effort along the
//!   breakaway's direction equals its magnitude (the effort grows with friction, so a
//!   bisection finds it), with the measured mass when there is one. It solves the target's
//!   neighbourhood 14 times (1.3 ms for a lone box, 84 ms in the middle of the bench's
//!   30-object wall), so the daemon runs it off its query thread.
//!
//! Each scale is the posterior of its observations in log space: a prior at 1 whose one-σ
//! factor is `prior_factor`, and observations whose one-σ factor is `observation_factor`
//! (perception's volume and the pile's geometry are themselves uncertain), so one odd
//! object moves the scale part of the way, and many agreeing ones all of it. Scales stay
//! within `range`. The models built after an extraction use the new scales.

use serde::Deserialize;

use crate::mechanics::{self, MechanicsError, Model};

/// `[model.refine]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineParams {
    /// Whether measurements change the priors (they are journaled either way).
    pub enabled: bool,
    /// The prior's one-σ factor: a scale of 2 (or ½) is one σ from 1.
    pub prior_factor: f64,
    /// One observation's one-σ factor.
    pub observation_factor: f64,
    /// The lowest and highest scale.
    pub range: [f64; 2],
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            enabled: true,
            prior_factor: 2.0,
            observation_factor: 1.5,
            range: [0.25, 4.0],
        }
    }
}

impl RefineParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        for (key, v) in [
            ("prior_factor", self.prior_factor),
            ("observation_factor", self.observation_factor),
        ] {
            if !(v.is_finite() && v > 1.0 && v <= 100.0) {
                return Err((
                    key.into(),
                    format!("must be more than 1 and at most 100, got {v}"),
                ));
            }
        }
        let [lo, hi] = self.range;
        if !(lo > 0.0 && lo <= 1.0 && (1.0..=100.0).contains(&hi)) {
            return Err((
                "range".into(),
                format!(
                    "must be [lo, hi] with 0 < lo <= 1 <= hi <= 100, got {:?}",
                    self.range
                ),
            ));
        }
        Ok(())
    }

    /// The scales the density and the friction observations so far give.
    pub fn scales(&self, observed: &[Vec<f64>; 2]) -> Scales {
        Scales {
            density: self.posterior(&observed[0]),
            friction: self.posterior(&observed[1]),
        }
    }

    /// The posterior scale of `observations` (each a scale, > 0).
    pub fn posterior(&self, observations: &[f64]) -> f64 {
        if !self.enabled {
            return 1.0;
        }
        // Gaussian in log space: prior N(0, σp²), observations N(log s, σo²).
        let (sp, so) = (self.prior_factor.ln(), self.observation_factor.ln());
        let weight = (sp / so).powi(2);
        let sum: f64 = observations.iter().map(|s| s.ln()).sum();
        let n = observations.len() as f64;
        let mean = weight * sum / (1.0 + weight * n);
        mean.exp().clamp(self.range[0], self.range[1])
    }
}

/// The scales the models are built with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scales {
    /// On the density prior.
    pub density: f64,
    /// On the friction coefficient.
    pub friction: f64,
}

impl Scales {
    /// The factors on the prior's [lowest, expected, highest] mass: the expected mass takes
    /// the density scale; the ends move only to widen the interval, never to narrow it, so
    /// that weighing hollow debris never makes a solid block look light to the feasibility
    /// test (which uses the highest mass).
    pub fn mass_factors(&self) -> [f64; 3] {
        let s = self.density;
        [s.min(1.0), s, s.max(1.0)]
    }
}

impl Default for Scales {
    fn default() -> Self {
        Self {
            density: 1.0,
            friction: 1.0,
        }
    }
}

/// A friction observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionFit {
    /// The factor on the model's friction coefficients.
    pub factor: f64,
    /// The breakaway lay outside what the factors allowed: `factor` is the nearer end.
    pub at_limit: bool,
    /// SOCPs solved.
    pub solves: usize,
}

/// Solves per friction fit: the bisection's steps, after the two ends.
const BISECTION_STEPS: usize = 12;

/// The factor on every friction coefficient of `model` (within `factors`) at which the
/// effort of pulling body `target` along the direction of `breakaway` equals its magnitude
/// (N), within `hops` contacts, capped at `cap_n`. `mass_kg` replaces the target's mass
/// when given. A model that cannot stand as perceived gives no observation.
pub fn fit_friction(
    model: &Model,
    target: usize,
    breakaway: [f64; 3],
    mass_kg: Option<f64>,
    hops: usize,
    cap_n: f64,
    factors: [f64; 2],
) -> Result<FrictionFit, MechanicsError> {
    let magnitude = breakaway.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(magnitude.is_finite() && magnitude > 0.0) {
        return Err(MechanicsError::Invalid(format!(
            "breakaway {breakaway:?} has no direction"
        )));
    }
    if target >= model.bodies.len() {
        return Err(MechanicsError::Invalid(format!(
            "target {target} of {} bodies",
            model.bodies.len()
        )));
    }
    let direction = breakaway.map(|v| v / magnitude);
    let (mut near, t, _) = model.neighbourhood(target, hops);
    if let Some(m) = mass_kg {
        near.bodies[t].mass_kg = m;
    }
    let mu: Vec<f64> = near.contacts.iter().map(|c| c.mu).collect();
    let mut solves = 0;
    // The effort at factor f; `None` when held beyond the cap.
    let mut effort = |f: f64| -> Result<Option<f64>, MechanicsError> {
        for (c, m) in near.contacts.iter_mut().zip(&mu) {
            c.mu = m * f;
        }
        solves += 1;
        let e = mechanics::effort(&near, t, direction, cap_n)?;
        if e.relaxed {
            return Err(MechanicsError::Invalid(
                "the pile around it cannot stand as perceived".into(),
            ));
        }
        Ok(e.newtons)
    };
    let above = |e: Option<f64>| e.is_none_or(|n| n >= magnitude);
    let [lo, hi] = factors;
    let lowest = effort(lo)?;
    if lowest.is_none() {
        // Held beyond the cap even with the least friction: no friction explains a pull
        // this way (a force pressing the object into what holds it; a sensor's reaction
        // force reported with its sign flipped).
        return Err(MechanicsError::Invalid(format!(
            "the pile holds the object along {direction:.2?} beyond {cap_n} N whatever the \
             friction: is the breakaway's sign right (the force the gripper applied to it)?"
        )));
    }
    if above(lowest) {
        return Ok(FrictionFit {
            factor: lo,
            at_limit: true,
            solves,
        });
    }
    if !above(effort(hi)?) {
        return Ok(FrictionFit {
            factor: hi,
            at_limit: true,
            solves,
        });
    }
    // The effort grows with friction (every cone widens): bisect in log space.
    let (mut a, mut b) = (lo.ln(), hi.ln());
    for _ in 0..BISECTION_STEPS {
        let m = 0.5 * (a + b);
        if above(effort(m.exp())?) {
            b = m;
        } else {
            a = m;
        }
    }
    Ok(FrictionFit {
        factor: (0.5 * (a + b)).exp(),
        at_limit: false,
        solves,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mechanics::{Body, Contact, G, Other};

    /// A 10 kg box on the ground, four corner contacts at friction `mu`.
    fn box_on_ground(mu: f64) -> Model {
        let contacts = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .map(|(sx, sy)| Contact {
                a: 0,
                b: Other::Fixed,
                point: [0.1 * sx, 0.1 * sy, 0.0],
                normal: [0.0, 0.0, 1.0],
                mu,
                max_normal_n: None,
            })
            .collect();
        Model {
            bodies: vec![Body {
                mass_kg: 10.0,
                centre_of_mass: [0.0, 0.0, 0.1],
            }],
            contacts,
        }
    }

    #[test]
    fn the_posterior_moves_part_of_the_way_and_then_all_of_it() {
        let p = RefineParams::default();
        assert_eq!(p.posterior(&[]), 1.0);
        // One observation of 2 with σp = ln 2, σo = ln 1.5: the weight is
        // (ln 2 / ln 1.5)² ≈ 2.92, so log s = 2.92 ln 2 / 3.92.
        let w = (2f64.ln() / 1.5f64.ln()).powi(2);
        let one = p.posterior(&[2.0]);
        assert!(
            (one.ln() - w * 2f64.ln() / (1.0 + w)).abs() < 1e-12,
            "{one}"
        );
        assert!(1.0 < one && one < 2.0);
        // Many agreeing observations: nearly all the way.
        let many = p.posterior(&[2.0; 50]);
        assert!((many - 2.0).abs() < 0.02, "{many}");
        // Within the range, and 1 when disabled.
        assert_eq!(p.posterior(&[100.0; 50]), 4.0);
        let off = RefineParams {
            enabled: false,
            ..p
        };
        assert_eq!(off.posterior(&[2.0; 50]), 1.0);
        assert!(
            RefineParams {
                range: [2.0, 4.0],
                ..p
            }
            .check()
            .is_err()
        );
        assert!(
            RefineParams {
                prior_factor: 1.0,
                ..p
            }
            .check()
            .is_err()
        );
    }

    #[test]
    fn the_mass_interval_only_widens() {
        let lighter = Scales {
            density: 0.5,
            friction: 1.0,
        };
        assert_eq!(lighter.mass_factors(), [0.5, 0.5, 1.0]);
        let heavier = Scales {
            density: 2.0,
            ..lighter
        };
        assert_eq!(heavier.mass_factors(), [1.0, 2.0, 2.0]);
    }

    #[test]
    fn a_box_pulled_sideways_gives_back_the_friction_it_broke_away_at() {
        // Modelled at μ = 0.5; it came free at μ = 0.3's force, μ m g = 29.43 N sideways.
        let model = box_on_ground(0.5);
        let fit = fit_friction(
            &model,
            0,
            [0.3 * 10.0 * G, 0.0, 0.0],
            None,
            2,
            1000.0,
            [0.25, 4.0],
        )
        .unwrap();
        assert!(!fit.at_limit);
        assert!((fit.factor - 0.6).abs() < 0.6 * 1e-3, "{fit:?}");
        // With a measured mass of 15 kg the same force means μ = 0.2.
        let fit = fit_friction(
            &model,
            0,
            [0.3 * 10.0 * G, 0.0, 0.0],
            Some(15.0),
            2,
            1000.0,
            [0.25, 4.0],
        )
        .unwrap();
        assert!((fit.factor - 0.4).abs() < 0.4 * 1e-3, "{fit:?}");
        // A force beyond what any allowed friction resists: the top of the range, said so.
        let fit = fit_friction(&model, 0, [500.0, 0.0, 0.0], None, 2, 1000.0, [0.25, 4.0]).unwrap();
        assert!(fit.at_limit && fit.factor == 4.0, "{fit:?}");
        // Straight up, friction does nothing: a lift at half the weight is below every
        // factor's effort (m g), so the fit is the bottom of the range, said so.
        let fit = fit_friction(&model, 0, [0.0, 0.0, 50.0], None, 2, 1000.0, [0.25, 4.0]).unwrap();
        assert!(fit.at_limit && fit.factor == 0.25, "{fit:?}");
        // Pressed into the ground (a reaction force with its sign flipped): refused, named.
        let e = fit_friction(&model, 0, [0.0, 0.0, -50.0], None, 2, 1000.0, [0.25, 4.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("sign"), "{e}");
        assert!(fit_friction(&model, 0, [0.0; 3], None, 2, 1000.0, [0.25, 4.0]).is_err());
    }
}
