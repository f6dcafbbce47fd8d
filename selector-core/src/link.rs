//! The host <-> MCU serial protocol of the chunk executor.
//!
//! Every frame is `COBS(direction ++ postcard(message) ++ crc32_le) ++ 0x00`,
//! the CRC over the direction byte and the message. The direction byte
//! ([`HOST_TO_MCU`] or [`MCU_TO_HOST`]) gives each side its own tag space, so
//! a frame from the wrong side (say the MCU's `NeedChunk { seq: 3 }`, whose
//! postcard bytes begin as those of the host's `Tick { step: 3, .. }`) is an
//! error, never the other message. A frame that fails COBS, fails its CRC, overflows
//! the receiver, comes from the wrong side, or is not exactly one message (no
//! trailing bytes) is dropped and counted by the receiver; the protocol recovers by
//! retransmission (host side) and idempotent replies (MCU side):
//!
//! ```text
//! MCU  -> host  Boot { .. }                      once, after validating the image
//! MCU  -> host  NeedChunk { seq }                 ask for chunk `seq`
//! host -> MCU   Chunk { seq, first_of_episode,    answered by Decision + Target(step 0);
//!                       features, actions }       a repeated seq is answered again;
//!                                                 first_of_episode clears the chunks
//!                                                 an ensembled image buffers
//! host -> MCU   Tick { step, joints }             physics advanced past target `step`,
//!                                                 the joints then measured (or none);
//!                                                 answered by the next Target, or
//!                                                 NeedChunk after the k'-th, or earlier
//!                                                 when the stale-plan trigger fires
//! MCU  -> host  Starved { .. }                    answers Late when no action is left:
//!                                                 the last target is held
//! host -> MCU   Late { step }                     the next step's deadline passed with no
//!                                                 chunk: answered by a buffered Target
//! host -> MCU   Configure(ExecutorConfig)         answered by Configured; applies from
//!                                                 the next chunk (idempotent)
//! host -> MCU   Sync                              answered by the last reply again
//! host -> MCU   Report                            answered by Report { counters }
//!
//! A request equal to the previous one (a retransmission) is answered with the
//! previous reply and not processed twice.
//! ```
//!
//! Float arrays travel as little-endian bytes, borrowed from the frame, so a
//! receiver never needs an allocator or a second copy.
//!
//! Under a latency of d steps (`ExecutorConfig::latency_steps` > 0) the robot
//! does not stop while a chunk is computed and travels:
//!
//! ```text
//! host -> MCU   Tick { step, joints }             answered by NeedChunk (when the chosen
//!                                                 actions less d have run, or the trigger
//!                                                 fired) and then always by the next
//!                                                 Target, or Starved when none is left
//! host -> MCU   Chunk { .. }                      the chunk asked for d steps ago: answered
//!                                                 by Decision alone (the next Tick gets
//!                                                 its first target); the episode's first
//!                                                 by Decision, NeedChunk if k' <= d, and
//!                                                 its first target
//! ```
//!
//! Wire changes ([`LINK_VERSION`]): `Chunk.first_of_episode` (one byte after `seq`) and
//! `BootInfo.profile` (two bytes at its end: the execution mode and the
//! feature set) were added together with image profiles; `Tick.joints`,
//! `Configure`, `Configured` and `Counters.bad_joints` with the stale-plan
//! trigger. A host and a firmware from before a change do not understand
//! each other (their frames fail to decode and are counted as unknown).
//! Version 2 added `ExecutorConfig.latency_steps`.

use serde::{Deserialize, Serialize};

use crate::error::Error;
use crate::image::CRC;
use crate::profile::Profile;
use crate::Logits;

/// The link protocol's version: raised with every wire change above.
pub const LINK_VERSION: u16 = 2;

/// Joints of the bimanual ALOHA action (2 x (6 joints + gripper)).
pub const ACTION_DIM: usize = 14;

/// Byte that ends every frame.
pub const DELIMITER: u8 = 0;

/// First byte of every host -> MCU frame (`'H'`).
pub const HOST_TO_MCU: u8 = 0x48;

/// First byte of every MCU -> host frame (`'M'`).
pub const MCU_TO_HOST: u8 = 0x4d;

/// A message type with its direction on the link: [`HostMessage`] travels
/// host -> MCU, [`McuMessage`] MCU -> host.
pub trait Direction {
    /// The frame's first byte, [`HOST_TO_MCU`] or [`MCU_TO_HOST`].
    const TAG: u8;
}

impl Direction for HostMessage<'_> {
    const TAG: u8 = HOST_TO_MCU;
}

impl Direction for McuMessage {
    const TAG: u8 = MCU_TO_HOST;
}

/// Why the firmware is, or is not, running the selector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// No valid image: every chunk runs to its full length, like vanilla ACT.
    Fallback,
    /// A valid image is loaded: k' comes from the selector.
    Adaptive,
}

/// What the firmware found in its image slot at boot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BootInfo {
    /// Adaptive or fallback.
    pub mode: Mode,
    /// Image kind byte (0 f32, 1 q8), or 255 without a valid image.
    pub kind: u8,
    /// D, H, C and K of the image (zeros in fallback).
    pub dims: [u32; 4],
    /// In fallback: [`Error::code`] of the decode error; 0 otherwise.
    pub image_error: u16,
    /// K used for execution (the image's, or the firmware default in fallback).
    pub chunk_len: u16,
    /// How the firmware executes chunks and what the selector reads: the
    /// image's profile, or [`Profile::PAPER`] in fallback.
    pub profile: Profile,
}

impl BootInfo {
    /// Encoder features each Chunk must carry: D less the chunk features the
    /// firmware computes itself (0 in fallback, where features are ignored).
    pub fn encoder_dim(&self) -> usize {
        let [d, _, c, _] = self.dims;
        (d as usize).saturating_sub(self.profile.features.chunk_inputs(c as usize))
    }
}

/// The firmware's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Frames received intact.
    pub frames_ok: u32,
    /// Frames dropped for bad COBS.
    pub bad_cobs: u32,
    /// Frames dropped for a bad CRC.
    pub bad_crc: u32,
    /// Frames dropped for overflowing the receive buffer.
    pub oversized: u32,
    /// Frames that passed CRC but are not one known host message (wrong
    /// direction, unknown tag, trailing bytes).
    pub unknown: u32,
    /// Chunks rejected (answered with [`McuMessage::Rejected`]), counted once
    /// per copy received.
    pub rejected: u32,
    /// Ticks answered with a held target because no actions were left.
    pub starved: u32,
    /// Decisions made.
    pub decisions: u32,
    /// SysTick ticks (25 MHz) spent in the selector, summed over decisions.
    pub select_ticks: u64,
    /// Deepest stack use seen, in bytes (painted-stack high-water mark).
    pub stack_high_water: u32,
    /// Ticks whose measured joints the stale-plan trigger could not use
    /// (not 14 values, or not finite); the chunk then runs on.
    pub bad_joints: u32,
}

/// How the executor runs chunks beyond what its image says, set by the host
/// with [`HostMessage::Configure`]. The default changes nothing.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ExecutorConfig {
    /// The most actions a chunk runs: caps the selector's k' (or K in
    /// fallback); 0 for no cap.
    pub max_k: u16,
    /// The stale-plan trigger (`chunk::stale`): its threshold on the change
    /// of the tracking error, or `None` for no trigger.
    pub stale_threshold: Option<f32>,
    /// Steps of a chunk before the trigger may fire.
    pub stale_min_steps: u16,
    /// Without an image (fallback), execute ensembled instead of plain.
    pub ensembled_fallback: bool,
    /// Control steps from a request to its chunk's arrival (ACT's time and
    /// the link's): the executor then asks that many steps before the chosen
    /// actions run out and streams on while the chunk travels (see
    /// `executor`). 0, the default, is the lockstep world that stops.
    pub latency_steps: u16,
}

/// Host -> MCU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum HostMessage<'a> {
    /// A new chunk: `features` is the image's encoder features
    /// ([`BootInfo::encoder_dim`]: D, less the chunk features the MCU
    /// computes for a [`crate::profile::FeatureSet::EncoderAndChunk`] image) as
    /// little-endian f32, `actions` K x 14.
    Chunk {
        /// Chunk number, as asked for by NeedChunk.
        seq: u32,
        /// True for the first chunk of an episode: an ensembled image's
        /// buffered chunks belong to the previous episode and are dropped.
        first_of_episode: bool,
        /// Selector features, LE f32 bytes.
        #[serde(borrow)]
        features: &'a [u8],
        /// Action chunk, row-major K x 14 LE f32 bytes.
        #[serde(borrow)]
        actions: &'a [u8],
    },
    /// The physics advanced past the target with this global step number.
    Tick {
        /// Global step of the target that was executed.
        step: u32,
        /// The joints measured after it, 14 LE f32 bytes (as a servo bus
        /// gives them); empty when the host measures none.
        #[serde(borrow)]
        joints: &'a [u8],
    },
    /// The deadline for the step after `step` passed without a chunk: the MCU
    /// answers with a buffered action beyond k' or, when none is left, the held
    /// last target and Starved.
    Late {
        /// Global step of the last executed target.
        step: u32,
    },
    /// "Send your last reply again" (the host's recovery at start-up).
    Sync,
    /// Asks for the counters.
    Report,
    /// Sets how chunks run from the next one on; answered by Configured.
    Configure(ExecutorConfig),
}

/// MCU -> host.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum McuMessage {
    /// Sent once at boot.
    Boot(BootInfo),
    /// Asks for chunk `seq`.
    NeedChunk {
        /// The chunk wanted.
        seq: u32,
    },
    /// The selector's choice for chunk `seq`.
    Decision {
        /// Chunk number.
        seq: u32,
        /// Candidate index (0 in fallback).
        index: u8,
        /// Actions that will be executed.
        k: u16,
        /// Logits (empty in fallback).
        logits: Logits,
        /// SysTick ticks the selector took.
        ticks: u32,
    },
    /// The joint target for one control step.
    Target {
        /// Chunk the target comes from.
        seq: u32,
        /// Index of the action within its chunk.
        index: u16,
        /// Global step number, echoed by the Tick that follows.
        step: u32,
        /// The target.
        q: [f32; ACTION_DIM],
    },
    /// Answer to Late with no buffered action left: hold the last target.
    Starved {
        /// Chunk the held target came from.
        seq: u32,
        /// Its index in that chunk.
        index: u16,
        /// Global step it is held for.
        step: u32,
        /// The held target.
        q: [f32; ACTION_DIM],
    },
    /// The counters.
    Report(Counters),
    /// Answer to Configure: the configuration now in force, and 0 or the
    /// [`Error::code`] that refused the new one (the old one then stays).
    Configured {
        /// The configuration in force.
        config: ExecutorConfig,
        /// 0 when applied, else why it was refused.
        error: u16,
    },
    /// A Chunk whose arrays had the wrong lengths or non-finite values.
    Rejected {
        /// Chunk number.
        seq: u32,
        /// The cause: [`Error::code`] ([`Error::InputLength`],
        /// [`Error::NonFiniteInput`], ...).
        error: u16,
        /// The array at fault.
        part: ChunkPart,
        /// For a non-finite value, its index in that array (row-major for the
        /// actions); for a wrong length, the number of f32 values received.
        index: u32,
    },
}

/// Which array of a Chunk a rejection concerns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChunkPart {
    /// The D selector features.
    Features,
    /// The K x 14 actions.
    Actions,
}

/// Encodes `message` as a delimited frame into `out`, using `scratch` for the
/// unframed bytes. Returns the frame.
///
/// ```
/// use selector_core::link::{decode_frame, encode_frame, HostMessage, McuMessage};
/// use selector_core::Error;
///
/// let (mut scratch, mut out) = ([0u8; 64], [0u8; 80]);
/// let frame = encode_frame(&McuMessage::NeedChunk { seq: 3 }, &mut scratch, &mut out)?;
/// let mut bytes = frame[..frame.len() - 1].to_vec(); // without the delimiter
/// // The host reads it back ...
/// assert_eq!(decode_frame::<McuMessage>(&mut bytes.clone())?, McuMessage::NeedChunk { seq: 3 });
/// // ... and the same bytes are never a host message (a Tick { step: 3 }).
/// assert_eq!(decode_frame::<HostMessage<'_>>(&mut bytes), Err(Error::FrameWrongDirection));
/// # Ok::<(), Error>(())
/// ```
pub fn encode_frame<'o, T: Serialize + Direction>(
    message: &T,
    scratch: &mut [u8],
    out: &'o mut [u8],
) -> Result<&'o [u8], Error> {
    let Some((tag, body)) = scratch.split_first_mut() else { return Err(Error::FrameTooLarge) };
    *tag = T::TAG;
    let used = 1 + postcard::to_slice(message, body).map_err(|_| Error::FrameTooLarge)?.len();
    if used + 4 > scratch.len() {
        return Err(Error::FrameTooLarge);
    }
    let crc = CRC.checksum(&scratch[..used]);
    scratch[used..used + 4].copy_from_slice(&crc.to_le_bytes());
    let n = cobs::try_encode(&scratch[..used + 4], out).map_err(|_| Error::FrameTooLarge)?;
    if n >= out.len() {
        return Err(Error::FrameTooLarge);
    }
    out[n] = DELIMITER;
    Ok(&out[..n + 1])
}

/// Decodes one frame's bytes (without the delimiter), in place.
///
/// # Errors
/// [`Error::FrameCobs`] (not COBS, or too short), [`Error::FrameCrc`],
/// [`Error::FrameWrongDirection`] (a frame of the other side's messages),
/// [`Error::FrameUnknown`] (no known direction byte, or not a message of `T`),
/// [`Error::FrameTrailingBytes`] (bytes after the message).
pub fn decode_frame<'b, T: Deserialize<'b> + Direction>(frame: &'b mut [u8]) -> Result<T, Error> {
    let n = cobs::decode_in_place(frame).map_err(|_| Error::FrameCobs)?;
    if n < 5 {
        return Err(Error::FrameCobs);
    }
    let (body, crc) = frame[..n].split_at(n - 4);
    let stored = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    if CRC.checksum(body) != stored {
        return Err(Error::FrameCrc);
    }
    let (&tag, message) = body.split_first().ok_or(Error::FrameCobs)?;
    match tag {
        t if t == T::TAG => {}
        HOST_TO_MCU | MCU_TO_HOST => return Err(Error::FrameWrongDirection),
        _ => return Err(Error::FrameUnknown),
    }
    let (value, rest) = postcard::take_from_bytes(message).map_err(|_| Error::FrameUnknown)?;
    if !rest.is_empty() {
        return Err(Error::FrameTrailingBytes);
    }
    Ok(value)
}

/// Reads little-endian f32 values from `bytes` into `out`; `bytes` must hold
/// exactly `out.len()` of them.
pub fn read_f32s(bytes: &[u8], out: &mut [f32]) -> Result<(), Error> {
    if bytes.len() != out.len() * 4 {
        return Err(Error::InputLength { expected: out.len(), found: bytes.len() / 4 });
    }
    for (v, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    }
    Ok(())
}

/// Splits a byte stream into frames: feed bytes, get each complete frame.
/// Overlong frames are discarded up to the next delimiter and counted.
pub struct FrameReceiver<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflowed: bool,
}

/// What one received byte completed.
#[derive(Debug, PartialEq, Eq)]
pub enum Received {
    /// Nothing yet.
    Pending,
    /// A frame of this many bytes is in [`FrameReceiver::frame`].
    Frame(usize),
    /// A frame overflowed the buffer and was dropped.
    Oversized,
}

impl<const N: usize> FrameReceiver<N> {
    /// An empty receiver.
    pub const fn new() -> Self {
        FrameReceiver { buf: [0; N], len: 0, overflowed: false }
    }

    /// Feeds one byte.
    pub fn push(&mut self, byte: u8) -> Received {
        if byte == DELIMITER {
            let len = core::mem::replace(&mut self.len, 0);
            if core::mem::replace(&mut self.overflowed, false) {
                return Received::Oversized;
            }
            return if len == 0 { Received::Pending } else { Received::Frame(len) };
        }
        if self.overflowed {
            return Received::Pending;
        }
        if self.len == N {
            self.overflowed = true;
            self.len = 0;
            return Received::Pending;
        }
        self.buf[self.len] = byte;
        self.len += 1;
        Received::Pending
    }

    /// The last complete frame's bytes (valid until the next push).
    pub fn frame(&mut self, len: usize) -> &mut [u8] {
        &mut self.buf[..len.min(N)]
    }
}

impl<const N: usize> Default for FrameReceiver<N> {
    fn default() -> Self {
        Self::new()
    }
}
