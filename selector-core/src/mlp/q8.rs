//! Fixed-point linear layers: int8 weights (per-row scale), int16 activations
//! (per-layer scale), 64-bit accumulators, integer requantisation with fused
//! ReLU. int16 activations are TFLite's "16x8" scheme: int8 activations lost
//! about 2.5% of greedy decisions against f32 on calibrated paper-size inputs,
//! int16 keeps the activation error well below the weight error.

use crate::image::layout::q8_row_len;
use crate::quant;

/// One q8 hidden layer (Linear -> ReLU), borrowed from the image.
#[derive(Debug, Clone, Copy)]
pub struct DenseQ8<'a> {
    /// Output rows.
    pub out_dim: usize,
    /// Inputs per row.
    pub in_dim: usize,
    /// `out_dim` stored rows of `q8_row_len(in_dim)` int8 weights.
    pub weight: &'a [i8],
    /// Bias in accumulator units (input scale x row weight scale).
    pub bias: &'a [i32],
    /// Q31 mantissas of `input_scale * weight_scale[r] / output_scale`.
    pub multiplier: &'a [i32],
    /// Matching power-of-two shifts.
    pub shift: &'a [i32],
}

impl DenseQ8<'_> {
    /// `y = relu(requant(W x + b))`, with `y` in [0, 32767]. `x` holds at
    /// least `q8_row_len(in_dim)` values (those past `in_dim` meet zero
    /// weights); `permuted` is scratch of the same length.
    pub fn forward(&self, x: &[i16], y: &mut [i16], permuted: &mut [i16]) {
        let row_len = q8_row_len(self.in_dim);
        let x = &x[..row_len];
        let out =
            |r: usize, acc: i64| quant::requantize_relu(acc + self.bias[r] as i64, self.multiplier[r], self.shift[r]);
        #[cfg(not(target_arch = "arm"))]
        {
            // Host: permute the activations once, then straight dot products.
            let xp = &mut permuted[..row_len];
            permute_groups(x, xp);
            for (r, (w, yr)) in self.weight.chunks_exact(row_len).zip(y[..self.out_dim].iter_mut()).enumerate() {
                *yr = out(r, dot_permuted(w, xp));
            }
        }
        #[cfg(target_arch = "arm")]
        let _ = permuted;
        #[cfg(target_arch = "arm")]
        self.forward_pairs(x, y, row_len, out);
    }

    /// Two rows at a time, sharing activation loads (the MCU path).
    #[cfg(target_arch = "arm")]
    fn forward_pairs(&self, x: &[i16], y: &mut [i16], row_len: usize, out: impl Fn(usize, i64) -> i16) {
        let mut pairs = self.weight.chunks_exact(2 * row_len);
        let mut r = 0;
        for pair in pairs.by_ref() {
            let (wa, wb) = pair.split_at(row_len);
            let (a, b) = dot2(wa, wb, x);
            y[r] = out(r, a);
            y[r + 1] = out(r + 1, b);
            r += 2;
        }
        if let Some(row) = pairs.remainder().get(..row_len) {
            y[r] = out(r, dot(row, x));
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
    /// C stored rows of `q8_row_len(H)` int8 weights.
    pub weight: &'a [i8],
    /// Bias in accumulator units.
    pub bias: &'a [i32],
    /// Real logit per accumulator unit, per row.
    pub output_scale: &'a [f32],
}

impl HeadQ8<'_> {
    /// `logit[r] = (W x + b)[r] * output_scale[r]`.
    pub fn forward(&self, x: &[i16], logits: &mut [f32]) {
        let row_len = q8_row_len(self.in_dim);
        let x = &x[..row_len];
        let rows = self.weight.chunks_exact(row_len);
        for (r, (out, w)) in logits[..self.out_dim].iter_mut().zip(rows).enumerate() {
            let acc = dot(w, x) + self.bias[r] as i64;
            *out = acc as f32 * self.output_scale[r];
        }
    }
}

/// Columns per exact i32 partial sum: 512 * 128 * 32767 = 2147418112 < 2^31.
const PARTIAL: usize = 512;

/// Exact dot product of one stored int8 row (padded, groups permuted as
/// `image::layout` describes) with int16 activations in their natural order.
/// Partial sums of 512 products cannot overflow i32; they are added in i64
/// (rows are at most 65536 long, so the total stays below 2^39). Integer sums
/// are exact in any order, so every kernel here gives the same result.
#[inline]
pub fn dot(w: &[i8], x: &[i16]) -> i64 {
    let mut total = 0i64;
    for (wc, xc) in w.chunks(PARTIAL).zip(x.chunks(PARTIAL)) {
        let mut acc = 0i32;
        for (wg, xg) in wc.chunks_exact(4).zip(xc.chunks_exact(4)) {
            // Stored (w0 w2 w1 w3) against (x0 x1 x2 x3).
            acc += wg[0] as i32 * xg[0] as i32
                + wg[1] as i32 * xg[2] as i32
                + wg[2] as i32 * xg[1] as i32
                + wg[3] as i32 * xg[3] as i32;
        }
        total += acc as i64;
    }
    total
}

/// Dot product of a stored row with activations already permuted the same way
/// (see [`permute_groups`]): a straight sum.
#[inline]
pub fn dot_permuted(w: &[i8], xp: &[i16]) -> i64 {
    #[cfg(target_arch = "x86_64")]
    {
        sse2::dot_permuted(w, xp)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        dot_permuted_portable(w, xp)
    }
}

/// The portable form of [`dot_permuted`].
#[inline]
pub fn dot_permuted_portable(w: &[i8], xp: &[i16]) -> i64 {
    let mut total = 0i64;
    for (wc, xc) in w.chunks(PARTIAL).zip(xp.chunks(PARTIAL)) {
        let mut acc = 0i32;
        for (&a, &b) in wc.iter().zip(xc) {
            acc += a as i32 * b as i32;
        }
        total += acc as i64;
    }
    total
}

/// x86_64 kernel (SSE2, the baseline ISA): sign-extend 16 weights to int16,
/// PMADDWD them with 16 activations, accumulate four i32 lanes per 512-column
/// chunk. The compiler's own vectorisation of the portable loop took 2.6x as
/// long at the paper size.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod sse2 {
    use core::arch::x86_64::*;

    #[target_feature(enable = "sse2")]
    fn load(bytes: &[u8; 16]) -> __m128i {
        // SAFETY: reads exactly 16 bytes from a 16-byte array; unaligned
        // loads are allowed by MOVDQU.
        unsafe { _mm_loadu_si128(bytes.as_ptr().cast()) }
    }

    pub fn dot_permuted(w: &[i8], xp: &[i16]) -> i64 {
        // SAFETY: SSE2 is part of the x86_64 baseline, so every x86_64 CPU
        // has the feature `kernel` is compiled for.
        unsafe { kernel(w, xp) }
    }

    #[target_feature(enable = "sse2")]
    fn kernel(w: &[i8], xp: &[i16]) -> i64 {
        let w: &[u8] = bytemuck::cast_slice(w);
        let x: &[u8] = bytemuck::cast_slice(xp);
        let mut total = 0i64;
        for (wc, xc) in w.chunks(super::PARTIAL).zip(x.chunks(2 * super::PARTIAL)) {
            let (wv, w_rest) = wc.as_chunks::<16>();
            let (xv, _) = xc.as_chunks::<32>();
            let mut acc = _mm_setzero_si128();
            for (wb, xb) in wv.iter().zip(xv) {
                let ws = load(wb);
                // Sign-extend bytes to words: interleave with themselves, shift.
                let lo = _mm_srai_epi16::<8>(_mm_unpacklo_epi8(ws, ws));
                let hi = _mm_srai_epi16::<8>(_mm_unpackhi_epi8(ws, ws));
                let (x0, x1) = xb.split_at(16);
                let x0 = load(x0.try_into().unwrap_or(&[0; 16]));
                let x1 = load(x1.try_into().unwrap_or(&[0; 16]));
                acc = _mm_add_epi32(acc, _mm_madd_epi16(lo, x0));
                acc = _mm_add_epi32(acc, _mm_madd_epi16(hi, x1));
            }
            let lanes: [i32; 4] = bytemuck::cast(acc);
            // Any subset of a chunk's products stays below 2^31: no overflow.
            let mut sum = lanes[0] + lanes[1] + lanes[2] + lanes[3];
            let done = wv.len() * 16;
            let x_rest: &[i16] = bytemuck::cast_slice(&xc[2 * done..]);
            for (&a, &b) in w_rest.iter().zip(x_rest) {
                sum += a as i8 as i32 * b as i32;
            }
            total += sum as i64;
        }
        total
    }
}

/// Copies `x` into `out` with each group of four reordered (x0 x2 x1 x3),
/// matching the stored weight order.
pub fn permute_groups(x: &[i16], out: &mut [i16]) {
    for (o, g) in out.chunks_exact_mut(4).zip(x.chunks_exact(4)) {
        o.copy_from_slice(&[g[0], g[2], g[1], g[3]]);
    }
}

/// Dot products of two rows with the same activations.
#[inline]
pub fn dot2(wa: &[i8], wb: &[i8], x: &[i16]) -> (i64, i64) {
    #[cfg(target_arch = "arm")]
    if let Some(sums) = dsp::dot2(wa, wb, x) {
        return sums;
    }
    (dot(wa, x), dot(wb, x))
}

/// Cortex-M4 DSP kernel: SXTB16 unpacks four int8 weights into two halfword
/// pairs, SMLAD multiplies each pair with two int16 activations and adds both
/// products. Two rows share each activation load. Measured under QEMU: the
/// portable loop took 4.7 instructions per MAC; this one is the reason the
/// crate is not `forbid(unsafe_code)`.
#[cfg(target_arch = "arm")]
#[allow(unsafe_code)]
mod dsp {
    use core::arch::asm;

    #[inline(always)]
    fn sxtb16(x: u32) -> u32 {
        let r;
        // SAFETY: a register-only instruction; no memory, stack or flags.
        unsafe {
            asm!("sxtb16 {r}, {x}", r = lateout(reg) r, x = in(reg) x, options(pure, nomem, nostack, preserves_flags))
        };
        r
    }

    #[inline(always)]
    fn sxtb16_ror8(x: u32) -> u32 {
        let r;
        // SAFETY: as for `sxtb16`.
        unsafe {
            asm!("sxtb16 {r}, {x}, ror #8", r = lateout(reg) r, x = in(reg) x, options(pure, nomem, nostack, preserves_flags))
        };
        r
    }

    #[inline(always)]
    fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let r;
        // SAFETY: register-only; SMLAD may set the sticky Q flag, which no
        // code reads, and the caller bounds the sum so it never overflows.
        unsafe {
            asm!("smlad {r}, {a}, {b}, {acc}", r = lateout(reg) r, a = in(reg) a, b = in(reg) b, acc = in(reg) acc, options(pure, nomem, nostack))
        };
        r
    }

    /// Both rows' dot products, or None when a slice is not word-aligned.
    /// (Four rows at a time ran out of registers and spilled: slower.)
    pub fn dot2(wa: &[i8], wb: &[i8], x: &[i16]) -> Option<(i64, i64)> {
        let wa: &[u32] = bytemuck::try_cast_slice(wa).ok()?;
        let wb: &[u32] = bytemuck::try_cast_slice(wb).ok()?;
        let x: &[u32] = bytemuck::try_cast_slice(x).ok()?;
        let (mut total_a, mut total_b) = (0i64, 0i64);
        const GROUPS: usize = super::PARTIAL / 4;
        for ((ga, gb), gx) in wa.chunks(GROUPS).zip(wb.chunks(GROUPS)).zip(x.chunks(2 * GROUPS)) {
            let (mut acc_a, mut acc_b) = (0i32, 0i32);
            let (pairs, _) = gx.as_chunks::<2>();
            for ((&a, &b), &[x01, x23]) in ga.iter().zip(gb).zip(pairs) {
                acc_a = smlad(sxtb16_ror8(a), x23, smlad(sxtb16(a), x01, acc_a));
                acc_b = smlad(sxtb16_ror8(b), x23, smlad(sxtb16(b), x01, acc_b));
            }
            total_a += acc_a as i64;
            total_b += acc_b as i64;
        }
        Some((total_a, total_b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kernel computes the same exact sum, including at the i32
    /// partial-sum bound (all weights -128, all activations 32767).
    #[test]
    fn kernels_agree_exactly() {
        let mut state = 0x1234_5678_9abc_def1u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for len in [4usize, 8, 512, 516, 1536, 2048] {
            let wa: std::vec::Vec<i8> = (0..len).map(|_| next() as i8).collect();
            let wb: std::vec::Vec<i8> = (0..len).map(|_| next() as i8).collect();
            let x: std::vec::Vec<i16> = (0..len).map(|_| (next() % 65535) as i16).map(|v| v.max(-32767)).collect();
            let mut xp = std::vec![0i16; len];
            permute_groups(&x, &mut xp);
            // Reference: undo the stored permutation explicitly, in i64.
            let reference = |w: &[i8]| -> i64 {
                (0..len).map(|c| w[crate::image::layout::q8_position(c)] as i64 * x[c] as i64).sum()
            };
            assert_eq!(dot(&wa, &x), reference(&wa));
            assert_eq!(dot_permuted(&wa, &xp), reference(&wa));
            assert_eq!(dot_permuted_portable(&wa, &xp), reference(&wa));
            assert_eq!(dot2(&wa, &wb, &x), (reference(&wa), reference(&wb)));
        }
        let w = std::vec![-128i8; 2048];
        let x = std::vec![32767i16; 2048];
        assert_eq!(dot(&w, &x), -128 * 32767 * 2048);
    }
}
