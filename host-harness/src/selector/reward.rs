//! The reward of one decision, behind one trait: the trainer asks a
//! [`ChunkReward`] and never matches on the reward kind.
//!
//! - [`PaperReward`]: the paper's five-term shaped reward, discount gamma per
//!   decision (selector-core's `paper_reward`).
//! - [`SemiMarkovReward`]: the task reward (success bonus minus query cost),
//!   discount gamma^k' since the chunk ran k' control steps, plus optional
//!   potential-based stage shaping (selector-core's `semi_markov_reward`
//!   and `stage_shaping`).

use anyhow::Result;
use selector_core::reward::{
    paper_reward, semi_markov_reward, stage_shaping, ChunkOutcome, RewardConfig, SemiMarkovConfig,
};

use super::config::{RewardKind, SelectorTrainConfig};

/// What one decision's chunk did.
#[derive(Debug, Clone, Copy)]
pub struct ChunkResult<'a> {
    /// Stage reward after each executed step.
    pub stage_rewards: &'a [u8],
    /// k' chosen.
    pub k: u16,
    /// Best stage reached before the chunk.
    pub best_stage_before: u8,
    /// The episode ended within the chunk.
    pub done: bool,
}

/// The reward and the discount of a decision.
pub trait ChunkReward {
    /// `(reward, discount)` of the decision whose chunk did `chunk`.
    ///
    /// # Errors
    /// When selector-core refuses the inputs (an invalid configuration).
    fn reward(&self, chunk: &ChunkResult<'_>) -> Result<(f32, f32)>;

    /// The stage reward that means success.
    fn max_stage_reward(&self) -> u8;
}

/// The paper's reward.
#[derive(Debug, Clone)]
pub struct PaperReward {
    config: RewardConfig,
    k_min: u16,
    k_max: u16,
    gamma: f32,
}

impl ChunkReward for PaperReward {
    fn reward(&self, chunk: &ChunkResult<'_>) -> Result<(f32, f32)> {
        let outcome = ChunkOutcome {
            stage_rewards: chunk.stage_rewards,
            k: chunk.k,
            k_min: self.k_min,
            k_max: self.k_max,
            succeeded_before: chunk.best_stage_before >= self.config.max_stage_reward,
        };
        Ok((paper_reward(&self.config, &outcome)?.total, self.gamma))
    }

    fn max_stage_reward(&self) -> u8 {
        self.config.max_stage_reward
    }
}

/// The semi-Markov task reward, with stage shaping of weight `shaping`.
#[derive(Debug, Clone)]
pub struct SemiMarkovReward {
    config: SemiMarkovConfig,
    shaping: f32,
    gamma: f32,
}

impl ChunkReward for SemiMarkovReward {
    fn reward(&self, chunk: &ChunkResult<'_>) -> Result<(f32, f32)> {
        let discount = self.gamma.powi(i32::from(chunk.k));
        let succeeded_before = chunk.best_stage_before >= self.config.max_stage_reward;
        let task = semi_markov_reward(&self.config, chunk.stage_rewards, succeeded_before)?;
        let shaping = stage_shaping(
            self.config.max_stage_reward,
            self.shaping,
            chunk.best_stage_before,
            chunk.stage_rewards,
            discount,
            chunk.done,
        )?;
        Ok((task + shaping, discount))
    }

    fn max_stage_reward(&self) -> u8 {
        self.config.max_stage_reward
    }
}

/// The reward a training run uses, at `query_cost` per ACT query (the run's
/// fixed cost, or under a budget the current iteration's; the paper's reward
/// has none).
pub fn for_run(cfg: &SelectorTrainConfig, query_cost: f32) -> Box<dyn ChunkReward> {
    let candidates = &cfg.selector.candidates;
    let gamma = cfg.ppo.gamma as f32;
    match cfg.reward {
        RewardKind::Paper => Box::new(PaperReward {
            config: RewardConfig {
                chunk_len: cfg.selector.chunk_len,
                exploration_weight: cfg.exploration_weight,
                ..RewardConfig::default()
            },
            k_min: candidates[0],
            k_max: candidates[candidates.len() - 1],
            gamma,
        }),
        RewardKind::SemiMarkov => {
            let config = SemiMarkovConfig { query_cost, ..SemiMarkovConfig::default() };
            Box::new(SemiMarkovReward { config, shaping: cfg.stage_shaping, gamma })
        }
    }
}
