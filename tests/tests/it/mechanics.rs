//! The mechanics model fed the simulator's own contacts agrees with its hold tests where
//! the answer is determinate: a small subset of `stiction-eval mechanics`.

use stiction_sim::pile::Pile;
use stiction_sim::validate;
use stiction_tests::mechanics_eval;

#[test]
fn on_two_stacked_boxes_the_model_matches_every_hold_test_within_two_percent_and_picks_the_cheapest()
 {
    let pile = Pile {
        seed: 0,
        scene: validate::stacked_boxes(),
        settle_s: 0.0,
    };
    let truth = stiction_sim::truth::truth(&pile, Some(400.0), 0.05);
    let compared = mechanics_eval::compare(&truth, &Default::default());
    assert_eq!(compared.len(), 26);
    for c in &compared {
        let t = c.truth_n.expect("every direction breaks free under 400 N");
        let m = c.model_n.expect("the model solves").expect("under the cap");
        assert!(
            (m - t).abs() <= 0.02 * t,
            "object {} along {:?}: hold test {t:.2} N, model {m:.2} N",
            c.object,
            c.direction
        );
    }
    // And the daemon's ranking on this geometry pulls the truly cheapest box first. Its
    // claim is the least over every direction, which lies between the test directions:
    // for a box that slides, μ m g / √(1 + μ²), 5 % under the least of the 13 (at 45°).
    let choice = mechanics_eval::choice(&truth, &Default::default());
    let (chosen, cheapest) = (choice.chosen.expect("a box is feasible"), choice.cheapest);
    assert_eq!(Some(chosen), cheapest, "{choice:?}");
    assert!(choice.chose_well(0.1));
    let claimed = choice.claimed.expect("a claim with the choice");
    assert!(
        (0.9 * chosen.1..=1.02 * chosen.1).contains(&claimed),
        "{choice:?}"
    );
}

#[test]
fn a_pile_assessed_on_several_threads_gets_the_same_answers_as_on_one() {
    use stiction_service::mechanics::{MassIntervals, MechanicsParams};
    use stiction_service::pile;

    let wall = mechanics_eval::wall(2, 4);
    let masses = MassIntervals::exact(&wall);
    let labels: Vec<u32> = (0..wall.bodies.len() as u32).collect();
    let on = |threads: usize| {
        let p = MechanicsParams {
            threads,
            ..Default::default()
        };
        pile::assess_model(
            wall.clone(),
            &masses,
            labels.clone(),
            &[],
            &p,
            &p.limits,
            &[],
        )
    };
    let one = on(1);
    for threads in [2, 3, 0] {
        let many = on(threads);
        assert_eq!(many.ranking, one.ranking, "{threads} threads");
        assert_eq!(many.assessments, one.assessments, "{threads} threads");
    }
}

#[test]
fn the_structured_solver_agrees_with_clarabel_on_a_neighbourhood_of_eighteen_bodies() {
    use stiction_service::mechanics::{Problem, Rows, manifold::fibonacci};
    // The bench's wall of 30 objects: object 4 within 3 contacts has 18 bodies, beyond the
    // 16 the structured solver took before; it now takes up to 24.
    let wall = mechanics_eval::wall(3, 10);
    let (local, target, _) = wall.neighbourhood(4, 3);
    assert_eq!(local.bodies.len(), 18);
    let problem = || Problem::new(&local, target, Rows::ForceTorque, None, 2000.0).unwrap();
    let (mut structured, mut clarabel) = (problem(), problem());
    clarabel.clarabel_only();
    for d in fibonacci(16) {
        let (a, b) = (structured.along(d).unwrap(), clarabel.along(d).unwrap());
        let (a, b) = (a.effort.newtons, b.effort.newtons);
        match (a, b) {
            (Some(a), Some(b)) => assert!((a - b).abs() <= 5e-5 * b, "along {d:?}: {a} N, {b} N"),
            _ => assert_eq!(a, b, "along {d:?}"),
        }
    }
    let (fast, fallbacks) = structured.solves_by_method();
    assert!(
        fast >= 14 && fallbacks <= 2,
        "{fast} structured, {fallbacks} clarabel"
    );
}

#[test]
fn the_certified_search_finds_what_a_dense_search_does_on_the_wall() {
    use stiction_service::mechanics::{self, MassIntervals, MechanicsParams, Method, SearchParams};

    // Five objects of the mechanics bench's wall (three layers of ten), from the corner to
    // the middle of the top layer and below it: their least efforts by the certified search
    // (the default) and by a dense refined search.
    let wall = mechanics_eval::wall(3, 10);
    let masses = MassIntervals::exact(&wall);
    let certified = MechanicsParams::default();
    assert_eq!(certified.search.method, Method::Certified);
    let dense = MechanicsParams {
        search: SearchParams {
            method: Method::Refined,
            samples: 256,
            starts: 4,
            steps: 16,
            ..SearchParams::default()
        },
        ..certified
    };
    let (mut fast, mut slow) = (0, 0);
    for target in [0, 4, 9, 14, 25] {
        let a = mechanics::assess(&wall, target, &masses, None, &[], &certified).unwrap();
        let d = mechanics::assess(&wall, target, &masses, None, &[], &dense).unwrap();
        let (n, dn) = (a.newtons[1].unwrap(), d.newtons[1].unwrap());
        println!(
            "object {target}: certified {n:.3} N in {} solves, dense {dn:.3} N in {}",
            a.manifold.solves, d.manifold.solves
        );
        // Proven to within its tolerance of the least effort, and never below what exists
        // (beyond the solvers' precision).
        assert!(
            n <= dn * (1.0 + certified.search.tolerance) && n >= dn * (1.0 - 1e-4),
            "object {target}: certified {n} N, dense {dn} N"
        );
        fast += a.manifold.solves;
        slow += d.manifold.solves;
    }
    assert!(4 * fast < slow, "{fast} solves against {slow}");
}
