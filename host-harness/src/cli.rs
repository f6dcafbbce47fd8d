//! The simulation subcommands of the `host-harness` binary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use host_harness::demos::{DemoGenerator, DemoOptions};
use host_harness::sim::ee::DEFAULT_WELD_TORQUESCALE;
use host_harness::sim::task::TaskId;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

/// Options of `scripted-eval`.
#[derive(Debug, Args)]
pub struct ScriptedEvalArgs {
    /// Task id: sim_transfer_cube_scripted, sim_insertion_scripted, sim_transfer_cube_human or sim_insertion_human.
    #[arg(long)]
    pub task: TaskId,
    /// Number of episodes (seeds seed-start .. seed-start + episodes).
    #[arg(long, default_value_t = 100)]
    pub episodes: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed_start: u64,
    /// Torquescale of the end-effector scene's welds.
    #[arg(long, default_value_t = DEFAULT_WELD_TORQUESCALE)]
    pub torquescale: f64,
    /// Results folder; the file is `<results>/<task id>/scripted.json`.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
}

/// What `scripted-eval` writes.
#[derive(Debug, Serialize)]
struct ScriptedEvalReport {
    task: String,
    demo_source: &'static str,
    episodes: u64,
    seed_start: u64,
    weld_torquescale: f64,
    success_rate: f64,
    held_success_rate: f64,
    max_reward_per_episode: Vec<u8>,
    longest_run_at_4_per_episode: Vec<usize>,
    seconds: f64,
}

/// A progress bar of `n` steps labelled `what`.
pub fn progress(n: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(n);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Writes `value` as pretty JSON to `path`, creating its folder.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

/// Runs `scripted-eval`.
pub fn scripted_eval(args: &ScriptedEvalArgs) -> Result<()> {
    let options = DemoOptions { weld_torquescale: args.torquescale, ..DemoOptions::default() };
    let mut generator = DemoGenerator::new(args.task, options)?;
    let bar = progress(args.episodes, &args.task.to_string());
    let start = Instant::now();
    let (mut max_rewards, mut runs) = (Vec::new(), Vec::new());
    for seed in args.seed_start..args.seed_start + args.episodes {
        let demo = generator.generate(seed)?;
        max_rewards.push(demo.tracker.max_reward);
        runs.push(demo.tracker.longest_run_at_max);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let n = args.episodes.max(1) as f64;
    let report = ScriptedEvalReport {
        task: args.task.to_string(),
        demo_source: args.task.source.label(),
        episodes: args.episodes,
        seed_start: args.seed_start,
        weld_torquescale: args.torquescale,
        success_rate: max_rewards.iter().filter(|&&r| r == 4).count() as f64 / n,
        held_success_rate: runs.iter().filter(|&&r| r >= host_harness::sim::reward::HELD_STEPS).count() as f64 / n,
        max_reward_per_episode: max_rewards,
        longest_run_at_4_per_episode: runs,
        seconds: start.elapsed().as_secs_f64(),
    };
    let path = args.results.join(&report.task).join("scripted.json");
    write_json(&path, &report)?;
    println!(
        "{} ({}): success {:.1}%, held 10 steps {:.1}% over {} episodes (torquescale {}), {:.1} s -> {}",
        report.task,
        report.demo_source,
        100.0 * report.success_rate,
        100.0 * report.held_success_rate,
        report.episodes,
        report.weld_torquescale,
        report.seconds,
        path.display()
    );
    Ok(())
}
