//! An experiment, not the product: how far the `pile` model's tail against the hold tests
//! comes from friction without dilatancy. The model takes the largest pull any Coulomb
//! equilibrium resists (the associated, upper-bound answer of limit analysis); the engine's
//! friction slides without opening, and a pile of frictional blocks gives way below that
//! bound (Drucker 1954). Gilbert, Casapulla and Ahmed (2006) approach the non-associated
//! limit by fixing each contact's shear capacity at μ times its normal force from the
//! previous solve, which then cannot grow with the normal force, and iterating; here with
//! the normal forces relaxed by `ALPHA` between solves, clarabel for every solve, and the
//! neighbourhood of `[mechanics] hops` as the product builds it.
//!
//!     cargo run --release -p stiction-tests --bin stiction-eval -- mechanics --piles 40 --truth-cache DIR
//!     cargo run --release -p stiction-tests --example nonassociative -- DIR [PILES [ITERATIONS [ALPHA [HOPS]]]]
//!
//! (defaults 20 piles, 10 iterations, 0.5, 2 hops; the first command writes the truth the
//! second reads). It prints the relative error against the hold tests of the model as it
//! is and of the iterated one, by the object's situation; "unconverged" counts the
//! comparisons whose last iteration still moved the effort by more than 1 %, and they are
//! kept apart (their error is large either way).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use nalgebra::Vector3;
use stiction_service::mechanics::Model;
use stiction_service::mechanics::socp::{Rows, equilibrium_rows};
use stiction_sim::truth::Truth;
use stiction_tests::mechanics_eval::{model_of, situation};

/// The largest pull on `target` along `d` (at its centre of mass, force and torque rows
/// for every body) with each contact's friction in its Coulomb cone (`capacity` `None`) or
/// within a fixed shear capacity, N. Returns it and every contact's normal force.
fn solve(
    model: &Model,
    target: usize,
    d: Vector3<f64>,
    capacity: Option<&[f64]>,
    cap_n: f64,
) -> Option<(f64, Vec<f64>)> {
    let nc = model.contacts.len();
    let (entries, mut b) = equilibrium_rows(model, Rows::ForceTorque);
    let (mut ri, mut ci, mut vals): (Vec<usize>, Vec<usize>, Vec<f64>) = (
        entries.iter().map(|e| e.0).collect(),
        entries.iter().map(|e| e.1).collect(),
        entries.iter().map(|e| e.2).collect(),
    );
    for row in 0..3 {
        ri.push(6 * target + row);
        ci.push(0);
        vals.push(d[row]);
    }
    let equilibrium = b.len();
    // 0 ≤ λ ≤ cap, the bounded normals, and (with fixed capacities) every normal ≥ 0.
    ri.extend([equilibrium, equilibrium + 1]);
    ci.extend([0, 0]);
    vals.extend([-1.0, 1.0]);
    b.extend([0.0, cap_n]);
    for (k, c) in model.contacts.iter().enumerate() {
        if let Some(bound) = c.max_normal_n {
            ri.push(b.len());
            ci.push(1 + 3 * k);
            vals.push(1.0);
            b.push(bound);
        }
        if capacity.is_some() {
            ri.push(b.len());
            ci.push(1 + 3 * k);
            vals.push(-1.0);
            b.push(0.0);
        }
    }
    let mut cones: Vec<SupportedConeT<f64>> = vec![
        ZeroConeT(equilibrium),
        NonnegativeConeT(b.len() - equilibrium),
    ];
    for (k, c) in model.contacts.iter().enumerate() {
        let r = b.len();
        match capacity {
            // (μ a, β1, β2) in the cone.
            None => {
                ri.extend([r, r + 1, r + 2]);
                ci.extend([1 + 3 * k, 2 + 3 * k, 3 + 3 * k]);
                vals.extend([-c.mu, -1.0, -1.0]);
                b.extend([0.0; 3]);
            }
            // (capacity, β1, β2) in the cone.
            Some(capacity) => {
                ri.extend([r + 1, r + 2]);
                ci.extend([2 + 3 * k, 3 + 3 * k]);
                vals.extend([-1.0, -1.0]);
                b.extend([capacity[k], 0.0, 0.0]);
            }
        }
        cones.push(SecondOrderConeT(3));
    }
    let nx = 1 + 3 * nc;
    let a = CscMatrix::new_from_triplets(b.len(), nx, ri, ci, vals);
    let p = CscMatrix::zeros((nx, nx));
    let mut q = vec![0.0; nx];
    q[0] = -1.0;
    let settings = DefaultSettings {
        verbose: false,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings).ok()?;
    solver.solve();
    if !matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    ) {
        return None;
    }
    let x = &solver.solution.x;
    Some((x[0], (0..nc).map(|k| x[1 + 3 * k].max(0.0)).collect()))
}

/// |error| median and p90, and the signed p10 / p50 / p90, %.
fn summary(errors: &[f64]) -> String {
    if errors.is_empty() {
        return "none".into();
    }
    let quantile = |mut v: Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize] * 100.0
    };
    let abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    format!(
        "{:>5} | {:>6.1} {:>6.1} | {:>+6.1} {:>+6.1} {:>+6.1}",
        errors.len(),
        quantile(abs.clone(), 0.5),
        quantile(abs, 0.9),
        quantile(errors.to_vec(), 0.1),
        quantile(errors.to_vec(), 0.5),
        quantile(errors.to_vec(), 0.9)
    )
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first() else {
        eprintln!("usage: nonassociative TRUTH_DIR [PILES [ITERATIONS [ALPHA [HOPS]]]]");
        std::process::exit(2);
    };
    let arg = |i: usize, default: f64| -> f64 {
        args.get(i)
            .map(|s| {
                s.parse()
                    .unwrap_or_else(|_| panic!("argument {i}: a number, got {s}"))
            })
            .unwrap_or(default)
    };
    let (piles, iterations, alpha, hops) = (
        arg(1, 20.0) as u64,
        arg(2, 10.0) as usize,
        arg(3, 0.5),
        arg(4, 2.0) as usize,
    );
    // Per situation (and "unconverged"): the errors as modelled and iterated.
    let mut errors: std::collections::BTreeMap<String, [Vec<f64>; 2]> = Default::default();
    let mut all: [Vec<f64>; 2] = Default::default();
    for seed in 1..=piles {
        let path = format!("{dir}/seed-{seed}-objects-10-cap-500.json");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!("{path}: {e} (write it with stiction-eval mechanics --truth-cache {dir})")
        });
        let truth: Truth = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"));
        let whole = model_of(&truth);
        for hold in &truth.breakaway {
            let Some(t) = hold.newtons else { continue };
            let i = (truth.objects.iter())
                .position(|o| o.id == hold.object)
                .expect("a breakaway of a known object");
            let (model, target, _) = whole.neighbourhood(i, hops);
            let d = Vector3::from(hold.direction);
            // A neighbourhood that cannot stand is relaxed by the product: not scored here.
            let Some((bound, mut normals)) = solve(&model, target, d, None, truth.cap_n) else {
                continue;
            };
            let (mut effort, mut before) = (bound, bound);
            for _ in 0..iterations {
                let capacity: Vec<f64> = (model.contacts.iter().zip(&normals))
                    .map(|(c, a)| c.mu * a)
                    .collect();
                let Some((next, new)) = solve(&model, target, d, Some(&capacity), truth.cap_n)
                else {
                    break;
                };
                (before, effort) = (effort, next);
                for (a, n) in normals.iter_mut().zip(&new) {
                    *a = alpha * n + (1.0 - alpha) * *a;
                }
            }
            let converged = (effort - before).abs() <= 0.01 * effort.max(1.0);
            let key = if converged {
                situation(&truth.contacts, hold.object).name().to_string()
            } else {
                "unconverged".to_string()
            };
            let e = [(bound - t) / t, (effort - t) / t];
            let entry = errors.entry(key).or_default();
            for w in 0..2 {
                entry[w].push(e[w]);
                all[w].push(e[w]);
            }
        }
    }
    println!(
        "{piles} piles, hops {hops}, {iterations} iterations, alpha {alpha}: error against the hold tests, %"
    );
    println!(
        "{:>22} {:>10} | {:>5} | {:>6} {:>6} | {:>6} {:>6} {:>6}",
        "situation", "friction", "n", "med", "p90", "p10", "p50", "p90"
    );
    for (key, [modelled, iterated]) in errors.iter().chain([(&"all".to_string(), &all)]) {
        println!("{key:>22} {:>10} | {}", "coulomb", summary(modelled));
        println!("{:>22} {:>10} | {}", "", "iterated", summary(iterated));
    }
}
