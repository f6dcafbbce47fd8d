//! What the core computes from an ACT chunk itself, beside the selector:
//! the ensembled targets of several overlapping chunks ([`ensemble`]), the
//! chunk-aware selector inputs ([`features`]) and the event-triggered cut of
//! a running chunk ([`stale`]).
//!
//! Both are 14-dimensional joint-vector math on [`Joints`]. Every sum runs
//! in one fixed order with separate multiplies and adds (nalgebra's
//! element-wise operators, no fused multiply-add), so the host and the
//! Cortex-M4F produce the same bits.

pub mod ensemble;
pub mod features;
pub mod stale;

use nalgebra::SVector;

use crate::error::Error;
use crate::link::ACTION_DIM;

/// One action (the 14 joint targets of both arms), as a vector.
pub type Joints = SVector<f32, ACTION_DIM>;

/// One action as stored in a chunk.
pub type Row = [f32; ACTION_DIM];

/// Bytes of one action on the link: 14 little-endian f32.
pub const ROW_BYTES: usize = ACTION_DIM * 4;

/// Read access to a chunk's actions by index. The chunk features are
/// computed through it, so the host (a slice of rows) and the firmware (the
/// validated wire bytes, [`LeRows`], decoded one row at a time without a
/// second chunk buffer) run the same code and get the same bits.
pub trait Rows {
    /// Actions in the chunk.
    fn count(&self) -> usize;
    /// Action `i`; callers keep `i < count()` (a row past the end reads as
    /// zeros rather than panicking).
    fn row(&self, i: usize) -> Row;
}

impl Rows for [Row] {
    fn count(&self) -> usize {
        self.len()
    }
    fn row(&self, i: usize) -> Row {
        self.get(i).copied().unwrap_or([0.0; ACTION_DIM])
    }
}

/// A chunk as it travels on the link: row-major little-endian f32 bytes.
#[derive(Debug, Clone, Copy)]
pub struct LeRows<'a> {
    bytes: &'a [u8],
}

impl<'a> LeRows<'a> {
    /// Views `bytes` as rows of [`ROW_BYTES`].
    ///
    /// # Errors
    /// [`Error::InputLength`] (in f32 values) when `bytes` is not a whole
    /// number of rows.
    pub fn new(bytes: &'a [u8]) -> Result<Self, Error> {
        if !bytes.len().is_multiple_of(ROW_BYTES) {
            let found = bytes.len() / 4;
            return Err(Error::InputLength { expected: found - found % ACTION_DIM, found });
        }
        Ok(LeRows { bytes })
    }
}

impl Rows for LeRows<'_> {
    fn count(&self) -> usize {
        self.bytes.len() / ROW_BYTES
    }
    fn row(&self, i: usize) -> Row {
        let mut row = [0.0f32; ACTION_DIM];
        let start = i.saturating_mul(ROW_BYTES);
        if let Some(bytes) = self.bytes.get(start..start.saturating_add(ROW_BYTES)) {
            for (v, b) in row.iter_mut().zip(bytes.chunks_exact(4)) {
                *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
        }
        row
    }
}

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
