//! PPO-clip with GAE(lambda) for the selector, after CleanRL's `ppo.py`: the
//! whole algorithm in [`update`], every equation written out, every
//! hyperparameter in [`PpoConfig`].
//!
//! One decision is one transition. Its `discount` is gamma for the paper's
//! per-decision reward, or gamma^k' for the semi-Markov reward (the chunk ran
//! k' control steps), so GAE here takes a per-transition discount:
//!
//! ```text
//! delta_t = r_t + d_t * V(s_{t+1}) * (1 - done_t) - V(s_t)
//! A_t     = delta_t + d_t * lambda * (1 - done_t) * A_{t+1}
//! R_t     = A_t + V(s_t)
//! ```
//!
//! Dropout is off both when a rollout samples k' and when the update
//! recomputes the log-probabilities: the policy PPO optimises is the one it
//! sampled (and the one exported), so the ratio of the first minibatch of
//! the first epoch is exactly 1 and the clip acts on the update, not on
//! dropout noise. The selector's dropout layers are therefore inert in PPO
//! training; they stay in the network for the paper's architecture.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use crate::optim::AdamW;

use super::network::SelectorNet;

/// PPO hyperparameters. Defaults follow CleanRL's `ppo.py` and
/// Stable-Baselines3 where they agree.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PpoConfig {
    /// Adam learning rate (CleanRL 2.5e-4).
    pub learning_rate: f64,
    /// Adam's denominator epsilon (CleanRL 1e-5).
    #[serde(default = "cleanrl_adam_eps")]
    pub adam_eps: f64,
    /// Linearly anneal the learning rate to 0 over training (CleanRL: on).
    pub anneal_lr: bool,
    /// Discount per control step (0.99).
    pub gamma: f64,
    /// GAE lambda (0.95).
    pub gae_lambda: f64,
    /// Minibatches per epoch (4).
    pub num_minibatches: usize,
    /// Epochs over each rollout (4).
    pub update_epochs: usize,
    /// Normalise advantages per minibatch (on).
    pub norm_adv: bool,
    /// Surrogate clipping epsilon (0.2).
    pub clip_coef: f64,
    /// Clip the value loss around the old values (on).
    pub clip_vloss: bool,
    /// Entropy bonus weight (0.01).
    pub ent_coef: f64,
    /// Value loss weight (0.5).
    pub vf_coef: f64,
    /// Global gradient-norm clip (0.5).
    pub max_grad_norm: f64,
    /// Stop the epochs early once the approximate KL exceeds this (off).
    pub target_kl: Option<f64>,
}

/// CleanRL's Adam epsilon; runs configured before it was a field used 1e-8
/// (tch's default) but are read with this one.
fn cleanrl_adam_eps() -> f64 {
    1e-5
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            learning_rate: 2.5e-4,
            adam_eps: cleanrl_adam_eps(),
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            num_minibatches: 4,
            update_epochs: 4,
            norm_adv: true,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: None,
        }
    }
}

/// One decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Selector features, D values.
    pub features: Vec<f32>,
    /// Chosen candidate index.
    pub action: i64,
    /// log pi_old(action | features), from rollout time (dropout off).
    pub log_prob: f32,
    /// V_old(features).
    pub value: f32,
    /// Reward of the executed chunk.
    pub reward: f32,
    /// Discount to the next decision: gamma, or gamma^k' (semi-Markov).
    pub discount: f32,
    /// Whether the episode ended with this chunk.
    pub done: bool,
}

/// One environment's consecutive decisions, and the value estimate after the
/// last one (used only if it is not terminal).
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    /// Decisions in order.
    pub steps: Vec<Transition>,
    /// V(s) after the last decision.
    pub last_value: f32,
}

/// GAE(lambda) advantages and returns of one trajectory.
pub fn gae(trajectory: &Trajectory, lambda: f32) -> (Vec<f32>, Vec<f32>) {
    let n = trajectory.steps.len();
    let mut advantages = vec![0.0f32; n];
    let (mut next_value, mut next_advantage) = (trajectory.last_value, 0.0f32);
    for t in (0..n).rev() {
        let s = &trajectory.steps[t];
        let nonterminal = if s.done { 0.0 } else { 1.0 };
        let delta = s.reward + s.discount * next_value * nonterminal - s.value;
        advantages[t] = delta + s.discount * lambda * nonterminal * next_advantage;
        next_value = s.value;
        next_advantage = advantages[t];
    }
    let returns = advantages.iter().zip(&trajectory.steps).map(|(a, s)| a + s.value).collect();
    (advantages, returns)
}

/// What one update did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// Clipped surrogate loss (last minibatch).
    pub policy_loss: f64,
    /// Value loss (last minibatch).
    pub value_loss: f64,
    /// Mean policy entropy (last minibatch).
    pub entropy: f64,
    /// Approximate KL(old || new), the k3 estimator (last minibatch).
    pub approx_kl: f64,
    /// Fraction of ratios outside the clip range, over all minibatches.
    pub clip_fraction: f64,
    /// Epochs run (fewer than configured after a target-KL stop).
    pub epochs: usize,
    /// Largest |ratio - 1| in the first minibatch of the first epoch: 0 up
    /// to rounding, since the update recomputes what the rollout sampled.
    pub first_ratio_error: f64,
}

/// The optimiser PPO steps: Adam (no weight decay) over `vs`, with `cfg`'s
/// learning rate and epsilon.
pub fn optimizer(vs: &tch::nn::VarStore, cfg: &PpoConfig) -> AdamW {
    let mut opt = AdamW::new(vs, cfg.learning_rate, cfg.learning_rate, 0.0, None);
    opt.eps = cfg.adam_eps;
    opt
}

/// One update's batch, flattened over the trajectories: [N, D] features
/// and [N] of everything else, with GAE's advantages and returns.
struct Batch {
    n: usize,
    x: Tensor,
    actions: Tensor,
    logp: Tensor,
    values: Tensor,
    adv: Tensor,
    ret: Tensor,
}

impl Batch {
    /// The batch of `trajectories` (`d` features a step); `None` when empty.
    fn flatten(trajectories: &[Trajectory], gae_lambda: f32, d: i64) -> Option<Self> {
        let (mut feats, mut actions, mut old_logp, mut old_values, mut advs, mut rets) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for traj in trajectories {
            let (a, r) = gae(traj, gae_lambda);
            for ((s, a), r) in traj.steps.iter().zip(a).zip(r) {
                feats.extend_from_slice(&s.features);
                actions.push(s.action);
                old_logp.push(s.log_prob);
                old_values.push(s.value);
                advs.push(a);
                rets.push(r);
            }
        }
        let n = actions.len();
        (n > 0).then(|| Batch {
            n,
            x: Tensor::from_slice(&feats).reshape([n as i64, d]),
            actions: Tensor::from_slice(&actions),
            logp: Tensor::from_slice(&old_logp),
            values: Tensor::from_slice(&old_values),
            adv: Tensor::from_slice(&advs),
            ret: Tensor::from_slice(&rets),
        })
    }
}

/// One PPO update on a batch of trajectories. `seed` fixes the minibatch order.
pub fn update(
    net: &SelectorNet,
    optimizer: &mut AdamW,
    trajectories: &[Trajectory],
    cfg: &PpoConfig,
    seed: u64,
) -> UpdateStats {
    let Some(Batch { n, x: b_x, actions: b_actions, logp: b_logp, values: b_values, adv: b_adv, ret: b_ret }) =
        Batch::flatten(trajectories, cfg.gae_lambda as f32, net.config.input_dim as i64)
    else {
        return UpdateStats::default();
    };

    let minibatch = (n / cfg.num_minibatches.max(1)).max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut order: Vec<i64> = (0..n as i64).collect();
    let mut stats = UpdateStats::default();
    let (mut clipped, mut counted) = (0.0f64, 0usize);
    for epoch in 0..cfg.update_epochs {
        order.shuffle(&mut rng);
        for mb in order.chunks(minibatch) {
            let idx = Tensor::from_slice(mb);
            let x = b_x.index_select(0, &idx);
            let action = b_actions.index_select(0, &idx).unsqueeze(-1);

            // New log-probabilities and entropy, dropout off (as sampled).
            let logits = net.logits(&x, false);
            let log_probs = logits.log_softmax(-1, Kind::Float);
            let new_logp = log_probs.gather(-1, &action, false).squeeze_dim(-1);
            let entropy = -(log_probs.exp() * &log_probs).sum_dim_intlist(-1, false, Kind::Float);

            // ratio = pi_new / pi_old; approx KL = E[(ratio - 1) - log ratio].
            let log_ratio = &new_logp - b_logp.index_select(0, &idx);
            let ratio = log_ratio.exp();
            let approx_kl = tch::no_grad(|| ((&ratio - 1.0) - &log_ratio).mean(Kind::Float).double_value(&[]));
            if epoch == 0 && counted == 0 {
                stats.first_ratio_error = tch::no_grad(|| (&ratio - 1.0).abs().max().double_value(&[]));
            }
            clipped += tch::no_grad(|| {
                (&ratio - 1.0).abs().gt(cfg.clip_coef).to_kind(Kind::Float).sum(Kind::Float).double_value(&[])
            });
            counted += mb.len();

            // Advantages, normalised per minibatch.
            let mut adv = b_adv.index_select(0, &idx);
            if cfg.norm_adv && mb.len() > 1 {
                adv = (&adv - adv.mean(Kind::Float)) / (adv.std(true) + 1e-8);
            }

            // Clipped surrogate: max(-A ratio, -A clip(ratio, 1 - eps, 1 + eps)).
            let pg1 = -&adv * &ratio;
            let pg2 = -&adv * ratio.clamp(1.0 - cfg.clip_coef, 1.0 + cfg.clip_coef);
            let policy_loss = pg1.max_other(&pg2).mean(Kind::Float);

            // Value loss, clipped around the old values.
            let new_value = net.value(&x, false);
            let ret = b_ret.index_select(0, &idx);
            let value_loss = if cfg.clip_vloss {
                let old = b_values.index_select(0, &idx);
                let unclipped = (&new_value - &ret).square();
                let clipped_value = &old + (&new_value - &old).clamp(-cfg.clip_coef, cfg.clip_coef);
                let clipped_sq = (clipped_value - &ret).square();
                unclipped.max_other(&clipped_sq).mean(Kind::Float) * 0.5
            } else {
                (&new_value - &ret).square().mean(Kind::Float) * 0.5
            };

            let entropy_mean = entropy.mean(Kind::Float);
            let loss = &policy_loss - cfg.ent_coef * &entropy_mean + cfg.vf_coef * &value_loss;
            optimizer.backward_step_clipped(&loss, cfg.max_grad_norm);

            stats.policy_loss = policy_loss.double_value(&[]);
            stats.value_loss = value_loss.double_value(&[]);
            stats.entropy = entropy_mean.double_value(&[]);
            stats.approx_kl = approx_kl;
        }
        stats.epochs = epoch + 1;
        if cfg.target_kl.is_some_and(|kl| stats.approx_kl > kl) {
            break;
        }
    }
    stats.clip_fraction = clipped / counted.max(1) as f64;
    stats
}
