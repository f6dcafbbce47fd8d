//! The adaptive action-chunk selector, as it runs on the robot's microcontroller.
//!
//! ACT predicts a chunk of `K` future joint targets. At every decision point this
//! crate's small MLP looks at ACT's encoder features and picks how many of those
//! actions to execute (`k'`, from a candidate set) before ACT is queried again.
//!
//! The crate is `#![no_std]` and never allocates. It is shared, unchanged, by the
//! host trainer (x86_64) and the Cortex-M4F firmware; both produce bit-identical
//! results because every dot product is summed in one fixed order with separate
//! multiplies and adds (see [`mlp`]).
//!
//! * [`image`]: the `.ksel` flash image (postcard header, in-place weight
//!   payload, CRC-32 trailer) and its validating decoder, [`Model::decode`].
//! * [`mlp`]: f32 and fixed-point (q8) inference kernels.
//! * [`Model::select`] / [`Model::select_sampled`] give a [`Decision`].
//! * [`reward`]: the paper's five-term PPO reward and a semi-Markov alternative.
//! * [`chunk`]: ensembled execution of overlapping chunks and the
//!   chunk-aware selector inputs, in 14-dim joint-vector math.
//! * [`profile`]: the execution mode and input an image was trained for.
//! * [`link`]: the host <-> MCU serial protocol (COBS + postcard + CRC frames).
//! * [`executor`]: the MCU's chunk executor (what the firmware runs), over a
//!   [`executor::Board`] and a [`executor::Link`], so the host tests it with fakes.
//! * [`limits`]: every size limit shared with the firmware and the host.
//! * `encode` (feature `std`): the host-side image writer and q8 calibration.
#![no_std]
// Unsafe code is confined to the SIMD kernels: the Cortex-M4 DSP assembly and
// the x86_64 SSE2/AVX2 intrinsics in `mlp`, and the CPUID check in `mlp::cpu`.
#![deny(unsafe_code)]
#![warn(missing_docs)]
// Sums are written `acc = acc + w * x` on purpose: the order of every f32
// operation is part of the bit-exactness contract, and this spells it out.
#![allow(clippy::assign_op_pattern)]

#[cfg(any(feature = "std", test))]
extern crate std;

pub mod chunk;
pub mod decision;
pub mod error;
pub mod executor;
pub mod image;
pub mod limits;
pub mod link;
pub mod math;
pub mod mlp;
pub mod model;
pub mod profile;
pub mod quant;
pub mod reward;

#[cfg(feature = "std")]
pub mod encode;

#[cfg(feature = "testkit")]
pub mod testkit;

pub use decision::{Decision, Logits};
pub use error::Error;
pub use image::{Header, Kind};
pub use model::{Model, Scratch};
pub use profile::{Execution, FeatureSet, Profile};

// The shape limits and paper sizes live in `limits`; re-exported here, where
// they were first defined.
pub use limits::{
    MAX_CANDIDATES, NUM_HIDDEN_LAYERS, NUM_LAYERS, PAPER_CANDIDATES, PAPER_CHUNK_LEN, PAPER_HIDDEN_DIM, PAPER_INPUT_DIM,
};

/// A model whose limits fit the paper-size selector (D = 1536, H = 512).
pub type PaperModel<'a> = Model<'a, PAPER_INPUT_DIM, PAPER_HIDDEN_DIM>;

/// Scratch buffers for a [`PaperModel`].
pub type PaperScratch = Scratch<PAPER_INPUT_DIM, PAPER_HIDDEN_DIM>;
