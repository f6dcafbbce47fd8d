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

pub use super::summary::{numerics_differences, ExperimentStamp, PolicySummary};
pub use crate::policy::EpisodeRecord;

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
    /// Set when a user put policies of different ACTs in one file on
    /// purpose (`--allow-mixed-acts`): the table then says so. Without it a
    /// file holds one ACT's policies (checked on read).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub mixed_acts: bool,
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
            mixed_acts: false,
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
        let doc: EvalDoc = guarded_io::input::read_json(path, "an eval file (written by `host-harness eval`)")?;
        doc.validate().with_context(|| format!("{} is not a valid eval file", path.display()))?;
        if let Some(named) = task_named_by(path) {
            ensure!(
                doc.task == named,
                "{} holds task {}, but its place names task {named}; it would be read against the wrong \
                 task's frontier: move it under its own task, or correct its `task`",
                path.display(),
                doc.task
            );
        }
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
        let latencies: BTreeSet<usize> = self.policies.values().map(|p| p.latency_steps).collect();
        ensure!(
            latencies.len() <= 1,
            "the policies ran at {} latencies ({latencies:?} control steps); one eval file holds one latency",
            latencies.len()
        );
        let acts: BTreeSet<&str> = self.policies.values().filter_map(|p| p.act_sha256.as_deref()).collect();
        ensure!(
            acts.len() <= 1 || self.mixed_acts,
            "the policies ran {} different ACTs ({}), and the file is not marked `mixed_acts`: its pairs would \
             compare different models. Split it by ACT",
            acts.len(),
            acts.iter().map(|a| &a[..a.len().min(12)]).collect::<Vec<_>>().join(", ")
        );
        for (key, p) in &self.mcnemar_p {
            ensure!((0.0..=1.0).contains(p), "mcnemar_p.{key} = {p} is not a probability");
        }
        Ok(())
    }

    /// Writes the document to `path` atomically, with sorted keys.
    ///
    /// # Errors
    /// Names the file that cannot be written.
    pub fn save(&self, out: &guarded_io::Output) -> Result<()> {
        out.write(self.to_text()?.as_bytes())
    }

    /// The file's text: pretty JSON with sorted keys and a final newline.
    ///
    /// # Errors
    /// When a value does not serialise (never for a validated document).
    pub fn to_text(&self) -> Result<String> {
        guarded_io::input::to_sorted_text(self)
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
        let mut summary = super::summary::summarize(&episodes);
        summary.act_sha256 = hashes.act;
        summary.selector_sha256 = hashes.selector;
        summary.ensemble_m = hashes.ensemble_m;
        summary.selector_mismatch = hashes.selector_mismatch;
        summary.latency_steps = hashes.latency_steps;
        summary.numerics = numerics;
        self.policies.insert(name.to_string(), summary);
        self.mcnemar_p = super::summary::mcnemar_against_vanilla(&self.policies, self.mixed_numerics);
    }

    /// Stamps policy `name` with the experiment `stamp` unless it carries a
    /// stamp of the same experiment file already (so a complete
    /// experiment's rerun writes nothing), and gives the file its purpose.
    /// True when the document changed.
    pub fn stamp(&mut self, name: &str, stamp: &ExperimentStamp) -> bool {
        let Some(p) = self.policies.get_mut(name) else { return false };
        if p.experiment.as_ref().is_some_and(|s| s.same_file(stamp)) {
            return false;
        }
        p.experiment = Some(stamp.clone());
        self.purpose.get_or_insert_with(|| format!("experiment {}", stamp.file));
        true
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

    /// The policies other than those in `except` that ran another ACT
    /// than the one whose weights hash to `act`, one line each.
    pub fn act_conflicts(&self, act: Option<&str>, except: &BTreeSet<&str>) -> Vec<String> {
        self.policies
            .iter()
            .filter(|(name, _)| !except.contains(name.as_str()))
            .filter_map(|(name, p)| match (p.act_sha256.as_deref(), act) {
                (Some(theirs), Some(ours)) if theirs != ours => Some(format!("{name} (ACT {theirs})")),
                _ => None,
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

/// The task a file's place names: the nearest folder named by a task id,
/// or else a file name that starts with one (`sim_insertion_human_val.json`).
fn task_named_by(path: &Path) -> Option<String> {
    let ids: Vec<String> = crate::sim::task::TaskId::ALL.iter().map(ToString::to_string).collect();
    let folder = path
        .parent()
        .into_iter()
        .flat_map(Path::ancestors)
        .filter_map(|a| a.file_name()?.to_str())
        .find(|name| ids.iter().any(|id| id == name));
    let named = folder.map(str::to_string).or_else(|| {
        let file = path.file_name()?.to_str()?;
        ids.iter().find(|id| file.starts_with(id.as_str())).cloned()
    });
    named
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
    /// What the selector was trained for, when it ran on another task or
    /// ACT on purpose (`--allow-selector-mismatch`).
    pub selector_mismatch: Option<String>,
    /// Control steps from a query to its chunk's arrival.
    pub latency_steps: usize,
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
        Self {
            act: summary.act_sha256.clone(),
            selector: summary.selector_sha256.clone(),
            ensemble_m,
            selector_mismatch: summary.selector_mismatch.clone(),
            latency_steps: summary.latency_steps,
        }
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

    /// Every committed file in the eval format (every JSON file under
    /// results/ whose top level has `seed_start` and `policies`) loads,
    /// validates, and is written back byte for byte as it is: the typed
    /// schema holds everything the files hold.
    #[test]
    fn committed_eval_files_round_trip_byte_for_byte() {
        fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
            for entry in std::fs::read_dir(dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    walk(&path, out);
                } else if path.extension().is_some_and(|e| e == "json") {
                    out.push(path);
                }
            }
        }
        let results = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../results");
        let mut files = Vec::new();
        walk(&results, &mut files);
        files.sort();
        let (mut checked, mut byte_for_byte) = (0, 0);
        for path in files {
            let theirs = std::fs::read_to_string(&path).unwrap();
            let value: serde_json::Value = serde_json::from_str(&theirs).unwrap();
            if value.get("seed_start").is_none() || value.get("policies").is_none() {
                continue;
            }
            let doc = EvalDoc::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
            let ours = doc.to_text().unwrap();
            // Files from eval are in the sorted layout and come back byte for
            // byte; a few older ones (written by scripts) in another key order
            // come back value for value.
            let sorted = guarded_io::input::to_sorted_text(&value).unwrap();
            if sorted == theirs {
                let first = ours.lines().zip(theirs.lines()).position(|(a, b)| a != b);
                assert!(
                    ours == theirs,
                    "{} line {first:?}: {:?}",
                    path.display(),
                    first.map(|i| (ours.lines().nth(i), theirs.lines().nth(i)))
                );
                byte_for_byte += 1;
            } else {
                let back: serde_json::Value = serde_json::from_str(&ours).unwrap();
                assert_eq!(back, value, "{}: the typed schema changes a value", path.display());
            }
            checked += 1;
        }
        assert!(checked >= 50, "only {checked} committed eval files found");
        assert!(byte_for_byte >= 45, "only {byte_for_byte} of {checked} came back byte for byte");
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
