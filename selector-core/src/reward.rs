//! The PPO reward for one executed chunk.
//!
//! The paper's shaped reward (equations 3-9), with `R_state_i` the
//! environment's stage reward (0..=4) at step i of the chunk:
//!
//! ```text
//! R_raw         = sum_{i=1..k'} R_state_i                                   (3)
//! p             = R_raw / (max_reward * K)       (constant K, not k': dividing
//!                                                 by k' collapses the selector to k' = 1)
//! R_success     = 10 if stage 4 is first reached in this chunk, else 0      (5)
//! R_progress    = 3 * min(p, 1)                                              (6)
//! R_efficiency  = k' / K                                                     (7)
//! R_exploration = 0.5 * max(1 - 2 |(k' - 1)/K - 0.7|, 0.1)                   (8)
//! R_effective   = (k' - k_max)/(k_max - k_min)      if p > 0.7               (9)
//!               = 1 - (k' - k_max)/(k_max - k_min)  otherwise
//! R_final       = R_success + R_progress + R_efficiency + R_exploration + R_effective  (4)
//! ```
//!
//! `k'` is the chosen chunk length even when the episode ended before all k'
//! steps ran; `R_raw` sums the steps that did run. With a single candidate
//! (`k_min == k_max`) the fraction in (9) is taken as 0.
//!
//! Also a task-level reward for a semi-Markov formulation:
//! `success_bonus * 1[first success in chunk] - query_cost`, which the trainer
//! discounts by `gamma^k'`, and an optional potential-based shaping term for
//! it on the best stage reached, which densifies the signal without changing
//! which selector is optimal (Ng, Harada and Russell, 1999):
//!
//! ```text
//! Phi(s) = best stage reward so far / max_reward     (0 once the episode has ended)
//! F      = weight * (gamma^k' * Phi(after) - Phi(before))
//! ```

use crate::error::Error;
use crate::math;

/// Weights of the paper's reward. `Default` is the paper's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardConfig {
    /// Largest stage reward (4 for both ALOHA tasks).
    pub max_stage_reward: u8,
    /// K, ACT's chunk length, normalising progress and efficiency.
    pub chunk_len: u16,
    /// R_success on first completion (10).
    pub success_bonus: f32,
    /// Weight of R_progress (3).
    pub progress_weight: f32,
    /// Cap on p inside R_progress (1).
    pub progress_cap: f32,
    /// Weight of R_exploration (0.5).
    pub exploration_weight: f32,
    /// Where R_exploration peaks, as (k' - 1)/K (0.7, so k' = 71 for K = 100).
    pub exploration_center: f32,
    /// Slope of R_exploration away from its peak (2).
    pub exploration_slope: f32,
    /// Floor of R_exploration's bracket (0.1).
    pub exploration_floor: f32,
    /// Progress above which R_effective rewards long chunks (0.7).
    pub effective_threshold: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            max_stage_reward: 4,
            chunk_len: 100,
            success_bonus: 10.0,
            progress_weight: 3.0,
            progress_cap: 1.0,
            exploration_weight: 0.5,
            exploration_center: 0.7,
            exploration_slope: 2.0,
            exploration_floor: 0.1,
            effective_threshold: 0.7,
        }
    }
}

/// What happened during one executed chunk.
#[derive(Debug, Clone, Copy)]
pub struct ChunkOutcome<'a> {
    /// Stage reward after each executed step (at most k' entries).
    pub stage_rewards: &'a [u8],
    /// The chosen chunk length k'.
    pub k: u16,
    /// Smallest candidate.
    pub k_min: u16,
    /// Largest candidate.
    pub k_max: u16,
    /// Whether the episode had already reached the final stage before this chunk.
    pub succeeded_before: bool,
}

/// Each term of the paper's reward, and their sum.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardTerms {
    /// R_raw, the summed stage rewards.
    pub raw: f32,
    /// p, the progress ratio.
    pub progress_ratio: f32,
    /// R_success.
    pub success: f32,
    /// R_progress.
    pub progress: f32,
    /// R_efficiency.
    pub efficiency: f32,
    /// R_exploration.
    pub exploration: f32,
    /// R_effective.
    pub effective: f32,
    /// R_final, the sum of the five terms.
    pub total: f32,
}

/// Whether the final stage is reached in this chunk for the first time.
pub fn first_success(stage_rewards: &[u8], max_stage_reward: u8, succeeded_before: bool) -> bool {
    !succeeded_before && stage_rewards.iter().any(|&r| r >= max_stage_reward)
}

fn check_stages(stage_rewards: &[u8], max_stage_reward: u8) -> Result<(), Error> {
    match stage_rewards.iter().position(|&r| r > max_stage_reward) {
        Some(step) => Err(Error::StageRewardOutOfRange { step, value: stage_rewards[step] }),
        None => Ok(()),
    }
}

/// The paper's reward (4) and its five terms.
pub fn paper_reward(cfg: &RewardConfig, outcome: &ChunkOutcome<'_>) -> Result<RewardTerms, Error> {
    let ChunkOutcome { stage_rewards, k, k_min, k_max, succeeded_before } = *outcome;
    if cfg.chunk_len == 0
        || cfg.max_stage_reward == 0
        || k_min > k_max
        || k < k_min
        || k > k_max
        || stage_rewards.len() > k as usize
    {
        return Err(Error::InvalidRewardArgument);
    }
    check_stages(stage_rewards, cfg.max_stage_reward)?;

    let big_k = cfg.chunk_len as f32;
    let kf = k as f32;
    let raw = stage_rewards.iter().map(|&r| r as u32).sum::<u32>() as f32;
    let p = raw / (cfg.max_stage_reward as f32 * big_k);

    let success =
        if first_success(stage_rewards, cfg.max_stage_reward, succeeded_before) { cfg.success_bonus } else { 0.0 };
    let progress = cfg.progress_weight * p.min(cfg.progress_cap);
    let efficiency = kf / big_k;
    let distance = math::abs((kf - 1.0) / big_k - cfg.exploration_center);
    let exploration = cfg.exploration_weight * (1.0 - cfg.exploration_slope * distance).max(cfg.exploration_floor);
    let span = (k_max - k_min) as f32;
    let fraction = if span > 0.0 { (kf - k_max as f32) / span } else { 0.0 };
    let effective = if p > cfg.effective_threshold { fraction } else { 1.0 - fraction };

    let total = success + progress + efficiency + exploration + effective;
    Ok(RewardTerms { raw, progress_ratio: p, success, progress, efficiency, exploration, effective, total })
}

/// Weights of the task-level (semi-Markov) reward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SemiMarkovConfig {
    /// Largest stage reward (4).
    pub max_stage_reward: u8,
    /// Paid once, in the chunk that first reaches the final stage (1.0).
    pub success_bonus: f32,
    /// Charged per ACT query, i.e. per decision (0.005: 400 queries of k' = 1
    /// cost 2 bonuses, 4 queries of k' = 100 cost 0.02).
    pub query_cost: f32,
}

impl Default for SemiMarkovConfig {
    fn default() -> Self {
        SemiMarkovConfig { max_stage_reward: 4, success_bonus: 1.0, query_cost: 0.005 }
    }
}

/// `success_bonus * 1[first success in chunk] - query_cost`. The trainer
/// discounts it by `gamma^k'`.
pub fn semi_markov_reward(cfg: &SemiMarkovConfig, stage_rewards: &[u8], succeeded_before: bool) -> Result<f32, Error> {
    check_stages(stage_rewards, cfg.max_stage_reward)?;
    let bonus =
        if first_success(stage_rewards, cfg.max_stage_reward, succeeded_before) { cfg.success_bonus } else { 0.0 };
    Ok(bonus - cfg.query_cost)
}

/// The best stage reward after a chunk: the larger of `best_before` and the
/// chunk's stage rewards.
pub fn best_stage(best_before: u8, stage_rewards: &[u8]) -> u8 {
    stage_rewards.iter().copied().fold(best_before, u8::max)
}

/// The potential-based shaping term for the semi-Markov reward:
/// `weight * (discount * Phi(after) - Phi(before))`, with `Phi` the best stage
/// reward reached so far over `max_stage_reward`, and `Phi(after) = 0` when the
/// episode ended in this chunk (so the terms of an episode telescope to
/// `-Phi(start)` whatever the selector did).
///
/// `best_before` is the best stage reward before the chunk, `discount` the
/// chunk's `gamma^k'`.
///
/// # Errors
/// [`Error::StageRewardOutOfRange`] for a stage above `max_stage_reward`;
/// [`Error::InvalidRewardArgument`] when `best_before` exceeds it, when
/// `max_stage_reward` is 0, when `discount` is outside `0..=1`, or when
/// `weight` is not finite.
pub fn stage_shaping(
    max_stage_reward: u8,
    weight: f32,
    best_before: u8,
    stage_rewards: &[u8],
    discount: f32,
    episode_ended: bool,
) -> Result<f32, Error> {
    if max_stage_reward == 0
        || best_before > max_stage_reward
        || !(0.0..=1.0).contains(&discount)
        || !weight.is_finite()
    {
        return Err(Error::InvalidRewardArgument);
    }
    check_stages(stage_rewards, max_stage_reward)?;
    let best_after = best_stage(best_before, stage_rewards);
    let max = max_stage_reward as f32;
    let before = best_before as f32 / max;
    let after = if episode_ended { 0.0 } else { best_after as f32 / max };
    Ok(weight * (discount * after - before))
}
