//! The eval file, typed: what `eval` writes and `table`, `plot` and `merge`
//! read.
//!
//! ```text
//! { "task", "seed_start", ["purpose"], ["shard": { index, count, episodes }],
//!   ["mixed_numerics": true],
//!   "policies": { NAME: { ["act_sha256"], ["numerics": Fingerprint], episodes, successes, success_rate,
//!                         wilson95: [lo, hi], held_successes, mean_act_queries,
//!                         mean_steps_to_success, k_histogram, k_entropy,
//!                         top_k_share, per_episode: [EpisodeRecord],
//!                         ["selector_sha256"] } },
//!   "mcnemar_p": { "NAME_vs_vanilla": p } }
//! ```
//!
//! Files are written with sorted keys (the committed layout), and
//! [`EvalDoc::load`] checks every field: a missing or malformed one is an
//! error naming the file and the field, never a default.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::Path;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

use crate::numerics::Fingerprint;
use crate::policy::name::Decay;
use crate::policy::{Policy, ACT_M};

/// Reads an `Option` field that must be present (as `null` or a value):
/// serde would otherwise take a missing field for `None`.
fn present<'de, D, T>(de: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(de)
}

pub use crate::policy::EpisodeRecord;

/// The summary of one policy's episodes, with the episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySummary {
    /// SHA-256 of the ACT checkpoint's weights file (absent in files
    /// written before weights were hashed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub act_sha256: Option<String>,
    /// SHA-256 of the selector image or flash binary (adaptive policies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selector_sha256: Option<String>,
    /// Temporal-ensembling decay m of an ensembled policy (absent for plain
    /// execution, and in files written before m was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ensemble_m: Option<f64>,
    /// The numerics the episodes ran under (absent in files written before
    /// fingerprints were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numerics: Option<Fingerprint>,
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

/// Which part of an evaluation a shard file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardInfo {
    /// This shard's index, below `count`.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
    /// Episodes of the whole evaluation (seeds `seed_start..seed_start + episodes`).
    pub episodes: usize,
}

impl fmt::Display for ShardInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "shard {}/{} of {} episodes", self.index, self.count, self.episodes)
    }
}

/// An eval file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalDoc {
    /// Task id.
    pub task: String,
    /// First seed: episode i ran from seed `seed_start + i`.
    pub seed_start: u64,
    /// Free text saying what the file is for (validation files have it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub purpose: Option<String>,
    /// Set in a shard file (`eval --shard`), absent in a whole evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardInfo>,
    /// Set when a user paired policies run under different numerics on
    /// purpose (`--allow-mixed-numerics`): the table then says so.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub mixed_numerics: bool,
    /// The policies by name.
    pub policies: BTreeMap<String, PolicySummary>,
    /// Exact McNemar p of each adaptive policy against `fixed_k100`, on the
    /// seeds both ran.
    pub mcnemar_p: BTreeMap<String, f64>,
}

impl EvalDoc {
    /// An empty document.
    pub fn new(task: &str, seed_start: u64) -> Self {
        Self {
            task: task.to_string(),
            seed_start,
            purpose: None,
            shard: None,
            mixed_numerics: false,
            policies: BTreeMap::new(),
            mcnemar_p: BTreeMap::new(),
        }
    }

    /// Reads and validates the eval file `path`.
    ///
    /// # Errors
    /// Names the file, and the field where one is missing, malformed or
    /// inconsistent with the episodes (see [`EvalDoc::validate`]).
    pub fn load(path: &Path) -> Result<Self> {
        let doc: EvalDoc = crate::json_file::read(path)?;
        doc.validate().with_context(|| format!("{} is not a valid eval file", path.display()))?;
        Ok(doc)
    }

    /// The document at `path`, or a new empty one for `task` and
    /// `seed_start` when the file does not exist.
    ///
    /// # Errors
    /// As [`EvalDoc::load`], and when the file holds another task or first seed.
    pub fn load_or_new(path: &Path, task: &str, seed_start: u64) -> Result<Self> {
        if !path.exists() {
            return Ok(Self::new(task, seed_start));
        }
        let doc = Self::load(path)?;
        ensure!(doc.task == task, "{} holds task {}, not {task}; use another --out", path.display(), doc.task);
        ensure!(
            doc.seed_start == seed_start,
            "{} was evaluated from seed {}, not {seed_start}; pass --seed-start {} or use another --out",
            path.display(),
            doc.seed_start,
            doc.seed_start
        );
        Ok(doc)
    }

    /// Checks that every policy name is known and every summary agrees with
    /// its episodes.
    ///
    /// # Errors
    /// Names the policy and the field that is wrong.
    pub fn validate(&self) -> Result<()> {
        for (name, p) in &self.policies {
            Policy::parse(name).with_context(|| format!("policies.{name}"))?;
            p.validate().with_context(|| format!("policies.{name}"))?;
            for e in &p.per_episode {
                ensure!(
                    e.seed >= self.seed_start,
                    "policies.{name}.per_episode: seed {} is below seed_start {}",
                    e.seed,
                    self.seed_start
                );
            }
        }
        for (key, p) in &self.mcnemar_p {
            ensure!((0.0..=1.0).contains(p), "mcnemar_p.{key} = {p} is not a probability");
        }
        Ok(())
    }

    /// Writes the document to `path` atomically, with sorted keys.
    ///
    /// # Errors
    /// Names the file that cannot be written.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::json_file::write_bytes_atomic(path, self.to_text()?.as_bytes())
    }

    /// The file's text: pretty JSON with sorted keys and a final newline.
    ///
    /// # Errors
    /// When a value does not serialise (never for a validated document).
    pub fn to_text(&self) -> Result<String> {
        crate::json_file::to_sorted_text(self)
    }

    /// Sets policy `name` to `episodes` (sorted by seed) with the weight
    /// hashes and numerics given, then recomputes the McNemar tests.
    pub fn set_policy(
        &mut self,
        name: &str,
        mut episodes: Vec<EpisodeRecord>,
        hashes: PolicyIdentity,
        numerics: Option<Fingerprint>,
    ) {
        episodes.sort_by_key(|e| e.seed);
        let mut summary = super::report::summarize(&episodes);
        summary.act_sha256 = hashes.act;
        summary.selector_sha256 = hashes.selector;
        summary.ensemble_m = hashes.ensemble_m;
        summary.numerics = numerics;
        self.policies.insert(name.to_string(), summary);
        self.mcnemar_p = super::report::mcnemar_against_vanilla(&self.policies, self.mixed_numerics);
    }

    /// Why `numerics` may not join this file's policies other than those in
    /// `except`: one line per policy whose numerics differ, with the fields;
    /// empty when all pair. A policy recorded without numerics never pairs
    /// with one that has them.
    pub fn numerics_conflicts(&self, numerics: Option<&Fingerprint>, except: &BTreeSet<&str>) -> Vec<String> {
        self.policies
            .iter()
            .filter(|(name, _)| !except.contains(name.as_str()))
            .filter_map(|(name, p)| {
                let why = numerics_differences(p.numerics.as_ref(), numerics);
                (!why.is_empty()).then(|| format!("{name} ({})", why.join("; ")))
            })
            .collect()
    }

    /// The policy names in reading order: vanilla ACT, the other fixed
    /// lengths (long to short), temporal ensembling, the adaptive policies,
    /// then any other name alphabetically.
    pub fn ordered_policies(&self) -> Vec<&str> {
        let mut names: Vec<&str> = self.policies.keys().map(String::as_str).collect();
        names.sort_by_key(|n| (reading_rank(n), *n));
        names
    }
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

/// What a policy ran with, beyond its name: the weights and the settings
/// that change an episode's outcome. Resume and merge pair only equal ones.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolicyIdentity {
    /// SHA-256 of the ACT weights file.
    pub act: Option<String>,
    /// SHA-256 of the selector image or flash binary.
    pub selector: Option<String>,
    /// Temporal-ensembling decay m of an ensembled policy (`None`: plain).
    pub ensemble_m: Option<f64>,
}

impl PolicyIdentity {
    /// The identity recorded in `summary` of policy `name`. Files from before
    /// m was recorded lack it: an ensembled policy other than
    /// `temporal_ensemble` then ran ACT's m (no other value reached it), and
    /// `temporal_ensemble`'s m is unknown (`None`, so it pairs with no run
    /// that records m).
    pub fn of(name: &str, summary: &PolicySummary) -> Self {
        let ensemble_m = summary.ensemble_m.or_else(|| match Policy::parse(name).map(|p| p.traits().decay) {
            Ok(Decay::Flag | Decay::Act) => Some(ACT_M),
            _ => None,
        });
        Self { act: summary.act_sha256.clone(), selector: summary.selector_sha256.clone(), ensemble_m }
    }
}

/// Names in reading order (see [`EvalDoc::ordered_policies`]).
const READING_ORDER: [&str; 12] = [
    "fixed_k100",
    "fixed_k90",
    "fixed_k70",
    "fixed_k50",
    "fixed_k30",
    "fixed_k1",
    "temporal_ensemble",
    "adaptive_f32",
    "adaptive_q8",
    "adaptive_mcu",
    "adaptive_te",
    "adaptive_mcu_te",
];

/// Rank of `name` in reading order: the canonical names first, in order,
/// then everything else.
fn reading_rank(name: &str) -> usize {
    READING_ORDER.iter().position(|n| *n == name).unwrap_or(READING_ORDER.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reading_order_puts_canonical_names_first() {
        let mut doc = EvalDoc::new("sim_transfer_cube_scripted", 100_000);
        for name in ["adaptive_q8_x", "adaptive_f32", "temporal_ensemble", "fixed_k30", "fixed_k100", "adaptive_mcu"] {
            doc.set_policy(name, Vec::new(), PolicyIdentity::default(), None);
        }
        assert_eq!(
            doc.ordered_policies(),
            ["fixed_k100", "fixed_k30", "temporal_ensemble", "adaptive_f32", "adaptive_mcu", "adaptive_q8_x"]
        );
    }
}

#[cfg(test)]
mod committed_files {
    use super::EvalDoc;

    /// Every committed eval file loads, validates, and is written back byte
    /// for byte as it is: the typed schema holds everything the files hold.
    #[test]
    fn committed_eval_files_round_trip_byte_for_byte() {
        let results = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../results");
        let mut checked = 0;
        let task_dirs = |root: std::path::PathBuf| std::fs::read_dir(root).unwrap().map(|e| e.unwrap().path());
        for dir in task_dirs(results.clone()).chain(task_dirs(results.join("history"))) {
            for name in ["eval.json", "validation.json"] {
                let path = dir.join(name);
                if !path.is_file() {
                    continue;
                }
                let doc = EvalDoc::load(&path).unwrap();
                if name == "eval.json" {
                    let (ours, theirs) = (doc.to_text().unwrap(), std::fs::read_to_string(&path).unwrap());
                    let first = ours.lines().zip(theirs.lines()).position(|(a, b)| a != b);
                    assert!(
                        ours == theirs,
                        "{} line {first:?}: {:?}",
                        path.display(),
                        first.map(|i| (ours.lines().nth(i), theirs.lines().nth(i)))
                    );
                }
                checked += 1;
            }
        }
        assert!(checked >= 6, "only {checked} committed eval files found");
    }

    /// A damaged file is an error naming the file and the field, never a default.
    #[test]
    fn a_missing_or_malformed_field_is_named() {
        let dir = std::env::temp_dir().join(format!("hh-schema-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("eval.json");
        let good = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../results/history/sim_transfer_cube_human/eval.json"),
        )
        .unwrap();
        for (from, to, want) in [
            ("\"mean_act_queries\": 5.96,", "", "missing field `mean_act_queries`"),
            ("\"held_successes\": 168,", "\"held_successes\": \"168\",", "policies.adaptive_f32.held_successes"),
            ("\"successes\": 168,", "\"successes\": 169,", "successes is 169"),
            ("\"seed_start\": 100000,", "", "missing field `seed_start`"),
        ] {
            assert!(good.contains(from), "{from}");
            std::fs::write(&path, good.replacen(from, to, 1)).unwrap();
            let err = match EvalDoc::load(&path) {
                Ok(_) => panic!("{want}: the damaged file was accepted"),
                Err(e) => format!("{e:#}"),
            };
            assert!(err.contains("eval.json") && err.contains(want), "{want}: {err}");
        }
        std::fs::write(&path, &good[..good.len() / 2]).unwrap();
        assert!(format!("{:#}", EvalDoc::load(&path).unwrap_err()).contains("eval.json"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
