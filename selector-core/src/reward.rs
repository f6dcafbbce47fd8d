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

/// Largest magnitude accepted for a reward weight, bonus, cost, cap or slope.
/// With every field within it (and the ranges in [`RewardConfig::validate`]),
/// each term is below 1e17 in magnitude whatever the chunk, so every reward
/// is a finite f32.
pub const MAX_REWARD_PARAM: f32 = 1.0e6;

fn check_param(field: &'static str, value: f32, low: f32, high: f32) -> Result<(), Error> {
    // `contains` is false for NaN, so NaN is rejected with the out-of-range values.
    if value.is_finite() && (low..=high).contains(&value) {
        Ok(())
    } else {
        Err(Error::InvalidRewardConfig { field })
    }
}

impl RewardConfig {
    /// Checks every field against the range its equation needs: K and the
    /// largest stage reward above 0; the weights and the bonus finite and at
    /// most [`MAX_REWARD_PARAM`] in magnitude; the progress cap in
    /// `(0, MAX_REWARD_PARAM]`; the exploration slope in `[0, MAX_REWARD_PARAM]`;
    /// the exploration centre and floor and the effective threshold, which are
    /// fractions of K or of the bracket, in `[0, 1]`.
    ///
    /// # Errors
    /// [`Error::InvalidRewardConfig`] naming the first field that is not.
    pub fn validate(&self) -> Result<(), Error> {
        const M: f32 = MAX_REWARD_PARAM;
        if self.max_stage_reward == 0 {
            return Err(Error::InvalidRewardConfig { field: "max_stage_reward" });
        }
        if self.chunk_len == 0 {
            return Err(Error::InvalidRewardConfig { field: "chunk_len" });
        }
        check_param("success_bonus", self.success_bonus, -M, M)?;
        check_param("progress_weight", self.progress_weight, -M, M)?;
        check_param("progress_cap", self.progress_cap, f32::MIN_POSITIVE, M)?;
        check_param("exploration_weight", self.exploration_weight, -M, M)?;
        check_param("exploration_center", self.exploration_center, 0.0, 1.0)?;
        check_param("exploration_slope", self.exploration_slope, 0.0, M)?;
        check_param("exploration_floor", self.exploration_floor, 0.0, 1.0)?;
        check_param("effective_threshold", self.effective_threshold, 0.0, 1.0)
    }

    /// This configuration, validated once ([`RewardConfig::validate`]), as a
    /// [`PaperReward`] that computes rewards without checking it again.
    pub fn checked(self) -> Result<PaperReward, Error> {
        PaperReward::new(self)
    }
}

/// A [`RewardConfig`] that passed [`RewardConfig::validate`]: the only way to
/// build one is [`PaperReward::new`], so its rewards are always finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperReward {
    cfg: RewardConfig,
}

impl PaperReward {
    /// Validates `cfg` (see [`RewardConfig::validate`]).
    pub fn new(cfg: RewardConfig) -> Result<Self, Error> {
        cfg.validate()?;
        Ok(PaperReward { cfg })
    }

    /// The validated configuration.
    pub fn config(&self) -> &RewardConfig {
        &self.cfg
    }

    /// The paper's reward (4) and its five terms for one chunk.
    ///
    /// # Errors
    /// [`Error::StageRewardOutOfRange`] for a stage above the maximum;
    /// [`Error::InvalidRewardArgument`] when `k_min <= k <= k_max` does not
    /// hold or more stage rewards than k' are given.
    pub fn reward(&self, outcome: &ChunkOutcome<'_>) -> Result<RewardTerms, Error> {
        terms(&self.cfg, outcome)
    }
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

/// The paper's reward (4) and its five terms: validates `cfg`
/// ([`RewardConfig::validate`]) and computes [`PaperReward::reward`]. A
/// trainer that computes many rewards can validate once with
/// [`RewardConfig::checked`] instead.
///
/// ```
/// use selector_core::reward::{paper_reward, ChunkOutcome, RewardConfig};
///
/// // k' = 50 of K = 100, the stage reaching 2 halfway through.
/// let stages: Vec<u8> = (0..50).map(|i| if i < 25 { 1 } else { 2 }).collect();
/// let outcome = ChunkOutcome { stage_rewards: &stages, k: 50, k_min: 1, k_max: 100, succeeded_before: false };
/// let terms = paper_reward(&RewardConfig::default(), &outcome)?;
/// assert_eq!(terms.raw, 75.0);
/// assert_eq!(terms.progress_ratio, 75.0 / 400.0);
/// assert_eq!(terms.success, 0.0);
/// assert_eq!(terms.efficiency, 0.5);
/// assert_eq!(terms.total, terms.success + terms.progress + terms.efficiency + terms.exploration + terms.effective);
///
/// // A NaN weight is an error, never a NaN reward.
/// let bad = RewardConfig { effective_threshold: f32::NAN, ..RewardConfig::default() };
/// assert!(paper_reward(&bad, &outcome).is_err());
/// # Ok::<(), selector_core::Error>(())
/// ```
pub fn paper_reward(cfg: &RewardConfig, outcome: &ChunkOutcome<'_>) -> Result<RewardTerms, Error> {
    cfg.validate()?;
    terms(cfg, outcome)
}

/// The five terms, for a validated `cfg`.
fn terms(cfg: &RewardConfig, outcome: &ChunkOutcome<'_>) -> Result<RewardTerms, Error> {
    let ChunkOutcome { stage_rewards, k, k_min, k_max, succeeded_before } = *outcome;
    if k_min > k_max || k < k_min || k > k_max || stage_rewards.len() > k as usize {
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
    if !total.is_finite() {
        // Unreachable with a validated config (see MAX_REWARD_PARAM); kept so
        // that no change to the equations can ever return a non-finite reward.
        return Err(Error::InvalidRewardArgument);
    }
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

impl SemiMarkovConfig {
    /// Checks the fields: the largest stage reward above 0, the bonus and the
    /// query cost finite and at most [`MAX_REWARD_PARAM`] in magnitude.
    ///
    /// # Errors
    /// [`Error::InvalidRewardConfig`] naming the first field that is not.
    pub fn validate(&self) -> Result<(), Error> {
        if self.max_stage_reward == 0 {
            return Err(Error::InvalidRewardConfig { field: "max_stage_reward" });
        }
        check_param("success_bonus", self.success_bonus, -MAX_REWARD_PARAM, MAX_REWARD_PARAM)?;
        check_param("query_cost", self.query_cost, -MAX_REWARD_PARAM, MAX_REWARD_PARAM)
    }

    /// This configuration, validated once, as a [`SemiMarkovReward`].
    pub fn checked(self) -> Result<SemiMarkovReward, Error> {
        SemiMarkovReward::new(self)
    }
}

/// A [`SemiMarkovConfig`] that passed [`SemiMarkovConfig::validate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SemiMarkovReward {
    cfg: SemiMarkovConfig,
}

impl SemiMarkovReward {
    /// Validates `cfg`.
    pub fn new(cfg: SemiMarkovConfig) -> Result<Self, Error> {
        cfg.validate()?;
        Ok(SemiMarkovReward { cfg })
    }

    /// The validated configuration.
    pub fn config(&self) -> &SemiMarkovConfig {
        &self.cfg
    }

    /// `success_bonus * 1[first success in chunk] - query_cost`.
    pub fn reward(&self, stage_rewards: &[u8], succeeded_before: bool) -> Result<f32, Error> {
        let cfg = &self.cfg;
        check_stages(stage_rewards, cfg.max_stage_reward)?;
        let bonus =
            if first_success(stage_rewards, cfg.max_stage_reward, succeeded_before) { cfg.success_bonus } else { 0.0 };
        Ok(bonus - cfg.query_cost)
    }
}

/// `success_bonus * 1[first success in chunk] - query_cost`. The trainer
/// discounts it by `gamma^k'`. Validates `cfg` ([`SemiMarkovConfig::validate`]),
/// so a NaN cost or bonus is an error, never a NaN reward.
///
/// ```
/// use selector_core::reward::{semi_markov_reward, SemiMarkovConfig};
///
/// let cfg = SemiMarkovConfig::default(); // bonus 1, cost 0.005
/// assert_eq!(semi_markov_reward(&cfg, &[3, 4], false)?, 1.0 - 0.005);
/// assert_eq!(semi_markov_reward(&cfg, &[4, 4], true)?, -0.005); // succeeded before: no bonus
/// let nan = SemiMarkovConfig { query_cost: f32::NAN, ..cfg };
/// assert!(semi_markov_reward(&nan, &[1], false).is_err());
/// # Ok::<(), selector_core::Error>(())
/// ```
pub fn semi_markov_reward(cfg: &SemiMarkovConfig, stage_rewards: &[u8], succeeded_before: bool) -> Result<f32, Error> {
    SemiMarkovReward::new(*cfg)?.reward(stage_rewards, succeeded_before)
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
