//! Deterministic f32 `exp` and `ln` for the categorical statistics.
//!
//! `core` has no transcendental functions, and micromath's are fast
//! approximations (about 1e-3 relative error), too coarse for PPO log-probs.
//! These use only IEEE-exact operations (+, -, *, /, bit casts) in a fixed
//! order, so they give the same bits on x86_64 and on the Cortex-M4F.
//! Relative error is below 3e-7 over the range used.

use micromath::F32Ext;

const LN2_HI: f32 = 0.693_145_75; // upper bits of ln 2; n * LN2_HI is exact for |n| < 2^11
const LN2_LO: f32 = 1.428_606_8e-6; // ln 2 - LN2_HI
const LOG2_E: f32 = core::f32::consts::LOG2_E;

/// Rounds half away from zero to an integer (the caller keeps |x| < 2^31).
#[inline]
pub fn round_to_i32(x: f32) -> i32 {
    let half = if x < 0.0 { -0.5 } else { 0.5 };
    (x + half) as i32
}

/// 2^n as f32, for -126 <= n <= 127.
#[inline]
fn pow2(n: i32) -> f32 {
    f32::from_bits(((n + 127) as u32) << 23)
}

/// e^x.
pub fn exp(x: f32) -> f32 {
    if x.is_nan() {
        return x;
    }
    if x > 88.72 {
        return f32::INFINITY;
    }
    if x < -103.97 {
        return 0.0;
    }
    let n = round_to_i32(x * LOG2_E);
    let nf = n as f32;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    // Taylor series to r^7 in Horner form; |r| <= 0.347.
    let mut p = 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // Scale by 2^n in two steps so subnormal results stay representable.
    if n < -126 {
        p * pow2(n + 64) * pow2(-64)
    } else if n > 127 {
        p * pow2(n - 1) * 2.0
    } else {
        p * pow2(n)
    }
}

/// ln(x); NaN for x < 0 or NaN, -inf for 0, +inf for +inf.
pub fn ln(x: f32) -> f32 {
    if x.is_nan() || x < 0.0 {
        return f32::NAN;
    }
    if x == 0.0 {
        return f32::NEG_INFINITY;
    }
    if x.is_infinite() {
        return x;
    }
    let (mut bits, mut e) = (x.to_bits(), 0i32);
    if bits < 0x0080_0000 {
        // Subnormal: scale into the normal range first.
        bits = (x * pow2(25)).to_bits();
        e = -25;
    }
    e += ((bits >> 23) as i32) - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    if m > core::f32::consts::SQRT_2 {
        m = m * 0.5;
        e += 1;
    }
    // ln m = 2 atanh(s), s = (m - 1) / (m + 1), |s| <= 0.1716.
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p = 1.0 / 11.0;
    p = p * s2 + 1.0 / 9.0;
    p = p * s2 + 1.0 / 7.0;
    p = p * s2 + 1.0 / 5.0;
    p = p * s2 + 1.0 / 3.0;
    p = p * s2 + 1.0;
    let ef = e as f32;
    (ef * LN2_HI + 2.0 * s * p) + ef * LN2_LO
}

/// |x|, exact.
#[inline]
pub fn abs(x: f32) -> f32 {
    F32Ext::abs(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f32, b: f64) -> f64 {
        ((a as f64) - b).abs() / b.abs().max(1e-300)
    }

    #[test]
    fn exp_matches_std() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            worst = worst.max(rel(exp(x), (x as f64).exp()));
            x += 0.0137;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-200.0), 0.0);
        assert!(exp(100.0).is_infinite());
        assert!(exp(f32::NAN).is_nan());
    }

    #[test]
    fn ln_matches_std() {
        let mut worst = 0.0f64;
        let mut x = 1e-30f32;
        while x < 1e30 {
            let want = (x as f64).ln();
            if want.abs() > 1e-3 {
                worst = worst.max(rel(ln(x), want));
            } else {
                assert!(((ln(x) as f64) - want).abs() < 1e-7);
            }
            x *= 1.013;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(ln(1.0), 0.0);
        assert!(ln(0.0).is_infinite() && ln(0.0) < 0.0);
        assert!(ln(-1.0).is_nan());
        assert!((ln(1e-40) as f64 - (1e-40f64).ln()).abs() < 1e-4);
    }

    #[test]
    fn rounding_is_half_away_from_zero() {
        assert_eq!(round_to_i32(2.5), 3);
        assert_eq!(round_to_i32(-2.5), -3);
        assert_eq!(round_to_i32(2.49), 2);
        assert_eq!(round_to_i32(-0.4), 0);
    }
}
