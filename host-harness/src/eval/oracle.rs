//! The rollout oracle: how far above the fixed-schedule frontier any k'
//! schedule can go for a given ACT. Evaluation only, not deployable: it
//! needs the simulator's snapshots.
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
//! ([`crate::selector::distill`]).

use anyhow::Result;

use selector_core::chunk::features;

use super::executor::{query, Episode, Query, Strategy};
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::sim::env::AlohaEnv;

/// The k' the oracle tries at each decision: the selectors' default
/// candidate set, so the oracle bounds what a selector over that set can do.
pub const ORACLE_CANDIDATES: [u16; 6] = selector_core::limits::PAPER_CANDIDATES;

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

/// The oracle's settings.
#[derive(Debug, Clone)]
pub struct Oracle {
    /// The k' tried at each decision.
    pub candidates: Vec<usize>,
    /// N of the base rule `fixed_k<N>_te` that finishes every branch.
    pub base: usize,
}

/// Runs `k` targets of `stream` from the current step; true when the
/// episode ended.
fn execute(
    env: &mut AlohaEnv,
    ep: &mut Episode,
    stream: &ChunkStream,
    k: usize,
    stop_on_success: bool,
) -> Result<bool> {
    let start = ep.record.steps;
    for step in start..start + k {
        if ep.step(env, &stream.target(step)?)? || (stop_on_success && env.tracker().success()) {
            return Ok(true);
        }
    }
    Ok(false)
}

/// One branch from the snapshot state: `k` targets of the chunk already in
/// `stream`, then the base rule until success or the episode's end.
fn branch(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    mut ep: Episode,
    mut stream: ChunkStream,
    k: usize,
    base: usize,
) -> Result<BranchOutcome> {
    let mut over = execute(env, &mut ep, &stream, k, true)?;
    while !over {
        let q = query(policy, env, &mut ep, false)?;
        stream.push(ep.record.steps, &q.chunk)?;
        over = execute(env, &mut ep, &stream, base.min(q.chunk.len()), true)?;
    }
    let success = env.tracker().success();
    Ok(BranchOutcome { success, queries: ep.record.queries, steps_to_success: ep.record.steps_to_success })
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
    /// The path's chunk buffer.
    pub stream: ChunkStream,
    /// When set, each branching decision of an episode is appended here.
    pub labels: Option<Vec<OracleDecision>>,
}

impl Strategy for OracleRun {
    fn run(&mut self, policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        run(policy, env, ep, &mut self.stream, &self.oracle, self.labels.as_mut())
    }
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

/// Runs one oracle episode on the reset `env`; `stream` must be an exact
/// ensembled buffer.
///
/// # Errors
/// A failed query, step or restore.
fn run(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    ep: &mut Episode,
    stream: &mut ChunkStream,
    oracle: &Oracle,
    mut labels: Option<&mut Vec<OracleDecision>>,
) -> Result<()> {
    stream.start_episode();
    let mut snapshot = env.snapshot();
    loop {
        let q = query(policy, env, ep, false)?;
        stream.push(ep.record.steps, &q.chunk)?;
        let longest = oracle.candidates.iter().max().map_or(1, |&k| k.clamp(1, q.chunk.len()));
        let k = if env.tracker().success() {
            longest
        } else {
            env.snapshot_into(&mut snapshot)?;
            let mut best: Option<(BranchOutcome, usize)> = None;
            let mut outcomes = Vec::with_capacity(oracle.candidates.len());
            for &k in &oracle.candidates {
                let k = k.clamp(1, q.chunk.len());
                let outcome = branch(policy, env, ep.clone(), stream.clone(), k, oracle.base)?;
                env.restore(&snapshot)?;
                outcomes.push(outcome);
                let better =
                    best.is_none_or(|(b, bk)| (outcome.key(), std::cmp::Reverse(k)) < (b.key(), std::cmp::Reverse(bk)));
                if better {
                    best = Some((outcome, k));
                }
            }
            let k = best.map_or(longest, |(_, k)| k);
            if let Some(labels) = labels.as_deref_mut() {
                labels.push(decision(oracle, &q, ep.record.steps, outcomes, k)?);
            }
            k
        };
        ep.record.ks.push(k as u16);
        if execute(env, ep, stream, k, false)? {
            return Ok(());
        }
    }
}
