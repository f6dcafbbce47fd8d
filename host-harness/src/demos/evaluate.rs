//! `scripted-eval`: success rates of the scripted or human-proxy
//! demonstrations themselves, into `<results>/<task>/scripted.json`.

use std::time::Instant;

use anyhow::{ensure, Result};
use serde::Serialize;

use super::{DemoGenerator, DemoOptions};
use crate::sim::task::TaskId;

/// What `scripted-eval` writes.
#[derive(Debug, Serialize)]
pub struct ScriptedEvalReport {
    /// Task id.
    pub task: String,
    /// `scripted` or `human-proxy`.
    pub demo_source: &'static str,
    /// Episodes run.
    pub episodes: u64,
    /// First seed.
    pub seed_start: u64,
    /// Torquescale of the end-effector scene's welds.
    pub weld_torquescale: f64,
    /// Iterations of tracking-error compensation.
    pub tracking_iterations: usize,
    /// Share of episodes reaching reward 4.
    pub success_rate: f64,
    /// Share of episodes holding reward 4 for 10 steps.
    pub held_success_rate: f64,
    /// Success of the end-effector rollouts before the joint-space replay.
    pub ee_rollout_success_rate: f64,
    /// Mean over episodes of the replay's largest arm-joint tracking error (rad).
    pub mean_max_tracking_error_rad: f64,
    /// Maximum stage reward per episode.
    pub max_reward_per_episode: Vec<u8>,
    /// Longest run at reward 4 per episode.
    pub longest_run_at_4_per_episode: Vec<usize>,
    /// Wall time.
    pub seconds: f64,
}

/// Runs `episodes` demonstrations of `task` from `seed_start`.
///
/// # Errors
/// No episodes, a seed range that overflows, or a failed simulation; an
/// episode whose replay reports no tracking error is an error, not a 0.
pub fn scripted_eval(
    task: TaskId,
    episodes: u64,
    seed_start: u64,
    options: DemoOptions,
    progress: bool,
) -> Result<ScriptedEvalReport> {
    ensure!(episodes >= 1, "--episodes must be at least 1");
    let end =
        seed_start.checked_add(episodes).ok_or_else(|| anyhow::anyhow!("--seed-start plus --episodes overflows"))?;
    let mut generator = DemoGenerator::new(task, options)?;
    let bar =
        if progress { crate::progress::bar(episodes, &task.to_string()) } else { indicatif::ProgressBar::hidden() };
    let start = Instant::now();
    let (mut max_rewards, mut runs, mut ee_ok, mut tracking) = (Vec::new(), Vec::new(), 0usize, 0.0);
    for seed in seed_start..end {
        let demo = generator.generate(seed)?;
        max_rewards.push(demo.tracker.max_reward);
        runs.push(demo.tracker.longest_run_at_max);
        ee_ok += usize::from(demo.ee_max_reward == Some(4));
        tracking +=
            demo.tracking_error.ok_or_else(|| anyhow::anyhow!("seed {seed}: the replay measured no tracking error"))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let n = episodes as f64;
    Ok(ScriptedEvalReport {
        task: task.to_string(),
        demo_source: task.source.label(),
        episodes,
        seed_start,
        weld_torquescale: options.weld_torquescale,
        tracking_iterations: options.tracking_iterations,
        success_rate: max_rewards.iter().filter(|&&r| r == 4).count() as f64 / n,
        held_success_rate: runs.iter().filter(|&&r| r >= crate::sim::reward::HELD_STEPS).count() as f64 / n,
        ee_rollout_success_rate: ee_ok as f64 / n,
        mean_max_tracking_error_rad: tracking / n,
        max_reward_per_episode: max_rewards,
        longest_run_at_4_per_episode: runs,
        seconds: start.elapsed().as_secs_f64(),
    })
}
