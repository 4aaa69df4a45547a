//! stiction-sim: the pile simulator, ground truth for perception and mechanics.
//!
//! * [`catalogue`]: materials and kinds of debris (`catalogue.toml`).
//! * [`physics`]: a rapier3d world of debris, settling, and the hold test that measures
//!   breakaway forces.
//! * [`validate`]: the analytic cases the simulator must reproduce.

pub mod catalogue;
pub mod physics;
pub mod pile;
pub mod truth;
pub mod validate;
