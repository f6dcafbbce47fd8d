//! Fixed-point linear layers: int8 weights (per-row scale), int16 activations
//! (per-layer scale), 64-bit accumulators, integer requantisation with fused
//! ReLU. int16 activations are TFLite's "16x8" scheme: int8 activations lost
//! about 2.5% of greedy decisions against f32 on calibrated paper-size inputs,
//! int16 keeps the activation error well below the weight error.
//!
//! Weights are stored in row quads (see `image::layout`): each 16-byte block
//! holds four columns of four rows, two row pairs of words
//! `[A_j + 128, B_j, A_j+1 + 128, B_j+1]`. Every kernel here computes, per pair,
//! the exact sums `u . x` (u = A + 128, the low bytes) and `B . x` (the high
//! bytes), from which [`quad_dots`] gets the four rows' dot products. Integer
//! sums are exact in any order, so all kernels give the same result:
//! - Cortex-M4: SMLALD on the raw word gives `256 B.x + u.x` and UXTB16 +
//!   SMLAD give `u.x`: 3 instructions per 4 MACs, no unpacking of `B`.
//! - x86_64: AVX2 when the CPU has it, else SSE2: mask and shift split each
//!   halfword into `u` and `B`, PMADDWD multiplies both with the activations.

use crate::image::layout::{q8_row_len, Q8_QUAD};
use crate::quant;

/// One q8 hidden layer (Linear -> ReLU), borrowed from the image.
#[derive(Debug, Clone, Copy)]
pub struct DenseQ8<'a> {
    /// Output rows.
    pub out_dim: usize,
    /// Inputs per row.
    pub in_dim: usize,
    /// `out_dim.div_ceil(4)` row quads of `4 * q8_row_len(in_dim)` bytes.
    pub weight: &'a [i8],
    /// Bias in accumulator units (input scale x row weight scale).
    pub bias: &'a [i32],
    /// Q31 mantissas of `input_scale * weight_scale[r] / output_scale`.
    pub multiplier: &'a [i32],
    /// Matching power-of-two shifts.
    pub shift: &'a [i32],
}

impl DenseQ8<'_> {
    /// `y = relu(requant(W x + b))`, with `y` in [0, 32767]; returns the sum
    /// of `y`, which the next layer needs. `x` holds `q8_row_len(in_dim)`
    /// values, word-aligned, those past `in_dim` zero; `sum_x` is their sum.
    /// `y[out_dim..]` is zeroed, so `y` can be the next layer's `x`.
    pub fn forward(&self, x: &[i16], sum_x: i64, y: &mut [i16]) -> i64 {
        let x = &x[..q8_row_len(self.in_dim)];
        let n = self.out_dim;
        let (y, padding) = y.split_at_mut(n);
        padding.fill(0);
        // Four rows per quad; zipped slices of exactly `n` rows need no bounds checks.
        let rows = y
            .chunks_mut(Q8_QUAD)
            .zip(self.bias[..n].chunks(Q8_QUAD))
            .zip(self.multiplier[..n].chunks(Q8_QUAD))
            .zip(self.shift[..n].chunks(Q8_QUAD));
        for (quad, (((out, bias), multiplier), shift)) in self.weight.chunks_exact(Q8_QUAD * x.len()).zip(rows) {
            let dots = quad_dots(bytemuck::cast_slice(quad), x, sum_x);
            for ((((o, &dot), &b), &m), &s) in out.iter_mut().zip(&dots).zip(bias).zip(multiplier).zip(shift) {
                *o = quant::requantize_relu(dot + b as i64, m, s);
            }
        }
        sum_activations(y)
    }
}

/// The q8 categorical head: int16 in, f32 logits out.
#[derive(Debug, Clone, Copy)]
pub struct HeadQ8<'a> {
    /// C.
    pub out_dim: usize,
    /// H.
    pub in_dim: usize,
    /// `C.div_ceil(4)` row quads of `4 * q8_row_len(H)` bytes.
    pub weight: &'a [i8],
    /// Bias in accumulator units.
    pub bias: &'a [i32],
    /// Real logit per accumulator unit, per row.
    pub output_scale: &'a [f32],
}

impl HeadQ8<'_> {
    /// `logit[r] = (W x + b)[r] * output_scale[r]`; `x` and `sum_x` as for
    /// [`DenseQ8::forward`].
    pub fn forward(&self, x: &[i16], sum_x: i64, logits: &mut [f32]) {
        let x = &x[..q8_row_len(self.in_dim)];
        let n = self.out_dim;
        let rows = logits[..n]
            .chunks_mut(Q8_QUAD)
            .zip(self.bias[..n].chunks(Q8_QUAD))
            .zip(self.output_scale[..n].chunks(Q8_QUAD));
        for (quad, ((out, bias), scale)) in self.weight.chunks_exact(Q8_QUAD * x.len()).zip(rows) {
            let dots = quad_dots(bytemuck::cast_slice(quad), x, sum_x);
            for (((o, &dot), &b), &s) in out.iter_mut().zip(&dots).zip(bias).zip(scale) {
                *o = (dot + b as i64) as f32 * s;
            }
        }
    }
}

/// The sum of int16 activations, which [`quad_dots`] needs.
#[inline]
pub fn sum_activations(x: &[i16]) -> i64 {
    #[cfg(target_arch = "arm")]
    if let Some(sum) = arm::sum(x) {
        return sum;
    }
    // i32 partial sums: 65536 values of magnitude at most 32768 fit.
    x.chunks(1 << 16).map(|c| c.iter().map(|&v| v as i32).sum::<i32>() as i64).sum()
}

/// Per row pair of a quad: `u . x` (low bytes, unsigned) and `B . x` (high
/// bytes, signed), each exact.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PairSums {
    /// `(A + 128) . x` for the pairs (rows 0,1) and (rows 2,3).
    pub unsigned: [i64; 2],
    /// `B . x` for both pairs.
    pub odd: [i64; 2],
}

impl PairSums {
    fn add(&mut self, other: PairSums) {
        for p in 0..2 {
            self.unsigned[p] += other.unsigned[p];
            self.odd[p] += other.odd[p];
        }
    }
}

/// The dot products of a quad's four rows with `x` (`x.len()` = padded row
/// length, a multiple of 4; `sum_x` = the sum of `x`).
#[inline(always)]
pub fn quad_dots(quad: &[u8], x: &[i16], sum_x: i64) -> [i64; 4] {
    let s = pair_sums(quad, x);
    let even = |p: usize| s.unsigned[p] - 128 * sum_x;
    [even(0), s.odd[0], even(1), s.odd[1]]
}

/// Blocks (4 columns) per exact i32 partial sum. The low-byte sums are the
/// largest: 2 * 255 * 32768 per SMLAD or PMADDWD lane, 128 of them per lane
/// stay below 2^31 (2 139 095 040). Two SMLADs per block per pair: 64 blocks.
const CHUNK_BLOCKS: usize = 64;

/// [`PairSums`] of one quad, by the fastest kernel this CPU has.
#[inline]
pub fn pair_sums(quad: &[u8], x: &[i16]) -> PairSums {
    #[cfg(target_arch = "x86_64")]
    {
        x86::pair_sums(quad, x)
    }
    #[cfg(target_arch = "arm")]
    {
        arm::pair_sums(quad, x)
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "arm")))]
    {
        pair_sums_portable(quad, x)
    }
}

/// The reference form of [`pair_sums`]: byte by byte, in i64.
pub fn pair_sums_portable(quad: &[u8], x: &[i16]) -> PairSums {
    let mut s = PairSums::default();
    for (block, xs) in quad.chunks_exact(16).zip(x.chunks_exact(4)) {
        for p in 0..2 {
            for (j, &xj) in xs.iter().enumerate() {
                let at = p * 8 + (j / 2) * 4 + (j % 2) * 2;
                s.unsigned[p] += block[at] as i64 * xj as i64;
                s.odd[p] += block[at + 1] as i8 as i64 * xj as i64;
            }
        }
    }
    s
}

/// x86_64 kernels: AVX2 (runtime-detected) or SSE2 (the baseline ISA).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    use super::{PairSums, CHUNK_BLOCKS};
    use core::arch::x86_64::*;
    pub fn pair_sums(quad: &[u8], x: &[i16]) -> PairSums {
        assert!(quad.len() == 4 * x.len() && x.len() % 4 == 0, "quad and activations disagree");
        if crate::mlp::cpu::has_avx2() {
            // SAFETY: AVX2 support was just checked; the assert bounds every load.
            unsafe { pair_sums_avx2(quad, x) }
        } else {
            // SAFETY: SSE2 is part of the x86_64 baseline; the assert bounds every load.
            unsafe { pair_sums_sse2(quad, x) }
        }
    }

    /// Lane sums of a pair's two lanes groups into i64.
    fn lanes(v: [i32; 8], pair: [usize; 4]) -> i64 {
        pair.iter().map(|&i| v[i] as i64).sum()
    }

    /// Two blocks (8 columns) per step. Halfwords of a step are
    /// [P1 c0..c3, P2 c0..c3, P1 c4..c7, P2 c4..c7]; the activations are
    /// spread to match, so PMADDWD lanes 0,1,4,5 belong to pair 1 and
    /// 2,3,6,7 to pair 2.
    #[target_feature(enable = "avx2")]
    unsafe fn pair_sums_avx2(quad: &[u8], x: &[i16]) -> PairSums {
        let mut total = PairSums::default();
        let low = _mm256_set1_epi16(0xff);
        let blocks = x.len() / 4;
        let mut b = 0;
        while b + 2 <= blocks {
            let steps = ((blocks - b) / 2).min(CHUNK_BLOCKS);
            let (mut acc_u, mut acc_b) = (_mm256_setzero_si256(), _mm256_setzero_si256());
            for s in 0..steps {
                let at = b + 2 * s;
                // SAFETY (both loads): `at + 2 <= blocks`, so 32 weight bytes and 8
                // activations are in bounds; unaligned loads are allowed.
                let h = _mm256_loadu_si256(quad.as_ptr().add(16 * at).cast());
                let xv = _mm_loadu_si128(x.as_ptr().add(4 * at).cast());
                let xd = _mm256_permute4x64_epi64::<0x50>(_mm256_castsi128_si256(xv));
                let u = _mm256_and_si256(h, low);
                let hi = _mm256_srai_epi16::<8>(h);
                acc_u = _mm256_add_epi32(acc_u, _mm256_madd_epi16(u, xd));
                acc_b = _mm256_add_epi32(acc_b, _mm256_madd_epi16(hi, xd));
            }
            let (u, o): ([i32; 8], [i32; 8]) = (core::mem::transmute(acc_u), core::mem::transmute(acc_b));
            total.add(PairSums {
                unsigned: [lanes(u, [0, 1, 4, 5]), lanes(u, [2, 3, 6, 7])],
                odd: [lanes(o, [0, 1, 4, 5]), lanes(o, [2, 3, 6, 7])],
            });
            b += 2 * steps;
        }
        if b < blocks {
            total.add(super::pair_sums_portable(&quad[16 * b..], &x[4 * b..]));
        }
        total
    }

    /// One block (4 columns) per step: halfwords [P1 c0..c3, P2 c0..c3].
    #[target_feature(enable = "sse2")]
    unsafe fn pair_sums_sse2(quad: &[u8], x: &[i16]) -> PairSums {
        let mut total = PairSums::default();
        let low = _mm_set1_epi16(0xff);
        let blocks = x.len() / 4;
        let mut b = 0;
        while b < blocks {
            let steps = (blocks - b).min(2 * CHUNK_BLOCKS);
            let (mut acc_u, mut acc_b) = (_mm_setzero_si128(), _mm_setzero_si128());
            for at in b..b + steps {
                // SAFETY (both loads): `at < blocks`: 16 weight bytes, 4 activations.
                let h = _mm_loadu_si128(quad.as_ptr().add(16 * at).cast());
                let xv = _mm_loadl_epi64(x.as_ptr().add(4 * at).cast());
                let xd = _mm_unpacklo_epi64(xv, xv);
                let u = _mm_and_si128(h, low);
                let hi = _mm_srai_epi16::<8>(h);
                acc_u = _mm_add_epi32(acc_u, _mm_madd_epi16(u, xd));
                acc_b = _mm_add_epi32(acc_b, _mm_madd_epi16(hi, xd));
            }
            let (u, o): ([i32; 4], [i32; 4]) = (core::mem::transmute(acc_u), core::mem::transmute(acc_b));
            total.add(PairSums {
                unsigned: [u[0] as i64 + u[1] as i64, u[2] as i64 + u[3] as i64],
                odd: [o[0] as i64 + o[1] as i64, o[2] as i64 + o[3] as i64],
            });
            b += steps;
        }
        total
    }

    /// The SSE2 kernel, for tests on AVX2 machines.
    #[cfg(test)]
    pub fn pair_sums_baseline(quad: &[u8], x: &[i16]) -> PairSums {
        // SAFETY: as in `pair_sums`.
        unsafe { pair_sums_sse2(quad, x) }
    }
}

/// Cortex-M4 kernel. Per block (16 MACs): LDRD of four activations, LDM of
/// the four weight words, then per word SMLALD (64-bit `256 B.x + u.x`),
/// UXTB16 and SMLAD (`u.x`): 14 instructions, 0.875 per MAC. Each 64-block
/// chunk is unrolled in full, so all 14 registers hold data; between chunks
/// the 32-bit `u.x` sums are added into 64-bit totals on the stack. Measured
/// under QEMU at the paper size: the previous kernel (SXTB16 unpacking, rows
/// in pairs) took 1.97 instructions per MAC.
#[cfg(target_arch = "arm")]
#[allow(unsafe_code)]
mod arm {
    use super::{PairSums, CHUNK_BLOCKS};

    // One block: x01/x23 in r2/r3, weight words in r4-r7, S1 in r8:r9,
    // S2 in r10:r11, T1 in r12, T2 in lr.
    macro_rules! block {
        () => {
            concat!(
                "ldrd r2, r3, [r0], #8\n",
                "ldm r1!, {{r4-r7}}\n",
                "smlald r8, r9, r4, r2\n",
                "uxtb16 r4, r4\n",
                "smlad r12, r4, r2, r12\n",
                "smlald r8, r9, r5, r3\n",
                "uxtb16 r5, r5\n",
                "smlad r12, r5, r3, r12\n",
                "smlald r10, r11, r6, r2\n",
                "uxtb16 r6, r6\n",
                "smlad lr, r6, r2, lr\n",
                "smlald r10, r11, r7, r3\n",
                "uxtb16 r7, r7\n",
                "smlad lr, r7, r3, lr\n",
            )
        };
    }

    core::arch::global_asm!(
        ".syntax unified",
        ".thumb",
        // selector_q8_chunks(x: r0, quad: r1, out: r2 -> [i32; 8], chunks: r3 >= 1)
        // out = S1 lo, S1 hi, S2 lo, S2 hi, T1 lo, T1 hi, T2 lo, T2 hi.
        // Stack: [sp] out, [sp+4] chunks left, [sp+8] T1 total, [sp+16] T2 total.
        ".section .text.selector_q8_chunks,\"ax\",%progbits",
        ".global selector_q8_chunks",
        ".type selector_q8_chunks,%function",
        ".thumb_func",
        "selector_q8_chunks:",
        "push {{r4-r11, lr}}",
        "sub sp, sp, #24",
        "strd r2, r3, [sp]",
        "movs r4, #0",
        "movs r5, #0",
        "strd r4, r5, [sp, #8]",
        "strd r4, r5, [sp, #16]",
        "movs r8, #0",
        "movs r9, #0",
        "movs r10, #0",
        "movs r11, #0",
        "2:",
        "movs r12, #0",
        "mov lr, #0",
        ".rept 64",
        block!(),
        ".endr",
        "ldrd r2, r3, [sp, #8]",
        "adds r2, r2, r12",
        "adc r3, r3, r12, asr #31",
        "strd r2, r3, [sp, #8]",
        "ldrd r2, r3, [sp, #16]",
        "adds r2, r2, lr",
        "adc r3, r3, lr, asr #31",
        "strd r2, r3, [sp, #16]",
        "ldr r2, [sp, #4]",
        "subs r2, r2, #1",
        "str r2, [sp, #4]",
        "bne 2b",
        "ldr r2, [sp]",
        "stm r2!, {{r8-r11}}",
        "ldrd r4, r5, [sp, #8]",
        "ldrd r6, r7, [sp, #16]",
        "stm r2, {{r4-r7}}",
        "add sp, sp, #24",
        "pop {{r4-r11, pc}}",
        ".size selector_q8_chunks, . - selector_q8_chunks",
        // selector_q8_tail(x: r0, quad: r1, out: r2 -> [i32; 6], blocks: r3 in 1..64):
        // out = S1 lo, S1 hi, S2 lo, S2 hi, T1, T2. A loop; LDRD pairs free r7.
        ".section .text.selector_q8_tail,\"ax\",%progbits",
        ".global selector_q8_tail",
        ".type selector_q8_tail,%function",
        ".thumb_func",
        "selector_q8_tail:",
        "push {{r4-r11, lr}}",
        "mov r7, r2",
        "movs r8, #0",
        "movs r9, #0",
        "movs r10, #0",
        "movs r11, #0",
        "movs r12, #0",
        "mov lr, #0",
        "3:",
        "ldrd r2, r6, [r0], #8",
        "ldrd r4, r5, [r1], #8",
        "smlald r8, r9, r4, r2",
        "uxtb16 r4, r4",
        "smlad r12, r4, r2, r12",
        "smlald r8, r9, r5, r6",
        "uxtb16 r5, r5",
        "smlad r12, r5, r6, r12",
        "ldrd r4, r5, [r1], #8",
        "smlald r10, r11, r4, r2",
        "uxtb16 r4, r4",
        "smlad lr, r4, r2, lr",
        "smlald r10, r11, r5, r6",
        "uxtb16 r5, r5",
        "smlad lr, r5, r6, lr",
        "subs r3, r3, #1",
        "bne 3b",
        "stm r7, {{r8-r12, lr}}",
        "pop {{r4-r11, pc}}",
        ".size selector_q8_tail, . - selector_q8_tail",
    );

    extern "C" {
        fn selector_q8_chunks(x: *const i16, quad: *const u8, out: *mut [i32; 8], chunks: u32);
        fn selector_q8_tail(x: *const i16, quad: *const u8, out: *mut [i32; 6], blocks: u32);
    }

    #[inline(always)]
    fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let r;
        // SAFETY: register-only; the caller bounds the sum so it never
        // overflows (SMLAD would set the sticky Q flag, which nothing reads).
        unsafe {
            core::arch::asm!("smlad {r}, {a}, {b}, {acc}", r = lateout(reg) r, a = in(reg) a, b = in(reg) b, acc = in(reg) acc, options(pure, nomem, nostack))
        };
        r
    }

    /// Sum of word-aligned activations, two per SMLAD against (1, 1); None
    /// when `x` is not word-aligned or is too long for an exact i32 sum.
    pub fn sum(x: &[i16]) -> Option<i64> {
        let words: &[u32] = bytemuck::try_cast_slice(x).ok()?;
        if x.len() > 1 << 16 {
            return None;
        }
        let (groups, rest) = words.as_chunks::<4>();
        let mut acc = 0i32;
        for g in groups {
            for &w in g {
                acc = smlad(w, 0x0001_0001, acc);
            }
        }
        for &w in rest {
            acc = smlad(w, 0x0001_0001, acc);
        }
        Some(acc as i64)
    }

    fn wide(lo: i32, hi: i32) -> i64 {
        ((hi as i64) << 32) | (lo as u32 as i64)
    }

    /// S = 256 B.x + u.x and T = u.x per pair, so B.x = (S - T) / 256 exactly.
    fn sums(s: [i64; 2], t: [i64; 2]) -> PairSums {
        PairSums { unsigned: t, odd: [(s[0] - t[0]) >> 8, (s[1] - t[1]) >> 8] }
    }

    #[inline(always)]
    pub fn pair_sums(quad: &[u8], x: &[i16]) -> PairSums {
        let aligned = quad.as_ptr() as usize % 4 == 0 && x.as_ptr() as usize % 4 == 0;
        if !(aligned && quad.len() == 4 * x.len() && x.len() % 4 == 0) {
            return super::pair_sums_portable(quad, x);
        }
        let blocks = x.len() / 4;
        let chunks = blocks / CHUNK_BLOCKS;
        let mut total = PairSums::default();
        // SAFETY (both calls): the pointers are word-aligned (checked above, as
        // LDRD and LDM need); the kernels read exactly the blocks asked for
        // (16 weight bytes and 4 activations each), in bounds because
        // `chunks * 64 + rest == blocks`; they follow the AAPCS (callee-saved
        // registers restored, stack balanced) and write only `out`.
        if chunks > 0 {
            let mut out = [0i32; 8];
            unsafe { selector_q8_chunks(x.as_ptr(), quad.as_ptr(), &mut out, chunks as u32) };
            let s = [wide(out[0], out[1]), wide(out[2], out[3])];
            let t = [wide(out[4], out[5]), wide(out[6], out[7])];
            total.add(sums(s, t));
        }
        let done = chunks * CHUNK_BLOCKS;
        if done < blocks {
            let mut out = [0i32; 6];
            unsafe {
                selector_q8_tail(
                    x.as_ptr().add(4 * done),
                    quad.as_ptr().add(16 * done),
                    &mut out,
                    (blocks - done) as u32,
                )
            };
            let s = [wide(out[0], out[1]), wide(out[2], out[3])];
            total.add(sums(s, [out[4] as i64, out[5] as i64]));
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::layout::{q8_index, q8_stored_byte, q8_weight_len};

    /// Every kernel computes the exact dot products of a quad-stored matrix,
    /// including at the bounds (weights -127 and +127, activations -32768 and 32767)
    /// and with lengths that leave a partial chunk.
    #[test]
    fn kernels_agree_exactly() {
        let mut state = 0x1234_5678_9abc_def1u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for (rows, len) in [(4usize, 4usize), (5, 8), (4, 512), (8, 516), (3, 1536), (4, 1028), (4, 4096)] {
            // 0: random; 1: the largest low-byte sums (A = 127, u = 255, x = 32767);
            // 2: the most negative; 3: alternating signs; 4: the most negative
            // low-byte sums (u = 255, x = -32768).
            for pattern in 0..5 {
                let w: std::vec::Vec<i8> = (0..rows * len)
                    .map(|i| match pattern {
                        0 => ((next() % 255) as i8).max(-127),
                        1 => 127,
                        2 => -127,
                        3 => [127, -127][i % 2],
                        _ => 127,
                    })
                    .collect();
                let x: std::vec::Vec<i16> = (0..len)
                    .map(|i| match pattern {
                        0 => next() as i16,
                        1 => 32767,
                        2 | 4 => -32768,
                        _ => [32767, -32768][(i / 2) % 2],
                    })
                    .collect();
                let mut stored = std::vec![0u8; q8_weight_len(rows, len)];
                for (i, b) in stored.iter_mut().enumerate() {
                    *b = q8_stored_byte(i % 2, 0);
                }
                for r in 0..rows {
                    for c in 0..len {
                        stored[q8_index(r, c, len)] = q8_stored_byte(r, w[r * len + c]);
                    }
                }
                let sum_x = x.iter().map(|&v| v as i64).sum::<i64>();
                let mut got = std::vec::Vec::new();
                for quad in stored.chunks_exact(4 * len) {
                    got.extend_from_slice(&quad_dots(quad, &x, sum_x));
                }
                for r in 0..rows {
                    let reference: i64 = (0..len).map(|c| w[r * len + c] as i64 * x[c] as i64).sum();
                    assert_eq!(got[r], reference, "row {r} of {rows}x{len}");
                }
                for quad in stored.chunks_exact(4 * len) {
                    let portable = pair_sums_portable(quad, &x);
                    assert_eq!(pair_sums(quad, &x), portable);
                    #[cfg(target_arch = "x86_64")]
                    assert_eq!(x86::pair_sums_baseline(quad, &x), portable);
                }
            }
        }
    }
}
