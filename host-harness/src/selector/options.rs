//! Checks of the selector-training options, shared by the CLI and callers
//! that build a run in code.

use anyhow::{ensure, Result};

use super::budget::{QueryBudget, DEFAULT_STEP};
use super::config::RewardKind;

/// Checks a candidate set: 1 to [`selector_core::MAX_CANDIDATES`] values,
/// strictly ascending, each in `1..=chunk_len`.
///
/// # Errors
/// Says which rule the set breaks.
pub fn check_candidates(candidates: &[u16], chunk_len: u16) -> Result<()> {
    let max = selector_core::MAX_CANDIDATES;
    ensure!((1..=max).contains(&candidates.len()), "--candidates needs 1 to {max} values, got {}", candidates.len());
    ensure!(candidates.windows(2).all(|w| w[0] < w[1]), "--candidates must be strictly ascending: {candidates:?}");
    ensure!(
        candidates.iter().all(|&k| (1..=chunk_len).contains(&k)),
        "--candidates must lie in 1..={chunk_len} (ACT's chunk length): {candidates:?}"
    );
    Ok(())
}

/// Checks that a weight flag's value is finite and not negative.
pub fn check_weight(flag: &str, value: f64) -> Result<()> {
    ensure!(value.is_finite() && value >= 0.0, "{flag} must be a finite number >= 0, got {value}");
    Ok(())
}

/// The reward weights a run uses: `(stage shaping, exploration weight)`,
/// from the flags or their defaults (0, and the paper's 0.5).
///
/// # Errors
/// A weight that is negative or not finite, or one given for the reward
/// that does not use it.
pub fn reward_weights(reward: RewardKind, stage_shaping: Option<f32>, exploration: Option<f32>) -> Result<(f32, f32)> {
    for (flag, weight) in [("--stage-shaping", stage_shaping), ("--exploration-weight", exploration)] {
        if let Some(w) = weight {
            check_weight(flag, w.into())?;
        }
    }
    ensure!(
        stage_shaping.is_none() || reward == RewardKind::SemiMarkov,
        "--stage-shaping shapes the semi-Markov reward: add --reward semi-markov"
    );
    ensure!(
        exploration.is_none() || reward == RewardKind::Paper,
        "--exploration-weight weighs a term of the paper's reward: use --reward paper"
    );
    let paper = selector_core::reward::RewardConfig::default();
    Ok((stage_shaping.unwrap_or(0.0), exploration.unwrap_or(paper.exploration_weight)))
}

/// The semi-Markov reward's cost per ACT query: `cost`, or selector-core's
/// default (0.005) when the flag is absent.
///
/// # Errors
/// A cost that is negative or not finite, or one given for the paper's reward.
pub fn query_cost(reward: RewardKind, cost: Option<f32>) -> Result<f32> {
    if let Some(c) = cost {
        check_weight("--query-cost", c.into())?;
    }
    ensure!(
        cost.is_none() || reward == RewardKind::SemiMarkov,
        "--query-cost is the semi-Markov reward's cost per ACT query: add --reward semi-markov"
    );
    Ok(cost.unwrap_or(selector_core::reward::SemiMarkovConfig::default().query_cost))
}

/// The query budget a run trains to: `queries` ACT queries per episode,
/// dual ascent's step `step` (default [`DEFAULT_STEP`]); none without
/// `--query-budget`.
///
/// # Errors
/// A budget or step that is not a finite number above 0, a step without a
/// budget, or a budget for the paper's reward (it has no query cost).
pub fn query_budget(reward: RewardKind, queries: Option<f32>, step: Option<f32>) -> Result<Option<QueryBudget>> {
    for (flag, value) in [("--query-budget", queries), ("--budget-step", step)] {
        if let Some(v) = value {
            ensure!(v.is_finite() && v > 0.0, "{flag} must be a finite number > 0, got {v}");
        }
    }
    ensure!(step.is_none() || queries.is_some(), "--budget-step moves the cost towards a budget: add --query-budget");
    ensure!(
        queries.is_none() || reward == RewardKind::SemiMarkov,
        "--query-budget moves the semi-Markov reward's query cost: add --reward semi-markov"
    );
    Ok(queries.map(|queries| QueryBudget { queries, step: step.unwrap_or(DEFAULT_STEP) }))
}

#[cfg(test)]
mod tests {
    use super::{check_candidates, query_budget, query_cost, reward_weights};
    use crate::selector::config::RewardKind;

    #[test]
    fn reward_weights_belong_to_their_reward() {
        assert_eq!(reward_weights(RewardKind::Paper, None, None).unwrap(), (0.0, 0.5));
        assert_eq!(reward_weights(RewardKind::SemiMarkov, Some(1.0), None).unwrap(), (1.0, 0.5));
        assert_eq!(reward_weights(RewardKind::Paper, None, Some(2.0)).unwrap(), (0.0, 2.0));
        for (reward, shaping, exploration, why) in [
            (RewardKind::Paper, Some(1.0), None, "add --reward semi-markov"),
            (RewardKind::SemiMarkov, None, Some(2.0), "use --reward paper"),
            (RewardKind::SemiMarkov, Some(-1.0), None, ">= 0"),
            (RewardKind::SemiMarkov, Some(f32::NAN), None, ">= 0"),
            (RewardKind::Paper, None, Some(f32::INFINITY), ">= 0"),
        ] {
            let err = reward_weights(reward, shaping, exploration).unwrap_err().to_string();
            assert!(err.contains(why), "{reward:?} {shaping:?} {exploration:?}: {err}");
        }
    }

    #[test]
    fn the_query_cost_belongs_to_the_semi_markov_reward() {
        assert_eq!(query_cost(RewardKind::SemiMarkov, None).unwrap(), 0.005);
        assert_eq!(query_cost(RewardKind::SemiMarkov, Some(0.001)).unwrap(), 0.001);
        assert_eq!(query_cost(RewardKind::Paper, None).unwrap(), 0.005);
        for (reward, cost, why) in [
            (RewardKind::Paper, Some(0.001), "add --reward semi-markov"),
            (RewardKind::SemiMarkov, Some(-0.001), ">= 0"),
            (RewardKind::SemiMarkov, Some(f32::NAN), ">= 0"),
        ] {
            let err = query_cost(reward, cost).unwrap_err().to_string();
            assert!(err.contains(why), "{reward:?} {cost:?}: {err}");
        }
    }

    #[test]
    fn a_query_budget_is_positive_and_belongs_to_the_semi_markov_reward() {
        assert_eq!(query_budget(RewardKind::SemiMarkov, None, None).unwrap(), None);
        let b = query_budget(RewardKind::SemiMarkov, Some(10.0), None).unwrap().unwrap();
        assert_eq!((b.queries, b.step), (10.0, super::DEFAULT_STEP));
        assert_eq!(query_budget(RewardKind::SemiMarkov, Some(20.0), Some(0.01)).unwrap().unwrap().step, 0.01);
        for (reward, queries, step, why) in [
            (RewardKind::Paper, Some(10.0), None, "add --reward semi-markov"),
            (RewardKind::SemiMarkov, None, Some(0.01), "add --query-budget"),
            (RewardKind::SemiMarkov, Some(0.0), None, "> 0"),
            (RewardKind::SemiMarkov, Some(f32::NAN), None, "> 0"),
            (RewardKind::SemiMarkov, Some(10.0), Some(-1.0), "> 0"),
            (RewardKind::SemiMarkov, Some(10.0), Some(f32::INFINITY), "> 0"),
        ] {
            let err = query_budget(reward, queries, step).unwrap_err().to_string();
            assert!(err.contains(why), "{reward:?} {queries:?} {step:?}: {err}");
        }
    }

    #[test]
    fn candidate_sets_must_be_ascending_and_within_the_chunk() {
        assert!(check_candidates(&[30, 50, 70, 90, 100], 100).is_ok());
        assert!(check_candidates(&[1], 100).is_ok());
        for (bad, why) in [
            (&[][..], "values"),
            (&[50, 30][..], "ascending"),
            (&[30, 30][..], "ascending"),
            (&[0, 30][..], "1..=100"),
            (&[30, 101][..], "1..=100"),
        ] {
            let err = check_candidates(bad, 100).unwrap_err().to_string();
            assert!(err.contains(why), "{bad:?}: {err}");
        }
        assert!(check_candidates(&(1..=17).collect::<Vec<u16>>(), 100).is_err(), "more than MAX_CANDIDATES");
    }
}
