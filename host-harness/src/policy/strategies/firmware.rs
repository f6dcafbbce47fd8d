//! The firmware in the loop: the Cortex-M4F firmware under QEMU picks k'
//! and streams the targets; the host only queries ACT when the firmware
//! asks for a chunk, and steps the environment with the targets it sends.
//! When measured, each Tick carries the joints after the step, which the
//! firmware's stale-plan trigger reads; a chunk it cuts short records the
//! steps that ran, as the host's trigger does. The firmware forms of the
//! trigger ([`super::stale`]) and of the selector ([`super::selector`])
//! run on this.
//!
//! Under a latency of d steps the firmware asks ahead on its own clock (its
//! Ticks) and streams on while the chunk is computed and travels: the host
//! queries ACT when the firmware asks, and sends the chunk d steps later,
//! as the host's loop (`policy::chunk_loop`) buffers it, step for step.

use std::path::Path;

use anyhow::{bail, ensure, Result};
use selector_core::link::ExecutorConfig;

use super::MIN_CUT;
use crate::act::policy::ActPolicy;
use crate::hil::{Mcu, McuOptions, StepReply, Streamed};
use crate::policy::chunk_loop::hold;
use crate::policy::episode::{query, Episode, Query, Strategy};
use crate::sim::env::AlohaEnv;

/// The firmware's configuration for the stale-plan trigger with
/// `threshold` (never before [`MIN_CUT`] steps): k' capped at `max_k`
/// (0: uncapped), and ensembled execution without an image if asked.
pub fn trigger_config(max_k: u16, threshold: f32, ensembled_fallback: bool) -> ExecutorConfig {
    ExecutorConfig {
        max_k,
        stale_threshold: Some(threshold),
        stale_min_steps: MIN_CUT as u16,
        ensembled_fallback,
        ..ExecutorConfig::default()
    }
}

/// The running firmware and the link's chunk numbering.
pub struct OnMcu {
    mcu: Box<Mcu>,
    next_seq: u32,
    measure: bool,
    /// What the firmware was configured with.
    config: ExecutorConfig,
}

impl OnMcu {
    /// Boots the firmware with the selector `image` at its slot (none: the
    /// fallback rule), its flash written under the name `label`.
    ///
    /// # Errors
    /// The flash cannot be written or QEMU does not boot it.
    pub fn boot(image: Option<&[u8]>, label: &str, console_log: Option<&Path>) -> Result<Self> {
        let flash = crate::hil::checks::write_flash(image, label)?;
        Self::boot_flash(&flash, console_log)
    }

    /// Boots the flash binary `flash`.
    ///
    /// # Errors
    /// QEMU does not boot it.
    pub fn boot_flash(flash: &Path, console_log: Option<&Path>) -> Result<Self> {
        let options = McuOptions { console_log: console_log.map(Path::to_path_buf), ..McuOptions::default() };
        Ok(Self::new(Mcu::spawn(flash, options)?))
    }

    /// Runs episodes on the running `mcu`.
    pub fn new(mcu: Mcu) -> Self {
        OnMcu { mcu: Box::new(mcu), next_seq: 0, measure: false, config: ExecutorConfig::default() }
    }

    /// The running firmware.
    pub fn mcu(&self) -> &Mcu {
        &self.mcu
    }

    /// Sends the executor's configuration.
    ///
    /// # Errors
    /// The firmware refuses it or the link fails.
    pub fn configure(&mut self, config: ExecutorConfig) -> Result<()> {
        self.mcu.configure(config)?;
        self.config = config;
        Ok(())
    }

    /// Chunks arrive `steps` control steps after the firmware asks (see
    /// the module docs); 0 is the lockstep world that stops.
    ///
    /// # Errors
    /// As [`OnMcu::configure`].
    pub fn with_latency(mut self, steps: usize) -> Result<Self> {
        if steps != self.config.latency_steps as usize {
            self.configure(ExecutorConfig { latency_steps: u16::try_from(steps)?, ..self.config })?;
        }
        Ok(self)
    }

    /// Sends the measured joints with every Tick.
    pub fn measured(mut self) -> Self {
        self.measure = true;
        self
    }

    /// Under latency: the Tick of target `step`, with the joints when measured.
    fn tick_ahead(&mut self, env: &AlohaEnv, step: u32) -> Result<Streamed> {
        let joints = self.measure.then(|| env.observation().qpos.map(|v| v as f32));
        Ok(self.mcu.tick_ahead(step, joints.as_ref())?)
    }

    /// Under latency (see the module docs): the firmware asks ahead and
    /// streams on; each chunk it asks for is computed from the observation
    /// then and sent d steps later. The decisions, starved steps and late
    /// choices are recorded as the host's loop records them.
    fn run_ahead(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let d = self.config.latency_steps as usize;
        // The episode's first chunk: the robot holds its pose while it is
        // computed and travels.
        let mut asked = ep.record.steps;
        let mut in_flight = Some(query(act, env, ep, false)?);
        let mut held = None;
        for _ in 0..d {
            let q = hold(held, env, ep);
            held = Some(q);
            if ep.step(env, &q)?.done {
                return Ok(()); // the firmware still waits for this chunk
            }
        }
        let mut first = true;
        let mut next = None;
        // Of the newest chunk: its chosen steps (k' - d) and those run.
        let (mut chosen, mut ran) = (0usize, 0usize);
        let mut last_step = 0u32;
        loop {
            if ep.record.steps == asked + d {
                if let Some(Query { chunk, features, .. }) = in_flight.take() {
                    let arrival = self.mcu.chunk_ahead(self.next_seq, first, &features, &chunk)?;
                    self.next_seq += 1;
                    first = false;
                    let k = arrival.k as usize;
                    ep.record.ks.push(arrival.k);
                    if k < d {
                        ep.record.late_choices += 1;
                    }
                    (chosen, ran) = (k.saturating_sub(d), 0);
                    next = arrival.next;
                }
            }
            let reply = match next.take() {
                Some(reply) => reply,
                None => self.tick_ahead(env, last_step)?,
            };
            if let Some(seq) = reply.need {
                ensure!(seq == self.next_seq, "the firmware asked for chunk {seq}, not {}", self.next_seq);
                if ran < chosen {
                    if let Some(last) = ep.record.ks.last_mut() {
                        *last = (ran + d) as u16; // the trigger cut the chunk: its actions from the arrival
                    }
                }
                asked = ep.record.steps;
                in_flight = Some(query(act, env, ep, false)?);
            }
            if reply.starved {
                ep.record.starved_steps += 1;
            }
            let done = ep.step(env, &reply.target.q)?.done;
            last_step = reply.target.step;
            if in_flight.is_none() {
                ran += 1;
            }
            if done {
                if in_flight.is_none() {
                    // Stream on until the firmware asks for the next
                    // episode's first chunk.
                    loop {
                        let reply = self.mcu.tick_ahead(last_step, None)?;
                        if reply.need.is_some() {
                            break;
                        }
                        last_step = reply.target.step;
                    }
                }
                return Ok(());
            }
        }
    }

    fn tick(&mut self, env: &AlohaEnv, step: u32) -> Result<StepReply> {
        if self.measure {
            // What a servo bus gives the MCU: the joints after the step, as f32.
            Ok(self.mcu.tick_measured(step, &env.observation().qpos.map(|v| v as f32))?)
        } else {
            Ok(self.mcu.tick(step)?)
        }
    }
}

impl Strategy for OnMcu {
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        if self.config.latency_steps > 0 {
            return self.run_ahead(act, env, ep);
        }
        loop {
            let Query { chunk, features, .. } = query(act, env, ep, false)?;
            let seq = self.next_seq;
            // The episode's first chunk empties an ensembled image's buffer.
            let first_of_episode = ep.record.queries == 1;
            let reply = self.mcu.chunk(seq, first_of_episode, &features, &chunk)?;
            self.next_seq += 1;
            ep.record.ks.push(reply.k);
            let mut target = reply.target;
            let mut ran: u16 = 0;
            let mut done;
            loop {
                done = ep.step(env, &target.q)?.done;
                ran += 1;
                match self.tick(env, target.step)? {
                    StepReply::Target(t) => {
                        if done {
                            // Episode over mid-chunk: drain the chunk so the
                            // firmware asks for the next one.
                            target = t;
                            while let StepReply::Target(t) = self.mcu.tick(target.step)? {
                                target = t;
                            }
                            break;
                        }
                        target = t;
                    }
                    StepReply::NeedChunk(next) if next == self.next_seq => {
                        if !done {
                            if let Some(last) = ep.record.ks.last_mut() {
                                *last = ran; // k', or fewer when the trigger cut the chunk
                            }
                        }
                        break;
                    }
                    other => bail!("unexpected MCU reply {other:?}"),
                }
            }
            if done {
                return Ok(());
            }
        }
    }
}
