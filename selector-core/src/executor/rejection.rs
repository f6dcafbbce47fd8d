//! Why the executor refused a chunk, and the requests it remembers.

use crate::error::Error;
use crate::link::ChunkPart;

/// Why a chunk was refused: the error, the array at fault, and the index of
/// the offending value (or the number of values received, for a length).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Rejection {
    pub(super) error: Error,
    pub(super) part: ChunkPart,
    pub(super) index: u32,
}

impl Rejection {
    pub(super) fn length(part: ChunkPart, expected: usize, bytes: usize) -> Self {
        let found = bytes / 4;
        Rejection { error: Error::InputLength { expected, found }, part, index: found as u32 }
    }

    /// A selector error on the features: a non-finite feature names its index.
    pub(super) fn features(error: Error) -> Self {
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
pub(super) enum Request {
    None,
    Chunk(u32),
    Tick(u32),
    Late(u32),
}
