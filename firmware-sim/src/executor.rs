//! The chunk executor: holds the current action chunk, asks the selector how
//! much of it to run, streams one joint target per control tick, and asks for
//! the next chunk. Hardware-free: it talks to the host through a [`Link`] and
//! to the board through a [`Board`] (a timer and a stack probe), so the same
//! code runs on the Cortex-M4F and in the host unit tests below.
//!
//! Invariants: every emitted target is an action of a chunk that arrived intact
//! (CRC-checked) and passed validation, or the held repeat of the last such
//! target. Nothing here panics on input.

use heapless::Vec;
use selector_core::limits::{FIRMWARE_MAX_CHUNK, FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT};
use selector_core::link::{
    decode_frame, read_f32s, BootInfo, ChunkPart, Counters, HostMessage, McuMessage, Mode, ACTION_DIM,
};
use selector_core::{Error, Logits, Model, Scratch};

/// Largest D the firmware's scratch holds (the paper's 1536).
pub const MAX_INPUT: usize = FIRMWARE_MAX_INPUT;
/// Largest H (the paper's 512).
pub const MAX_HIDDEN: usize = FIRMWARE_MAX_HIDDEN;
/// Largest K.
pub const MAX_CHUNK: usize = FIRMWARE_MAX_CHUNK;
/// K executed in fallback mode when no image is valid (vanilla ACT).
pub const FALLBACK_CHUNK: usize = MAX_CHUNK;

/// The selector model type the firmware runs.
pub type FirmwareModel = Model<'static, MAX_INPUT, MAX_HIDDEN>;

/// Sends messages to the host.
pub trait Link {
    /// Sends one message.
    fn send(&mut self, message: &McuMessage);
}

/// What the executor needs from the board.
pub trait Board {
    /// An opaque start mark of the selector timer (SysTick on the MCU).
    fn mark(&self) -> u32;
    /// Timer ticks since `mark`.
    fn since(&self, mark: u32) -> u32;
    /// Deepest stack use so far, in bytes (reported in the counters).
    fn stack_high_water(&self) -> u32;
}

/// Why a chunk was refused: the error, the array at fault, and the index of
/// the offending value (or the number of values received, for a length).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rejection {
    error: Error,
    part: ChunkPart,
    index: u32,
}

impl Rejection {
    fn length(part: ChunkPart, expected: usize, bytes: usize) -> Self {
        let found = bytes / 4;
        Rejection { error: Error::InputLength { expected, found }, part, index: found as u32 }
    }

    /// A selector error on the features: a non-finite feature names its index.
    fn features(error: Error) -> Self {
        let index = match error {
            Error::NonFiniteInput { index } => index as u32,
            Error::InputLength { found, .. } => found as u32,
            _ => 0,
        };
        Rejection { error, part: ChunkPart::Features, index }
    }
}

/// A request, remembered to recognise retransmissions.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Request {
    None,
    Chunk(u32),
    Tick(u32),
    Late(u32),
}

/// The executor's state. `const`-constructible so it can live in a static.
pub struct Executor {
    model: Option<FirmwareModel>,
    boot: BootInfo,
    scratch: Scratch<MAX_INPUT, MAX_HIDDEN>,
    features: [f32; MAX_INPUT],
    actions: [[f32; ACTION_DIM]; MAX_CHUNK],
    /// K of the current chunk; 0 before the first.
    chunk_len: usize,
    seq: u32,
    /// The chunk asked for, while one is outstanding.
    wanted: Option<u32>,
    /// k' of the current chunk.
    limit: usize,
    /// Index of the next action to emit.
    next: usize,
    /// Global step of the last emitted target.
    step: Option<u32>,
    last_q: [f32; ACTION_DIM],
    last_request: Request,
    reply: Vec<McuMessage, 2>,
    /// The counters reported to the host.
    pub counters: Counters,
}

impl Executor {
    /// An executor with no model and no chunk.
    pub const fn new() -> Self {
        Executor {
            model: None,
            // All zeros, so the 27 KiB executor lives in .bss, not in flash.
            // `boot` fills in the real values.
            boot: BootInfo { mode: Mode::Fallback, kind: 0, dims: [0; 4], image_error: 0, chunk_len: 0 },
            scratch: Scratch::new(),
            features: [0.0; MAX_INPUT],
            actions: [[0.0; ACTION_DIM]; MAX_CHUNK],
            chunk_len: 0,
            seq: 0,
            wanted: None,
            limit: 0,
            next: 0,
            step: None,
            last_q: [0.0; ACTION_DIM],
            last_request: Request::None,
            reply: Vec::new(),
            counters: Counters {
                frames_ok: 0,
                bad_cobs: 0,
                bad_crc: 0,
                oversized: 0,
                unknown: 0,
                rejected: 0,
                starved: 0,
                decisions: 0,
                select_ticks: 0,
                stack_high_water: 0,
            },
        }
    }

    /// Validates the image slot and picks the mode. Never runs an image that
    /// did not decode.
    pub fn boot(&mut self, slot: &'static [u8]) -> BootInfo {
        let decoded = selector_core::image::image_len(slot, MAX_INPUT, MAX_HIDDEN)
            .and_then(|len| FirmwareModel::decode(&slot[..len]))
            .and_then(|model| {
                if model.header().chunk_len as usize > MAX_CHUNK {
                    Err(Error::DimensionOutOfRange {
                        dim: selector_core::error::Dim::ChunkLen,
                        value: model.header().chunk_len as u32,
                        max: MAX_CHUNK as u32,
                    })
                } else {
                    Ok(model)
                }
            });
        self.boot = match decoded {
            Ok(model) => {
                let h = model.header();
                let info = BootInfo {
                    mode: Mode::Adaptive,
                    kind: h.kind.to_byte(),
                    dims: [h.input_dim as u32, h.hidden_dim as u32, h.num_candidates() as u32, h.chunk_len as u32],
                    image_error: 0,
                    chunk_len: h.chunk_len,
                };
                self.model = Some(model);
                info
            }
            Err(e) => BootInfo {
                mode: Mode::Fallback,
                kind: 255,
                dims: [0; 4],
                image_error: e.code(),
                chunk_len: FALLBACK_CHUNK as u16,
            },
        };
        self.wanted = Some(0);
        self.reply.clear();
        let _ = self.reply.push(McuMessage::Boot(self.boot));
        let _ = self.reply.push(McuMessage::NeedChunk { seq: 0 });
        self.boot
    }

    /// Sends the current reply (after boot: Boot and NeedChunk).
    pub fn resend(&self, link: &mut impl Link) {
        for m in &self.reply {
            link.send(m);
        }
    }

    /// Decodes one received frame (its bytes without the delimiter, decoded
    /// in place), counts it, and handles the message if it is intact.
    pub fn receive_frame(&mut self, frame: &mut [u8], link: &mut impl Link, board: &impl Board) {
        match decode_frame::<HostMessage<'_>>(frame) {
            Ok(message) => {
                self.counters.frames_ok += 1;
                self.handle(message, link, board);
            }
            Err(Error::FrameCobs) => self.counters.bad_cobs += 1,
            Err(Error::FrameCrc) => self.counters.bad_crc += 1,
            Err(_) => self.counters.unknown += 1,
        }
    }

    /// Counts a frame that overflowed the receive buffer.
    pub fn frame_oversized(&mut self) {
        self.counters.oversized += 1;
    }

    /// Handles one intact message from the host.
    pub fn handle(&mut self, message: HostMessage<'_>, link: &mut impl Link, board: &impl Board) {
        let request = match &message {
            HostMessage::Chunk { seq, .. } => Request::Chunk(*seq),
            HostMessage::Tick { step } => Request::Tick(*step),
            HostMessage::Late { step } => Request::Late(*step),
            HostMessage::Sync => return self.resend(link),
            HostMessage::Report => {
                self.counters.stack_high_water = board.stack_high_water();
                return link.send(&McuMessage::Report(self.counters));
            }
        };
        if request == self.last_request {
            return self.resend(link); // a retransmission: same answer, no new work
        }
        let handled = match message {
            HostMessage::Chunk { seq, features, actions } => self.on_chunk(seq, features, actions, board),
            HostMessage::Tick { step } => self.on_tick(step),
            HostMessage::Late { step } => self.on_late(step),
            _ => false,
        };
        if handled {
            // A rejected chunk may be sent again, corrected, under the same seq.
            let rejected = matches!(self.reply.first(), Some(McuMessage::Rejected { .. }));
            self.last_request = if rejected { Request::None } else { request };
            self.resend(link);
        }
    }

    fn on_chunk(&mut self, seq: u32, features: &[u8], actions: &[u8], board: &impl Board) -> bool {
        if self.wanted != Some(seq) {
            return false; // stale or unasked-for: ignore
        }
        match self.accept_chunk(seq, features, actions, board) {
            Ok(decision) => {
                self.reply.clear();
                let _ = self.reply.push(decision);
                let target = self.emit_next();
                let _ = self.reply.push(target);
            }
            Err(Rejection { error, part, index }) => {
                self.counters.rejected += 1;
                self.reply.clear();
                let _ = self.reply.push(McuMessage::Rejected { seq, error: error.code(), part, index });
            }
        }
        true
    }

    /// Validates a chunk completely, then commits it and decides k'.
    fn accept_chunk(
        &mut self,
        seq: u32,
        features: &[u8],
        actions: &[u8],
        board: &impl Board,
    ) -> Result<McuMessage, Rejection> {
        const ROW: usize = ACTION_DIM * 4;
        let k = actions.len() / ROW;
        let expected_k = self.boot.chunk_len as usize;
        if !actions.len().is_multiple_of(ROW) || k != expected_k {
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
        // Decide before touching the action buffer, so a rejected chunk leaves
        // the buffered actions intact.
        let (index, k_prime, logits, ticks) = match &self.model {
            Some(model) => {
                let d = model.header().input_dim;
                if features.len() != d * 4 {
                    return Err(Rejection::length(ChunkPart::Features, d, features.len()));
                }
                read_f32s(features, &mut self.features[..d]).map_err(Rejection::features)?;
                let start = board.mark();
                let decision = model.select(&self.features[..d], &mut self.scratch).map_err(Rejection::features)?;
                let ticks = board.since(start);
                self.counters.decisions += 1;
                self.counters.select_ticks += ticks as u64;
                (decision.index as u8, (decision.k as usize).min(k), decision.logits, ticks)
            }
            None => (0, k, Logits::new(), 0),
        };
        for (row, bytes) in self.actions.iter_mut().zip(actions.chunks_exact(ROW)) {
            // Lengths were checked above, so this cannot fail; were it to,
            // the chunk is refused rather than half-copied into use.
            read_f32s(bytes, row).map_err(|error| Rejection { error, part: ChunkPart::Actions, index: 0 })?;
        }
        self.chunk_len = k;
        self.seq = seq;
        self.wanted = None;
        self.limit = k_prime;
        self.next = 0;
        Ok(McuMessage::Decision { seq, index, k: k_prime as u16, logits, ticks })
    }

    /// Emits the next buffered action as a target for the next step.
    fn emit_next(&mut self) -> McuMessage {
        let index = self.next.min(self.chunk_len.saturating_sub(1));
        self.last_q = self.actions[index];
        self.next += 1;
        let step = self.step.map_or(0, |s| s.wrapping_add(1));
        self.step = Some(step);
        McuMessage::Target { seq: self.seq, index: index as u16, step, q: self.last_q }
    }

    fn on_tick(&mut self, step: u32) -> bool {
        if self.step != Some(step) {
            return false;
        }
        self.reply.clear();
        if self.wanted.is_none() && self.next < self.limit {
            let target = self.emit_next();
            let _ = self.reply.push(target);
        } else {
            let seq = self.wanted.unwrap_or(self.seq.wrapping_add(1));
            self.wanted = Some(seq);
            let _ = self.reply.push(McuMessage::NeedChunk { seq });
        }
        true
    }

    fn on_late(&mut self, step: u32) -> bool {
        if self.step != Some(step) || self.wanted.is_none() {
            return false;
        }
        self.reply.clear();
        if self.next < self.chunk_len {
            let target = self.emit_next(); // keep executing the buffered chunk past k'
            let _ = self.reply.push(target);
        } else {
            let next_step = step.wrapping_add(1);
            self.step = Some(next_step);
            self.counters.starved += 1;
            let index = self.chunk_len.saturating_sub(1) as u16;
            let _ = self.reply.push(McuMessage::Starved { seq: self.seq, index, step: next_step, q: self.last_q });
        }
        true
    }
}

impl Default for Executor {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests;
