//! Host side of the adaptive chunk selector.
//!
//! - [`commands`]: the command line, one module per command group.
//! - [`act`]: ACT in libtorch (model, policy, checkpoints, training, benchmarks).
//! - [`dataset`]: episodes in ACT's HDF5 layout.
//! - [`demos`]: scripted and human-proxy demonstrations, and `record`.
//! - [`policy`]: what a policy name means, and the one episode loop every
//!   policy runs (below both `eval` and `selector`).
//! - [`experiment`]: experiments as data: a TOML file of evaluations, run
//!   and checked by `host-harness experiment`.
//! - [`eval`]: paired-seed evaluation, its typed result files, tables and plots.
//! - [`hil`]: the Cortex-M4F firmware under QEMU, in the loop over its UART link.
//! - [`selector`]: the selector's actor-critic, PPO, presets and export.
//! - [`sim`]: the ALOHA MuJoCo scenes, stepped and rendered offscreen.
//! - [`weights`]: hashes of the weights a result ran, and the shipped manifest.
//! - [`optim`]: the optimiser both trainers use. Files are written and
//!   read through the `guarded-io` crate.
//! - [`presets`]: the shipped TOML presets, embedded, and the TOML reader.
//! - [`env_bench`]: the simulation's speed, replaying demonstrations (above
//!   both `sim` and `demos`).
//! - [`malloc`], [`machine`], [`progress`], [`smoke`], [`torch_check`]: support.

pub mod act;
pub mod commands;
pub mod dataset;
pub mod demos;
pub mod env_bench;
pub mod eval;
pub mod execution;
pub mod experiment;
pub mod hil;
pub mod lerobot;
pub mod machine;
pub mod malloc;
pub mod numerics;
pub mod optim;
pub mod policy;
pub mod presets;
pub mod progress;
pub mod selector;
pub mod sim;
pub mod smoke;
pub mod torch_check;
pub mod weights;
