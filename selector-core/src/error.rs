//! The crate's one error type, with its stable codes (derived from one list).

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
    /// A reward configuration field is not finite or outside the range its
    /// equation needs.
    InvalidRewardConfig {
        /// The field's name.
        field: &'static str,
    },
    /// A size or a header field does not fit its integer type (on this
    /// target's `usize`, or the format's field width).
    SizeOverflow,
    /// The header decodes but is not in its one canonical encoding (for
    /// instance a varint with a redundant continuation byte).
    NonCanonicalHeader,
    /// A link frame holds bytes after its message.
    FrameTrailingBytes,
    /// A link frame was sent by the wrong side (an MCU message where a host
    /// message is expected, or the reverse).
    FrameWrongDirection,
    /// The header's execution byte is neither plain (0) nor ensembled (1).
    UnknownExecution(u8),
    /// The header's feature-set byte is neither encoder (0) nor encoder and chunk (1).
    UnknownFeatureSet(u8),
    /// The chunk features (3 per candidate) leave no room for encoder
    /// features in the image's D.
    ChunkFeaturesExceedInput {
        /// D.
        input_dim: u32,
        /// Chunk features the candidates need.
        chunk_inputs: u32,
    },
    /// A chunk is empty, shorter than its use needs, or longer than the buffer.
    ChunkLength {
        /// Its length.
        len: usize,
        /// The least length accepted.
        min: usize,
        /// The largest length accepted.
        max: usize,
    },
    /// No buffered chunk covers the step whose target was asked for.
    StepNotCovered {
        /// The step.
        step: u32,
    },
    /// A chunk starts before the newest buffered one.
    ChunkOutOfOrder {
        /// Its first step.
        start: u32,
        /// The newest buffered chunk's first step.
        newest: u32,
    },
    /// The ensembling decay m is not finite or is negative.
    InvalidEnsembleDecay,
    /// A stale-plan trigger's threshold is not finite or is negative.
    InvalidTriggerThreshold,
    /// A chunk buffer's capacity outside 1..=its slots.
    EnsembleCapacity {
        /// The capacity asked for.
        requested: usize,
        /// The slots the buffer has.
        max: usize,
    },
    /// A configured latency leaves no action of a chunk to run.
    LatencyTooLong {
        /// The latency asked for, in control steps.
        steps: u16,
        /// The longest this firmware runs.
        max: u16,
    },
}

/// Declares each variant's stable code and short name in one list: the code
/// is the 1-based position in the list, so the two can never disagree, and
/// `code` matches every variant, so a variant missing from the list does not
/// compile. New variants go at the end, keeping the codes of the others.
macro_rules! error_codes {
    ($($variant:ident => $name:literal,)*) => {
        /// Short names, indexed by code - 1.
        const NAMES: &[&str] = &[$($name,)*];

        /// Variant names, indexed by code - 1.
        const VARIANTS: &[&str] = &[$(stringify!($variant),)*];

        /// The list's order, as discriminants.
        #[allow(non_camel_case_types, clippy::upper_case_acronyms, dead_code)]
        #[derive(Clone, Copy)]
        enum Order {
            $($variant,)*
        }

        impl Error {
            /// A stable numeric code for reporting over the link (1-based, in
            /// the order of the crate's code list).
            pub fn code(&self) -> u16 {
                match self {
                    $(Error::$variant { .. } => Order::$variant as u16 + 1,)*
                }
            }

            /// A short name for a [`Error::code`], for host-side reports.
            pub fn code_name(code: u16) -> &'static str {
                NAMES.get((code as usize).wrapping_sub(1)).copied().unwrap_or("unknown error")
            }

            /// The variant's name for a [`Error::code`] (`"CrcMismatch"`), for
            /// bindings that name an exception after each kind.
            pub fn code_variant(code: u16) -> &'static str {
                VARIANTS.get((code as usize).wrapping_sub(1)).copied().unwrap_or("Unknown")
            }

            /// How many codes there are (the largest valid code).
            pub const CODES: u16 = NAMES.len() as u16;
        }
    };
}

error_codes! {
    Truncated => "truncated",
    BadMagic => "bad magic",
    UnsupportedVersion => "unsupported version",
    UnknownKind => "unknown kind",
    MalformedHeader => "malformed header",
    DimensionOutOfRange => "dimension out of range",
    CandidateCountMismatch => "candidate count mismatch",
    NoCandidates => "no candidates",
    CandidatesNotIncreasing => "candidates not increasing",
    CandidateOutOfRange => "candidate out of range",
    NonZeroReserved => "non-zero reserved",
    LengthMismatch => "length mismatch",
    Misaligned => "misaligned",
    CrcMismatch => "CRC mismatch",
    NonFiniteWeight => "non-finite weight",
    NonPositiveScale => "non-positive scale",
    InvalidRequantization => "invalid requantization",
    InputLength => "input length",
    NonFiniteInput => "non-finite input",
    NonFiniteActivation => "non-finite activation",
    InvalidUniform => "invalid uniform",
    StageRewardOutOfRange => "stage reward out of range",
    InvalidRewardArgument => "invalid reward argument",
    ShapeMismatch => "shape mismatch",
    EmptyCalibration => "empty calibration",
    FrameTooLarge => "frame too large",
    FrameCobs => "frame COBS",
    FrameCrc => "frame CRC",
    FrameUnknown => "frame unknown",
    InvalidRewardConfig => "invalid reward config",
    SizeOverflow => "size overflow",
    NonCanonicalHeader => "non-canonical header",
    FrameTrailingBytes => "frame trailing bytes",
    FrameWrongDirection => "frame wrong direction",
    UnknownExecution => "unknown execution",
    UnknownFeatureSet => "unknown feature set",
    ChunkFeaturesExceedInput => "chunk features exceed input",
    ChunkLength => "chunk length",
    StepNotCovered => "step not covered",
    ChunkOutOfOrder => "chunk out of order",
    InvalidEnsembleDecay => "invalid ensemble decay",
    InvalidTriggerThreshold => "invalid trigger threshold",
    EnsembleCapacity => "ensemble capacity",
    LatencyTooLong => "latency too long",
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
            InvalidRewardConfig { field } => {
                write!(f, "reward config field `{field}` is not finite or outside its range")
            }
            SizeOverflow => write!(f, "a size or header field does not fit its integer type"),
            NonCanonicalHeader => write!(f, "image header is not in its canonical encoding"),
            FrameTrailingBytes => write!(f, "link frame has bytes after its message"),
            FrameWrongDirection => write!(f, "link frame comes from the wrong side of the link"),
            UnknownExecution(b) => write!(f, "unknown execution mode {b} (0 = plain, 1 = ensembled)"),
            UnknownFeatureSet(b) => write!(f, "unknown feature set {b} (0 = encoder, 1 = encoder and chunk)"),
            ChunkFeaturesExceedInput { input_dim, chunk_inputs } => {
                write!(f, "D = {input_dim} leaves no encoder features beside {chunk_inputs} chunk features")
            }
            ChunkLength { len, min, max } => write!(f, "chunk of {len} actions is outside {min}..={max}"),
            StepNotCovered { step } => write!(f, "no buffered chunk covers step {step}"),
            ChunkOutOfOrder { start, newest } => {
                write!(f, "chunk starting at step {start} is older than the newest one (step {newest})")
            }
            InvalidEnsembleDecay => write!(f, "the ensembling decay m must be finite and >= 0"),
            InvalidTriggerThreshold => write!(f, "the stale-plan trigger's threshold must be finite and >= 0"),
            EnsembleCapacity { requested, max } => {
                write!(f, "a chunk buffer of {max} slots cannot keep {requested} chunks (1..={max})")
            }
            LatencyTooLong { steps, max } => {
                write!(f, "a latency of {steps} control steps leaves no action of a chunk to run (at most {max})")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_stable_and_names_follow_them() {
        // Codes already reported by shipped firmware keep their numbers.
        assert_eq!(Error::Truncated { needed: 0, available: 0 }.code(), 1);
        assert_eq!(Error::BadMagic.code(), 2);
        assert_eq!(Error::CrcMismatch { stored: 0, computed: 0 }.code(), 14);
        assert_eq!(Error::NonFiniteInput { index: 0 }.code(), 19);
        assert_eq!(Error::FrameUnknown.code(), 29);
        assert_eq!(Error::FrameWrongDirection.code(), 34);
        assert_eq!(Error::InvalidTriggerThreshold.code(), 42);
        assert_eq!(Error::EnsembleCapacity { requested: 0, max: 0 }.code(), 43);
        assert_eq!(Error::LatencyTooLong { steps: 0, max: 0 }.code(), Error::CODES);
        assert_eq!(Error::code_name(Error::BadMagic.code()), "bad magic");
        assert_eq!(Error::code_name(Error::SizeOverflow.code()), "size overflow");
        assert_eq!(Error::code_name(0), "unknown error");
        assert_eq!(Error::code_variant(Error::CrcMismatch { stored: 0, computed: 0 }.code()), "CrcMismatch");
        assert_eq!(Error::code_variant(0), "Unknown");
        assert_eq!(Error::code_name(Error::CODES + 1), "unknown error");
        let names: std::vec::Vec<&str> = (1..=Error::CODES).map(Error::code_name).collect();
        for (i, n) in names.iter().enumerate() {
            assert!(!names[..i].contains(n), "{n} twice");
        }
    }
}
