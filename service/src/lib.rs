//! `stictiond`, the stiction daemon, as a library.
//!
//! The algorithms are plain modules over plain data, usable without IPC; [`daemon`] is the
//! thin IPC shell that wires them to iceoryx2 and systemd.
//!
//! * [`config`]: `stictiond.toml`, parsed and checked once.
//! * [`intake`]: which frames are accepted, and the counters.
//! * [`latency`]: latency summaries.
//! * [`perception`]: depth frames to objects with mass and contacts.
//! * [`mechanics`]: the stiction manifold and every object's extraction effort.
//! * [`pile`]: perception's objects as the mechanics model.
//! * [`model`]: the tracked pile model the daemon answers from; [`identity`]: which new
//!   object is which known one; [`reuse`]: which
//!   assessments a new model takes over; [`change`]: whether a frame shows a change;
//!   [`store`]: the registry and extraction journal; [`refine`]: the density and friction
//!   priors refined from measured extractions.
//! * [`daemon`]: services, the WaitSet loop, query answers.
//! * [`systemd`]: READY / WATCHDOG / STATUS / STOPPING.

pub mod change;
pub mod config;
pub mod daemon;
pub mod identity;
pub mod intake;
pub mod latency;
pub mod mechanics;
pub mod model;
pub mod perception;
pub mod pile;
pub mod refine;
pub mod removal;
pub mod reuse;
pub mod store;
pub mod systemd;
