//! The `.ksel` flash image: what the host trainer writes and the firmware boots.
//!
//! ```text
//! offset            contents
//! 0                 header, postcard: Preamble { magic "KSEL", version } then the
//!                   header body of that version (2: the network; 3: and the
//!                   profile; 4: and the provenance, the task and ACT it was trained on)
//! header_len        zero padding to a multiple of ALIGN (16)
//! payload_start     payload: little-endian arrays, each starting at a multiple of ALIGN,
//!                   zero padding between them (see `layout`)
//! len - 4           CRC-32 (ISO-HDLC) of bytes [0, len - 4), little-endian
//! ```
//!
//! Weights are read in place, so the image buffer must be 4-byte aligned
//! (flash offsets are; on the host use `encode::AlignedImage`).

mod decode;
pub mod layout;

pub use decode::{decode, image_len, DecodedImage};
pub use layout::{Layout, Span};

use serde::{Deserialize, Serialize};

use crate::error::{Dim, Error};
use crate::profile::{Execution, FeatureSet, Profile};
use crate::MAX_CANDIDATES;

/// The four bytes every image starts with.
pub const MAGIC: [u8; 4] = *b"KSEL";

/// The newest format version this build writes and reads: version 3 plus
/// the [`Provenance`] (the task and the ACT a selector was trained for).
/// Every image with a provenance is written in version 4. Images without one
/// (older exports, tests) are written as before: version 3 with a profile,
/// version 2 with the paper's, byte for byte; both still read, with no
/// provenance.
pub const FORMAT_VERSION: u16 = 4;

/// The version of images with a [`Profile`] and no provenance.
pub const FORMAT_VERSION_PROFILE: u16 = 3;

/// The version of images with [`Profile::PAPER`] (no profile bytes).
pub const FORMAT_VERSION_PAPER: u16 = 2;

/// Alignment of the payload and of every array in it.
pub const ALIGN: usize = 16;

/// Bytes of the CRC-32 trailer.
pub const CRC_LEN: usize = 4;

/// Largest D or H any build accepts, whatever its scratch limits. Keeps every
/// q8 accumulator far from overflow (128 * 32767 * 65535 < 2^39).
pub const FORMAT_MAX_DIM: u32 = 65_535;

/// The CRC used for the trailer.
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Longest task name a [`Provenance`] holds.
pub const MAX_TASK_LEN: usize = 32;

/// What a selector was trained for: `eval` refuses to run it on another
/// task or over another ACT unless asked to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// The task id (for example `sim_insertion_scripted`).
    pub task: heapless::String<MAX_TASK_LEN>,
    /// SHA-256 of the ACT weights file (`model.safetensors`) it was trained on.
    pub act_sha256: [u8; 32],
}

/// Number representation of the weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// IEEE f32 weights, blocked by 8 output rows.
    F32,
    /// int8 weights with per-row scales, int16 activations, 64-bit accumulators.
    Q8,
}

impl Kind {
    /// The byte stored in the header.
    pub fn to_byte(self) -> u8 {
        match self {
            Kind::F32 => 0,
            Kind::Q8 => 1,
        }
    }

    /// Parses the header byte.
    pub fn from_byte(b: u8) -> Result<Self, Error> {
        match b {
            0 => Ok(Kind::F32),
            1 => Ok(Kind::Q8),
            other => Err(Error::UnknownKind(other)),
        }
    }
}

/// Decoded first, so a wrong magic or version is reported before anything else.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Preamble {
    /// Must be [`MAGIC`].
    pub magic: [u8; 4],
    /// Must be [`FORMAT_VERSION`].
    pub version: u16,
}

/// The rest of the header, as read. Version 4 stores every field; version 3
/// ([`FORMAT_VERSION_PROFILE`]) stops before `provenance` (then `None`);
/// version 2 ([`FORMAT_VERSION_PAPER`]) also before `execution`, which then
/// reads as 0 (plain) and `features` as 0 (encoder).
#[derive(Debug, Clone, PartialEq)]
pub struct HeaderBody {
    /// [`Kind::to_byte`].
    pub kind: u8,
    /// D.
    pub input_dim: u32,
    /// H.
    pub hidden_dim: u32,
    /// C; must equal `candidates.len()`.
    pub num_candidates: u32,
    /// K, ACT's chunk length.
    pub chunk_len: u16,
    /// The chunk lengths the head chooses between, strictly increasing, in 1..=K.
    pub candidates: heapless::Vec<u16, MAX_CANDIDATES>,
    /// Whether a per-feature mean/std normalisation precedes the first layer.
    pub normalization: bool,
    /// q8: the scale of each linear layer's int16 input (real = q * scale).
    /// f32: unused and zero.
    pub activation_scales: [f32; crate::NUM_LAYERS],
    /// [`Execution::to_byte`] (version 3 and later).
    pub execution: u8,
    /// [`FeatureSet::to_byte`] (version 3 and later).
    pub features: u8,
    /// What the selector was trained for (version 4).
    pub provenance: Option<Provenance>,
}

impl HeaderBody {
    /// Whether the profile is the paper's (plain execution, encoder features).
    fn has_paper_profile(&self) -> bool {
        self.execution == 0 && self.features == 0
    }

    /// The version [`write_header`] writes this header in: 4 with a
    /// provenance; without one, 2 for the paper's profile and 3 for any other.
    pub fn format_version(&self) -> u16 {
        match (&self.provenance, self.has_paper_profile()) {
            (Some(_), _) => FORMAT_VERSION,
            (None, true) => FORMAT_VERSION_PAPER,
            (None, false) => FORMAT_VERSION_PROFILE,
        }
    }
}

/// [`HeaderBody`] as format version 2 stores it: the network alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct HeaderBodyV2 {
    kind: u8,
    input_dim: u32,
    hidden_dim: u32,
    num_candidates: u32,
    chunk_len: u16,
    candidates: heapless::Vec<u16, MAX_CANDIDATES>,
    normalization: bool,
    activation_scales: [f32; crate::NUM_LAYERS],
}

impl HeaderBodyV2 {
    /// The header body of this network with the fields later versions add.
    fn with(self, execution: u8, features: u8, provenance: Option<Provenance>) -> HeaderBody {
        HeaderBody {
            kind: self.kind,
            input_dim: self.input_dim,
            hidden_dim: self.hidden_dim,
            num_candidates: self.num_candidates,
            chunk_len: self.chunk_len,
            candidates: self.candidates,
            normalization: self.normalization,
            activation_scales: self.activation_scales,
            execution,
            features,
            provenance,
        }
    }

    pub(crate) fn upgrade(self) -> HeaderBody {
        self.with(Execution::Plain.to_byte(), FeatureSet::Encoder.to_byte(), None)
    }

    fn of(body: &HeaderBody) -> Self {
        HeaderBodyV2 {
            kind: body.kind,
            input_dim: body.input_dim,
            hidden_dim: body.hidden_dim,
            num_candidates: body.num_candidates,
            chunk_len: body.chunk_len,
            candidates: body.candidates.clone(),
            normalization: body.normalization,
            activation_scales: body.activation_scales,
        }
    }
}

/// [`HeaderBody`] as format version 3 stores it: version 2's fields, then
/// the profile bytes (postcard writes a nested struct's fields in place, so
/// the bytes are those of the flat list). Version 4 stores it followed by
/// the [`Provenance`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct HeaderBodyV3 {
    network: HeaderBodyV2,
    execution: u8,
    features: u8,
}

impl HeaderBodyV3 {
    pub(crate) fn upgrade(self, provenance: Option<Provenance>) -> HeaderBody {
        self.network.with(self.execution, self.features, provenance)
    }

    fn of(body: &HeaderBody) -> Self {
        HeaderBodyV3 { network: HeaderBodyV2::of(body), execution: body.execution, features: body.features }
    }
}

/// A validated header.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// Weight representation.
    pub kind: Kind,
    /// D.
    pub input_dim: usize,
    /// H.
    pub hidden_dim: usize,
    /// K.
    pub chunk_len: u16,
    /// Candidate chunk lengths (C = its length).
    pub candidates: heapless::Vec<u16, MAX_CANDIDATES>,
    /// Whether normalisation is present.
    pub normalization: bool,
    /// q8 activation scales (zero for f32).
    pub activation_scales: [f32; crate::NUM_LAYERS],
    /// The execution mode and input the selector was trained for.
    pub profile: Profile,
    /// The task and ACT it was trained for (`None`: an image before version 4).
    pub provenance: Option<Provenance>,
}

impl Header {
    /// Inputs that come from ACT's encoder: D less the chunk features.
    pub fn encoder_dim(&self) -> usize {
        self.input_dim - self.profile.features.chunk_inputs(self.num_candidates())
    }

    /// C.
    pub fn num_candidates(&self) -> usize {
        self.candidates.len()
    }

    /// Multiply-accumulates per decision (in u64: at the format's largest
    /// dimensions the count exceeds a 32-bit `usize`).
    pub fn macs(&self) -> u64 {
        let (d, h, c) = (self.input_dim as u64, self.hidden_dim as u64, self.num_candidates() as u64);
        // Exact for every header the decoder accepts (dims <= 65535); it
        // saturates instead of wrapping for a hand-built one.
        d.saturating_mul(h).saturating_add(h.saturating_mul(h).saturating_mul(2)).saturating_add(h.saturating_mul(c))
    }

    /// Checks a stored header against the format rules and the caller's limits.
    pub fn validate(body: &HeaderBody, max_input: usize, max_hidden: usize) -> Result<Self, Error> {
        let kind = Kind::from_byte(body.kind)?;
        let profile = Profile {
            execution: Execution::from_byte(body.execution)?,
            features: FeatureSet::from_byte(body.features)?,
        };
        check_dim(Dim::Input, body.input_dim, max_input)?;
        check_dim(Dim::Hidden, body.hidden_dim, max_hidden)?;
        if body.kind == Kind::Q8.to_byte() {
            // q8 kernels read activations in groups of four.
            check_dim(Dim::Input, layout::q8_row_len(body.input_dim as usize) as u32, max_input)?;
            check_dim(Dim::Hidden, layout::q8_row_len(body.hidden_dim as usize) as u32, max_hidden)?;
        }
        if body.candidates.is_empty() {
            return Err(Error::NoCandidates);
        }
        if body.num_candidates as usize != body.candidates.len() {
            return Err(Error::CandidateCountMismatch { header: body.num_candidates, list: body.candidates.len() });
        }
        if body.chunk_len == 0 {
            return Err(Error::DimensionOutOfRange { dim: Dim::ChunkLen, value: 0, max: u16::MAX as u32 });
        }
        for (i, &k) in body.candidates.iter().enumerate() {
            if k == 0 || k > body.chunk_len {
                return Err(Error::CandidateOutOfRange { candidate: k, chunk_len: body.chunk_len });
            }
            if i > 0 && k <= body.candidates[i - 1] {
                return Err(Error::CandidatesNotIncreasing { index: i });
            }
        }
        let chunk_inputs = profile.features.chunk_inputs(body.candidates.len()) as u32;
        if chunk_inputs >= body.input_dim {
            return Err(Error::ChunkFeaturesExceedInput { input_dim: body.input_dim, chunk_inputs });
        }
        match kind {
            Kind::F32 => {
                if body.activation_scales.iter().any(|s| s.to_bits() != 0) {
                    return Err(Error::NonZeroReserved);
                }
            }
            Kind::Q8 => {
                for (i, s) in body.activation_scales.iter().enumerate() {
                    if !(s.is_finite() && *s > 0.0) {
                        return Err(Error::NonPositiveScale {
                            section: crate::error::Section::ActivationScale(i as u8),
                            index: i,
                        });
                    }
                }
            }
        }
        Ok(Header {
            kind,
            input_dim: body.input_dim as usize,
            hidden_dim: body.hidden_dim as usize,
            chunk_len: body.chunk_len,
            candidates: body.candidates.clone(),
            normalization: body.normalization,
            activation_scales: body.activation_scales,
            profile,
            provenance: body.provenance.clone(),
        })
    }

    /// The stored form of this header.
    ///
    /// # Errors
    /// [`Error::SizeOverflow`] when D or H does not fit the header's u32
    /// field (a `Header` built by hand; [`Header::validate`] never makes one).
    pub fn to_body(&self) -> Result<HeaderBody, Error> {
        let field = |v: usize| u32::try_from(v).map_err(|_| Error::SizeOverflow);
        Ok(HeaderBody {
            kind: self.kind.to_byte(),
            input_dim: field(self.input_dim)?,
            hidden_dim: field(self.hidden_dim)?,
            num_candidates: field(self.candidates.len())?,
            chunk_len: self.chunk_len,
            candidates: self.candidates.clone(),
            normalization: self.normalization,
            activation_scales: self.activation_scales,
            execution: self.profile.execution.to_byte(),
            features: self.profile.features.to_byte(),
            provenance: self.provenance.clone(),
        })
    }
}

fn check_dim(dim: Dim, value: u32, limit: usize) -> Result<(), Error> {
    let max = (limit as u64).min(FORMAT_MAX_DIM as u64) as u32;
    if value == 0 || value > max {
        return Err(Error::DimensionOutOfRange { dim, value, max });
    }
    Ok(())
}

/// Rounds `n` up to a multiple of [`ALIGN`]; `None` when that overflows.
pub const fn align_up(n: usize) -> Option<usize> {
    match n.checked_add(ALIGN - 1) {
        Some(m) => Some(m / ALIGN * ALIGN),
        None => None,
    }
}

/// Writes the header as the format stores it (the preamble with [`MAGIC`]
/// and the version, then `body`, postcard) into `out`; returns its length.
/// A header with a provenance is written in version 4; without one, the
/// paper's profile in version 2 (without the profile bytes) and every other
/// profile in version 3. The encoder writes images with it, and the decoder
/// compares a stored header with it to reject non-canonical encodings.
///
/// # Errors
/// [`Error::SizeOverflow`] when `out` is too short (a header never needs
/// more than [`MAX_HEADER_LEN`] bytes).
pub fn write_header(body: &HeaderBody, out: &mut [u8]) -> Result<usize, Error> {
    let paper = body.has_paper_profile();
    let preamble = Preamble { magic: MAGIC, version: body.format_version() };
    let used = postcard::to_slice(&preamble, out).map_err(|_| Error::SizeOverflow)?.len();
    let rest = out.get_mut(used..).ok_or(Error::SizeOverflow)?;
    let written = match &body.provenance {
        Some(provenance) => postcard::to_slice(&(HeaderBodyV3::of(body), provenance), rest),
        None if paper => postcard::to_slice(&HeaderBodyV2::of(body), rest),
        None => postcard::to_slice(&HeaderBodyV3::of(body), rest),
    };
    let body_len = written.map_err(|_| Error::SizeOverflow)?.len();
    Ok(used + body_len)
}

/// Longest encoded header (preamble and body) the format allows: the
/// largest varints, 16 candidates and the four scales take 92 bytes, the
/// provenance at most 1 + 32 + 32 more.
pub const MAX_HEADER_LEN: usize = 192;
