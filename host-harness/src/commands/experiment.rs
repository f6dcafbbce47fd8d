//! `experiment run FILE`, `experiment status FILE`.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::{Args, Subcommand};

use crate::experiment::{self, Experiment};
use crate::sim::task::TaskId;

/// The experiment commands.
#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Run an experiment file: every run resumes what its eval file holds;
    /// sharded runs evaluate every shard, then merge them.
    Run(RunArgs),
    /// Say what an experiment has recorded, run by run and policy by policy;
    /// fails unless every episode is there.
    Status(StatusArgs),
}

/// Options of `experiment run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The experiment file (experiments/*.toml).
    pub file: PathBuf,
    /// Only this task's runs.
    #[arg(long)]
    pub task: Option<TaskId>,
    /// Only shard I of each sharded run (for N processes side by side; no
    /// merge, and the unsharded runs are left to the process without --shard).
    #[arg(long)]
    pub shard: Option<usize>,
}

/// Options of `experiment status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The experiment file.
    pub file: PathBuf,
}

/// Runs an experiment command (ACT on `kernels`, which must be the pinned ones).
///
/// # Errors
/// A bad experiment file, a failing run, or (status) a missing episode.
pub fn run(command: &ExperimentCommand, kernels: crate::act::kernels::ActKernels) -> Result<()> {
    match command {
        ExperimentCommand::Run(args) => {
            let exp = Experiment::load(&args.file)?;
            experiment::run(&exp, args.task, args.shard, true, kernels)
        }
        ExperimentCommand::Status(args) => {
            let exp = Experiment::load(&args.file)?;
            let runs = experiment::status(&exp)?;
            let mut missing = 0;
            for r in &runs {
                for (name, have, want, stamped) in &r.policies {
                    let mark = if *stamped { "" } else { " (not stamped by this file as it is)" };
                    println!("{:<28} {:<44} {have:>4}/{want:<4}{mark}", r.task, name);
                    missing += want - have.min(want);
                }
            }
            for run in exp.run.iter().filter(|r| !r.unshipped.is_empty()) {
                for name in &run.unshipped {
                    println!("{:<28} {name:<44} recorded; its image was never shipped, so it is not re-run", run.task);
                }
            }
            let extra = experiment::runner::uncovered(&exp)?;
            for (file, name) in &extra {
                println!("{}: policy {name} is in no run of this experiment", file.display());
            }
            if missing > 0 {
                bail!(
                    "{}: {missing} episodes still to run (host-harness experiment run {})",
                    args.file.display(),
                    args.file.display()
                );
            }
            if !extra.is_empty() {
                bail!("{}: {} policies of its eval files are in none of its runs", args.file.display(), extra.len());
            }
            println!("{}: every run is complete", args.file.display());
            Ok(())
        }
    }
}
