//! The one episode loop. Decision after decision: query ACT, buffer its
//! chunk, let the policy pick k', run up to k' targets from the chunk
//! stream; until the episode ends. Evaluation, the oracle's path and its
//! branches, PPO rollouts and oracle-label collection all run it, so a
//! selector trains, is labelled and is judged in one world.
//!
//! The loop body is [`ChunkRunner::push`] then [`ChunkRunner::run`]:
//! [`run_loop`] drives it for one environment, the PPO rollouts for several
//! at once (ACT batched over them).

use anyhow::Result;
use selector_core::chunk::stale::StaleTrigger;
use selector_core::chunk::Row;

use super::episode::{query, Episode, Query, Strategy};
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::sim::env::AlohaEnv;

/// One episode's chunk execution: the buffered chunks, the stale-plan
/// trigger that may end a chunk early, and whether the first success ends
/// the episode.
#[derive(Clone)]
pub struct ChunkRunner {
    /// The buffered chunks and the targets they give.
    pub stream: ChunkStream,
    trigger: Option<StaleTrigger>,
    stop_on_success: bool,
}

/// What running one chunk came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkRun {
    /// Stage reward after each step run (one per step).
    pub stage_rewards: Vec<u8>,
    /// The episode is over: its last step, or its first success when the
    /// runner stops there.
    pub over: bool,
}

impl ChunkRunner {
    /// A runner over `stream` that runs chunks to their k' and episodes to
    /// their last step.
    pub fn new(stream: ChunkStream) -> Self {
        ChunkRunner { stream, trigger: None, stop_on_success: false }
    }

    /// The stale-plan `trigger` may end each chunk after any step where it
    /// fires; the decision's k' is then the steps run.
    pub fn with_trigger(mut self, trigger: Option<StaleTrigger>) -> Self {
        self.trigger = trigger;
        self
    }

    /// The episode ends at its first success (training and the oracle's
    /// branches: nothing after it changes the outcome).
    pub fn stopping_on_success(mut self, stop: bool) -> Self {
        self.stop_on_success = stop;
        self
    }

    /// Forgets the previous episode's chunks.
    pub fn start_episode(&mut self) {
        self.stream.start_episode();
    }

    /// Buffers `chunk`, whose first action is the target of the episode's
    /// current step.
    ///
    /// # Errors
    /// The chunk does not fit the buffer.
    pub fn push(&mut self, ep: &Episode, chunk: &[Row]) -> Result<()> {
        self.stream.push(ep.record.steps, chunk)?;
        if let Some(t) = self.trigger.as_mut() {
            t.start_chunk();
        }
        Ok(())
    }

    /// Records the decision `k` in `ep` and runs up to `k` targets from the
    /// current step: fewer when the episode ends or the trigger fires (then
    /// the decision records the steps run).
    ///
    /// # Errors
    /// No chunk covers a step, or the environment refuses one.
    pub fn run(&mut self, env: &mut AlohaEnv, ep: &mut Episode, k: usize) -> Result<ChunkRun> {
        ep.record.ks.push(k as u16);
        self.run_unrecorded(env, ep, k)
    }

    /// Runs up to `k` targets, as [`ChunkRunner::run`], without recording a
    /// decision (a base rule's chunks inside an oracle branch).
    ///
    /// # Errors
    /// As [`ChunkRunner::run`].
    pub fn run_unrecorded(&mut self, env: &mut AlohaEnv, ep: &mut Episode, k: usize) -> Result<ChunkRun> {
        let start = ep.record.steps;
        let mut stage_rewards = Vec::with_capacity(k);
        for step in start..start + k {
            let target = self.stream.target(step)?;
            let out = ep.step(env, &target)?;
            stage_rewards.push(out.reward);
            if out.done || (self.stop_on_success && out.success) {
                return Ok(ChunkRun { stage_rewards, over: true });
            }
            if let Some(t) = self.trigger.as_mut() {
                // What a servo bus gives the MCU: the joints after the step, as f32.
                let measured = env.observation().qpos.map(|v| v as f32);
                if t.step(&target, &measured)? {
                    if let Some(last) = ep.record.ks.last_mut() {
                        *last = (step + 1 - start) as u16;
                    }
                    break;
                }
            }
        }
        Ok(ChunkRun { stage_rewards, over: false })
    }
}

/// Where a decision is taken: what a policy that looks ahead (the oracle)
/// may read and branch from.
pub struct DecisionPoint<'a> {
    /// The environment, at the decision's step.
    pub env: &'a mut AlohaEnv,
    /// The episode so far.
    pub ep: &'a Episode,
    /// The runner, with the decision's chunk buffered.
    pub runner: &'a ChunkRunner,
}

/// Runs the episode on `env` to its end through `runner`: each query (with
/// the uncertainty cut's latent samples when `sampled`) is buffered, then
/// `decide` picks k' (clamped to 1..=K) and the runner runs it.
///
/// # Errors
/// A failed query, decision or step.
pub fn run_loop(
    act: &ActPolicy,
    env: &mut AlohaEnv,
    ep: &mut Episode,
    runner: &mut ChunkRunner,
    sampled: bool,
    mut decide: impl FnMut(&Query, DecisionPoint<'_>) -> Result<usize>,
) -> Result<()> {
    runner.start_episode();
    loop {
        let q = query(act, env, ep, sampled)?;
        runner.push(ep, &q.chunk)?;
        let k = decide(&q, DecisionPoint { env, ep, runner })?.clamp(1, q.chunk.len());
        if runner.run(env, ep, k)?.over {
            return Ok(());
        }
    }
}

/// A policy that is the loop with a decision rule: `decide` reads each
/// query and gives k'. Most strategies are one of these.
pub struct Looped<F> {
    runner: ChunkRunner,
    sampled: bool,
    decide: F,
}

impl<F: FnMut(&Query) -> Result<usize>> Looped<F> {
    /// `decide` over `runner`; `sampled` queries also decode the latent samples.
    pub fn new(runner: ChunkRunner, sampled: bool, decide: F) -> Self {
        Looped { runner, sampled, decide }
    }
}

impl<F: FnMut(&Query) -> Result<usize>> Strategy for Looped<F> {
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let decide = &mut self.decide;
        run_loop(act, env, ep, &mut self.runner, self.sampled, |q, _| decide(q))
    }
}
