//! Integer requantisation for int8 weights with int16 activations (the
//! TFLite "16x8" convention, as CMSIS-NN's s16 kernels use it).
//!
//! A positive real multiplier `m` is stored as a Q31 mantissa `M0` in
//! [2^30, 2^31) and a power-of-two `shift`: `m = M0 / 2^31 * 2^shift`.
//! Applying it to a 64-bit accumulator uses `M0` rounded to 15 fractional bits
//! and one rounding right shift, all in i64, so the host and the MCU agree bit
//! for bit.

/// Smallest valid Q31 mantissa (0.5).
pub const MIN_MULTIPLIER: i32 = 1 << 30;

/// Range of valid shifts.
pub const SHIFT_RANGE: core::ops::RangeInclusive<i32> = -31..=7;

/// Largest int16 activation (hidden activations are in [0, 32767]; quantised
/// inputs in [-32768, 32767]).
pub const ACTIVATION_MAX: i32 = 32_767;

/// Whether `m` is a normalised Q31 mantissa.
pub fn valid_multiplier(m: i32) -> bool {
    m >= MIN_MULTIPLIER
}

/// Whether `s` is a usable shift.
pub fn valid_shift(s: i32) -> bool {
    SHIFT_RANGE.contains(&s)
}

/// `round(acc * M0 / 2^31 * 2^shift)`, rounding half up, for |acc| < 2^47.
///
/// `M0` is first reduced to Q15 (`(M0 + 2^15) >> 16`, at most 2^15 - 1) so the
/// product stays below 2^62.
#[inline]
pub fn multiply_by_quantized_multiplier(acc: i64, multiplier: i32, shift: i32) -> i64 {
    let reduced = ((multiplier as i64 + (1 << 15)) >> 16).min(0x7fff);
    let total_shift = (15 - shift) as u32; // 8..=46
    (acc * reduced + (1i64 << (total_shift - 1))) >> total_shift
}

/// Requantises an accumulator to a ReLU'd int16 activation in [0, 32767].
#[inline]
pub fn requantize_relu(acc: i64, multiplier: i32, shift: i32) -> i16 {
    // The multiplier is positive and rounding adds less than one unit, so an
    // accumulator <= 0 always gives 0: skip the 64-bit multiply (the ReLU'd
    // half of the rows on the MCU). The result is the same either way.
    if acc <= 0 {
        return 0;
    }
    // The same formula as `multiply_by_quantized_multiplier`, in u64: every
    // term is positive here, which saves the MCU the signed 64-bit steps.
    // multiplier < 2^31, so the rounding add fits u32.
    let reduced = ((multiplier as u32 + (1 << 15)) >> 16).min(0x7fff) as u64;
    let total_shift = (15 - shift) as u32; // 8..=46
    let y = (acc as u64 * reduced + (1u64 << (total_shift - 1))) >> total_shift;
    y.min(ACTIVATION_MAX as u64) as i16
}

/// 1.5 * 2^23: adding and subtracting it rounds an f32 of magnitude below
/// 2^22 to the nearest integer (ties to even), exactly, in two instructions.
const ROUNDING_MAGIC: f32 = 12_582_912.0;

/// Quantises a real value with `scale` to int16 in [-32768, 32767]: round to
/// nearest (ties to even), saturate; NaN gives 0. Larger magnitudes stay
/// beyond the int16 range through the rounding, so they saturate with their
/// sign. (Branch-free: on the MCU this is VDIV, VADD, VSUB, VCVT, SSAT.)
#[inline]
pub fn quantize_input(x: f32, scale: f32) -> i16 {
    let q = x / scale;
    let rounded = (q + ROUNDING_MAGIC) - ROUNDING_MAGIC;
    // `as` saturates and maps NaN to 0.
    (rounded as i32).clamp(i16::MIN as i32, i16::MAX as i32) as i16
}

/// Splits a positive real multiplier into (Q31 mantissa, shift). Host side.
#[cfg(feature = "std")]
pub fn quantize_multiplier(real: f64) -> Option<(i32, i32)> {
    if !(real.is_finite() && real > 0.0) {
        return None;
    }
    let mut mantissa = real;
    let mut shift = 0i32;
    while mantissa >= 1.0 {
        mantissa /= 2.0;
        shift += 1;
    }
    while mantissa < 0.5 {
        mantissa *= 2.0;
        shift -= 1;
    }
    let mut q = (mantissa * (1u64 << 31) as f64).round() as i64;
    if q == 1i64 << 31 {
        q /= 2;
        shift += 1;
    }
    if shift < *SHIFT_RANGE.start() {
        // Below 2^-32: every accumulator the format allows maps to 0 or +-1
        // either way; use the smallest representable multiplier.
        return Some((MIN_MULTIPLIER, *SHIFT_RANGE.start()));
    }
    if !valid_shift(shift) {
        return None;
    }
    Some((q as i32, shift))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requantisation_rounds_half_up() {
        let half = 1 << 30; // 0.5 with shift 0
        assert_eq!(multiply_by_quantized_multiplier(100, half, 0), 50);
        assert_eq!(multiply_by_quantized_multiplier(101, half, 0), 51); // 50.5 -> 51
        assert_eq!(multiply_by_quantized_multiplier(-101, half, 0), -50); // -50.5 -> -50
        assert_eq!(multiply_by_quantized_multiplier(1 << 40, half, -10), 1 << 29);
        assert_eq!(requantize_relu(-5000, half, 0), 0);
        assert_eq!(requantize_relu(1 << 40, half, 0), 32_767);
    }

    /// The early exit for accumulators <= 0 gives what the full formula gives.
    #[test]
    fn relu_shortcut_matches_the_formula() {
        for shift in SHIFT_RANGE {
            for m in [MIN_MULTIPLIER, MIN_MULTIPLIER + 12_345, i32::MAX] {
                for acc in [0i64, -1, -2, -255, -65_536, -(1 << 40), 1, 2, 77, 1 << 20, 12_345_678_901, (1 << 46) + 3] {
                    let full = multiply_by_quantized_multiplier(acc, m, shift).clamp(0, ACTIVATION_MAX as i64) as i16;
                    assert_eq!(requantize_relu(acc, m, shift), full, "acc {acc} m {m} shift {shift}");
                }
            }
        }
    }

    #[cfg(feature = "std")]
    #[test]
    fn quantized_multiplier_reproduces_real_scaling() {
        for &real in &[0.000123, 0.0071, 0.25, 0.5, 0.9999, 1.0, 3.7, 100.0] {
            let (m, s) = quantize_multiplier(real).unwrap();
            assert!(valid_multiplier(m) && valid_shift(s));
            for &x in &[0i64, 1, -1, 1000, -77_777, 1 << 20, -(1 << 40)] {
                let got = multiply_by_quantized_multiplier(x, m, s) as f64;
                let want = x as f64 * real;
                // Q15 multiplier: relative error below 2^-15, plus half a unit of rounding.
                assert!((got - want).abs() <= 0.5 + want.abs() * 3.1e-5, "{real} {x}: {got} vs {want}");
            }
        }
        assert!(quantize_multiplier(0.0).is_none());
        assert!(quantize_multiplier(f64::NAN).is_none());
        assert!(quantize_multiplier(1e6).is_none());
        assert_eq!(quantize_multiplier(1e-12), Some((MIN_MULTIPLIER, -31)));
    }

    #[test]
    fn input_quantization_saturates_and_rounds() {
        assert_eq!(quantize_input(0.26, 0.1), 3);
        assert_eq!(quantize_input(-0.26, 0.1), -3);
        assert_eq!(quantize_input(1e9, 0.1), 32_767);
        assert_eq!(quantize_input(-1e9, 0.1), -32_768);
        assert_eq!(quantize_input(2.5, 1.0), 2); // ties to even
        assert_eq!(quantize_input(3.5, 1.0), 4);
        assert_eq!(quantize_input(-2.5, 1.0), -2);
        assert_eq!(quantize_input(32_767.4, 1.0), 32_767);
        assert_eq!(quantize_input(4_194_305.0, 1.0), 32_767);
        assert_eq!(quantize_input(-4_194_305.0, 1.0), -32_768);
        assert_eq!(quantize_input(-3.0e38, 1.0), -32_768);
        assert_eq!(quantize_input(f32::INFINITY, 1.0), 32_767);
        assert_eq!(quantize_input(f32::NAN, 1.0), 0);
    }
}
