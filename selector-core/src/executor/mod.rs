//! The chunk executor: holds the current action chunk, asks the selector how
//! much of it to run, streams one joint target per control tick, and asks for
//! the next chunk. Hardware-free: it talks to the host through a [`Link`] and
//! to the board through a [`Board`] (a timer and a stack probe), so the same
//! code runs on the Cortex-M4F firmware (`firmware-sim`), on the host, and
//! in the unit tests below.
//!
//! The image's profile picks how the k' actions run and what the selector
//! reads (`crate::profile`):
//!
//! * Plain execution: the first k' actions of the newest chunk, as predicted.
//! * Ensembled execution: each of the k' targets is the temporal-ensembling
//!   average (`crate::chunk::ensemble`, weights `exp(-0.01 i)`) over
//!   every buffered chunk that covers the step. An ensembled image averages
//!   over [`SELECTOR_SLOTS`] chunks, the buffer it was trained with: with
//!   K = 100 and k' >= 25 no covering chunk is ever dropped (a smaller k'
//!   drops the oldest). With the stale-plan trigger configured, or without
//!   an image, all [`ENSEMBLE_SLOTS`] are used, in
//!   a pool of [`ENSEMBLE_ROWS`] rows that keeps only the rows still to
//!   come: chunks at least 10 steps apart (the stale-plan trigger's shortest
//!   cut) are never dropped, so the targets are temporal ensembling's exactly. A
//!   Chunk with `first_of_episode` empties the buffer first. Past k' (the
//!   host's Late path) the targets are the newest chunk's raw actions, as in
//!   plain execution: the ensemble is for the steps the selector chose.
//! * Encoder features: the Chunk carries the selector's whole input.
//! * Encoder and chunk features: the Chunk carries the encoder features
//!   only; the MCU appends three values per candidate computed from the
//!   chunk's actions (`crate::chunk::features`).
//!
//! The host's `Configure` adds, from the next chunk on: a cap on k' (or on K
//! without an image), ensembled execution without an image, and the
//! stale-plan trigger (`crate::chunk::stale`), which reads the joints
//! each Tick carries and ends the chunk early when the tracking error has
//! changed by more than its threshold since the chunk began.
//!
//! Under a configured latency of d control steps (`ExecutorConfig::latency_steps`)
//! the robot does not stop for a chunk. The executor asks for the next one
//! when the chosen k' actions less d have run (or when the trigger fires),
//! and streams on while it is computed and travels: the buffered chunks'
//! targets, ensembled or plain as the mode says, then the held last target
//! (counted as starved) when none covers the step. The chunk it asked for
//! is aligned to the step it asked at, so its first d actions are past, and
//! k' counts its actions from its arrival. The episode's first chunk comes
//! after the robot held its pose for d steps (the host's side), so the
//! executor's clock skips those. This is the host's loop under
//! `--latency-steps d` (`policy::chunk_loop`), step for step.
//!
//! Invariants: every emitted target is an action of a chunk that arrived intact
//! (CRC-checked) and passed validation, the ensembled average of such actions,
//! or the held repeat of the last such target. A rejected chunk changes
//! nothing but the counters. Nothing here panics on input.

use heapless::Vec;

mod arrival;
mod rejection;
mod seams;

use crate::chunk::ensemble::{Ensemble, Weights, ACT_DECAY};
use crate::chunk::stale::StaleTrigger;
use crate::chunk::Row;
use crate::error::Dim;
use crate::limits::{
    FIRMWARE_ENSEMBLE_ROWS, FIRMWARE_ENSEMBLE_SLOTS, FIRMWARE_MAX_CHUNK, FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT,
    SELECTOR_ENSEMBLE_ROWS, SELECTOR_ENSEMBLE_SLOTS,
};
use crate::link::{
    decode_frame, read_f32s, BootInfo, Counters, ExecutorConfig, HostMessage, McuMessage, Mode, ACTION_DIM,
};
use crate::{Error, Execution, FeatureSet, Model, Profile, Scratch};
use rejection::Request;
pub use seams::{Board, Link};

/// Largest D the firmware's scratch holds (the paper's 1536).
pub const MAX_INPUT: usize = FIRMWARE_MAX_INPUT;
/// Largest H (the paper's 512).
pub const MAX_HIDDEN: usize = FIRMWARE_MAX_HIDDEN;
/// Largest K.
pub const MAX_CHUNK: usize = FIRMWARE_MAX_CHUNK;
/// K executed in fallback mode when no image is valid (vanilla ACT).
pub const FALLBACK_CHUNK: usize = MAX_CHUNK;
/// Chunks buffered for ensembled execution.
pub const ENSEMBLE_SLOTS: usize = FIRMWARE_ENSEMBLE_SLOTS;
/// Rows of their pool.
pub const ENSEMBLE_ROWS: usize = FIRMWARE_ENSEMBLE_ROWS;
/// Chunks an ensembled selector image averages over (of [`ENSEMBLE_SLOTS`]).
pub const SELECTOR_SLOTS: usize = SELECTOR_ENSEMBLE_SLOTS;
// A selector's chunks fit the pool whole, so only their count limits them.
const _: () = assert!(SELECTOR_SLOTS >= 1 && SELECTOR_SLOTS <= ENSEMBLE_SLOTS);
const _: () = assert!(SELECTOR_ENSEMBLE_ROWS <= ENSEMBLE_ROWS);
/// Chunk features need a speed at the cut, so at least two actions.
pub const MIN_CHUNK_FOR_FEATURES: usize = 2;

/// The selector model type the firmware runs.
pub type FirmwareModel = Model<'static, MAX_INPUT, MAX_HIDDEN>;

/// The executor's state. `const`-constructible so it can live in a static.
pub struct Executor {
    model: Option<FirmwareModel>,
    boot: BootInfo,
    scratch: Scratch<MAX_INPUT, MAX_HIDDEN>,
    features: [f32; MAX_INPUT],
    /// The buffered chunks, newest last. Plain execution keeps only the
    /// newest; ensembled execution keeps every one that still covers a step.
    chunks: Ensemble<ENSEMBLE_SLOTS, MAX_CHUNK, ENSEMBLE_ROWS>,
    /// The ensembling weights; `Some` only for an ensembled image.
    weights: Option<Weights<ENSEMBLE_SLOTS>>,
    /// K of the current chunk; 0 before the first.
    chunk_len: usize,
    seq: u32,
    /// The chunk asked for, while one is outstanding.
    wanted: Option<u32>,
    /// Index into the newest chunk where its chosen actions end and the
    /// next chunk is asked for: k' (at latency d, the arrival's index plus
    /// k' - d); the trigger moves it forward to now.
    limit: usize,
    /// The latency in force for the newest chunk (from `config` at its arrival).
    lead: usize,
    /// Under latency, the step whose target is the first action of the
    /// chunk asked for: where it was asked.
    asked: u32,
    /// Under latency, the newest chunk arrived and none of its targets has
    /// run yet (the next Tick reports an in-flight step, which the trigger
    /// must not read).
    fresh: bool,
    /// Index of the next action to emit.
    next: usize,
    /// Global step of the last emitted target.
    step: Option<u32>,
    last_q: [f32; ACTION_DIM],
    last_request: Request,
    /// The last reply: at most Decision, NeedChunk and a target.
    reply: Vec<McuMessage, 3>,
    /// What the host's Configure set.
    config: ExecutorConfig,
    /// The stale-plan trigger, when configured.
    trigger: Option<StaleTrigger>,
    /// The counters reported to the host.
    pub counters: Counters,
}

impl Executor {
    /// An executor with no model and no chunk.
    pub const fn new() -> Self {
        Executor {
            model: None,
            // `boot` fills in the real values. Not all zeros (`None` of the
            // model is a niche value), so the 54 KB executor is in .data and
            // its initial image takes as much flash; RAM is the same either way.
            boot: BootInfo {
                mode: Mode::Fallback,
                kind: 0,
                dims: [0; 4],
                image_error: 0,
                chunk_len: 0,
                profile: Profile::PAPER,
            },
            scratch: Scratch::new(),
            features: [0.0; MAX_INPUT],
            chunks: Ensemble::new(),
            weights: None,
            chunk_len: 0,
            seq: 0,
            wanted: None,
            limit: 0,
            lead: 0,
            asked: 0,
            fresh: false,
            next: 0,
            step: None,
            last_q: [0.0; ACTION_DIM],
            last_request: Request::None,
            reply: Vec::new(),
            config: ExecutorConfig {
                max_k: 0,
                stale_threshold: None,
                stale_min_steps: 0,
                ensembled_fallback: false,
                latency_steps: 0,
            },
            trigger: None,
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
                bad_joints: 0,
            },
        }
    }

    /// Validates the image slot and picks the mode. Never runs an image that
    /// did not decode, or one whose profile this firmware cannot run.
    pub fn boot(&mut self, slot: &'static [u8]) -> BootInfo {
        let decoded = crate::image::image_len(slot, MAX_INPUT, MAX_HIDDEN)
            .and_then(|len| FirmwareModel::decode(&slot[..len]))
            .and_then(|model| {
                let weights = Self::runnable(model.header())?;
                Ok((model, weights))
            });
        self.boot = match decoded {
            Ok((model, weights)) => {
                let h = model.header();
                let info = BootInfo {
                    mode: Mode::Adaptive,
                    kind: h.kind.to_byte(),
                    dims: [h.input_dim as u32, h.hidden_dim as u32, h.num_candidates() as u32, h.chunk_len as u32],
                    image_error: 0,
                    chunk_len: h.chunk_len,
                    profile: h.profile,
                };
                self.model = Some(model);
                self.weights = weights;
                info
            }
            Err(e) => BootInfo {
                mode: Mode::Fallback,
                kind: 255,
                dims: [0; 4],
                image_error: e.code(),
                chunk_len: FALLBACK_CHUNK as u16,
                profile: Profile::PAPER,
            },
        };
        self.chunks.clear();
        let slots = if self.model.is_some() { SELECTOR_SLOTS } else { ENSEMBLE_SLOTS };
        // Cannot fail: 1 <= slots <= ENSEMBLE_SLOTS (checked at compile time).
        let _ = self.chunks.set_capacity(slots);
        self.wanted = Some(0);
        self.reply.clear();
        let _ = self.reply.push(McuMessage::Boot(self.boot));
        let _ = self.reply.push(McuMessage::NeedChunk { seq: 0 });
        self.boot
    }

    /// Checks that this firmware can run a decoded image: K fits the chunk
    /// buffer, chunk features have the two actions they need; returns the
    /// ensembling weights an ensembled image needs.
    fn runnable(h: &crate::Header) -> Result<Option<Weights<ENSEMBLE_SLOTS>>, Error> {
        let k = h.chunk_len as usize;
        if k > MAX_CHUNK {
            return Err(Error::DimensionOutOfRange { dim: Dim::ChunkLen, value: k as u32, max: MAX_CHUNK as u32 });
        }
        if h.profile.features == FeatureSet::EncoderAndChunk && k < MIN_CHUNK_FOR_FEATURES {
            return Err(Error::ChunkLength { len: k, min: MIN_CHUNK_FOR_FEATURES, max: MAX_CHUNK });
        }
        match h.profile.execution {
            Execution::Plain => Ok(None),
            Execution::Ensembled => Weights::new(ACT_DECAY).map(Some),
        }
    }

    /// Applies a configuration from the next chunk on; a refused one (an
    /// invalid trigger threshold, a latency that leaves no action to run)
    /// changes nothing.
    fn configure(&mut self, config: ExecutorConfig) -> Result<(), Error> {
        if config.latency_steps as usize >= MAX_CHUNK {
            return Err(Error::LatencyTooLong { steps: config.latency_steps, max: MAX_CHUNK as u16 - 1 });
        }
        let trigger = match config.stale_threshold {
            Some(threshold) => Some(StaleTrigger::new(threshold, config.stale_min_steps)?),
            None => None,
        };
        if self.model.is_none() {
            // Without an image the configuration picks the execution mode.
            self.weights = if config.ensembled_fallback { Some(Weights::new(ACT_DECAY)?) } else { None };
        } else {
            // The trigger cuts chunks as short as its minimum: an image then
            // ensembles over every slot, as the host's selector_with_trigger.
            let slots = if trigger.is_some() { ENSEMBLE_SLOTS } else { SELECTOR_SLOTS };
            // Cannot fail: 1 <= slots <= ENSEMBLE_SLOTS (checked at compile time).
            let _ = self.chunks.set_capacity(slots);
        }
        self.config = config;
        self.trigger = trigger;
        Ok(())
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
            HostMessage::Tick { step, .. } => Request::Tick(*step),
            HostMessage::Late { step } => Request::Late(*step),
            HostMessage::Sync => return self.resend(link),
            HostMessage::Report => {
                self.counters.stack_high_water = board.stack_high_water();
                return link.send(&McuMessage::Report(self.counters));
            }
            // Idempotent, so a retransmitted Configure is simply applied again.
            HostMessage::Configure(config) => {
                let error = self.configure(*config).err().map_or(0, |e| e.code());
                return link.send(&McuMessage::Configured { config: self.config, error });
            }
        };
        if request == self.last_request {
            return self.resend(link); // a retransmission: same answer, no new work
        }
        let handled = match message {
            HostMessage::Chunk { seq, first_of_episode, features, actions } => {
                self.on_chunk(seq, first_of_episode, features, actions, board)
            }
            HostMessage::Tick { step, joints } => self.on_tick(step, joints),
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

    /// The global step of the next target.
    fn next_step(&self) -> u32 {
        self.step.map_or(0, |s| s.wrapping_add(1))
    }

    /// Action `index` of the newest chunk (the held target if there is none).
    fn raw(&self, index: usize) -> Row {
        self.chunks.newest().and_then(|(_, rows)| rows.get(index).copied()).unwrap_or(self.last_q)
    }

    /// Emits the next target: within k' of an ensembled image the ensemble's
    /// average for the step, otherwise the newest chunk's next action.
    fn emit_next(&mut self) -> McuMessage {
        let index = self.next.min(self.chunk_len.saturating_sub(1));
        let step = self.next_step();
        let ensembled = match &self.weights {
            Some(weights) if self.next < self.limit => self.chunks.target(step, weights).ok(),
            _ => None,
        };
        // The newest chunk covers every step within k' <= K, so the ensemble
        // always answers there; the raw action is the never-taken fallback.
        self.last_q = ensembled.unwrap_or_else(|| self.raw(index));
        self.next += 1;
        self.step = Some(step);
        McuMessage::Target { seq: self.seq, index: index as u16, step, q: self.last_q }
    }

    fn on_tick(&mut self, step: u32, joints: &[u8]) -> bool {
        if self.step != Some(step) {
            return false;
        }
        let chosen = self.wanted.is_none() && !self.fresh && self.next < self.limit;
        if let (Some(trigger), true) = (self.trigger.as_mut(), chosen) {
            if !joints.is_empty() {
                // The target just executed is the last one sent.
                let mut measured = [0.0f32; ACTION_DIM];
                match read_f32s(joints, &mut measured).and_then(|()| trigger.step(&self.last_q, &measured)) {
                    Ok(true) => self.limit = self.next, // the plan is stale: ask for a chunk now
                    Ok(false) => {}
                    Err(_) => self.counters.bad_joints += 1,
                }
            }
        }
        self.reply.clear();
        if self.lead > 0 {
            self.stream_ahead();
        } else if self.wanted.is_none() && self.next < self.limit {
            let target = self.emit_next();
            let _ = self.reply.push(target);
        } else {
            let seq = self.wanted.unwrap_or(self.seq.wrapping_add(1));
            self.wanted = Some(seq);
            let _ = self.reply.push(McuMessage::NeedChunk { seq });
        }
        true
    }

    /// Under latency: asks for the next chunk once the chosen actions have
    /// run, then streams the next step's target whatever comes.
    fn stream_ahead(&mut self) {
        if self.wanted.is_none() && self.next >= self.limit {
            let seq = self.seq.wrapping_add(1);
            self.wanted = Some(seq);
            self.asked = self.next_step();
            let _ = self.reply.push(McuMessage::NeedChunk { seq });
        }
        let target = self.emit_ahead();
        let _ = self.reply.push(target);
    }

    /// The next step's target under latency: the buffered chunks' (the
    /// ensemble's average over those covering it, or the newest chunk's
    /// action), or when none covers it the last target held, counted as
    /// starved.
    fn emit_ahead(&mut self) -> McuMessage {
        let step = self.next_step();
        self.step = Some(step);
        self.fresh = false;
        if self.next >= self.chunk_len {
            self.counters.starved += 1;
            let index = self.chunk_len.saturating_sub(1) as u16;
            return McuMessage::Starved { seq: self.seq, index, step, q: self.last_q };
        }
        // The newest chunk covers the step, so the ensemble always answers;
        // the raw action is the never-taken fallback.
        let ensembled = self.weights.as_ref().and_then(|weights| self.chunks.target(step, weights).ok());
        self.last_q = ensembled.unwrap_or_else(|| self.raw(self.next));
        let index = self.next as u16;
        self.next += 1;
        McuMessage::Target { seq: self.seq, index, step, q: self.last_q }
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

#[cfg(all(test, feature = "testkit"))]
mod tests;
