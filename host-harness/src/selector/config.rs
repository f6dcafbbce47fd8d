//! Everything a selector training run is configured by, in one leaf module:
//! the presets deserialize into it, and the loop ([`super::train`]), the
//! rollouts, the reward and the checkpoint read it without importing one
//! another.

use selector_core::reward::{RewardConfig, SemiMarkovConfig};
use serde::{Deserialize, Serialize};

use super::budget::QueryBudget;
use super::network::SelectorConfig;
use super::ppo::PpoConfig;

/// Which reward trains the selector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum RewardKind {
    /// The paper's five-term shaped reward, discount gamma per decision.
    Paper,
    /// success_bonus * 1[success] - query_cost, discount gamma^k'.
    SemiMarkov,
}

/// Everything a selector training run is configured by.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectorTrainConfig {
    /// The network.
    pub selector: SelectorConfig,
    /// PPO hyperparameters.
    pub ppo: PpoConfig,
    /// Reward.
    pub reward: RewardKind,
    /// Weight of the semi-Markov reward's potential-based stage shaping
    /// (selector-core's `stage_shaping`); 0 turns it off. Not used by the
    /// paper's reward, which has its own progress term.
    #[serde(default)]
    pub stage_shaping: f32,
    /// The semi-Markov reward's cost per ACT query (selector-core's default
    /// 0.005 against a success bonus of 1). Not used by the paper's reward.
    #[serde(default = "semi_markov_query_cost")]
    pub query_cost: f32,
    /// A target mean number of ACT queries per episode: `query_cost` is then
    /// only the first iteration's cost, and dual ascent moves it after every
    /// iteration (see [`super::budget`]). Semi-Markov reward only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub query_budget: Option<QueryBudget>,
    /// Weight of the paper reward's R_exploration (the paper: 0.5).
    #[serde(default = "paper_exploration_weight")]
    pub exploration_weight: f32,
    /// PPO iterations (the paper's "epochs": 200).
    pub iterations: usize,
    /// Episodes collected per iteration (the paper: 50).
    pub episodes_per_iteration: usize,
    /// Environments run side by side (ACT is batched over them).
    pub num_envs: usize,
    /// Warm-up episodes (random k') that measure the feature normalisation.
    pub warmup_episodes: usize,
    /// End an episode once it succeeds (its reward is then complete).
    pub stop_on_success: bool,
    /// Training seed; rollout episode seeds start at `seed * 1_000_000`.
    pub seed: u64,
    /// Control steps from a query to its chunk's arrival in the rollouts
    /// (`--latency-steps`; absent for 0, the world that stops).
    #[serde(default, skip_serializing_if = "crate::policy::episode::is_zero")]
    pub latency_steps: usize,
}

fn semi_markov_query_cost() -> f32 {
    SemiMarkovConfig::default().query_cost
}

fn paper_exploration_weight() -> f32 {
    RewardConfig::default().exploration_weight
}

impl SelectorTrainConfig {
    /// A configuration for ACT features of dimension `input_dim`.
    pub fn new(input_dim: usize, iterations: usize, episodes_per_iteration: usize) -> Self {
        SelectorTrainConfig {
            selector: SelectorConfig { input_dim, ..SelectorConfig::paper(input_dim / 3) },
            ppo: PpoConfig::default(),
            reward: RewardKind::Paper,
            stage_shaping: 0.0,
            query_cost: semi_markov_query_cost(),
            query_budget: None,
            exploration_weight: paper_exploration_weight(),
            iterations,
            episodes_per_iteration,
            num_envs: 4,
            warmup_episodes: 4,
            stop_on_success: true,
            seed: 1,
            latency_steps: 0,
        }
    }
}
