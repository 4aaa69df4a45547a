//! stiction-sim: the pile simulator, ground truth for perception and mechanics.
//!
//! * [`catalogue`]: materials and kinds of debris (`catalogue.toml`).
//! * [`physics`]: a rapier3d world of debris, settling, and the hold test that measures
//!   breakaway forces.
//! * [`pile`]: random piles dropped and settled; their contact graph.
//! * [`render`]: the simulated D435 (ray-cast depth, labels, noise).
//! * [`truth`]: what truth.json holds.
//! * [`output`]: what `generate` writes (capture, truth, labels, removal sequence).
//! * [`validate`]: the analytic cases the simulator must reproduce.

pub mod catalogue;
pub mod output;
pub mod physics;
pub mod pile;
pub mod render;
pub mod truth;
pub mod validate;
