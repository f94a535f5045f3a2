//! The `remar` host as a library: config resolution, plugin loading, the pipeline and its
//! reports. `main.rs` is the command line over it; tests drive it directly.
pub mod bench;
pub mod compare;
pub mod config;
pub mod display;
pub mod eval;
pub mod features;
pub mod final_trajectory;
pub mod held_out;
pub mod instruct;
pub mod loader;
pub mod pipeline;
pub mod plots;
pub mod report;
pub mod synth;
