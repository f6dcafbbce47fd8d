//! The chunk-execution strategies of the evaluation, one per file, each an
//! [`super::executor::Strategy`]:
//!
//! * [`chunked`]: query ACT, let a [`chunked::Rule`] pick k' (a fixed k,
//!   a training-free cut, the selector on the host), run k' targets through
//!   a [`crate::execution::ChunkStream`] (plain or ensembled); temporal
//!   ensembling is `fixed_k1` over the exact ensembled buffer.
//! * [`mcu`]: the firmware under QEMU picks k' and streams the targets.
//! * the rollout oracle lives in [`super::oracle`].

pub mod chunked;
pub mod mcu;
