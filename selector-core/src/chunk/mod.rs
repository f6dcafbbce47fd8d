//! What the core computes from an ACT chunk itself, beside the selector:
//! the ensembled targets of several overlapping chunks ([`ensemble`]) and
//! the chunk-aware selector inputs ([`features`]).
//!
//! Both are 14-dimensional joint-vector math on [`Joints`]. Every sum runs
//! in one fixed order with separate multiplies and adds (nalgebra's
//! element-wise operators, no fused multiply-add), so the host and the
//! Cortex-M4F produce the same bits.

pub mod ensemble;
pub mod features;

use nalgebra::SVector;

use crate::link::ACTION_DIM;

/// One action (the 14 joint targets of both arms), as a vector.
pub type Joints = SVector<f32, ACTION_DIM>;

/// One action as stored in a chunk.
pub type Row = [f32; ACTION_DIM];

/// A row as a [`Joints`] vector.
#[inline]
pub fn joints(row: &Row) -> Joints {
    Joints::from_column_slice(row)
}

/// Sum of |v_j| over the joints, in index order: the L1 norm, which needs
/// no square root and so is exact on every target.
#[inline]
pub fn l1(v: &Joints) -> f32 {
    let mut sum = 0.0f32;
    for x in v.iter() {
        sum = sum + x.abs();
    }
    sum
}
