//! The simulator's validation against analytic physics (MECHANICS.md), as a table anyone can
//! rerun (`stiction-sim validate`) and the tests assert (each within 1 %).

use rapier3d::prelude::*;

use crate::catalogue::{Item, ShapeKind};
use crate::physics::{G, Scene};

/// μ of every surface in the validation cases.
pub const MU: f64 = 0.5;
/// The tolerance the cases must meet.
pub const TOLERANCE: f64 = 0.01;

/// One validation case.
#[derive(Debug, Clone)]
pub struct Check {
    /// What is measured.
    pub name: &'static str,
    /// The analytic value, N.
    pub expected_n: f64,
    /// The hold-test value, N (`None`: not moved by the cap).
    pub measured_n: Option<f64>,
}

impl Check {
    /// Relative error, or infinity when nothing was measured.
    pub fn error(&self) -> f64 {
        self.measured_n.map_or(f64::INFINITY, |m| {
            (m - self.expected_n).abs() / self.expected_n
        })
    }
}

/// A box of `mass_kg` and `size` with friction [`MU`].
pub fn block(mass_kg: f64, size: [f64; 3]) -> Item {
    Item {
        kind: "test_box".into(),
        shape: ShapeKind::Box,
        material: "test".into(),
        size,
        density_kg_m3: mass_kg / (size[0] * size[1] * size[2]),
        friction: MU,
    }
}

fn at(x: f64, y: f64, z: f64) -> Pose {
    Pose::from_translation(Vector::new(x as Real, y as Real, z as Real))
}

/// A settled 10 kg box (0.4 × 0.4 × 0.2 m) on the ground.
pub fn box_on_ground() -> Scene {
    let mut s = Scene::new(MU);
    s.add(&block(10.0, [0.4, 0.4, 0.2]), at(0.0, 0.0, 0.1005));
    s.settle(0.5, 5.0).expect("one box settles");
    s
}

/// The 10 kg box with a free 5 kg box (0.3 × 0.3 × 0.15 m) on top, settled.
pub fn stacked_boxes() -> Scene {
    let mut s = box_on_ground();
    s.add(
        &block(5.0, [0.3, 0.3, 0.15]),
        at(0.0, 0.0, 0.2 + 0.075 + 0.002),
    );
    s.settle(0.5, 5.0).expect("two boxes settle");
    s
}

/// A settled 10 kg column (0.2 × 0.2 × 0.6 m) standing on the ground.
pub fn column_on_ground() -> Scene {
    let mut s = Scene::new(MU);
    s.add(&block(10.0, [0.2, 0.2, 0.6]), at(0.0, 0.0, 0.3005));
    s.settle(0.5, 5.0).expect("one column settles");
    s
}

/// Bisection tolerance of the validation, N.
pub const BISECTION_N: f64 = 0.02;
/// Force cap of the validation, N.
pub const CAP_N: f64 = 400.0;

/// Runs every case.
pub fn run() -> Vec<Check> {
    let single = box_on_ground();
    let stacked = stacked_boxes();
    let a = MU.atan();
    let measure =
        |s: &Scene, target: usize, d: [f64; 3]| s.breakaway(target, d, CAP_N, BISECTION_N);
    vec![
        Check {
            name: "box on the ground, pulled sideways: mu m g",
            expected_n: MU * 10.0 * G,
            measured_n: measure(&single, 0, [1.0, 0.0, 0.0]),
        },
        Check {
            name: "box on the ground, lifted: m g",
            expected_n: 10.0 * G,
            measured_n: measure(&single, 0, [0.0, 0.0, 1.0]),
        },
        Check {
            name: "box on the ground, at elevation atan mu: mu m g / sqrt(1 + mu^2)",
            expected_n: MU * 10.0 * G / (1.0 + MU * MU).sqrt(),
            measured_n: measure(&single, 0, [a.cos(), 0.0, a.sin()]),
        },
        Check {
            name: "column pulled sideways at its centre of mass tips: m g (w / 2) / (h / 2)",
            expected_n: 10.0 * G * 0.1 / 0.3,
            measured_n: measure(&column_on_ground(), 0, [1.0, 0.0, 0.0]),
        },
        Check {
            name: "free box on top, bottom box pulled sideways: mu (m1 + m2) g",
            expected_n: MU * 15.0 * G,
            measured_n: measure(&stacked, 0, [1.0, 0.0, 0.0]),
        },
    ]
}
