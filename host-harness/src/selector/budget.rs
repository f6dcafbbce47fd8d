//! A query budget instead of a query price (issue 28, part 3).
//!
//! With a fixed cost per ACT query, how many queries a trained selector buys
//! depends on the task and on the run, so its frontier point is wherever it
//! lands. Under a budget the cost is a Lagrange multiplier: after every PPO
//! iteration dual ascent moves it by the rollouts' excess over the target,
//!
//! ```text
//! cost' = max(0, cost + step * (measured - target) / target)
//! ```
//!
//! so the selector is trained to spend `target` queries per episode and is
//! compared with the frontier there. The excess is relative, so one step
//! suits budgets of 5 and of 25 queries alike.

use serde::{Deserialize, Serialize};

/// The default dual step: a selector at twice its budget pays 0.001 more per
/// query after one iteration (the fixed default cost is 0.005 against a
/// success bonus of 1).
pub const DEFAULT_STEP: f32 = 0.001;

/// A target mean number of ACT queries per episode, with its dual step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QueryBudget {
    /// Target mean ACT queries per episode.
    pub queries: f32,
    /// Dual ascent's step on the relative excess.
    pub step: f32,
}

impl QueryBudget {
    /// The query cost of the next iteration, after one whose rollouts ran at
    /// `measured` queries per episode under `cost`.
    pub fn next_cost(&self, cost: f32, measured: f64) -> f32 {
        let excess = (measured - f64::from(self.queries)) / f64::from(self.queries);
        (f64::from(cost) + f64::from(self.step) * excess).max(0.0) as f32
    }
}

/// ACT queries per episode at the rollouts' query rate: an episode of
/// `episode_len` steps over the decisions' mean k'. Training stops an episode
/// at success and evaluation does not, so counting decisions would undercount
/// the queries of successful episodes; the rate does not. (Evaluation counts
/// the last, cut chunk as a whole query: it reports up to one more.)
pub fn queries_per_episode(episode_len: usize, mean_k: f64) -> f64 {
    episode_len as f64 / mean_k.max(1.0)
}

#[cfg(test)]
mod tests {
    use super::{queries_per_episode, QueryBudget};

    #[test]
    fn the_cost_rises_above_the_budget_falls_below_it_and_stays_non_negative() {
        let budget = QueryBudget { queries: 10.0, step: 0.001 };
        assert_eq!(budget.next_cost(0.005, 10.0), 0.005, "at the budget the cost stays");
        assert!((budget.next_cost(0.005, 20.0) - 0.006).abs() < 1e-9, "twice the budget: one step up");
        assert!((budget.next_cost(0.005, 5.0) - 0.0045).abs() < 1e-9, "half the budget: half a step down");
        assert_eq!(budget.next_cost(0.0001, 1.0), 0.0, "never below zero");
    }

    #[test]
    fn queries_follow_the_rate_not_the_decisions() {
        assert_eq!(queries_per_episode(500, 50.0), 10.0);
        assert_eq!(queries_per_episode(400, 100.0), 4.0);
        assert_eq!(queries_per_episode(400, 0.0), 400.0, "a mean k' below 1 (no decision) counts as k' = 1");
    }
}
