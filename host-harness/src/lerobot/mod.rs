//! LeRobot interop: ACT policies and datasets written by `lerobot` 0.6.1.
//!
//! - [`config`]: LeRobot's `config.json` of an ACT policy <-> this
//!   project's [`crate::act::ActConfig`]; every field LeRobot has is either
//!   mapped, checked to be a value this project can run, or named in the
//!   error.
//! - [`names`]: LeRobot's state-dict names <-> this project's variables
//!   (the attention's packed `in_proj` splits into q, k and v).
//! - [`stats`]: the pre- and post-processor files (normalisation modes and
//!   statistics) <-> [`crate::act::Normalization`] and the image statistics.
//! - [`policy`]: `import-lerobot` and `export-lerobot`.
//! - [`dataset`]: `import-dataset` (v3 layout: parquet, mp4 and `meta/`).
//!
//! Every LeRobot normalisation mode is an affine map per dimension, so an
//! imported policy computes what LeRobot computes, in f32, with the
//! constants folded into (mean, std).

pub mod config;
pub mod dataset;
pub mod names;
pub mod policy;
pub mod stats;

pub use crate::act::policy::LerobotOrigin as Origin;

/// The sub-folder of an imported checkpoint that keeps LeRobot's own files
/// (config and processors, verbatim), so that an export of an unchanged
/// policy writes them back byte for byte.
pub const SOURCE_DIR: &str = "lerobot";
