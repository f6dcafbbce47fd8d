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
//!     weight i8[out][in4] row-major, bias i32[out], multiplier i32[out],
//!     shift i32[out], weight_scale f32[out]
//! q8 head:
//!     weight i8[C][H4] row-major, bias i32[C], output_scale f32[C],
//!     weight_scale f32[C]
//! where in4 is `in` rounded up to a multiple of 4 (zero weights pad each
//! row), and each group of four weights (w0 w1 w2 w3) is stored as
//! (w0 w2 w1 w3): the Cortex-M4's SXTB16 then unpacks bytes 0,2 and 1,3 into
//! the halfword pairs (w0, w1) and (w2, w3) that SMLAD multiplies with the
//! int16 activations (x0, x1) and (x2, x3) as they lie in memory.
//! ```

use super::{align_up, Header, Kind};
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

/// Appends arrays at aligned offsets.
struct Cursor(usize);

impl Cursor {
    fn take(&mut self, elements: usize, size: usize) -> Span {
        let start = align_up(self.0);
        self.0 = start + elements * size;
        Span { start, len: elements * size }
    }
}

impl Layout {
    /// Layout of an image with this header whose postcard header is `header_len` bytes.
    pub fn new(header: &Header, header_len: usize) -> Self {
        let (d, h, c) = (header.input_dim, header.hidden_dim, header.num_candidates());
        let mut at = Cursor(align_up(header_len));
        let payload_start = at.0;
        let (norm_mean, norm_std) = if header.normalization {
            (at.take(d, 4), at.take(d, 4))
        } else {
            (Span { start: payload_start, len: 0 }, Span { start: payload_start, len: 0 })
        };
        let shapes = [(h, d), (h, h), (h, h), (c, h)];
        let mut layers = [LayerSpans::default(); NUM_LAYERS];
        for (l, &(out_dim, in_dim)) in shapes.iter().enumerate() {
            let spans = &mut layers[l];
            spans.out_dim = out_dim;
            spans.in_dim = in_dim;
            match header.kind {
                Kind::F32 => {
                    spans.weight = at.take(out_dim * in_dim, 4);
                    spans.bias = at.take(out_dim, 4);
                }
                Kind::Q8 => {
                    spans.weight = at.take(out_dim * q8_row_len(in_dim), 1);
                    spans.bias = at.take(out_dim, 4);
                    if l + 1 < NUM_LAYERS {
                        spans.multiplier = at.take(out_dim, 4);
                        spans.shift = at.take(out_dim, 4);
                    } else {
                        spans.output_scale = at.take(out_dim, 4);
                    }
                    spans.weight_scale = at.take(out_dim, 4);
                }
            }
        }
        Layout { payload_start, norm_mean, norm_std, layers, payload_end: at.0 }
    }

    /// Total image length including the CRC trailer.
    pub fn image_len(&self) -> usize {
        self.payload_end + super::CRC_LEN
    }
}

/// Stored length of a q8 weight row: `in_dim` rounded up to a multiple of 4.
pub const fn q8_row_len(in_dim: usize) -> usize {
    in_dim.div_ceil(4) * 4
}

/// Position within its row of weight `col` in the q8 layout (groups of four
/// stored as w0 w2 w1 w3).
pub const fn q8_position(col: usize) -> usize {
    const ORDER: [usize; 4] = [0, 2, 1, 3];
    col - col % 4 + ORDER[col % 4]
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
