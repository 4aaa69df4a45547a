//! The seed paper's model, kept faithfully: the target alone, force only, one contact per
//! neighbour with its normal along the line between the centres of mass, loads bounded by
//! the weight they carry, supports unbounded.
//!
//! The contact graph is directed by height: a neighbour whose centre of mass is above the
//! target's loads it, one below supports it, and the ground supports whatever touches it.
//! The weight a body carries is its own plus, shared equally among each loaded body's
//! supports, the weight of every body resting on it, propagated from the top down.
//!
//! Being force-only, the manifold's support function has a closed form ([`support`]), which
//! cross-checks the solver.

use nalgebra::Vector3;

use super::{Contact, G, MechanicsError, Model, Other};

/// The weight each body of `model` carries, N: its own, plus its share of what rests on it.
pub fn carried_weights(model: &Model) -> Vec<f64> {
    let nb = model.bodies.len();
    let z = |i: usize| model.bodies[i].centre_of_mass[2];
    // Supports of each body: the neighbours below it and the ground (counted once).
    let mut supports: Vec<Vec<usize>> = vec![Vec::new(); nb];
    let mut on_ground = vec![false; nb];
    for c in &model.contacts {
        match c.b {
            Other::Fixed => on_ground[c.a] = true,
            Other::Body(j) => {
                let (upper, lower) = if z(c.a) > z(j) { (c.a, j) } else { (j, c.a) };
                if !supports[upper].contains(&lower) {
                    supports[upper].push(lower);
                }
            }
        }
    }
    let mut carried: Vec<f64> = model.bodies.iter().map(|b| b.mass_kg * G).collect();
    let mut order: Vec<usize> = (0..nb).collect();
    order.sort_by(|&a, &b| z(b).total_cmp(&z(a)));
    for &i in &order {
        let share = supports[i].len() + usize::from(on_ground[i]);
        if share == 0 {
            continue;
        }
        let passed = carried[i] / share as f64;
        for &j in &supports[i] {
            carried[j] += passed;
        }
    }
    carried
}

/// The paper's model of `target` in `model`: one body, and per neighbour one fixed
/// contact at the mean of their contact points, its normal from the neighbour's centre of
/// mass to the target's, bounded by the neighbour's carried weight when it is above (a
/// load), unbounded below (a support). Ground contacts keep their normal and are supports.
pub fn model(model: &Model, target: usize) -> Result<Model, MechanicsError> {
    super::socp::check(model, target, 1.0)?;
    let carried = carried_weights(model);
    let c_t = Vector3::from(model.bodies[target].centre_of_mass);
    // Group the target's contacts by what they touch.
    let mut groups: Vec<(Other, Vec<&Contact>)> = Vec::new();
    for c in &model.contacts {
        let other = if c.a == target {
            c.b
        } else if c.b == Other::Body(target) {
            Other::Body(c.a)
        } else {
            continue;
        };
        match groups.iter_mut().find(|(o, _)| *o == other) {
            Some((_, list)) => list.push(c),
            None => groups.push((other, vec![c])),
        }
    }
    let mut contacts = Vec::new();
    for (other, list) in groups {
        let n = list.len() as f64;
        let point = list
            .iter()
            .fold(Vector3::zeros(), |s, c| s + Vector3::from(c.point))
            / n;
        let mu = list.iter().map(|c| c.mu).sum::<f64>() / n;
        let (normal, bound) = match other {
            Other::Fixed => {
                // The ground (or a fixed body): its mean normal into the target.
                let sum = list.iter().fold(Vector3::zeros(), |s, c| {
                    let n = Vector3::from(c.normal);
                    s + if c.a == target { n } else { -n }
                });
                (sum.normalize(), None)
            }
            Other::Body(j) => {
                let c_j = Vector3::from(model.bodies[j].centre_of_mass);
                let line = c_t - c_j;
                if line.norm() < 1e-9 {
                    return Err(MechanicsError::Invalid(format!(
                        "bodies {target} and {j} share a centre of mass"
                    )));
                }
                let load = c_j.z > c_t.z;
                (line.normalize(), load.then_some(carried[j]))
            }
        };
        if !normal.iter().all(|v| v.is_finite()) {
            return Err(MechanicsError::Invalid(format!(
                "the ground normals of body {target} cancel"
            )));
        }
        contacts.push(Contact {
            a: 0,
            b: Other::Fixed,
            point: point.into(),
            normal: normal.into(),
            mu,
            max_normal_n: bound,
        });
    }
    Ok(Model {
        bodies: vec![model.bodies[target]],
        contacts,
    })
}

/// The support function of a one-body force-only model's manifold (the set of pulls at the
/// centre of mass it resists): h(u) = max over that set of u·w
/// = m g u_z + Σ_k N̄_k·max(0, v·n_k + μ‖v − (v·n_k)n_k‖) with v = −u, where an unbounded
/// contact adds 0 or +∞ (+∞ beyond a reach of 1e-6‖u‖, so that a normal computed to
/// solver precision on a support's edge counts as on it). The effort along d is min over
/// u·d > 0 of h(u) / (u·d), and the least effort over all directions is min over unit u
/// of h(u).
pub fn support(model: &Model, u: [f64; 3]) -> f64 {
    let u = Vector3::from(u);
    let v = -u;
    let body = &model.bodies[0];
    let mut h = body.mass_kg * G * u.z;
    for c in &model.contacts {
        let n = Vector3::from(c.normal);
        let along = v.dot(&n);
        let reach = along + c.mu * (v - along * n).norm();
        match c.max_normal_n {
            Some(bound) => h += bound * reach.max(0.0),
            None if reach > 1e-6 * u.norm() => return f64::INFINITY,
            None => {}
        }
    }
    h
}
