//! `host-harness oracle-labels`: the rollout oracle's decisions as training
//! data. On each episode the oracle (`oracle_k<N>_te`, evaluation only)
//! tries every candidate k' from a simulator snapshot; each branching
//! decision is kept with the selector's inputs and every branch's outcome
//! ([`OracleDecision`]). Branches share one state and one continuation, so
//! they compare the candidates with no noise between them: the paired,
//! low-variance signal that [`super::distill`] trains on.
//!
//! The file is rewritten atomically after every episode; `--resume` runs the
//! seeds it does not hold yet, under the same task, ACT, base rule, decay
//! and numerics.

use std::collections::BTreeSet;
use std::path::Path;

use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};

use crate::act::policy::ActPolicy;
use crate::numerics::Fingerprint;
use crate::policy::strategies::oracle::{Oracle, OracleDecision, OracleRun, ORACLE_CANDIDATES};
use crate::policy::{run_episode, EpisodeRecord};
use crate::sim::env::{AlohaEnv, EarlyTermination, EnvConfig};
use crate::sim::task::TaskId;

/// One episode of the oracle with its branching decisions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledEpisode {
    /// The oracle's executed path, as `eval` records `oracle_k<N>_te`.
    pub record: EpisodeRecord,
    /// Every decision where the oracle branched (none once the path has succeeded).
    pub decisions: Vec<OracleDecision>,
}

/// An oracle-labels file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelsDoc {
    /// Task id.
    pub task: String,
    /// SHA-256 of the ACT weights the labels were recorded on.
    pub act_sha256: String,
    /// The numerics they were recorded under.
    pub numerics: Fingerprint,
    /// N of the base rule `fixed_k<N>_te` that finishes every branch.
    pub base: usize,
    /// The ensembling decay m.
    pub ensemble_m: f32,
    /// The k' tried at each decision, in the order of each decision's outcomes.
    pub candidates: Vec<u16>,
    /// The episodes, in the order they ran.
    pub episodes: Vec<LabelledEpisode>,
}

impl LabelsDoc {
    /// Reads a labels file.
    ///
    /// # Errors
    /// A missing or corrupt file, or decisions whose sizes disagree with the header.
    pub fn load(path: &Path) -> Result<Self> {
        let doc: LabelsDoc = guarded_io::input::read_json(path, "an oracle labels file (from `oracle-labels`)")?;
        let c = doc.candidates.len();
        for e in &doc.episodes {
            for d in &e.decisions {
                ensure!(
                    d.outcomes.len() == c && d.chunk_features.len() == 3 * c,
                    "{}: seed {} step {} holds {} outcomes and {} chunk features for {c} candidates",
                    path.display(),
                    e.record.seed,
                    d.step,
                    d.outcomes.len(),
                    d.chunk_features.len()
                );
                ensure!(
                    d.features.iter().chain(&d.chunk_features).all(|v| v.is_finite()),
                    "{}: seed {} step {} holds a feature that is not finite",
                    path.display(),
                    e.record.seed,
                    d.step
                );
            }
        }
        Ok(doc)
    }

    /// Branching decisions over all episodes.
    pub fn decisions(&self) -> usize {
        self.episodes.iter().map(|e| e.decisions.len()).sum()
    }
}

/// What to record.
#[derive(Debug, Clone, Copy)]
pub struct LabelRequest {
    /// The task.
    pub task: TaskId,
    /// N of the base rule `fixed_k<N>_te`.
    pub base: usize,
    /// The ensembling decay m.
    pub ensemble_m: f32,
    /// First episode seed.
    pub seed_start: u64,
    /// Episodes (seeds `seed_start ..`).
    pub episodes: usize,
    /// Continue the file at `out`.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
}

/// Records the oracle's labels for `request` on `act` (weights hash
/// `act_sha256`) into `out`, saving after every episode.
///
/// # Errors
/// A first seed in the test or validation range, an existing `out` without
/// `resume`, a `resume` without one or of another run, or a failed episode
/// or write (the episodes before it stay).
pub fn record(act: &ActPolicy, act_sha256: &str, request: LabelRequest, out: &Path) -> Result<LabelsDoc> {
    ensure!(
        !(100_000..300_000).contains(&request.seed_start),
        "--seed-start {} is in the test (100000+) or validation (200000+) range; labels train a selector, so \
         record them on other seeds (the default 300000)",
        request.seed_start
    );
    let chunk = act.config().chunk_size as usize;
    ensure!((1..=chunk).contains(&request.base), "the base rule's N = {} must be in 1..={chunk}", request.base);
    let output = guarded_io::Output::file(out).resume(request.resume).open()?;
    let fresh = LabelsDoc {
        task: request.task.to_string(),
        act_sha256: act_sha256.to_string(),
        numerics: act.fingerprint(),
        base: request.base,
        ensemble_m: request.ensemble_m,
        candidates: ORACLE_CANDIDATES.to_vec(),
        episodes: Vec::new(),
    };
    let mut doc = match (output.existed(), request.resume) {
        (true, false) => unreachable!("Output refuses an existing file without --resume"),
        (false, true) => anyhow::bail!("--resume: {} does not exist; drop --resume to start it", out.display()),
        (false, false) => fresh,
        (true, true) => {
            let old = LabelsDoc::load(out)?;
            let same = (&old.task, &old.act_sha256, old.base, old.ensemble_m.to_bits(), &old.candidates)
                == (&fresh.task, &fresh.act_sha256, fresh.base, fresh.ensemble_m.to_bits(), &fresh.candidates);
            ensure!(
                same,
                "{} holds labels of another run (task {}, ACT {}, base {}, m {}, candidates {:?}); resume it with \
                 the same arguments, or choose another --out",
                out.display(),
                old.task,
                old.act_sha256,
                old.base,
                old.ensemble_m,
                old.candidates
            );
            crate::act::fingerprint::check_resume(Some(&old.numerics), out, act.kernels())?;
            old
        }
    };
    let done: BTreeSet<u64> = doc.episodes.iter().map(|e| e.record.seed).collect();
    let todo: Vec<u64> =
        (0..request.episodes as u64).map(|i| request.seed_start + i).filter(|s| !done.contains(s)).collect();
    let render = act.config().render_settings();
    let task = request.task;
    let mut env = AlohaEnv::new(
        task.task,
        EnvConfig { episode_len: task.episode_len(), early_termination: EarlyTermination::Never, render },
    )?;
    let oracle = Oracle::with_base(request.base);
    let bar = if request.progress {
        crate::progress::bar(todo.len() as u64, "oracle-labels")
    } else {
        indicatif::ProgressBar::hidden()
    };
    for seed in todo {
        let mut run = OracleRun::labelling(oracle.clone(), request.ensemble_m)?;
        let record = run_episode(act, &mut env, seed, &mut run)?;
        let decisions = run.labels.take().context("the oracle run dropped its labels")?;
        doc.episodes.push(LabelledEpisode { record, decisions });
        output.write_json(&doc)?;
        let successes = doc.episodes.iter().filter(|e| e.record.success).count();
        bar.set_message(format!(
            "oracle-labels: success {successes}/{}, {} decisions",
            doc.episodes.len(),
            doc.decisions()
        ));
        bar.inc(1);
    }
    bar.finish();
    Ok(doc)
}
