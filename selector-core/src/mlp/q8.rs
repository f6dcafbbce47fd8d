//! Fixed-point linear layers: int8 weights (per-row scale), int16 activations
//! (per-layer scale), 64-bit accumulators, integer requantisation with fused
//! ReLU. int16 activations are TFLite's "16x8" scheme: int8 activations lost
//! about 2.5% of greedy decisions against f32 on calibrated paper-size inputs,
//! int16 keeps the activation error well below the weight error.

use crate::quant;

/// One q8 hidden layer (Linear -> ReLU), borrowed from the image.
#[derive(Debug, Clone, Copy)]
pub struct DenseQ8<'a> {
    /// Output rows.
    pub out_dim: usize,
    /// Inputs per row.
    pub in_dim: usize,
    /// `out_dim x in_dim` int8 weights, row-major.
    pub weight: &'a [i8],
    /// Bias in accumulator units (input scale x row weight scale).
    pub bias: &'a [i32],
    /// Q31 mantissas of `input_scale * weight_scale[r] / output_scale`.
    pub multiplier: &'a [i32],
    /// Matching power-of-two shifts.
    pub shift: &'a [i32],
}

impl DenseQ8<'_> {
    /// `y = relu(requant(W x + b))`, with `y` in [0, 32767].
    pub fn forward(&self, x: &[i16], y: &mut [i16]) {
        let x = &x[..self.in_dim];
        let rows = self.weight.chunks_exact(self.in_dim);
        for (r, (out, w)) in y[..self.out_dim].iter_mut().zip(rows).enumerate() {
            let acc = dot(w, x) + self.bias[r] as i64;
            *out = quant::requantize_relu(acc, self.multiplier[r], self.shift[r]);
        }
    }
}

/// The q8 categorical head: int16 in, f32 logits out.
#[derive(Debug, Clone, Copy)]
pub struct HeadQ8<'a> {
    /// C.
    pub out_dim: usize,
    /// H.
    pub in_dim: usize,
    /// `C x H` int8 weights, row-major.
    pub weight: &'a [i8],
    /// Bias in accumulator units.
    pub bias: &'a [i32],
    /// Real logit per accumulator unit, per row.
    pub output_scale: &'a [f32],
}

impl HeadQ8<'_> {
    /// `logit[r] = (W x + b)[r] * output_scale[r]`.
    pub fn forward(&self, x: &[i16], logits: &mut [f32]) {
        let x = &x[..self.in_dim];
        let rows = self.weight.chunks_exact(self.in_dim);
        for (r, (out, w)) in logits[..self.out_dim].iter_mut().zip(rows).enumerate() {
            let acc = dot(w, x) + self.bias[r] as i64;
            *out = acc as f32 * self.output_scale[r];
        }
    }
}

/// Inputs per exact i32 partial sum: 256 * 128 * 32767 < 2^31.
const PARTIAL: usize = 256;

/// Exact dot product of int8 weights and int16 activations. Partial sums of
/// 256 products cannot overflow i32; they are added in i64 (rows are at most
/// 65535 long, so the total stays below 2^39).
#[inline]
pub fn dot(w: &[i8], x: &[i16]) -> i64 {
    let mut total = 0i64;
    for (wc, xc) in w.chunks(PARTIAL).zip(x.chunks(PARTIAL)) {
        let mut acc = 0i32;
        for (&a, &b) in wc.iter().zip(xc) {
            acc += a as i32 * b as i32;
        }
        total += acc as i64;
    }
    total
}
