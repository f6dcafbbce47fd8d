//! Experiments as data: an experiment is a TOML file under `experiments/`
//! that says which evaluations make a result — tasks, seeds and their
//! role, policies with their images, episodes, numerics, shards, output
//! files — and `host-harness experiment run FILE` runs it, resumably and
//! shardably, recording the experiment with every policy it runs.
//! `experiment status FILE` says what is done.
//!
//! * [`file`]: the format, checked on load;
//! * [`runner`]: running it through `eval` and `merge`, and its status.

pub mod file;
pub mod runner;

pub use file::{Experiment, Run, SeedRole};
pub use runner::{run, status, RunStatus};
