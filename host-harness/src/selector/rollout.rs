//! PPO rollouts for the selector: episodes on several environments at once,
//! ACT batched over every environment that needs a decision, each run by
//! the one episode loop ([`ChunkRunner`]) over the firmware's chunk buffer
//! in the selector's execution mode, exactly as `eval` runs the selector;
//! each decision scored by a [`ChunkReward`]. The input is ACT's encoder
//! features, followed by the chunk features when the config asks for them.

use anyhow::{Context, Result};
use selector_core::chunk::features;
use selector_core::reward::best_stage;
use tch::Tensor;

use super::config::SelectorTrainConfig;
use super::ppo::{Trajectory, Transition};
use super::reward::{ChunkResult, ChunkReward};
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::policy::chunk_loop::ChunkRunner;
use crate::policy::episode::{Episode, Observation, Query};
use crate::sim::env::AlohaEnv;

/// One environment's episode in progress.
struct Slot {
    env: AlohaEnv,
    episode: Episode,
    runner: ChunkRunner,
    steps: Vec<Transition>,
    /// Best stage reward reached so far (success, and the shaping potential).
    best_stage: u8,
    episode_return: f64,
}

impl Slot {
    /// Resets `env` to `seed` and starts an episode on it.
    fn start(mut env: AlohaEnv, seed: u64, cfg: &SelectorTrainConfig) -> Result<Self> {
        env.reset(seed)?;
        let stream = ChunkStream::selector(cfg.selector.execution.core());
        let mut runner =
            ChunkRunner::new(stream).stopping_on_success(cfg.stop_on_success).with_latency(cfg.latency_steps);
        runner.start_episode();
        Ok(Slot { env, episode: Episode::new(seed), runner, steps: Vec::new(), best_stage: 0, episode_return: 0.0 })
    }

    /// Whether the episode has reached the final stage.
    fn succeeded(&self, max_stage_reward: u8) -> bool {
        self.best_stage >= max_stage_reward
    }
}

/// What [`collect`] gathers.
pub struct Rollouts {
    /// One trajectory per finished episode.
    pub trajectories: Vec<Trajectory>,
    /// (undiscounted return, success) per episode.
    pub outcomes: Vec<(f64, bool)>,
    /// Every decision's features (for q8 calibration).
    pub features: Vec<Vec<f32>>,
}

/// Collects `episodes` episodes from seeds `first_seed ..` on `envs`, ACT
/// batched over them. `choose(features [N, D]) -> (index, log_prob, value)`
/// per environment; `scorer` gives each decision its reward.
pub fn collect(
    act: &ActPolicy,
    envs: &mut Vec<AlohaEnv>,
    cfg: &SelectorTrainConfig,
    scorer: &dyn ChunkReward,
    first_seed: u64,
    episodes: usize,
    mut choose: impl FnMut(&Tensor) -> Result<(Vec<i64>, Vec<f32>, Vec<f32>)>,
) -> Result<Rollouts> {
    let candidates = &cfg.selector.candidates;
    let max_stage = scorer.max_stage_reward();
    let (mut trajectories, mut outcomes, mut all_features) = (Vec::new(), Vec::new(), Vec::new());
    // Environments move into slots while an episode runs on them, and back
    // into `idle` when no episode is left to start.
    let mut idle: Vec<AlohaEnv> = Vec::new();
    let mut slots: Vec<Option<Slot>> = Vec::new();
    let mut next_episode = 0usize;
    let start = |env, i: usize| Slot::start(env, first_seed + i as u64, cfg);
    for env in envs.drain(..) {
        if next_episode < episodes {
            slots.push(Some(start(env, next_episode)?));
            next_episode += 1;
        } else {
            idle.push(env);
        }
    }
    while slots.iter().any(Option::is_some) {
        // Batch ACT over every environment that needs a decision (all active ones).
        let active: Vec<usize> = (0..slots.len()).filter(|&i| slots[i].is_some()).collect();
        let mut observations: Vec<Observation> = Vec::with_capacity(active.len());
        let mut asked: Vec<usize> = Vec::with_capacity(active.len());
        for &i in &active {
            let slot = slots[i].as_mut().context("slot")?;
            asked.push(slot.episode.record.steps);
            observations.push(slot.episode.observe(&mut slot.env)?);
        }
        let qpos: Vec<[f64; 14]> = observations.iter().map(|o| o.qpos).collect();
        let frames: Vec<&[u8]> = observations.iter().map(|o| o.frame.as_slice()).collect();
        let inference = act.infer_frames(&qpos, &frames)?;
        let queries: Vec<Query> = (0..active.len()).map(|b| Query::of_batch(&inference, b)).collect();
        let mut feats: Vec<Vec<f32>> = queries.iter().map(|q| q.features.clone()).collect();
        if cfg.selector.chunk_features {
            for (f, q) in feats.iter_mut().zip(&queries) {
                let mut extra = vec![0f32; features::PER_CANDIDATE * candidates.len()];
                features::compute(&q.chunk, candidates, &mut extra)?;
                f.extend_from_slice(&extra);
            }
        }
        let x = Tensor::from_slice(&feats.concat()).reshape([active.len() as i64, cfg.selector.input_dim as i64]);
        let (indices, log_probs, values) = choose(&x)?;
        for (b, &i) in active.iter().enumerate() {
            let slot = slots[i].as_mut().context("slot")?;
            let k = candidates[indices[b] as usize];
            // The one loop's body: the chunk arrives (after the latency), k' of its targets run.
            let k_run = (k as usize).min(queries[b].chunk.len());
            let run = slot.runner.run_decision(&mut slot.env, &mut slot.episode, asked[b], &queries[b].chunk, k_run)?;
            let chunk = ChunkResult {
                stage_rewards: &run.stage_rewards,
                // A late choice (k' below the latency) ran d steps before the next decision.
                k: k.max(u16::try_from(run.stage_rewards.len())?),
                best_stage_before: slot.best_stage,
                done: run.over,
            };
            let (reward, discount) = scorer.reward(&chunk)?;
            slot.best_stage = best_stage(slot.best_stage, &run.stage_rewards);
            slot.episode_return += reward as f64;
            all_features.push(feats[b].clone());
            slot.steps.push(Transition {
                features: feats[b].clone(),
                action: indices[b],
                log_prob: log_probs[b],
                value: values[b],
                reward,
                discount,
                done: run.over,
            });
            if run.over {
                let finished = slots[i].take().context("slot")?;
                outcomes.push((finished.episode_return, finished.succeeded(max_stage)));
                trajectories.push(Trajectory { steps: finished.steps, last_value: 0.0 });
                if next_episode < episodes {
                    slots[i] = Some(start(finished.env, next_episode)?);
                    next_episode += 1;
                } else {
                    idle.push(finished.env);
                }
            }
        }
    }
    envs.extend(idle);
    Ok(Rollouts { trajectories, outcomes, features: all_features })
}
