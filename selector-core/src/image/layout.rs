//! Where each array sits in the payload. The encoder and decoder share this, so
//! they cannot disagree.
//!
//! Payload, in order (every array starts at a multiple of 16 bytes):
//!
//! ```text
//! if normalization:  mean f32[D], std f32[D]
//! f32 kind, for layers l = 0..=3 (three hidden, then the head):
//!     weight f32[out*in], blocked: rows in groups of 8 (the last group may be
//!     narrower); a group of width w holds its [in][w] columns-then-rows, so
//!     element (r, j) is at 8*in*(r/8) + j*w + r%8
//!     bias f32[out]
//! q8 kind, for hidden layers l = 0..=2:
//!     weight i8[out4 * in4] in row quads (below), bias i32[out],
//!     multiplier i32[out], shift i32[out], weight_scale f32[out]
//! q8 head:
//!     weight i8[C4 * H4] in row quads, bias i32[C], output_scale f32[C],
//!     weight_scale f32[C]
//! where in4 and out4 are `in` and `out` rounded up to multiples of 4; zero
//! weights pad each row and whole zero rows pad the last quad.
//!
//! Row quads: rows 4q..4q+3 are stored together, one 16-byte block per four
//! columns c..c+3. A block holds two words for the row pair (4q, 4q+1), then
//! two for (4q+2, 4q+3); the word of a pair (A, B) for columns (j, j+1) is the
//! bytes [A_j + 128, B_j, A_j+1 + 128, B_j+1]. Read as two int16 halfwords,
//! that word is (256 B_j + u_j, 256 B_j+1 + u_j+1) with u = A + 128 in
//! [1, 255], so one Cortex-M4 SMLALD with the activation word (x_j, x_j+1)
//! adds 256 (B . x) + (u . x) for four weights, and UXTB16 + SMLAD add u . x
//! alone: both rows from three instructions, without unpacking B.
//! A . x = u . x - 128 * sum(x) and B . x = (all - u . x) / 256, exactly.
//! ```

use super::{Header, Kind};
use crate::error::Error;
use crate::NUM_LAYERS;

/// A byte range of the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Span {
    /// First byte, from the start of the image.
    pub start: usize,
    /// Length in bytes.
    pub len: usize,
}

impl Span {
    /// One past the last byte.
    pub fn end(&self) -> usize {
        self.start + self.len
    }
}

/// Spans of one linear layer's arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LayerSpans {
    /// Output rows.
    pub out_dim: usize,
    /// Inputs per row.
    pub in_dim: usize,
    /// Weights (f32 blocked, or i8 in padded, permuted rows).
    pub weight: Span,
    /// Bias (f32, or i32 in accumulator units: input scale x row weight scale).
    pub bias: Span,
    /// q8 hidden: Q31 requantisation multipliers (i32). Empty otherwise.
    pub multiplier: Span,
    /// q8 hidden: requantisation shifts (i32). Empty otherwise.
    pub shift: Span,
    /// q8 head: real logit per accumulator unit (f32). Empty otherwise.
    pub output_scale: Span,
    /// q8: per-row weight scale (f32), kept for inspection. Empty otherwise.
    pub weight_scale: Span,
}

/// The whole image layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Start of the payload (end of header padding).
    pub payload_start: usize,
    /// Normalisation mean (empty when absent).
    pub norm_mean: Span,
    /// Normalisation std (empty when absent).
    pub norm_std: Span,
    /// The four linear layers.
    pub layers: [LayerSpans; NUM_LAYERS],
    /// End of the payload, where the CRC trailer starts.
    pub payload_end: usize,
}

/// Appends arrays at aligned offsets. Sizes are computed in u64 with checked
/// operations, so nothing wraps on any target; [`Layout::with_limit`] then
/// checks the end against the target's address space.
struct Cursor(u64);

impl Cursor {
    fn take(&mut self, elements: u64, size: u64) -> Result<(u64, u64), Error> {
        let start = checked_align_up(self.0).ok_or(Error::SizeOverflow)?;
        let len = elements.checked_mul(size).ok_or(Error::SizeOverflow)?;
        self.0 = start.checked_add(len).ok_or(Error::SizeOverflow)?;
        Ok((start, len))
    }
}

/// `n` rounded up to a multiple of [`ALIGN`](super::ALIGN), or `None` on overflow.
const fn checked_align_up(n: u64) -> Option<u64> {
    let a = super::ALIGN as u64;
    match n.checked_add(a - 1) {
        Some(m) => Some(m / a * a),
        None => None,
    }
}

/// A span whose bounds were checked to lie within `limit`.
fn span(bounds: (u64, u64)) -> Span {
    // Every caller's bounds are below the layout's checked end, which fits usize.
    Span { start: bounds.0 as usize, len: bounds.1 as usize }
}

impl Layout {
    /// Layout of an image with this header whose postcard header is
    /// `header_len` bytes.
    ///
    /// # Errors
    /// [`Error::SizeOverflow`] when the image would be larger than this
    /// target's address space (`usize::MAX` bytes; 4 GiB on the 32-bit
    /// firmware), so no length can wrap and pass a length check.
    pub fn new(header: &Header, header_len: usize) -> Result<Self, Error> {
        Self::with_limit(header, header_len, usize::MAX as u64)
    }

    /// [`Layout::new`] for an address space of `limit` bytes: every offset,
    /// length and the image length with its CRC trailer must be at most
    /// `limit`. `Layout::new` passes `usize::MAX`; a host test passes
    /// `u32::MAX` to check the 32-bit target's arithmetic exactly.
    pub fn with_limit(header: &Header, header_len: usize, limit: u64) -> Result<Self, Error> {
        let (d, h, c) = (header.input_dim as u64, header.hidden_dim as u64, header.num_candidates() as u64);
        let mut at = Cursor(checked_align_up(header_len as u64).ok_or(Error::SizeOverflow)?);
        let payload_start = at.0;
        let (norm_mean, norm_std) = if header.normalization {
            (at.take(d, 4)?, at.take(d, 4)?)
        } else {
            ((payload_start, 0), (payload_start, 0))
        };
        let shapes = [(h, d), (h, h), (h, h), (c, h)];
        let mut bounds = [[(0u64, 0u64); 6]; NUM_LAYERS];
        for (l, &(out_dim, in_dim)) in shapes.iter().enumerate() {
            let [weight, bias, multiplier, shift, output_scale, weight_scale] = &mut bounds[l];
            match header.kind {
                Kind::F32 => {
                    *weight = at.take(out_dim.checked_mul(in_dim).ok_or(Error::SizeOverflow)?, 4)?;
                    *bias = at.take(out_dim, 4)?;
                }
                Kind::Q8 => {
                    *weight = at.take(checked_q8_weight_len(out_dim, in_dim).ok_or(Error::SizeOverflow)?, 1)?;
                    *bias = at.take(out_dim, 4)?;
                    if l + 1 < NUM_LAYERS {
                        *multiplier = at.take(out_dim, 4)?;
                        *shift = at.take(out_dim, 4)?;
                    } else {
                        *output_scale = at.take(out_dim, 4)?;
                    }
                    *weight_scale = at.take(out_dim, 4)?;
                }
            }
        }
        let payload_end = at.0;
        // Every offset and length above is at most `payload_end`, so this one
        // check covers them all.
        let image_len = payload_end.checked_add(super::CRC_LEN as u64).ok_or(Error::SizeOverflow)?;
        if image_len > limit || image_len > usize::MAX as u64 {
            return Err(Error::SizeOverflow);
        }
        let mut layers = [LayerSpans::default(); NUM_LAYERS];
        for (l, spans) in layers.iter_mut().enumerate() {
            let (out_dim, in_dim) = shapes[l];
            let [weight, bias, multiplier, shift, output_scale, weight_scale] = bounds[l];
            // A q8 span not used by this layer is empty at 0, as before.
            *spans = LayerSpans {
                out_dim: out_dim as usize,
                in_dim: in_dim as usize,
                weight: span(weight),
                bias: span(bias),
                multiplier: span(multiplier),
                shift: span(shift),
                output_scale: span(output_scale),
                weight_scale: span(weight_scale),
            };
        }
        Ok(Layout {
            payload_start: payload_start as usize,
            norm_mean: span(norm_mean),
            norm_std: span(norm_std),
            layers,
            payload_end: payload_end as usize,
        })
    }

    /// Total image length including the CRC trailer (cannot overflow: checked
    /// when the layout was made).
    pub fn image_len(&self) -> usize {
        self.payload_end + super::CRC_LEN
    }
}

/// [`q8_weight_len`] in u64 with checked arithmetic.
pub const fn checked_q8_weight_len(out_dim: u64, in_dim: u64) -> Option<u64> {
    let q = Q8_QUAD as u64;
    let rows = match out_dim.checked_add(q - 1) {
        Some(n) => n / q * q,
        None => return None,
    };
    let row_len = match in_dim.checked_add(3) {
        Some(n) => n / 4 * 4,
        None => return None,
    };
    rows.checked_mul(row_len)
}

// The index helpers below are plain `usize` arithmetic: they are used only
// with the dimensions of a layout that `Layout::new` accepted, whose every
// byte offset is below the image length and so fits `usize`.

/// Stored length of a q8 weight row: `in_dim` rounded up to a multiple of 4.
pub const fn q8_row_len(in_dim: usize) -> usize {
    in_dim.div_ceil(4) * 4
}

/// Rows stored together in the q8 layout.
pub const Q8_QUAD: usize = 4;

/// Bytes of a q8 layer's weights: `out` rounded up to whole quads, times the
/// padded row length.
pub const fn q8_weight_len(out_dim: usize, in_dim: usize) -> usize {
    out_dim.div_ceil(Q8_QUAD) * Q8_QUAD * q8_row_len(in_dim)
}

/// Byte offset of weight (row, col) in a q8 layer's weight array (see the
/// module docs for the row-quad layout).
pub const fn q8_index(row: usize, col: usize, in_dim: usize) -> usize {
    let quad_start = (row / Q8_QUAD) * Q8_QUAD * q8_row_len(in_dim);
    let block = (col / 4) * 16;
    let pair = ((row % Q8_QUAD) / 2) * 8;
    let word = ((col % 4) / 2) * 4;
    let byte = (col % 2) * 2 + row % 2;
    quad_start + block + pair + word + byte
}

/// Stored byte of int8 weight `w` in `row`: even rows are offset by 128.
pub const fn q8_stored_byte(row: usize, w: i8) -> u8 {
    if row % 2 == 0 {
        (w as i16 + 128) as u8
    } else {
        w as u8
    }
}

/// The weight a stored byte of `row` holds (the inverse of [`q8_stored_byte`]).
pub const fn q8_weight_of(row: usize, byte: u8) -> i8 {
    if row % 2 == 0 {
        (byte as i16 - 128) as i8
    } else {
        byte as i8
    }
}

/// Rows per block in the f32 weight layout. Eight rows accumulate side by side,
/// which lets the host vectorise across rows while each row keeps its order.
pub const F32_ROW_BLOCK: usize = 8;

/// Index of element (row, col) of an `out x in` matrix in the blocked f32 layout.
pub fn blocked_index(row: usize, col: usize, out_dim: usize, in_dim: usize) -> usize {
    let block = row / F32_ROW_BLOCK;
    let first = block * F32_ROW_BLOCK;
    let width = F32_ROW_BLOCK.min(out_dim - first);
    first * in_dim + col * width + (row - first)
}
