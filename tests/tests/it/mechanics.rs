//! The mechanics model fed the simulator's own contacts agrees with its hold tests where
//! the answer is determinate: a small subset of `stiction-eval mechanics`.

use stiction_sim::pile::Pile;
use stiction_sim::validate;
use stiction_tests::mechanics_eval;

#[test]
fn on_two_stacked_boxes_the_model_matches_every_hold_test_within_two_percent() {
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
}
