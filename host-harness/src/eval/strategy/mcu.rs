//! The firmware under QEMU picks k' and streams the targets: the host only
//! queries ACT when the firmware asks for a chunk, and steps the
//! environment with the targets the firmware sends. With `measure` each
//! Tick carries the joints measured after the step, which the firmware's
//! stale-plan trigger reads; a chunk it cuts short records the steps that
//! ran, as the host's trigger does.

use anyhow::{bail, Result};

use crate::act::policy::ActPolicy;
use crate::eval::executor::{query, Episode, Query, Strategy};
use crate::hil::{Mcu, StepReply};
use crate::sim::env::AlohaEnv;

/// The running firmware and the link's chunk numbering.
pub struct OnMcu {
    /// The running firmware.
    pub mcu: Box<Mcu>,
    /// Next chunk number.
    pub next_seq: u32,
    /// Send the measured joints with every Tick.
    pub measure: bool,
}

impl Strategy for OnMcu {
    fn run(&mut self, policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let measure = self.measure;
        let mcu = &mut self.mcu;
        let tick = |mcu: &mut Mcu, env: &AlohaEnv, step: u32| -> Result<StepReply> {
            if measure {
                // What a servo bus gives the MCU: the joints after the step, as f32.
                Ok(mcu.tick_measured(step, &env.observation().qpos.map(|v| v as f32))?)
            } else {
                Ok(mcu.tick(step)?)
            }
        };
        loop {
            let Query { chunk, features, .. } = query(policy, env, ep, false)?;
            let seq = self.next_seq;
            // The episode's first chunk empties an ensembled image's buffer.
            let first_of_episode = ep.record.queries == 1;
            let reply = mcu.chunk(seq, first_of_episode, &features, &chunk)?;
            self.next_seq += 1;
            ep.record.ks.push(reply.k);
            let mut target = reply.target;
            let mut ran: u16 = 0;
            let mut done;
            loop {
                done = ep.step(env, &target.q)?;
                ran += 1;
                match tick(mcu, env, target.step)? {
                    StepReply::Target(t) => {
                        if done {
                            // Episode over mid-chunk: drain the chunk so the
                            // firmware asks for the next one.
                            target = t;
                            while let StepReply::Target(t) = mcu.tick(target.step)? {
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
