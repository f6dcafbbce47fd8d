//! What the firmware answers the host, as the host reads it, and the host's
//! link statistics.

use selector_core::link::ACTION_DIM;
use selector_core::Logits;

/// Host-side link statistics.
#[derive(Debug, Default, Clone, Copy)]
pub struct HostLinkStats {
    /// Frames received intact.
    pub frames_ok: u64,
    /// Frames received but failing COBS, CRC or decoding.
    pub frames_bad: u64,
    /// Host -> MCU frames the fault injector dropped.
    pub tx_dropped: u64,
    /// Host -> MCU frames the fault injector corrupted.
    pub tx_corrupted: u64,
    /// MCU -> host frames the fault injector dropped.
    pub rx_dropped: u64,
    /// MCU -> host frames the fault injector corrupted.
    pub rx_corrupted: u64,
    /// Requests sent again after a timeout.
    pub retransmissions: u64,
}

/// What the MCU answered to a chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkReply {
    /// Candidate index.
    pub index: u8,
    /// k'.
    pub k: u16,
    /// Logits (empty in fallback).
    pub logits: Logits,
    /// SysTick ticks the selector took.
    pub ticks: u32,
    /// The first target.
    pub target: Target,
}

/// Under latency: what the MCU answered to a chunk that arrived while the
/// robot ran on.
#[derive(Debug, Clone, PartialEq)]
pub struct Arrival {
    /// Candidate index.
    pub index: u8,
    /// k', counted from the arrival.
    pub k: u16,
    /// Logits (empty in fallback).
    pub logits: Logits,
    /// SysTick ticks the selector took.
    pub ticks: u32,
    /// For an episode's first chunk, what streams next; the others' first
    /// target answers the next Tick.
    pub next: Option<Streamed>,
}

/// Under latency: the next step's target, and the request that went out
/// with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Streamed {
    /// The chunk the firmware asked for with this reply.
    pub need: Option<u32>,
    /// The next step's target.
    pub target: Target,
    /// No buffered chunk covers the step: the last target, held.
    pub starved: bool,
}

/// One joint target the MCU streamed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Chunk it came from.
    pub seq: u32,
    /// Index within the chunk.
    pub index: u16,
    /// Global step.
    pub step: u32,
    /// Joint targets.
    pub q: [f32; ACTION_DIM],
}

/// What the MCU answered to a Tick or Late.
#[derive(Debug, Clone, PartialEq)]
pub enum StepReply {
    /// The target for the next step.
    Target(Target),
    /// The chunk is used up: send chunk `seq`.
    NeedChunk(u32),
    /// No chunk and nothing buffered: the last target, held (Starved).
    Starved(Target),
}
