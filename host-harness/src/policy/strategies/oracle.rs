//! `oracle_k<N>_te`, the rollout oracle: how far above the fixed-schedule
//! frontier any k' schedule can go for a given ACT. Evaluation only, not
//! deployable: it needs the simulator's snapshots.
//!
//! At each decision the oracle queries ACT (the executed path's query),
//! snapshots the simulation (deterministic, see [`AlohaEnv::snapshot`]) and
//! the chunk buffer, and tries every candidate k'. Each branch executes k'
//! ensembled targets, then finishes the episode with the base rule
//! `fixed_k<N>_te`, and stops early at the first success (success is
//! sticky: the episode's maximum reward reached 4). The oracle keeps the
//! best branch, by
//!
//! 1. success,
//! 2. then fewer ACT queries over the whole branch,
//! 3. then an earlier first success,
//! 4. then the longer k' (fewer queries ahead),
//!
//! and executes its k' on the path. Once the path has succeeded every
//! branch is a success at once, so the oracle runs the longest k' without
//! branching. Only the executed path's queries count.
//!
//! With [`OracleRun::labels`] set, every branching decision is also
//! recorded ([`OracleDecision`]: the selector's inputs and every branch's
//! outcome), the training data of a distilled selector
//! (`crate::selector::distill`).

use std::any::Any;
use std::sync::Arc;

use anyhow::Result;
use selector_core::chunk::features;
use selector_core::Execution;

use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::policy::chunk_loop::{run_loop, ChunkRunner, DecisionPoint};
use crate::policy::episode::{query, Episode, Query, Strategy};
use crate::policy::name::{count, within_chunk, Decay, PolicyRule, Setup, Traits};
use crate::policy::registry::Family;
use crate::sim::env::AlohaEnv;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "oracle_k<N>_te",
    takes_file: false,
    summary: "the rollout oracle (evaluation only): tries every candidate k' from a simulator snapshot, \
              each branch finished by fixed_k<N>_te, and keeps the best",
    parse,
};

/// The k' the oracle tries at each decision: the selectors' default
/// candidate set, so the oracle bounds what a selector over that set can do.
pub const ORACLE_CANDIDATES: [u16; 6] = selector_core::limits::PAPER_CANDIDATES;

/// The oracle's settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Oracle {
    /// The k' tried at each decision.
    pub candidates: Vec<usize>,
    /// N of the base rule `fixed_k<N>_te` that finishes every branch.
    pub base: usize,
}

impl Oracle {
    /// The oracle over [`ORACLE_CANDIDATES`] with base rule `fixed_k<base>_te`.
    pub fn with_base(base: usize) -> Self {
        Oracle { candidates: ORACLE_CANDIDATES.iter().map(|&k| k as usize).collect(), base }
    }
}

fn parse(name: &str) -> Option<Result<Arc<dyn PolicyRule>>> {
    let base = name.strip_prefix("oracle_k")?;
    let form = "oracle_k<N>_te";
    Some(match base.strip_suffix("_te") {
        Some(n) => count(name, n, form).map(|base| Arc::new(Oracle::with_base(base)) as _),
        None => Err(anyhow::anyhow!("bad policy {name}: expected {form} (the oracle's branches run ensembled)")),
    })
}

impl PolicyRule for Oracle {
    fn traits(&self) -> Traits {
        Traits {
            execution: Execution::Ensembled,
            fixed_k: None,
            chooses_k: true,
            selector: None,
            decay: Decay::Flag,
            on_mcu: false,
        }
    }

    fn check(&self, chunk_len: usize) -> Result<()> {
        within_chunk("N", self.base, chunk_len)
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        self.check(setup.chunk_len)?;
        setup.refuse_latency("oracle", "its branches do not yet run the latency")?;
        Ok(Box::new(OracleRun::new(self.clone(), setup.ensemble_m)?))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// What one branch came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BranchOutcome {
    /// The branch reached reward 4.
    pub success: bool,
    /// ACT queries of the whole episode along the branch.
    pub queries: usize,
    /// Steps to the first success (episode steps).
    pub steps_to_success: Option<usize>,
}

impl BranchOutcome {
    /// Sort key: smaller is better (success, fewer queries, earlier success).
    fn key(&self) -> (bool, usize, usize) {
        (!self.success, self.queries, self.steps_to_success.unwrap_or(usize::MAX))
    }
}

/// One branching decision of the oracle's path: what a selector would
/// see there, and what every candidate k' came to from that state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OracleDecision {
    /// The episode step the decision is taken at.
    pub step: usize,
    /// ACT's encoder features at the decision (the selector's input, 3 x d_model).
    pub features: Vec<f32>,
    /// The chunk features for the oracle's candidates
    /// (`selector_core::chunk::features`, 3 per candidate).
    pub chunk_features: Vec<f32>,
    /// Per candidate, in the order of [`Oracle::candidates`]: its branch's outcome.
    pub outcomes: Vec<BranchOutcome>,
    /// The k' the oracle executed.
    pub chosen: u16,
}

/// The oracle over its path's chunk buffer (an exact ensembled one).
pub struct OracleRun {
    /// Candidates and base rule.
    pub oracle: Oracle,
    /// The path's chunks.
    runner: ChunkRunner,
    /// When set, each branching decision of an episode is appended here.
    pub labels: Option<Vec<OracleDecision>>,
}

impl OracleRun {
    /// The oracle with ensembling decay `m`, recording no labels.
    ///
    /// # Errors
    /// `m` is not finite and >= 0.
    pub fn new(oracle: Oracle, m: f32) -> Result<Self> {
        Ok(OracleRun { oracle, runner: ChunkRunner::new(ChunkStream::exact(Execution::Ensembled, m)?), labels: None })
    }

    /// The same, recording every branching decision into [`OracleRun::labels`].
    ///
    /// # Errors
    /// As [`OracleRun::new`].
    pub fn labelling(oracle: Oracle, m: f32) -> Result<Self> {
        Ok(OracleRun { labels: Some(Vec::new()), ..Self::new(oracle, m)? })
    }
}

impl Strategy for OracleRun {
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let (oracle, mut labels) = (&self.oracle, self.labels.as_mut());
        let mut snapshot = env.snapshot();
        run_loop(act, env, ep, &mut self.runner, false, |q, at| {
            let longest = oracle.candidates.iter().max().map_or(1, |&k| k.clamp(1, q.chunk.len()));
            if at.env.tracker().success() {
                return Ok(longest);
            }
            at.env.snapshot_into(&mut snapshot)?;
            let step = at.ep.record.steps;
            let (k, outcomes) = best_branch(act, oracle, q, at, &snapshot)?;
            if let Some(labels) = labels.as_deref_mut() {
                labels.push(decision(oracle, q, step, outcomes, k)?);
            }
            Ok(k)
        })
    }
}

/// Every candidate's branch from the decision point, restoring the
/// snapshot after each; the best candidate and every outcome.
fn best_branch(
    act: &ActPolicy,
    oracle: &Oracle,
    q: &Query,
    at: DecisionPoint<'_>,
    snapshot: &crate::sim::env::EnvSnapshot,
) -> Result<(usize, Vec<BranchOutcome>)> {
    let longest = oracle.candidates.iter().max().map_or(1, |&k| k.clamp(1, q.chunk.len()));
    let mut best: Option<(BranchOutcome, usize)> = None;
    let mut outcomes = Vec::with_capacity(oracle.candidates.len());
    for &k in &oracle.candidates {
        let k = k.clamp(1, q.chunk.len());
        let outcome = branch(act, at.env, at.ep.clone(), at.runner.clone(), k, oracle.base)?;
        at.env.restore(snapshot)?;
        outcomes.push(outcome);
        let better =
            best.is_none_or(|(b, bk)| (outcome.key(), std::cmp::Reverse(k)) < (b.key(), std::cmp::Reverse(bk)));
        if better {
            best = Some((outcome, k));
        }
    }
    Ok((best.map_or(longest, |(_, k)| k), outcomes))
}

/// One branch from the decision point: `k` targets of the chunk already
/// buffered, then the base rule, until success or the episode's end.
fn branch(
    act: &ActPolicy,
    env: &mut AlohaEnv,
    mut ep: Episode,
    runner: ChunkRunner,
    k: usize,
    base: usize,
) -> Result<BranchOutcome> {
    let mut runner = runner.stopping_on_success(true);
    let mut over = runner.run_unrecorded(env, &mut ep, k)?.over;
    while !over {
        let q = query(act, env, &mut ep, false)?;
        runner.push(&ep, &q.chunk)?;
        over = runner.run_unrecorded(env, &mut ep, base.min(q.chunk.len()))?.over;
    }
    let success = env.tracker().success();
    Ok(BranchOutcome { success, queries: ep.record.queries, steps_to_success: ep.record.steps_to_success })
}

/// The record of one branching decision at `step`.
fn decision(
    oracle: &Oracle,
    q: &Query,
    step: usize,
    outcomes: Vec<BranchOutcome>,
    chosen: usize,
) -> Result<OracleDecision> {
    let candidates: Vec<u16> = oracle.candidates.iter().map(|&k| k as u16).collect();
    let mut chunk_features = vec![0f32; features::PER_CANDIDATE * candidates.len()];
    features::compute(&q.chunk, &candidates, &mut chunk_features)?;
    Ok(OracleDecision { step, features: q.features.clone(), chunk_features, outcomes, chosen: chosen as u16 })
}
