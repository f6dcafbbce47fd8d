//! How an image expects to be run: the execution mode its k' was trained
//! for, and the input it reads. Both are recorded in the image header, so a
//! selector is never run in a mode or on an input it was not trained for.
//! The firmware reports the profile it runs in its Boot message
//! ([`crate::link::BootInfo::profile`]): on the link each enum is one byte,
//! its variant index, which equals its header byte.

use serde::{Deserialize, Serialize};

use crate::error::Error;

/// How the chosen k' actions are executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Execution {
    /// The first k' actions of the newest chunk, as predicted.
    #[default]
    Plain,
    /// Each of the next k' targets is the temporal-ensembling average of
    /// every buffered chunk that covers the step (see [`crate::chunk::ensemble`]).
    Ensembled,
}

/// What the selector's input vector holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum FeatureSet {
    /// ACT's encoder output only (the paper's 3 x d_model).
    #[default]
    Encoder,
    /// ACT's encoder output, then [`crate::chunk::features`] of the chunk:
    /// three values per candidate, so D = encoder + 3 C.
    EncoderAndChunk,
}

/// An image's execution mode and input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Profile {
    /// How the k' actions run.
    pub execution: Execution,
    /// What the input holds.
    pub features: FeatureSet,
}

impl Profile {
    /// The paper's profile: plain execution on the encoder features. Images
    /// with it are written in format version 2, byte for byte as before.
    pub const PAPER: Profile = Profile { execution: Execution::Plain, features: FeatureSet::Encoder };

    /// True for [`Profile::PAPER`].
    pub fn is_paper(self) -> bool {
        self == Self::PAPER
    }
}

impl Execution {
    /// The byte stored in the header.
    pub fn to_byte(self) -> u8 {
        match self {
            Execution::Plain => 0,
            Execution::Ensembled => 1,
        }
    }

    /// Parses the header byte.
    pub fn from_byte(b: u8) -> Result<Self, Error> {
        match b {
            0 => Ok(Execution::Plain),
            1 => Ok(Execution::Ensembled),
            other => Err(Error::UnknownExecution(other)),
        }
    }
}

impl FeatureSet {
    /// The byte stored in the header.
    pub fn to_byte(self) -> u8 {
        match self {
            FeatureSet::Encoder => 0,
            FeatureSet::EncoderAndChunk => 1,
        }
    }

    /// Parses the header byte.
    pub fn from_byte(b: u8) -> Result<Self, Error> {
        match b {
            0 => Ok(FeatureSet::Encoder),
            1 => Ok(FeatureSet::EncoderAndChunk),
            other => Err(Error::UnknownFeatureSet(other)),
        }
    }

    /// Inputs this set adds after the encoder's, for `num_candidates` candidates.
    pub fn chunk_inputs(self, num_candidates: usize) -> usize {
        match self {
            FeatureSet::Encoder => 0,
            FeatureSet::EncoderAndChunk => crate::chunk::features::PER_CANDIDATE * num_candidates,
        }
    }
}
