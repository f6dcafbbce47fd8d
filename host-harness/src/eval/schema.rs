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

use anyhow::{bail, ensure, Context, Result};
use selector_core::Execution;
use serde::{Deserialize, Serialize};

use crate::numerics::Fingerprint;

/// Reads an `Option` field that must be present (as `null` or a value):
/// serde would otherwise take a missing field for `None`.
fn present<'de, D, T>(de: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(de)
}

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// Seed of the initial state.
    pub seed: u64,
    /// Maximum stage reward.
    pub max_reward: u8,
    /// Reward 4 reached.
    pub success: bool,
    /// Reward 4 held for 10 steps.
    pub held_success: bool,
    /// ACT queries.
    pub queries: usize,
    /// Control steps run.
    pub steps: usize,
    /// Steps until the first success.
    #[serde(deserialize_with = "present")]
    pub steps_to_success: Option<usize>,
    /// k' of each decision.
    pub ks: Vec<u16>,
    /// Stage reward at each decision (for k' by stage).
    pub decision_stages: Vec<u8>,
    /// FNV-1a hash of every executed target's f32 bits, in order.
    pub targets_hash: u64,
    /// ACT forward samples (chunks decoded), where a query decodes more
    /// than one (the uncertainty cut); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub act_samples: Option<usize>,
}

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
            PolicyKind::of_name(name).with_context(|| format!("policies.{name}"))?;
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
        names.sort_by_key(|n| (PolicyKind::reading_rank(n), *n));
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

/// ACT's ensembling decay m as the command line spells it (`--ensemble-m`'s
/// default); as f32 it is selector-core's `ACT_DECAY`, what every ensembled
/// buffer computes with.
pub const ACT_M: f64 = 0.01;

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
        let ensemble_m = summary.ensemble_m.or_else(|| match PolicyKind::of_name(name) {
            Ok(kind) if kind.ensembled() && kind != PolicyKind::TemporalEnsemble => Some(ACT_M),
            _ => None,
        });
        Self { act: summary.act_sha256.clone(), selector: summary.selector_sha256.clone(), ensemble_m }
    }
}

/// How an adaptive policy's selector computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Numbers {
    /// f32 weights and activations.
    F32,
    /// int8 weights, int16 activations.
    Q8,
}

/// Where an adaptive policy's selector runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SelectorSite {
    /// selector-core on the host.
    Host,
    /// The Cortex-M4F firmware under QEMU, in the loop.
    Mcu,
}

/// What a policy name means. Names are:
/// - `fixed_k<N>`: the first N actions of every chunk; `fixed_k<N>_te` runs
///   them ensembled with the earlier chunks' remainders;
/// - `temporal_ensemble`: ACT's temporal ensembling (a query every step);
/// - `oracle_k<N>_te`: the rollout oracle with base rule `fixed_k<N>_te`
///   (evaluation only: it needs the simulator's snapshots);
/// - `speed_cut_<x>`, `gripper_cut_<x>`, `uncertainty_cut_<x>` (each
///   optionally `_te`): the training-free cut rules of [`CutRule`], with
///   threshold x;
/// - `stale_cut_<x>_k<N>` (optionally `_te`): at most N actions per chunk,
///   cut earlier when the measured tracking error has changed by more than
///   x since the chunk began (selector-core's `chunk::stale`);
///   `stale_mcu_cut_<x>_k<N>[_te]` runs the same trigger on the firmware;
/// - `adaptive_f32`, `adaptive_q8`, `adaptive_mcu`, `adaptive_mcu_q8` (plain
///   execution) and `adaptive_te`, `adaptive_te_q8`, `adaptive_mcu_te`,
///   `adaptive_mcu_te_q8` (ensembled execution), each optionally followed by
///   `_<label>` (for example `adaptive_f32_with_k1`). A label ending in
///   `_stale_<x>` (alone, or after another: `adaptive_te_distill_stale_0.2`)
///   adds the stale-plan trigger with threshold x: the selector picks k',
///   the trigger may end the chunk earlier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PolicyKind {
    /// Execute the first k actions of every chunk (k = K is vanilla ACT).
    Fixed {
        /// Actions per chunk.
        k: usize,
        /// Plain or ensembled.
        execution: Execution,
    },
    /// Query every step and average the chunks' predictions (ACT's).
    TemporalEnsemble,
    /// A training-free rule cuts each chunk.
    Cut {
        /// Which rule.
        rule: CutRule,
        /// Its threshold.
        threshold: f32,
        /// Plain or ensembled.
        execution: Execution,
    },
    /// At most `k` actions per chunk, cut earlier inside the chunk when the
    /// measured joints say the plan is stale (an event-triggered re-query).
    Stale {
        /// The trigger's threshold on the change of the tracking error.
        threshold: f32,
        /// The most actions a chunk runs.
        k: usize,
        /// Plain or ensembled.
        execution: Execution,
        /// Host or MCU.
        site: SelectorSite,
    },
    /// The rollout oracle (evaluation only): at each decision it tries every
    /// candidate k' from a simulator snapshot, continues each branch with
    /// `fixed_k<base>_te`, and keeps the best (see [`super::oracle`]).
    Oracle {
        /// N of the base rule that finishes every branch.
        base: usize,
    },
    /// The trained selector picks k' per chunk.
    Adaptive {
        /// f32 or q8.
        numbers: Numbers,
        /// Host or MCU.
        site: SelectorSite,
        /// Plain or ensembled (the image must say the same).
        execution: Execution,
        /// The stale-plan trigger's threshold, when it may also end the
        /// selector's chunks early (label `_stale_<x>`).
        stale: Option<f32>,
    },
}

/// The training-free baselines from the 2025-26 adaptive-horizon
/// literature. Each cuts the chunk at the first step t >= [`MIN_CUT`] that
/// its test picks (k' = t), and runs the whole chunk when none does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CutRule {
    /// PACE-like: the predicted joint speed `|a[t] - a[t-1]|_1` drops below
    /// the threshold (a low-speed point).
    Speed,
    /// The predicted gripper command changes by more than the threshold
    /// between steps t-1 and t (summed over both grippers); the cut comes
    /// right after the change (k' = t + 1).
    Gripper,
    /// AAC / ChunkTrust-like: the spread (mean over joints of the standard
    /// deviation) of [`UNCERTAINTY_SAMPLES`] chunks decoded from latents
    /// z ~ N(0, I) exceeds the threshold; the executed chunk is ACT's z = 0.
    Uncertainty,
}

/// The shortest chunk a cut rule executes.
pub const MIN_CUT: usize = 10;

/// Latent samples M of the uncertainty cut: each query decodes ACT's z = 0
/// chunk (the one executed) and, in one batch sharing the image backbone,
/// M chunks from z ~ N(0, I); `act_samples` counts 1 + M per query.
pub const UNCERTAINTY_SAMPLES: usize = 8;

impl CutRule {
    const ALL: [(CutRule, &'static str); 3] = [
        (CutRule::Speed, "speed_cut_"),
        (CutRule::Gripper, "gripper_cut_"),
        (CutRule::Uncertainty, "uncertainty_cut_"),
    ];
}

/// The adaptive name stems, longest first so that `adaptive_mcu_q8` is not
/// read as `adaptive_mcu` with label `q8`, nor `adaptive_mcu_te` as
/// `adaptive_mcu` with label `te`.
const ADAPTIVE_STEMS: [(&str, Numbers, SelectorSite, Execution); 8] = [
    ("adaptive_mcu_te_q8", Numbers::Q8, SelectorSite::Mcu, Execution::Ensembled),
    ("adaptive_mcu_te", Numbers::F32, SelectorSite::Mcu, Execution::Ensembled),
    ("adaptive_mcu_q8", Numbers::Q8, SelectorSite::Mcu, Execution::Plain),
    ("adaptive_mcu", Numbers::F32, SelectorSite::Mcu, Execution::Plain),
    ("adaptive_te_q8", Numbers::Q8, SelectorSite::Host, Execution::Ensembled),
    ("adaptive_te", Numbers::F32, SelectorSite::Host, Execution::Ensembled),
    ("adaptive_f32", Numbers::F32, SelectorSite::Host, Execution::Plain),
    ("adaptive_q8", Numbers::Q8, SelectorSite::Host, Execution::Plain),
];

/// The stem of an adaptive policy of this kind.
fn adaptive_stem(numbers: Numbers, site: SelectorSite, execution: Execution) -> &'static str {
    ADAPTIVE_STEMS
        .iter()
        .find(|(_, n, s, e)| (*n, *s, *e) == (numbers, site, execution))
        .map_or("adaptive_f32", |(stem, ..)| stem)
}

/// Splits an adaptive name into its kind and its label suffix (`""` or
/// `_<label>`).
fn split_adaptive(name: &str) -> Option<(Numbers, SelectorSite, Execution, &str)> {
    ADAPTIVE_STEMS.iter().find_map(|&(stem, numbers, site, execution)| {
        let rest = name.strip_prefix(stem)?;
        (rest.is_empty() || (rest.len() > 1 && rest.starts_with('_'))).then_some((numbers, site, execution, rest))
    })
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

impl PolicyKind {
    /// The kind a policy name stands for.
    ///
    /// # Errors
    /// Says which names exist when `name` is none of them.
    pub fn of_name(name: &str) -> Result<Self> {
        if name == "temporal_ensemble" {
            return Ok(Self::TemporalEnsemble);
        }
        if let Some(base) = name.strip_prefix("oracle_k").and_then(|r| r.strip_suffix("_te")) {
            let base: usize =
                base.parse().map_err(|_| anyhow::anyhow!("bad policy {name}: expected oracle_k<N>_te, N a number"))?;
            ensure!(base >= 1, "bad policy {name}: N must be at least 1");
            return Ok(Self::Oracle { base });
        }
        let (base, execution) = match name.strip_suffix("_te") {
            Some(base) if !name.starts_with("adaptive") => (base, Execution::Ensembled),
            _ => (name, Execution::Plain),
        };
        let stale = [("stale_cut_", SelectorSite::Host), ("stale_mcu_cut_", SelectorSite::Mcu)]
            .into_iter()
            .find_map(|(prefix, site)| base.strip_prefix(prefix).map(|rest| (rest, site)));
        if let Some((rest, site)) = stale {
            let bad = || anyhow::anyhow!("bad policy {name}: expected stale_cut_<x>_k<N>[_te], x and N numbers");
            let (x, k) = rest.rsplit_once("_k").ok_or_else(bad)?;
            let threshold: f32 = x.parse().map_err(|_| bad())?;
            let k: usize = k.parse().map_err(|_| bad())?;
            ensure!(
                threshold.is_finite() && threshold >= 0.0,
                "bad policy {name}: the threshold must be a finite number >= 0"
            );
            ensure!(k >= 1, "bad policy {name}: N must be at least 1");
            return Ok(Self::Stale { threshold, k, execution, site });
        }
        if let Some(k) = base.strip_prefix("fixed_k") {
            let k: usize = k
                .parse()
                .map_err(|_| anyhow::anyhow!("bad policy {name}: expected fixed_k<N> or fixed_k<N>_te, N a number"))?;
            ensure!(k >= 1, "bad policy {name}: k must be at least 1");
            return Ok(Self::Fixed { k, execution });
        }
        for (rule, prefix) in CutRule::ALL {
            if let Some(x) = base.strip_prefix(prefix) {
                let threshold: f32 = x.parse().map_err(|_| {
                    anyhow::anyhow!("bad policy {name}: expected {prefix}<threshold>, the threshold a number")
                })?;
                ensure!(
                    threshold.is_finite() && threshold >= 0.0,
                    "bad policy {name}: the threshold must be a finite number >= 0"
                );
                return Ok(Self::Cut { rule, threshold, execution });
            }
        }
        if let Some((numbers, site, execution, label)) = split_adaptive(name) {
            // `_stale_<x>` ends the label, alone or after another (`_distill_stale_0.2`).
            let stale = match label.rfind("_stale_").map(|at| &label[at + "_stale_".len()..]) {
                None => None,
                Some(x) => {
                    let threshold: f32 = x
                        .parse()
                        .map_err(|_| anyhow::anyhow!("bad policy {name}: expected the label _stale_<x>, x a number"))?;
                    ensure!(
                        threshold.is_finite() && threshold >= 0.0,
                        "bad policy {name}: the threshold must be a finite number >= 0"
                    );
                    Some(threshold)
                }
            };
            return Ok(Self::Adaptive { numbers, site, execution, stale });
        }
        bail!(
            "unknown policy {name:?}: use fixed_k<N>[_te], temporal_ensemble, oracle_k<N>_te, speed_cut_<x>[_te], \
             gripper_cut_<x>[_te], uncertainty_cut_<x>[_te], stale_cut_<x>_k<N>[_te], \
             stale_mcu_cut_<x>_k<N>[_te], or adaptive_f32, adaptive_q8, adaptive_mcu, adaptive_mcu_q8, adaptive_te, \
             adaptive_te_q8, adaptive_mcu_te, adaptive_mcu_te_q8 (each optionally followed by _<label>)"
        )
    }

    /// True for the selector policies.
    pub fn is_adaptive(self) -> bool {
        matches!(self, Self::Adaptive { .. })
    }

    /// True for the policies that choose k' per decision and so have a
    /// matched frontier point: the selectors, the stale-plan trigger and the
    /// rollout oracle.
    pub fn chooses_k(self) -> bool {
        matches!(self, Self::Adaptive { .. } | Self::Stale { .. } | Self::Oracle { .. })
    }

    /// True for the policies whose targets average buffered chunks
    /// (ensembled execution, temporal ensembling, the oracle).
    pub fn ensembled(self) -> bool {
        match self {
            Self::Fixed { execution, .. }
            | Self::Cut { execution, .. }
            | Self::Stale { execution, .. }
            | Self::Adaptive { execution, .. } => execution == Execution::Ensembled,
            Self::TemporalEnsemble | Self::Oracle { .. } => true,
        }
    }

    /// True for the policies that need a selector file.
    pub fn needs_file(self) -> bool {
        self.is_adaptive()
    }

    /// Rank of `name` in reading order: the canonical names first, in order,
    /// then everything else.
    fn reading_rank(name: &str) -> usize {
        READING_ORDER.iter().position(|n| *n == name).unwrap_or(READING_ORDER.len())
    }
}

impl fmt::Display for Numbers {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Numbers::F32 => "f32",
            Numbers::Q8 => "q8",
        })
    }
}

/// The name a host policy takes when `--executor mcu` runs it on the
/// firmware: `stale_cut_*` becomes `stale_mcu_cut_*`, and
/// `adaptive_f32[_label]` becomes `adaptive_mcu[_label]`,
/// `adaptive_q8[_label]` `adaptive_mcu_q8[_label]`, `adaptive_te[_label]`
/// `adaptive_mcu_te[_label]`, `adaptive_te_q8[_label]`
/// `adaptive_mcu_te_q8[_label]`.
pub fn mcu_name(name: &str) -> String {
    if let Some(rest) = name.strip_prefix("stale_cut_") {
        return format!("stale_mcu_cut_{rest}");
    }
    match split_adaptive(name) {
        Some((numbers, SelectorSite::Host, execution, label)) => {
            format!("{}{label}", adaptive_stem(numbers, SelectorSite::Mcu, execution))
        }
        _ => name.to_string(),
    }
}

/// An adaptive `name` with its number format and execution changed (its
/// site and label kept): the name an image of that kind must run under.
pub fn adaptive_renamed(name: &str, numbers: Numbers, execution: Execution) -> String {
    match split_adaptive(name) {
        Some((_, site, _, label)) => format!("{}{label}", adaptive_stem(numbers, site, execution)),
        None => name.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_committed_policy_name_has_a_kind() {
        let (plain, te) = (Execution::Plain, Execution::Ensembled);
        let host_f32 =
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Host, execution: plain, stale: None };
        assert_eq!(PolicyKind::of_name("fixed_k100").unwrap(), PolicyKind::Fixed { k: 100, execution: plain });
        assert_eq!(PolicyKind::of_name("fixed_k10_te").unwrap(), PolicyKind::Fixed { k: 10, execution: te });
        assert_eq!(
            PolicyKind::of_name("speed_cut_0.05_te").unwrap(),
            PolicyKind::Cut { rule: CutRule::Speed, threshold: 0.05, execution: te }
        );
        assert_eq!(
            PolicyKind::of_name("uncertainty_cut_2").unwrap(),
            PolicyKind::Cut { rule: CutRule::Uncertainty, threshold: 2.0, execution: plain }
        );
        assert_eq!(
            PolicyKind::of_name("adaptive_mcu_te").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Mcu, execution: te, stale: None }
        );
        assert_eq!(
            PolicyKind::of_name("adaptive_te_q8_chunk").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::Q8, site: SelectorSite::Host, execution: te, stale: None }
        );
        assert_eq!(PolicyKind::of_name("temporal_ensemble").unwrap(), PolicyKind::TemporalEnsemble);
        assert_eq!(ACT_M as f32, selector_core::chunk::ensemble::ACT_DECAY);
        assert_eq!(PolicyKind::of_name("oracle_k50_te").unwrap(), PolicyKind::Oracle { base: 50 });
        assert_eq!(
            PolicyKind::of_name("stale_cut_0.05_k50_te").unwrap(),
            PolicyKind::Stale { threshold: 0.05, k: 50, execution: Execution::Ensembled, site: SelectorSite::Host }
        );
        assert_eq!(
            PolicyKind::of_name("stale_mcu_cut_0.2_k70_te").unwrap(),
            PolicyKind::Stale { threshold: 0.2, k: 70, execution: Execution::Ensembled, site: SelectorSite::Mcu }
        );
        assert_eq!(
            PolicyKind::of_name("stale_cut_1_k100").unwrap(),
            PolicyKind::Stale { threshold: 1.0, k: 100, execution: Execution::Plain, site: SelectorSite::Host }
        );
        for bad in ["stale_cut_0.05", "stale_cut_x_k50", "stale_cut_0.1_k0_te", "stale_cut_-1_k50", "stale_cut_nan_k5"]
        {
            assert!(PolicyKind::of_name(bad).is_err(), "{bad}");
        }
        for bad in ["oracle_k50", "oracle_k0_te", "oracle_kx_te", "oracle_k_te"] {
            assert!(PolicyKind::of_name(bad).is_err(), "{bad}");
        }
        assert_eq!(
            PolicyKind::of_name("adaptive_te_stale_0.2").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Host, execution: te, stale: Some(0.2) }
        );
        assert_eq!(mcu_name("adaptive_te_stale_0.1"), "adaptive_mcu_te_stale_0.1");
        assert_eq!(
            PolicyKind::of_name("adaptive_te_distill_b0.5_stale_0.2").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Host, execution: te, stale: Some(0.2) }
        );
        assert_eq!(
            PolicyKind::of_name("adaptive_te_distill_b0.5").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Host, execution: te, stale: None }
        );
        assert!(PolicyKind::of_name("adaptive_te_distill_stale_x").is_err());
        assert_eq!(mcu_name("adaptive_te_distill_stale_0.2"), "adaptive_mcu_te_distill_stale_0.2");
        assert_eq!(
            PolicyKind::of_name("adaptive_mcu_te_stale_0.1").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Mcu, execution: te, stale: Some(0.1) }
        );
        for bad in ["adaptive_te_stale_x", "adaptive_te_stale_-1", "adaptive_f32_stale_nan", "adaptive_te_stale_"] {
            assert!(PolicyKind::of_name(bad).is_err(), "{bad}");
        }
        assert_eq!(PolicyKind::of_name("adaptive_f32_ent_coef_0.01").unwrap(), host_f32);
        assert_eq!(
            PolicyKind::of_name("adaptive_mcu_q8").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::Q8, site: SelectorSite::Mcu, execution: plain, stale: None }
        );
        assert_eq!(
            PolicyKind::of_name("adaptive_mcu_with_k1").unwrap(),
            PolicyKind::Adaptive { numbers: Numbers::F32, site: SelectorSite::Mcu, execution: plain, stale: None }
        );
        for bad in [
            "fixed_k",
            "fixed_k0",
            "fixed_kx",
            "fixed_k10_",
            "adaptive",
            "adaptive_f32_",
            "adaptive_f32x",
            "vanilla",
            "speed_cut_",
            "speed_cut_x",
            "gripper_cut_-1",
            "uncertainty_cut_nan",
            "",
        ] {
            assert!(PolicyKind::of_name(bad).is_err(), "{bad:?} must be refused");
        }
    }

    #[test]
    fn mcu_names_keep_their_labels() {
        assert_eq!(mcu_name("adaptive_f32"), "adaptive_mcu");
        assert_eq!(mcu_name("adaptive_q8_with_k1"), "adaptive_mcu_q8_with_k1");
        assert_eq!(mcu_name("fixed_k100"), "fixed_k100");
        assert_eq!(mcu_name("stale_cut_0.2_k50_te"), "stale_mcu_cut_0.2_k50_te");
        assert_eq!(mcu_name("adaptive_te"), "adaptive_mcu_te");
        assert_eq!(mcu_name("adaptive_te_q8_chunk"), "adaptive_mcu_te_q8_chunk");
        assert_eq!(adaptive_renamed("adaptive_f32_x", Numbers::Q8, Execution::Ensembled), "adaptive_te_q8_x");
        assert_eq!(adaptive_renamed("adaptive_mcu_te", Numbers::F32, Execution::Plain), "adaptive_mcu");
    }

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
