//! Cross-process integration tests: real `stictiond`, `stiction` and librealsense
//! recordings. One test binary, one file per behaviour.

mod bad_frames;
mod cli;
mod daemon;
mod deprojection;
mod mechanics;
mod model;
mod perception;
mod pipeline;
mod recordings;
