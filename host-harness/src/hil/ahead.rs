//! The link under latency (`ExecutorConfig::latency_steps`): chunks arrive
//! while the robot runs on, and every Tick is answered by the next target,
//! with the firmware's request for the next chunk when it makes one.

use selector_core::link::{HostMessage, McuMessage, ACTION_DIM};

use super::{le_bytes, Arrival, HilError, Mcu, Result, Streamed, Target};

impl Mcu {
    /// Under latency: sends chunk `seq`, which arrives while the robot runs
    /// on, and returns the decision; for an episode's first chunk also what
    /// streams next (a k' no longer than the latency asks at once).
    ///
    /// # Errors
    /// No reply, or the firmware rejected the chunk.
    pub fn chunk_ahead(
        &mut self,
        seq: u32,
        first_of_episode: bool,
        features: &[f32],
        actions: &[[f32; ACTION_DIM]],
    ) -> Result<Arrival> {
        let (features, actions) = (le_bytes(features), le_bytes(actions.iter().flatten()));
        let request = HostMessage::Chunk { seq, first_of_episode, features: &features, actions: &actions };
        let mut decision: Option<Arrival> = None;
        let mut need = None;
        type Refusal = (u16, selector_core::link::ChunkPart, u32);
        let reply = self.exchange(&request, |m| {
            let streamed = |target, starved, need| Streamed { need, target, starved };
            match m {
                McuMessage::Decision { seq: s, index, k, logits, ticks } if s == seq => {
                    let arrival = Arrival { index, k, logits, ticks, next: None };
                    if !first_of_episode {
                        return Some(Ok(arrival));
                    }
                    decision = Some(arrival);
                    need = None;
                }
                McuMessage::NeedChunk { seq: s } if s == seq.wrapping_add(1) && decision.is_some() => need = Some(s),
                McuMessage::Target { seq: s, index, step, q } | McuMessage::Starved { seq: s, index, step, q }
                    if s == seq && decision.is_some() =>
                {
                    let starved = matches!(m, McuMessage::Starved { .. });
                    let target = Target { seq: s, index, step, q };
                    let mut arrival = decision.take()?;
                    arrival.next = Some(streamed(target, starved, need.take()));
                    return Some(Ok(arrival));
                }
                McuMessage::Rejected { seq: s, error, part, index } if s == seq => {
                    return Some(Err::<Arrival, Refusal>((error, part, index)));
                }
                _ => {}
            }
            None
        })?;
        let reply = reply.map_err(|(cause, part, index)| HilError::Rejected { seq, cause, part, index })?;
        self.accepted = Some(seq);
        Ok(reply)
    }

    /// Under latency: reports that target `step` ran (with the joints then
    /// measured, or none) and returns the next step's target, with the
    /// request for the next chunk when the firmware made it now.
    ///
    /// # Errors
    /// No reply.
    pub fn tick_ahead(&mut self, step: u32, joints: Option<&[f32; ACTION_DIM]>) -> Result<Streamed> {
        let bytes = le_bytes(joints.into_iter().flatten());
        let next = step.wrapping_add(1);
        let wanted = self.accepted.map(|seq| seq.wrapping_add(1));
        let mut need = None;
        self.exchange(&HostMessage::Tick { step, joints: &bytes }, |m| match m {
            McuMessage::NeedChunk { seq } if Some(seq) == wanted => {
                need = Some(seq);
                None
            }
            McuMessage::Target { seq, index, step, q } if step == next => {
                Some(Streamed { need: need.take(), target: Target { seq, index, step, q }, starved: false })
            }
            McuMessage::Starved { seq, index, step, q } if step == next => {
                Some(Streamed { need: need.take(), target: Target { seq, index, step, q }, starved: true })
            }
            _ => None,
        })
    }
}
