//! Inference kernels for one linear layer, f32 and q8.
//!
//! **Determinism rule.** Every output is `bias + (((0 + w0*x0) + w1*x1) + ...)`,
//! summed over the inputs in index order with separate multiplies and adds
//! (Rust never fuses them). The f32 kernel accumulates 8 or 16 rows side by
//! side, which vectorises across rows on the host while each row keeps that
//! order, so x86_64 and the Cortex-M4F give identical bits. Integer (q8) sums
//! are exact in any order.

#[cfg(target_arch = "x86_64")]
pub mod cpu;
pub mod f32;
pub mod q8;

pub use self::f32::DenseF32;
pub use self::q8::{DenseQ8, HeadQ8};
