//! A chunk's arrival: validated completely, decided, then committed, so a
//! rejected chunk changes nothing but the counters (see the module docs of
//! [`super`], and its latency rules).

use super::rejection::Rejection;
use super::{Board, Executor, MAX_CHUNK};
use crate::chunk::{LeRows, ROW_BYTES};
use crate::link::{read_f32s, ChunkPart, McuMessage, ACTION_DIM};
use crate::{Error, Logits};

impl Executor {
    pub(super) fn on_chunk(
        &mut self,
        seq: u32,
        first: bool,
        features: &[u8],
        actions: &[u8],
        board: &impl Board,
    ) -> bool {
        if self.wanted != Some(seq) {
            return false; // stale or unasked-for: ignore
        }
        match self.accept_chunk(seq, first, features, actions, board) {
            Ok(decision) => {
                self.reply.clear();
                let _ = self.reply.push(decision);
                if self.lead == 0 {
                    let target = self.emit_next();
                    let _ = self.reply.push(target);
                } else if first {
                    // Nothing ran since the robot started holding: the
                    // chunk's first target is this reply's, as at d = 0.
                    self.stream_ahead();
                }
                // Otherwise the chunk arrived while the robot ran on: the
                // next Tick reports that step and gets the first target.
            }
            Err(Rejection { error, part, index }) => {
                self.counters.rejected += 1;
                self.reply.clear();
                let _ = self.reply.push(McuMessage::Rejected { seq, error: error.code(), part, index });
            }
        }
        true
    }

    /// Validates a chunk completely and decides k', then commits it.
    ///
    /// Nothing is written before the decision has succeeded, so a rejected
    /// chunk leaves the buffered chunks and the step count as they were. The
    /// chunk features are therefore computed from the validated wire bytes
    /// (`LeRows`, one row decoded at a time) straight into the input's tail,
    /// by the same selector-core code the host runs on rows: no staging copy
    /// of the chunk, whose 5.6 KB would otherwise sit beside the buffer.
    fn accept_chunk(
        &mut self,
        seq: u32,
        first: bool,
        features: &[u8],
        actions: &[u8],
        board: &impl Board,
    ) -> Result<McuMessage, Rejection> {
        let k = actions.len() / ROW_BYTES;
        let expected_k = self.boot.chunk_len as usize;
        if !actions.len().is_multiple_of(ROW_BYTES) || k != expected_k || k == 0 || k > MAX_CHUNK {
            return Err(Rejection::length(ChunkPart::Actions, expected_k * ACTION_DIM, actions.len()));
        }
        let non_finite =
            actions.chunks_exact(4).position(|b| !f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite());
        if let Some(index) = non_finite {
            return Err(Rejection {
                error: Error::NonFiniteInput { index },
                part: ChunkPart::Actions,
                index: index as u32,
            });
        }
        let rows = LeRows::new(actions).map_err(|error| Rejection { error, part: ChunkPart::Actions, index: 0 })?;
        let (index, k_prime, logits, ticks) = match &self.model {
            Some(model) => {
                let (d, e) = (model.header().input_dim, model.header().encoder_dim());
                if features.len() != e * 4 {
                    return Err(Rejection::length(ChunkPart::Features, e, features.len()));
                }
                let input = &mut self.features[..d];
                let (encoder, tail) = input.split_at_mut(e);
                read_f32s(features, encoder).map_err(Rejection::features)?;
                model.chunk_inputs(&rows, tail).map_err(|error| Rejection {
                    error,
                    part: ChunkPart::Actions,
                    index: 0,
                })?;
                let start = board.mark();
                // A non-finite chunk feature (finite actions can overflow a
                // difference) is rejected here, its index >= e.
                let decision = model.select(input, &mut self.scratch).map_err(Rejection::features)?;
                let ticks = board.since(start);
                self.counters.decisions += 1;
                self.counters.select_ticks += ticks as u64;
                (decision.index as u8, (decision.k as usize).min(k), decision.logits, ticks)
            }
            None => (0, k, Logits::new(), 0),
        };
        // Commit. The chunk's first action is the target of the next step,
        // or under latency of the step it was asked at: `past` of its
        // actions ran out while it travelled.
        let lead = self.config.latency_steps as usize;
        let now = self.next_step();
        let (start, past) = match (lead, first) {
            (0, _) => (now, 0),
            // The robot held its pose for `lead` steps before the episode's
            // first chunk came; the clock counts them.
            (_, true) => (now, lead),
            (_, false) => (self.asked, now.wrapping_sub(self.asked) as usize),
        };
        let ensembled = self.weights.is_some();
        // Plain execution keeps the newest chunk only. A start before the
        // newest chunk's (the u32 step count wrapped) would be refused by
        // `begin`, so it starts afresh too.
        let stale = self.chunks.newest().is_some_and(|(newest, _)| start < newest);
        if first || !ensembled || stale {
            self.chunks.clear();
        }
        // Cannot fail: 1 <= k <= MAX_CHUNK and `start` is not before the newest chunk.
        let slot =
            self.chunks.begin(start, k).map_err(|error| Rejection { error, part: ChunkPart::Actions, index: 0 })?;
        for (row, bytes) in slot.iter_mut().zip(actions.chunks_exact(ROW_BYTES)) {
            // Lengths were checked above, so this cannot fail either.
            let _ = read_f32s(bytes, row);
        }
        self.chunk_len = k;
        self.seq = seq;
        self.wanted = None;
        let cap = self.config.max_k as usize;
        let k_chosen = if cap > 0 { k_prime.min(cap) } else { k_prime };
        // The next request goes out `lead` steps before the k' actions
        // counted from the arrival run out (at once when k' <= lead).
        self.limit = past + k_chosen.saturating_sub(lead);
        self.lead = lead;
        self.next = past;
        self.fresh = lead > 0;
        if lead > 0 && first {
            self.step = Some(start.wrapping_add(lead as u32).wrapping_sub(1));
        }
        if let Some(trigger) = self.trigger.as_mut() {
            trigger.start_chunk();
        }
        Ok(McuMessage::Decision { seq, index, k: k_chosen as u16, logits, ticks })
    }
}
