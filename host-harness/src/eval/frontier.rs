//! The fixed-schedule frontier of an eval file and each adaptive policy's
//! **matched frontier point**: the `fixed_k<N>_te` rule (ensembled execution,
//! a new query every N steps) with the fewest ACT queries per episode at or
//! above the policy's own, so that the rule never has less compute. The
//! comparison is paired by seed, with the exact McNemar p.

use std::collections::BTreeMap;

use selector_core::Execution;

use super::hull;
pub use super::rules::{rules, NoMatch, RulePoint};
use super::schema::{numerics_differences, EvalDoc, PolicySummary};
use super::stats::{discordant, mcnemar_exact, p_value};
use crate::policy::Policy;

/// An adaptive policy against its matched frontier point, on the seeds both ran.
#[derive(Debug, Clone, PartialEq)]
pub struct Matched {
    /// The rule's name.
    pub rule: String,
    /// Seeds both ran.
    pub episodes: usize,
    /// The policy's successes on those seeds.
    pub policy_successes: usize,
    /// The rule's successes on those seeds.
    pub rule_successes: usize,
    /// The policy's mean queries per episode (all its episodes).
    pub policy_queries: f64,
    /// The rule's mean queries per episode (all its episodes).
    pub rule_queries: f64,
    /// Seeds only the policy solved.
    pub won: usize,
    /// Seeds only the rule solved.
    pub lost: usize,
    /// Exact two-sided McNemar p of `won` against `lost`.
    pub p: f64,
}

impl Matched {
    /// `+won/−lost`.
    pub fn paired(&self) -> String {
        format!("+{}/\u{2212}{}", self.won, self.lost)
    }
}

/// The matched frontier point of policy `name` in `doc`. A rule counts
/// when it ran every seed the policy ran, under numerics that pair with
/// the policy's (or the file pairs numerics on purpose).
///
/// # Errors
/// [`NoMatch`] says why there is none.
pub fn matched(doc: &EvalDoc, name: &str) -> Result<Matched, NoMatch> {
    let policy = &doc.policies[name];
    let queries = policy.mean_act_queries.ok_or(NoMatch::NoQueries)?;
    let outcomes = policy.outcomes();
    let pairs_with = |rule: &PolicySummary| {
        let seeds = rule.outcomes();
        let numerics_pair =
            doc.mixed_numerics || numerics_differences(rule.numerics.as_ref(), policy.numerics.as_ref()).is_empty();
        numerics_pair && outcomes.keys().all(|s| seeds.contains_key(s))
    };
    // Fewest queries at or above the policy's; ties go to the larger N.
    let rule = rules(doc, Execution::Ensembled)
        .into_iter()
        .find(|r| r.queries >= queries && pairs_with(&doc.policies[&r.name]))
        .ok_or(NoMatch::NoRuleAtBudget { queries })?;
    let summary = &doc.policies[&rule.name];
    let rule_outcomes: BTreeMap<u64, bool> = summary.outcomes();
    let a: Vec<bool> = outcomes.values().copied().collect();
    let r: Vec<bool> = outcomes.keys().map(|s| rule_outcomes[s]).collect();
    let (won, lost) = discordant(&a, &r);
    Ok(Matched {
        rule: rule.name,
        episodes: a.len(),
        policy_successes: a.iter().filter(|&&x| x).count(),
        rule_successes: r.iter().filter(|&&x| x).count(),
        policy_queries: queries,
        rule_queries: rule.queries,
        won,
        lost,
        p: mcnemar_exact(won, lost),
    })
}

/// The hull comparison of `name`, in words.
fn hull_text(doc: &EvalDoc, name: &str) -> String {
    match hull::compare(doc, name) {
        Ok(h) => format!(
            "vs the hull at its queries ({}: {:.1}%): {} pp",
            h.mixture(),
            100.0 * h.hull.success_rate,
            h.difference_pp()
        ),
        Err(_) => "no hull point at its queries".to_string(),
    }
}

/// Every policy of `doc` that chooses k' (selectors, the oracle) with its matched point (or why it has none),
/// in reading order.
pub fn matched_all(doc: &EvalDoc) -> Vec<(String, Result<Matched, NoMatch>)> {
    doc.ordered_policies()
        .into_iter()
        .filter(|n| Policy::parse(n).is_ok_and(|p| p.traits().chooses_k))
        .map(|n| (n.to_string(), matched(doc, n)))
        .collect()
}

/// One line per adaptive policy: the policy, its matched rule, the paired
/// difference and p (what `host-harness frontier` and `cargo xtask run` print).
pub fn report_lines(doc: &EvalDoc) -> Vec<String> {
    matched_all(doc)
        .into_iter()
        .map(|(name, m)| match m {
            Ok(m) => format!(
                "{name}: {}/{} ({:.1} queries) vs matched {}: {}/{} ({:.1} queries), paired {}, McNemar p = {}; {}",
                m.policy_successes,
                m.episodes,
                m.policy_queries,
                m.rule,
                m.rule_successes,
                m.episodes,
                m.rule_queries,
                m.paired(),
                p_value(m.p),
                hull_text(doc, &name)
            ),
            Err(NoMatch::NoQueries) => format!("{name}: no episodes"),
            Err(NoMatch::NoRuleAtBudget { queries }) => format!(
                "{name}: no fixed_k<N>_te rule in the file uses {queries:.1} queries or more on its seeds \
                 (evaluate fixed_k<N>_te with a smaller N)"
            ),
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::eval::schema::{EpisodeRecord, PolicyIdentity};

    /// An episode of `seed` with `queries` decisions of k' = 1, a success or not.
    pub(crate) fn episode(seed: u64, success: bool, queries: usize) -> EpisodeRecord {
        EpisodeRecord {
            seed,
            max_reward: if success { 4 } else { 2 },
            success,
            held_success: success,
            queries,
            steps: 400,
            steps_to_success: success.then_some(200),
            ks: vec![1; queries],
            decision_stages: vec![0; queries],
            targets_hash: seed,
            act_samples: None,
            starved_steps: 0,
            late_choices: 0,
        }
    }

    fn doc(rows: &[(&str, usize, &[bool])]) -> EvalDoc {
        let mut doc = EvalDoc::new("sim_insertion_scripted", 0);
        for &(name, queries, outcomes) in rows {
            let eps = outcomes.iter().enumerate().map(|(s, &ok)| episode(s as u64, ok, queries)).collect();
            doc.set_policy(name, eps, PolicyIdentity::default(), None);
        }
        doc
    }

    #[test]
    fn the_matched_rule_is_the_cheapest_with_at_least_the_policys_queries() {
        let d = doc(&[
            ("adaptive_te", 7, &[true, true, false, true]),
            ("fixed_k100_te", 4, &[true, true, true, true]),
            ("fixed_k50_te", 8, &[false, true, true, false]),
            ("fixed_k20_te", 20, &[true, true, true, true]),
            ("fixed_k70", 6, &[true, true, true, true]),
        ]);
        let m = matched(&d, "adaptive_te").unwrap();
        assert_eq!(m.rule, "fixed_k50_te", "fewest queries >= 7, never the cheaper k100_te nor a plain rule");
        assert_eq!((m.won, m.lost, m.policy_successes, m.rule_successes), (2, 1, 3, 2));
        assert_eq!(m.p, mcnemar_exact(2, 1));
        assert_eq!(m.paired(), "+2/\u{2212}1");
    }

    #[test]
    fn a_rule_must_have_the_policys_seeds_and_its_numerics() {
        let mut d = doc(&[("adaptive_f32", 7, &[true, false]), ("fixed_k50_te", 8, &[true, true])]);
        let mut short = d.policies["fixed_k50_te"].per_episode.clone();
        short.pop();
        d.set_policy("fixed_k40_te", short, PolicyIdentity::default(), None);
        d.set_policy("fixed_k30_te", d.policies["fixed_k50_te"].per_episode.clone(), PolicyIdentity::default(), None);
        // k40 ran one seed only; k30 has the seeds but not the numerics.
        d.policies.get_mut("fixed_k30_te").unwrap().numerics =
            Some(crate::act::fingerprint::of(crate::act::kernels::ActKernels::DEFAULT));
        assert_eq!(matched(&d, "adaptive_f32").unwrap().rule, "fixed_k50_te");
        d.policies.remove("fixed_k50_te");
        assert_eq!(matched(&d, "adaptive_f32"), Err(NoMatch::NoRuleAtBudget { queries: 7.0 }));
        d.mixed_numerics = true;
        assert_eq!(matched(&d, "adaptive_f32").unwrap().rule, "fixed_k30_te");
    }

    #[test]
    fn rules_sort_by_queries_and_keep_one_family() {
        let d = doc(&[("fixed_k10_te", 40, &[true]), ("fixed_k100_te", 4, &[true]), ("fixed_k10", 40, &[false])]);
        let te: Vec<_> = rules(&d, Execution::Ensembled).into_iter().map(|r| r.name).collect();
        assert_eq!(te, ["fixed_k100_te", "fixed_k10_te"]);
        assert_eq!(rules(&d, Execution::Plain).len(), 1);
        assert_eq!(report_lines(&d), Vec::<String>::new(), "no adaptive rows, no lines");
    }
}
