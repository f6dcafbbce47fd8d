//! The crate's one error type.

use core::fmt;

/// Which array of an image a problem was found in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// Per-feature normalisation mean.
    NormMean,
    /// Per-feature normalisation standard deviation.
    NormStd,
    /// Weights of linear layer `n` (0..=2 hidden, 3 head).
    Weight(u8),
    /// Bias of linear layer `n`.
    Bias(u8),
    /// Per-row weight scale of q8 layer `n`.
    WeightScale(u8),
    /// Per-row requantisation multiplier of q8 hidden layer `n`.
    Multiplier(u8),
    /// Per-row requantisation shift of q8 hidden layer `n`.
    Shift(u8),
    /// Per-row logit scale of the q8 head.
    OutputScale,
    /// The header's activation scales.
    ActivationScale(u8),
}

/// Which dimension of the network a problem concerns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dim {
    /// D, the feature vector length.
    Input,
    /// H, the hidden width.
    Hidden,
    /// C, the number of candidates.
    Candidates,
    /// K, ACT's chunk length.
    ChunkLen,
}

/// Everything that can go wrong in this crate. Each variant says what it was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Error {
    /// The image is shorter than its fixed parts need.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        available: usize,
    },
    /// The first bytes are not the `.ksel` magic.
    BadMagic,
    /// A format version this build cannot read.
    UnsupportedVersion {
        /// Version in the image.
        found: u16,
        /// Version this build reads.
        supported: u16,
    },
    /// The kind byte is neither f32 nor q8.
    UnknownKind(u8),
    /// The postcard header does not decode.
    MalformedHeader,
    /// A dimension is zero or above the limit this build was compiled for.
    DimensionOutOfRange {
        /// Which dimension.
        dim: Dim,
        /// Its value in the image.
        value: u32,
        /// The largest value accepted.
        max: u32,
    },
    /// The header's C disagrees with its candidate list.
    CandidateCountMismatch {
        /// C in the header.
        header: u32,
        /// Length of the candidate list.
        list: usize,
    },
    /// The candidate list is empty.
    NoCandidates,
    /// Candidates must be strictly increasing; this index is not.
    CandidatesNotIncreasing {
        /// Index of the offending candidate.
        index: usize,
    },
    /// A candidate is 0 or larger than K.
    CandidateOutOfRange {
        /// The candidate.
        candidate: u16,
        /// K.
        chunk_len: u16,
    },
    /// A field that must be zero for this kind (or padding) is not.
    NonZeroReserved,
    /// The image length does not match what its header describes.
    LengthMismatch {
        /// Length the header implies.
        expected: usize,
        /// Actual length.
        found: usize,
    },
    /// The image is not aligned for in-place reads.
    Misaligned {
        /// Required alignment in bytes.
        required: usize,
    },
    /// The CRC-32 trailer does not match the contents.
    CrcMismatch {
        /// CRC stored in the trailer.
        stored: u32,
        /// CRC computed over header and payload.
        computed: u32,
    },
    /// A weight is NaN or infinite.
    NonFiniteWeight {
        /// Where.
        section: Section,
        /// Element index within the section.
        index: usize,
    },
    /// A scale (std, weight or activation scale) is not finite and > 0.
    NonPositiveScale {
        /// Where.
        section: Section,
        /// Element index within the section.
        index: usize,
    },
    /// A q8 requantisation multiplier or shift is outside its valid range.
    InvalidRequantization {
        /// Where.
        section: Section,
        /// Row.
        index: usize,
    },
    /// The feature vector has the wrong length.
    InputLength {
        /// D.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// A feature is NaN or infinite.
    NonFiniteInput {
        /// Index of the first such feature.
        index: usize,
    },
    /// An activation or logit overflowed to a non-finite value.
    NonFiniteActivation {
        /// Linear layer (0..=3) where it happened; 255 for normalisation.
        layer: u8,
    },
    /// The uniform number given for sampling is not in [0, 1).
    InvalidUniform,
    /// A stage reward above the configured maximum.
    StageRewardOutOfRange {
        /// Step within the chunk.
        step: usize,
        /// The reward given.
        value: u8,
    },
    /// A reward argument is inconsistent (k' not within [k_min, k_max], K = 0, ...).
    InvalidRewardArgument,
    /// Host-side encoding: an array has the wrong length.
    ShapeMismatch {
        /// Which array.
        section: Section,
        /// Expected length.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// Host-side q8 calibration got no feature vectors.
    EmptyCalibration,
    /// A link frame does not fit its buffer.
    FrameTooLarge,
    /// A link frame is not valid COBS.
    FrameCobs,
    /// A link frame's CRC does not match.
    FrameCrc,
    /// A link frame passed its CRC but is not a known message.
    FrameUnknown,
}

impl Error {
    /// A stable numeric code for reporting over the link (1-based, in
    /// declaration order).
    pub fn code(&self) -> u16 {
        use Error::*;
        match self {
            Truncated { .. } => 1,
            BadMagic => 2,
            UnsupportedVersion { .. } => 3,
            UnknownKind(_) => 4,
            MalformedHeader => 5,
            DimensionOutOfRange { .. } => 6,
            CandidateCountMismatch { .. } => 7,
            NoCandidates => 8,
            CandidatesNotIncreasing { .. } => 9,
            CandidateOutOfRange { .. } => 10,
            NonZeroReserved => 11,
            LengthMismatch { .. } => 12,
            Misaligned { .. } => 13,
            CrcMismatch { .. } => 14,
            NonFiniteWeight { .. } => 15,
            NonPositiveScale { .. } => 16,
            InvalidRequantization { .. } => 17,
            InputLength { .. } => 18,
            NonFiniteInput { .. } => 19,
            NonFiniteActivation { .. } => 20,
            InvalidUniform => 21,
            StageRewardOutOfRange { .. } => 22,
            InvalidRewardArgument => 23,
            ShapeMismatch { .. } => 24,
            EmptyCalibration => 25,
            FrameTooLarge => 26,
            FrameCobs => 27,
            FrameCrc => 28,
            FrameUnknown => 29,
        }
    }

    /// A short name for a [`Error::code`], for host-side reports.
    pub fn code_name(code: u16) -> &'static str {
        const NAMES: [&str; 29] = [
            "truncated",
            "bad magic",
            "unsupported version",
            "unknown kind",
            "malformed header",
            "dimension out of range",
            "candidate count mismatch",
            "no candidates",
            "candidates not increasing",
            "candidate out of range",
            "non-zero reserved",
            "length mismatch",
            "misaligned",
            "CRC mismatch",
            "non-finite weight",
            "non-positive scale",
            "invalid requantization",
            "input length",
            "non-finite input",
            "non-finite activation",
            "invalid uniform",
            "stage reward out of range",
            "invalid reward argument",
            "shape mismatch",
            "empty calibration",
            "frame too large",
            "frame COBS",
            "frame CRC",
            "frame unknown",
        ];
        NAMES.get((code as usize).wrapping_sub(1)).copied().unwrap_or("unknown error")
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use Error::*;
        match self {
            Truncated { needed, available } => {
                write!(f, "image truncated: needs {needed} bytes, has {available}")
            }
            BadMagic => write!(f, "not a .ksel image (bad magic)"),
            UnsupportedVersion { found, supported } => {
                write!(f, "image format version {found}, this build reads version {supported}")
            }
            UnknownKind(k) => write!(f, "unknown image kind {k} (0 = f32, 1 = q8)"),
            MalformedHeader => write!(f, "image header does not decode"),
            DimensionOutOfRange { dim, value, max } => {
                write!(f, "{dim:?} dimension {value} is outside 1..={max}")
            }
            CandidateCountMismatch { header, list } => {
                write!(f, "header says {header} candidates but lists {list}")
            }
            NoCandidates => write!(f, "candidate list is empty"),
            CandidatesNotIncreasing { index } => {
                write!(f, "candidate list is not strictly increasing at index {index}")
            }
            CandidateOutOfRange { candidate, chunk_len } => {
                write!(f, "candidate {candidate} is outside 1..={chunk_len}")
            }
            NonZeroReserved => write!(f, "a reserved field or padding byte is not zero"),
            LengthMismatch { expected, found } => {
                write!(f, "image is {found} bytes, its header implies {expected}")
            }
            Misaligned { required } => {
                write!(f, "image buffer is not {required}-byte aligned")
            }
            CrcMismatch { stored, computed } => {
                write!(f, "CRC mismatch: stored {stored:#010x}, computed {computed:#010x}")
            }
            NonFiniteWeight { section, index } => {
                write!(f, "non-finite value in {section:?} at {index}")
            }
            NonPositiveScale { section, index } => {
                write!(f, "scale in {section:?} at {index} is not finite and > 0")
            }
            InvalidRequantization { section, index } => {
                write!(f, "invalid requantisation parameter in {section:?} at row {index}")
            }
            InputLength { expected, found } => {
                write!(f, "feature vector has {found} values, the model takes {expected}")
            }
            NonFiniteInput { index } => write!(f, "feature {index} is NaN or infinite"),
            NonFiniteActivation { layer } => {
                write!(f, "activation overflowed to a non-finite value in layer {layer}")
            }
            InvalidUniform => write!(f, "sampling uniform must be finite and in [0, 1)"),
            StageRewardOutOfRange { step, value } => {
                write!(f, "stage reward {value} at step {step} exceeds the maximum")
            }
            InvalidRewardArgument => write!(f, "inconsistent reward arguments"),
            ShapeMismatch { section, expected, found } => {
                write!(f, "{section:?} has {found} values, expected {expected}")
            }
            EmptyCalibration => write!(f, "q8 calibration needs at least one feature vector"),
            FrameTooLarge => write!(f, "link frame does not fit its buffer"),
            FrameCobs => write!(f, "link frame is not valid COBS"),
            FrameCrc => write!(f, "link frame CRC mismatch"),
            FrameUnknown => write!(f, "link frame is not a known message"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}
