//! A policy's summary in an eval file: [`PolicySummary`], computed from
//! its episodes ([`summarize`]) and checked against them, and the McNemar
//! tests of the selectors against vanilla ACT ([`mcnemar_against_vanilla`]).

use std::collections::{BTreeMap, BTreeSet};

use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};

use super::stats::{discordant, mcnemar_exact, wilson95};
use crate::numerics::{Cpu, Fingerprint};
use crate::policy::{EpisodeRecord, Policy};

/// Reads an `Option` field that must be present (as `null` or a value):
/// serde would otherwise take a missing field for `None`.
fn present<'de, D, T>(de: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(de)
}

/// Which experiment recorded a policy's episodes, and how.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentStamp {
    /// The experiment file, as the command named it.
    pub file: String,
    /// SHA-256 of the experiment file's bytes.
    pub sha256: String,
    /// The seeds' role: `test`, `validation` or `replication`.
    pub role: String,
    /// The command line that ran it.
    pub command: String,
    /// The commit it ran at (`+dirty` with uncommitted changes; `unknown`
    /// outside a git checkout).
    pub commit: String,
}

impl ExperimentStamp {
    /// True when `self` and `other` name the same experiment file at the same hash.
    pub fn same_file(&self, other: &ExperimentStamp) -> bool {
        (&self.file, &self.sha256) == (&other.file, &other.sha256)
    }
}

/// The summary of one policy's episodes, with the episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySummary {
    /// The experiment whose run recorded these episodes (absent for a
    /// plain `eval`, and in files written before experiments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment: Option<ExperimentStamp>,
    /// SHA-256 of the ACT checkpoint's weights file (absent in files
    /// written before weights were hashed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub act_sha256: Option<String>,
    /// SHA-256 of the selector image or flash binary (adaptive policies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selector_sha256: Option<String>,
    /// What the selector was trained for, when it ran on another task or
    /// ACT with `--allow-selector-mismatch` (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selector_mismatch: Option<String>,
    /// Control steps from a query to its chunk's arrival (`--latency-steps`;
    /// absent for 0, the world that stops, as every file before it had).
    #[serde(default, skip_serializing_if = "crate::policy::episode::is_zero")]
    pub latency_steps: usize,
    /// How the latency was obtained, when measured (`--latency-steps auto`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latency_source: Option<String>,
    /// Mean starved steps per episode (the robot held its last target), under latency.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_starved_steps: Option<f64>,
    /// Temporal-ensembling decay m of an ensembled policy (absent for plain
    /// execution, and in files written before m was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ensemble_m: Option<f64>,
    /// The numerics the episodes ran under (absent in files written before
    /// fingerprints were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numerics: Option<Fingerprint>,
    /// Every CPU the episodes ran on, when `merge` joined shards from more
    /// than one (`numerics` names the first shard's; portable numerics pair
    /// across CPUs); absent otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shard_cpus: Vec<Cpu>,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that reached reward 4.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Wilson 95% interval of the success rate.
    pub wilson95: [f64; 2],
    /// Episodes that held reward 4 for 10 steps.
    pub held_successes: usize,
    /// Mean ACT queries per episode (`None` for no episodes).
    #[serde(deserialize_with = "present")]
    pub mean_act_queries: Option<f64>,
    /// Mean ACT forward samples per episode, for policies whose queries
    /// decode several chunks (the uncertainty cut); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_act_samples: Option<f64>,
    /// Mean steps to the first success over successful episodes.
    #[serde(deserialize_with = "present")]
    pub mean_steps_to_success: Option<f64>,
    /// Decisions per k' (keys are k' in decimal).
    pub k_histogram: BTreeMap<String, usize>,
    /// Entropy of the k' distribution (nats).
    pub k_entropy: f64,
    /// Share of the most frequent k'.
    pub top_k_share: f64,
    /// The episodes, by seed.
    pub per_episode: Vec<EpisodeRecord>,
}

impl PolicySummary {
    /// Checks the counts against the episodes.
    ///
    /// # Errors
    /// Names the field that disagrees.
    pub fn validate(&self) -> Result<()> {
        let n = self.per_episode.len();
        ensure!(self.episodes == n, "episodes is {} but per_episode holds {n}", self.episodes);
        let successes = self.per_episode.iter().filter(|e| e.success).count();
        ensure!(self.successes == successes, "successes is {} but {successes} episodes succeeded", self.successes);
        let held = self.per_episode.iter().filter(|e| e.held_success).count();
        ensure!(self.held_successes == held, "held_successes is {} but {held} episodes held", self.held_successes);
        let mut seeds = BTreeSet::new();
        for e in &self.per_episode {
            ensure!(seeds.insert(e.seed), "per_episode holds seed {} twice", e.seed);
        }
        let decisions: usize = self.per_episode.iter().map(|e| e.ks.len()).sum();
        let histogram_total: usize = self.k_histogram.values().sum();
        ensure!(
            decisions == histogram_total,
            "k_histogram counts {histogram_total} decisions but the episodes hold {decisions}"
        );
        for key in self.k_histogram.keys() {
            key.parse::<u16>().map_err(|_| anyhow::anyhow!("k_histogram key {key:?} is not a chunk length"))?;
        }
        for (field, value) in [
            ("success_rate", self.success_rate),
            ("wilson95[0]", self.wilson95[0]),
            ("wilson95[1]", self.wilson95[1]),
            ("top_k_share", self.top_k_share),
        ] {
            ensure!((0.0..=1.0).contains(&value), "{field} = {value} is not in [0, 1]");
        }
        ensure!(self.k_entropy.is_finite() && self.k_entropy > -1e-12, "k_entropy = {} is not >= 0", self.k_entropy);
        for (field, value) in
            [("mean_act_queries", self.mean_act_queries), ("mean_steps_to_success", self.mean_steps_to_success)]
        {
            if let Some(v) = value {
                ensure!(v.is_finite() && v >= 0.0, "{field} = {v} is not a finite count");
            }
        }
        for (field, hash) in [("act_sha256", &self.act_sha256), ("selector_sha256", &self.selector_sha256)] {
            if let Some(h) = hash {
                ensure!(is_sha256_hex(h), "{field} {h:?} is not a SHA-256 in hex");
            }
        }
        Ok(())
    }

    /// Successes per seed.
    pub fn outcomes(&self) -> BTreeMap<u64, bool> {
        self.per_episode.iter().map(|e| (e.seed, e.success)).collect()
    }

    /// Against `other` on the seeds both ran: (won, lost) pairs, or `None`
    /// when they share no seed.
    pub fn paired_with(&self, other: &PolicySummary) -> Option<(usize, usize)> {
        let theirs = other.outcomes();
        let (ours, them): (Vec<bool>, Vec<bool>) =
            self.outcomes().into_iter().filter_map(|(seed, ok)| theirs.get(&seed).map(|&t| (ok, t))).unzip();
        (!ours.is_empty()).then(|| discordant(&ours, &them))
    }
}

/// Why two recorded numerics do not pair (empty when they do): both
/// absent pair (files from before fingerprints), one absent never does.
pub fn numerics_differences(a: Option<&Fingerprint>, b: Option<&Fingerprint>) -> Vec<String> {
    match (a, b) {
        (None, None) => Vec::new(),
        (Some(a), Some(b)) => a.differences(b),
        (Some(_), None) | (None, Some(_)) => vec!["one was recorded without a numerics fingerprint".into()],
    }
}

/// True for 64 lowercase hex digits.
fn is_sha256_hex(text: &str) -> bool {
    text.len() == 64 && text.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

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
        experiment: None,
        act_sha256: None,
        selector_sha256: None,
        selector_mismatch: None,
        latency_steps: 0,
        latency_source: None,
        mean_starved_steps: if episodes.iter().any(|e| e.starved_steps > 0) {
            mean(episodes.iter().map(|e| e.starved_steps as f64).collect())
        } else {
            None
        },
        ensemble_m: None,
        numerics: None,
        shard_cpus: Vec::new(),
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
            starved_steps: 0,
            late_choices: 0,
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
        policies.get_mut("adaptive_f32").unwrap().numerics =
            Some(crate::act::fingerprint::of(crate::act::kernels::ActKernels::DEFAULT));
        assert!(mcnemar_against_vanilla(&policies, false).is_empty());
        assert_eq!(mcnemar_against_vanilla(&policies, true).len(), 1);
    }
}
