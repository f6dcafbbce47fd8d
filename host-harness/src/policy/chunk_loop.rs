//! The one episode loop. Decision after decision: query ACT, buffer its
//! chunk, let the policy pick k', run up to k' targets from the chunk
//! stream; until the episode ends. Evaluation, the oracle's path and its
//! branches, PPO rollouts and oracle-label collection all run it, so a
//! selector trains, is labelled and is judged in one world.
//!
//! The loop body is [`ChunkRunner::push`] then [`ChunkRunner::run`]:
//! [`run_loop`] drives it for one environment, the PPO rollouts for several
//! at once (ACT batched over them).
//!
//! Under a latency of d control steps (`--latency-steps`), the world does
//! not stop while ACT thinks and the chunk travels: a query issued at step t
//! reads the observation at t, and its chunk arrives at t + d, aligned to
//! absolute time (its first d actions are past and never run). Until it
//! arrives the robot runs what is buffered, or holds its last target when
//! nothing is (a starved step). The policy's k' counts the actions run from
//! the chunk's arrival; the next request goes out d steps before they run
//! out, and never before the chunk arrived (one query in flight). A k'
//! below d is a late choice: the chunk after it arrives d steps after the
//! decision. At d = 0 this is the loop as it always was, bit for bit.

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
    /// Control steps from a query to its chunk's arrival.
    latency: usize,
    /// The last target run: what the robot holds on a starved step.
    last_target: Option<Row>,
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
        ChunkRunner { stream, trigger: None, stop_on_success: false, latency: 0, last_target: None }
    }

    /// Chunks arrive `steps` control steps after their query (see the
    /// module docs); 0, the default, is the world that stops.
    pub fn with_latency(mut self, steps: usize) -> Self {
        self.latency = steps;
        self
    }

    /// The stale-plan `trigger` may end each chunk after any step where it
    /// fires; the decision's k' is then the steps run (under latency, plus
    /// the d that run while the next chunk travels: its actions from the
    /// arrival).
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
        self.last_target = None;
    }

    /// Buffers `chunk`, whose first action is the target of the episode's
    /// current step.
    ///
    /// # Errors
    /// The chunk does not fit the buffer.
    pub fn push(&mut self, ep: &Episode, chunk: &[Row]) -> Result<()> {
        self.push_from(ep.record.steps, chunk)
    }

    /// Buffers `chunk`, whose first action is the target of step `step`
    /// (the step its query read: under latency, an earlier one).
    ///
    /// # Errors
    /// The chunk does not fit the buffer.
    pub fn push_from(&mut self, step: usize, chunk: &[Row]) -> Result<()> {
        self.stream.push(step, chunk)?;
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
        self.run_steps(env, ep, k, true)
    }

    /// Runs `steps` steps while a query is in flight: what is buffered, or
    /// the held target (no decision, no trigger).
    ///
    /// # Errors
    /// As [`ChunkRunner::run`].
    pub fn run_in_flight(&mut self, env: &mut AlohaEnv, ep: &mut Episode, steps: usize) -> Result<ChunkRun> {
        self.run_steps(env, ep, steps, false)
    }

    /// Runs up to `k` targets; with `triggered`, the stale-plan trigger (if
    /// any) may end them early and rewrites the decision's k'.
    fn run_steps(&mut self, env: &mut AlohaEnv, ep: &mut Episode, k: usize, triggered: bool) -> Result<ChunkRun> {
        let start = ep.record.steps;
        let mut stage_rewards = Vec::with_capacity(k);
        for step in start..start + k {
            let target = self.target(env, ep, step)?;
            let out = ep.step(env, &target)?;
            stage_rewards.push(out.reward);
            if out.done || (self.stop_on_success && out.success) {
                return Ok(ChunkRun { stage_rewards, over: true });
            }
            if let Some(t) = self.trigger.as_mut().filter(|_| triggered) {
                // What a servo bus gives the MCU: the joints after the step, as f32.
                let measured = env.observation().qpos.map(|v| v as f32);
                if t.step(&target, &measured)? {
                    if let Some(last) = ep.record.ks.last_mut() {
                        // Its actions from the arrival: those run, then the
                        // d that run while the next chunk travels.
                        *last = (step + 1 - start + self.latency) as u16;
                    }
                    break;
                }
            }
        }
        Ok(ChunkRun { stage_rewards, over: false })
    }

    /// One decision already taken: the in-flight steps, the chunk's
    /// arrival (its first action the target of step `asked`, where its
    /// query read), then k' − d of its targets, with k' recorded (a late
    /// choice when below d). The stage rewards cover every step run. For a
    /// decision taken from the query alone (the PPO rollouts, batched);
    /// [`run_loop`] decides after the arrival.
    ///
    /// # Errors
    /// As [`ChunkRunner::run`].
    pub fn run_decision(
        &mut self,
        env: &mut AlohaEnv,
        ep: &mut Episode,
        asked: usize,
        chunk: &[Row],
        k: usize,
    ) -> Result<ChunkRun> {
        let mut ran = self.arrive(env, ep, asked, chunk)?;
        if ran.over {
            return Ok(ran);
        }
        let rest = self.run_chosen(env, ep, k)?;
        ran.stage_rewards.extend(rest.stage_rewards);
        ran.over = rest.over;
        Ok(ran)
    }

    /// The chunk of the query that read step `asked` travels for the
    /// latency's d steps (the robot runs on what it has), then is buffered
    /// from step `asked`; unless the episode ended meanwhile.
    ///
    /// # Errors
    /// As [`ChunkRunner::run`], or the chunk does not fit the buffer.
    pub fn arrive(&mut self, env: &mut AlohaEnv, ep: &mut Episode, asked: usize, chunk: &[Row]) -> Result<ChunkRun> {
        let ran = self.run_in_flight(env, ep, self.latency)?;
        if !ran.over {
            self.push_from(asked, chunk)?;
        }
        Ok(ran)
    }

    /// Records the decision `k` (a late choice when below the latency) and
    /// runs k' − d targets: the next request goes out d steps before the k'
    /// actions run out.
    ///
    /// # Errors
    /// As [`ChunkRunner::run`].
    pub fn run_chosen(&mut self, env: &mut AlohaEnv, ep: &mut Episode, k: usize) -> Result<ChunkRun> {
        if k < self.latency {
            ep.record.late_choices += 1;
        }
        ep.record.ks.push(k as u16);
        self.run_unrecorded(env, ep, k.saturating_sub(self.latency))
    }

    /// The target of `step`: the buffered chunks'; under latency, when none
    /// covers it, the last target run (or, before any, the joints at the
    /// episode's start), counted as a starved step.
    fn target(&mut self, env: &AlohaEnv, ep: &mut Episode, step: usize) -> Result<Row> {
        let target = match self.stream.target(step) {
            Ok(target) => target,
            Err(_) if self.latency > 0 => hold(self.last_target, env, ep),
            Err(e) => return Err(e),
        };
        self.last_target = Some(target);
        Ok(target)
    }
}

/// What the robot runs on a starved step, counted in `ep`: its `last`
/// target, or before any, the joints it started from.
pub fn hold(last: Option<Row>, env: &AlohaEnv, ep: &mut Episode) -> Row {
    ep.record.starved_steps += 1;
    last.unwrap_or_else(|| env.observation().qpos.map(|v| v as f32))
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
        let asked = ep.record.steps;
        let q = query(act, env, ep, sampled)?;
        if runner.arrive(env, ep, asked, &q.chunk)?.over {
            return Ok(());
        }
        let k = decide(&q, DecisionPoint { env, ep, runner })?.clamp(1, q.chunk.len());
        if runner.run_chosen(env, ep, k)?.over {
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
