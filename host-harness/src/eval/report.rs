//! Per-policy summaries and the McNemar tests of an eval file.

use std::collections::BTreeMap;

use super::schema::{numerics_differences, EpisodeRecord, PolicySummary};
use super::stats::{discordant, mcnemar_exact, wilson95};
use crate::policy::Policy;

/// The summary of one policy's episodes (no weight hashes: the caller sets them).
pub fn summarize(episodes: &[EpisodeRecord]) -> PolicySummary {
    let n = episodes.len();
    let successes = episodes.iter().filter(|e| e.success).count();
    let held_successes = episodes.iter().filter(|e| e.held_success).count();
    let (lo, hi) = wilson95(successes, n);
    let mean = |values: Vec<f64>| -> Option<f64> {
        (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
    };
    let mut by_k: BTreeMap<u16, usize> = BTreeMap::new();
    for e in episodes {
        for &k in &e.ks {
            *by_k.entry(k).or_default() += 1;
        }
    }
    let decisions: usize = by_k.values().sum();
    let entropy: f64 = by_k
        .values()
        .map(|&c| {
            let p = c as f64 / decisions.max(1) as f64;
            -p * p.ln()
        })
        .sum();
    let top_k_share = by_k.values().max().map_or(0.0, |&c| c as f64 / decisions.max(1) as f64);
    PolicySummary {
        act_sha256: None,
        selector_sha256: None,
        ensemble_m: None,
        numerics: None,
        episodes: n,
        successes,
        success_rate: if n > 0 { successes as f64 / n as f64 } else { 0.0 },
        wilson95: [lo, hi],
        held_successes,
        mean_act_queries: mean(episodes.iter().map(|e| e.queries as f64).collect()),
        mean_act_samples: if episodes.iter().any(|e| e.act_samples.is_some()) {
            mean(episodes.iter().map(|e| e.act_samples.unwrap_or(e.queries) as f64).collect())
        } else {
            None
        },
        mean_steps_to_success: mean(episodes.iter().filter_map(|e| e.steps_to_success.map(|s| s as f64)).collect()),
        k_histogram: by_k.iter().map(|(k, c)| (k.to_string(), *c)).collect(),
        // One k' only gives -0.0 (a sum of -1 * ln 1); say 0.
        k_entropy: entropy + 0.0,
        top_k_share,
        per_episode: episodes.to_vec(),
    }
}

/// The exact McNemar p of every adaptive policy against `fixed_k100`, on
/// the seeds both ran, keyed `NAME_vs_vanilla`; empty without `fixed_k100`.
/// A policy whose numerics do not pair with vanilla's gets no test unless
/// `mixed_numerics` (the user paired them on purpose).
pub fn mcnemar_against_vanilla(
    policies: &BTreeMap<String, PolicySummary>,
    mixed_numerics: bool,
) -> BTreeMap<String, f64> {
    let mut tests = BTreeMap::new();
    let Some(vanilla_summary) = policies.get("fixed_k100") else { return tests };
    let vanilla = vanilla_summary.outcomes();
    for (name, summary) in policies {
        if !Policy::parse(name).is_ok_and(|p| p.is_selector()) {
            continue;
        }
        let paired = numerics_differences(summary.numerics.as_ref(), vanilla_summary.numerics.as_ref()).is_empty();
        if !paired && !mixed_numerics {
            continue;
        }
        let adaptive = summary.outcomes();
        let seeds: Vec<u64> = adaptive.keys().filter(|s| vanilla.contains_key(s)).copied().collect();
        let a: Vec<bool> = seeds.iter().map(|s| adaptive[s]).collect();
        let v: Vec<bool> = seeds.iter().map(|s| vanilla[s]).collect();
        let (b, c) = discordant(&a, &v);
        tests.insert(format!("{name}_vs_vanilla"), mcnemar_exact(b, c));
    }
    tests
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(seed: u64, success: bool, ks: Vec<u16>) -> EpisodeRecord {
        EpisodeRecord {
            seed,
            max_reward: if success { 4 } else { 2 },
            success,
            held_success: success,
            queries: ks.len(),
            steps: 400,
            steps_to_success: success.then_some(200),
            decision_stages: vec![0; ks.len()],
            ks,
            targets_hash: seed,
            act_samples: None,
        }
    }

    #[test]
    fn a_single_chunk_length_has_zero_entropy_not_minus_zero() {
        let s = summarize(&[episode(1, true, vec![100, 100]), episode(2, false, vec![100])]);
        assert_eq!(s.k_entropy.to_bits(), 0f64.to_bits());
        assert_eq!((s.episodes, s.successes, s.held_successes), (2, 1, 1));
        assert_eq!(s.k_histogram, BTreeMap::from([("100".to_string(), 3)]));
        assert_eq!(s.mean_act_queries, Some(1.5));
        s.validate().unwrap();
    }

    #[test]
    fn mcnemar_pairs_adaptive_policies_with_vanilla_by_seed() {
        let mut policies = BTreeMap::new();
        let vanilla: Vec<_> = (0..10).map(|s| episode(s, false, vec![100])).collect();
        let adaptive: Vec<_> = (0..10).map(|s| episode(s, true, vec![30])).collect();
        policies.insert("fixed_k100".to_string(), summarize(&vanilla));
        policies.insert("adaptive_f32".to_string(), summarize(&adaptive));
        policies.insert("fixed_k30".to_string(), summarize(&adaptive));
        let tests = mcnemar_against_vanilla(&policies, false);
        assert_eq!(tests.keys().collect::<Vec<_>>(), ["adaptive_f32_vs_vanilla"]);
        assert!((tests["adaptive_f32_vs_vanilla"] - mcnemar_exact(10, 0)).abs() < 1e-15);
        // Recorded under other numerics than vanilla: no paired test, unless
        // the file pairs them on purpose.
        policies.get_mut("adaptive_f32").unwrap().numerics = Some(crate::numerics::Fingerprint::this_process());
        assert!(mcnemar_against_vanilla(&policies, false).is_empty());
        assert_eq!(mcnemar_against_vanilla(&policies, true).len(), 1);
    }
}
