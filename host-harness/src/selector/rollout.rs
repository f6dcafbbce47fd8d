//! PPO rollouts for the selector: episodes on several environments at once,
//! ACT batched over every environment that needs a decision, k' targets of
//! each chunk run in MuJoCo (plain, or ensembled through the firmware's
//! [`ChunkStream`]), each decision scored by a [`ChunkReward`]. The input is
//! ACT's encoder features, followed by the chunk features when the config
//! asks for them.

use anyhow::{Context, Result};
use selector_core::chunk::features;
use selector_core::reward::best_stage;
use selector_core::Execution;
use tch::Tensor;

use super::config::SelectorTrainConfig;
use super::ppo::{Trajectory, Transition};
use super::reward::{ChunkResult, ChunkReward};
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::sim::env::AlohaEnv;

/// One environment's episode in progress.
struct Slot {
    env: AlohaEnv,
    steps: Vec<Transition>,
    /// Best stage reward reached so far (success, and the shaping potential).
    best_stage: u8,
    episode_return: f64,
    /// The episode's chunks (ensembled execution).
    stream: ChunkStream,
    /// Control steps run.
    t: usize,
}

impl Slot {
    fn new(env: AlohaEnv, execution: Execution) -> Self {
        let stream = ChunkStream::selector(execution);
        Slot { env, steps: Vec::new(), best_stage: 0, episode_return: 0.0, stream, t: 0 }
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
    let execution = cfg.selector.execution.core();
    let max_stage = scorer.max_stage_reward();
    let (mut trajectories, mut outcomes, mut all_features) = (Vec::new(), Vec::new(), Vec::new());
    // Environments move into slots while an episode runs on them, and back
    // into `idle` when no episode is left to start.
    let mut idle: Vec<AlohaEnv> = Vec::new();
    let mut slots: Vec<Option<Slot>> = Vec::new();
    let mut next_episode = 0usize;
    for mut env in envs.drain(..) {
        if next_episode < episodes {
            let seed = first_seed + next_episode as u64;
            env.reset(seed)?;
            slots.push(Some(Slot::new(env, execution)));
            next_episode += 1;
        } else {
            idle.push(env);
        }
    }
    while slots.iter().any(Option::is_some) {
        // Batch ACT over every environment that needs a decision (all active ones).
        let active: Vec<usize> = (0..slots.len()).filter(|&i| slots[i].is_some()).collect();
        let mut qpos = Vec::new();
        let mut frames = Vec::new();
        for &i in &active {
            let slot = slots[i].as_mut().context("slot")?;
            qpos.push(slot.env.observation().qpos);
            frames.push(slot.env.render_top()?.to_vec());
        }
        let frame_refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let inference = act.infer_frames(&qpos, &frame_refs)?;
        let chunks: Vec<Vec<[f64; 14]>> = (0..active.len()).map(|b| inference.chunk(b)).collect();
        let chunks32: Vec<Vec<[f32; 14]>> =
            chunks.iter().map(|c| c.iter().map(|r| std::array::from_fn(|j| r[j] as f32)).collect()).collect();
        let mut feats: Vec<Vec<f32>> = (0..active.len()).map(|b| inference.features_of(b)).collect();
        if cfg.selector.chunk_features {
            for (f, chunk) in feats.iter_mut().zip(&chunks32) {
                let mut extra = vec![0f32; features::PER_CANDIDATE * candidates.len()];
                features::compute(chunk, candidates, &mut extra)?;
                f.extend_from_slice(&extra);
            }
        }
        let x = Tensor::from_slice(&feats.concat()).reshape([active.len() as i64, cfg.selector.input_dim as i64]);
        let (indices, log_probs, values) = choose(&x)?;
        for (b, &i) in active.iter().enumerate() {
            let slot = slots[i].as_mut().context("slot")?;
            let k = candidates[indices[b] as usize];
            let mut stages = Vec::with_capacity(k as usize);
            let mut done = false;
            // Plain execution steps with ACT's f64 rows; ensembled with the
            // f32 targets the firmware computes.
            let start = slot.t;
            if execution == Execution::Ensembled {
                slot.stream.push(start, &chunks32[b])?;
            }
            for (i, action) in chunks[b].iter().take(k as usize).enumerate() {
                let out = if execution == Execution::Ensembled {
                    let q = slot.stream.target(start + i)?;
                    slot.env.step(&q.map(f64::from))?
                } else {
                    slot.env.step(action)?
                };
                slot.t += 1;
                stages.push(out.reward);
                done = out.done || (cfg.stop_on_success && out.success);
                if done {
                    break;
                }
            }
            let chunk = ChunkResult { stage_rewards: &stages, k, best_stage_before: slot.best_stage, done };
            let (reward, discount) = scorer.reward(&chunk)?;
            slot.best_stage = best_stage(slot.best_stage, &stages);
            slot.episode_return += reward as f64;
            all_features.push(feats[b].clone());
            slot.steps.push(Transition {
                features: feats[b].clone(),
                action: indices[b],
                log_prob: log_probs[b],
                value: values[b],
                reward,
                discount,
                done,
            });
            if done {
                let finished = slots[i].take().context("slot")?;
                outcomes.push((finished.episode_return, finished.succeeded(max_stage)));
                trajectories.push(Trajectory { steps: finished.steps, last_value: 0.0 });
                let mut env = finished.env;
                if next_episode < episodes {
                    let seed = first_seed + next_episode as u64;
                    env.reset(seed)?;
                    slots[i] = Some(Slot::new(env, execution));
                    next_episode += 1;
                } else {
                    idle.push(env);
                }
            }
        }
    }
    envs.extend(idle);
    Ok(Rollouts { trajectories, outcomes, features: all_features })
}
