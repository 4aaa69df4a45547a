//! The simulator against analytic physics (MECHANICS.md): each breakaway force within 1 %.

use stiction_sim::physics::G;
use stiction_sim::validate::{self, CAP_N, MU, TOLERANCE};

#[test]
fn every_analytic_case_is_reproduced_within_one_percent() {
    for check in validate::run() {
        assert!(
            check.error() <= TOLERANCE,
            "{}: measured {:?} N, expected {:.3} N",
            check.name,
            check.measured_n,
            check.expected_n
        );
    }
}

#[test]
fn the_masses_are_what_was_asked() {
    let s = validate::stacked_boxes();
    assert!((s.mass(0) - 10.0).abs() < 1e-3 && (s.mass(1) - 5.0).abs() < 1e-3);
}

#[test]
fn elevation_atan_mu_is_the_cheapest_direction() {
    let s = validate::box_on_ground();
    let a = MU.atan();
    let best = MU * 10.0 * G / (1.0 + MU * MU).sqrt();
    for e in [a - 0.3, a + 0.3] {
        let f = s
            .breakaway(0, [e.cos(), 0.0, e.sin()], CAP_N, 0.05)
            .unwrap();
        assert!(f > best * 1.01, "elevation {e:.2}: {f:.2} N");
    }
}

#[test]
fn an_unmovable_pull_reports_the_cap() {
    let s = validate::box_on_ground();
    // Straight down into the ground: nothing moves it.
    assert_eq!(s.breakaway(0, [0.0, 0.0, -1.0], 200.0, 0.1), None);
}
