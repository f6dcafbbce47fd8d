//! The firmware in the loop: the Cortex-M4F firmware under QEMU picks k'
//! and streams the targets; the host only queries ACT when the firmware
//! asks for a chunk, and steps the environment with the targets it sends.
//! When measured, each Tick carries the joints after the step, which the
//! firmware's stale-plan trigger reads; a chunk it cuts short records the
//! steps that ran, as the host's trigger does. The firmware forms of the
//! trigger ([`super::stale`]) and of the selector ([`super::selector`])
//! run on this.

use std::path::Path;

use anyhow::{bail, Result};
use selector_core::link::ExecutorConfig;

use super::MIN_CUT;
use crate::act::policy::ActPolicy;
use crate::hil::{Mcu, McuOptions, StepReply};
use crate::policy::episode::{query, Episode, Query, Strategy};
use crate::sim::env::AlohaEnv;

/// The firmware's configuration for the stale-plan trigger with
/// `threshold` (never before [`MIN_CUT`] steps): k' capped at `max_k`
/// (0: uncapped), and ensembled execution without an image if asked.
pub fn trigger_config(max_k: u16, threshold: f32, ensembled_fallback: bool) -> ExecutorConfig {
    ExecutorConfig { max_k, stale_threshold: Some(threshold), stale_min_steps: MIN_CUT as u16, ensembled_fallback }
}

/// The running firmware and the link's chunk numbering.
pub struct OnMcu {
    mcu: Box<Mcu>,
    next_seq: u32,
    measure: bool,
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
        OnMcu { mcu: Box::new(mcu), next_seq: 0, measure: false }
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
        Ok(self.mcu.configure(config)?)
    }

    /// Sends the measured joints with every Tick.
    pub fn measured(mut self) -> Self {
        self.measure = true;
        self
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
