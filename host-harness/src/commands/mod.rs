//! The command layer: one module per command group, each holding the clap
//! arguments and a thin `run` that checks them and calls the domain module.
//!
//! - [`sim`]: `smoke`, `render`, `scripted-eval`, `record`, `replay`.
//! - [`act`]: `train-act`, `ship-act`.
//! - [`selector`]: `train-selector`, `export`.
//! - [`eval`]: `eval`, `merge`, `table`, `plot`.
//! - [`experiment`]: `experiment run`, `experiment status`.
//! - [`bench`]: `bench env`, `bench act`.
//! - [`lerobot`]: `import-lerobot`, `export-lerobot`, `import-dataset`.
//!
//! The firmware tools are the separate `mcu` binary (`src/bin/mcu.rs`).

pub mod act;
pub mod bench;
pub mod eval;
pub mod experiment;
pub mod lerobot;
pub mod selector;
pub mod sim;

use std::path::PathBuf;

use crate::sim::task::TaskId;

/// The task and the frozen ACT a command runs on.
#[derive(Debug, clap::Args)]
pub struct ActArgs {
    /// Task id.
    #[arg(long)]
    pub task: TaskId,
    /// ACT checkpoint folder (default: the shipped weights/act/<task>).
    #[arg(long)]
    pub act: Option<PathBuf>,
    /// Run an ACT trained for another task.
    #[arg(long)]
    pub allow_task_mismatch: bool,
}

impl ActArgs {
    /// The ACT folder: `--act`, or the shipped one.
    ///
    /// # Errors
    /// When neither is given.
    pub fn dir(&self) -> anyhow::Result<PathBuf> {
        crate::weights::act_dir_or_default(self.act.as_deref(), self.task)
    }
}

/// Whether an existing output is replaced: when the user said `--replace`,
/// or when it lies under `target/`, the build tree that holds the
/// commands' default outputs (their own scratch, never a user's file).
pub fn replaces(replace: bool, path: &std::path::Path) -> bool {
    replace || path.starts_with("target")
}

/// Parses a finite number for a flag (NaN and infinities are refused at
/// parse time, before any work).
///
/// # Errors
/// Text that is not a finite number.
pub fn finite_f64(text: &str) -> Result<f64, String> {
    let v: f64 = text.trim().parse().map_err(|_| format!("{text:?} is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{text:?} is not a finite number"))
    }
}

/// Parses a finite number >= 0.
///
/// # Errors
/// Text that is not a finite, non-negative number.
pub fn non_negative_f64(text: &str) -> Result<f64, String> {
    let v = finite_f64(text)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is negative"))
    }
}

/// Parses a finite number > 0.
///
/// # Errors
/// Text that is not a finite, positive number.
pub fn positive_f64(text: &str) -> Result<f64, String> {
    let v = finite_f64(text)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not positive"))
    }
}

/// Parses a count of at least 1.
///
/// # Errors
/// Text that is not a whole number >= 1.
pub fn at_least_one(text: &str) -> Result<usize, String> {
    let v: usize = text.trim().parse().map_err(|_| format!("{text:?} is not a whole number"))?;
    if v >= 1 {
        Ok(v)
    } else {
        Err("must be at least 1".to_string())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn numeric_flags_refuse_non_finite_values_at_parse_time() {
        assert_eq!(super::finite_f64("0.01"), Ok(0.01));
        for bad in ["nan", "inf", "-inf", "x", ""] {
            assert!(super::finite_f64(bad).is_err(), "{bad}");
        }
        assert!(super::non_negative_f64("-1").is_err());
        assert!(super::positive_f64("0").is_err());
        assert!(super::at_least_one("0").is_err());
        assert_eq!(super::at_least_one("3"), Ok(3));
    }
}
