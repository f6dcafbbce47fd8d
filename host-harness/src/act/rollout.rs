//! Running an ACT policy in the simulation: one episode, querying the policy
//! every `k` steps and executing the first `k` actions of each chunk (k = K
//! is vanilla ACT). The evaluation harness builds on this.

use anyhow::{ensure, Result};

use super::policy::ActPolicy;
use crate::sim::env::AlohaEnv;

/// What one [`run_episode`] gives.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutResult {
    /// Seed of the initial object poses.
    pub seed: u64,
    /// Maximum stage reward reached.
    pub max_reward: u8,
    /// Reward 4 was reached.
    pub success: bool,
    /// Reward 4 held for 10 consecutive steps.
    pub held_success: bool,
    /// Policy queries made.
    pub queries: usize,
    /// Control steps taken.
    pub steps: usize,
    /// First step (1-based count of steps taken) at which the episode was a success.
    pub steps_to_success: Option<usize>,
}

/// Runs one episode of `env` from `seed`, executing `k` actions of each
/// chunk before querying again (the env's render size must be the model's
/// image size).
///
/// # Errors
/// Fails when `k` is 0 or above the chunk size, on a size mismatch, or when
/// the simulation fails.
pub fn run_episode(policy: &ActPolicy, env: &mut AlohaEnv, seed: u64, k: usize) -> Result<RolloutResult> {
    let config = policy.config();
    ensure!(k > 0 && k as i64 <= config.chunk_size, "k = {k} must be in 1..={}", config.chunk_size);
    let render = env.config().render;
    ensure!(
        (render.height as i64, render.width as i64) == (config.image_height, config.image_width),
        "the environment renders {}x{} but the policy takes {}x{}",
        render.height,
        render.width,
        config.image_height,
        config.image_width
    );
    let mut obs = env.reset(seed)?;
    let (mut queries, mut steps, mut steps_to_success) = (0, 0, None);
    let last = 'episode: loop {
        let frame = env.render_top()?.to_vec();
        let inference = policy.infer_frames(&[obs.qpos], &[&frame])?;
        queries += 1;
        for action in inference.chunk(0).into_iter().take(k) {
            let out = env.step(&action)?;
            steps += 1;
            if out.success && steps_to_success.is_none() {
                steps_to_success = Some(steps);
            }
            obs = out.observation;
            if out.done {
                break 'episode out;
            }
        }
    };
    let tracker = env.tracker();
    Ok(RolloutResult {
        seed,
        max_reward: tracker.max_reward,
        success: last.success,
        held_success: last.held_success,
        queries,
        steps,
        steps_to_success,
    })
}
