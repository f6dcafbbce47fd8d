//! Interval and test statistics for success rates.

/// Wilson score interval at 95% for `successes` out of `n`; (0, 1) for n = 0.
pub fn wilson95(successes: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Exact two-sided McNemar test on paired outcomes: `b` pairs where only the
/// first policy succeeded, `c` where only the second did. Under the null each
/// discordant pair is a fair coin: p = min(1, 2 P[Bin(b + c, 1/2) <= min(b, c)]).
pub fn mcnemar_exact(b: usize, c: usize) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    // Sum binomial probabilities in log space so large n stays exact enough.
    let ln_choose = |n: usize, k: usize| -> f64 { ln_factorial(n) - ln_factorial(k) - ln_factorial(n - k) };
    let tail: f64 = (0..=b.min(c)).map(|k| (ln_choose(n, k) - n as f64 * std::f64::consts::LN_2).exp()).sum();
    (2.0 * tail).min(1.0)
}

fn ln_factorial(n: usize) -> f64 {
    (2..=n).map(|k| (k as f64).ln()).sum()
}

/// Discordant pair counts (only-first, only-second) of two paired outcome lists.
pub fn discordant(first: &[bool], second: &[bool]) -> (usize, usize) {
    first.iter().zip(second).fold((0, 0), |(b, c), (&x, &y)| (b + (x && !y) as usize, c + (!x && y) as usize))
}

/// A p-value with three decimals, or in scientific notation below 0.001
/// (where three decimals would print a misleading 0.000).
pub fn p_value(p: f64) -> String {
    if p < 1e-3 {
        format!("{p:.1e}")
    } else {
        format!("{p:.3}")
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn small_p_values_keep_their_size() {
        assert_eq!(super::p_value(0.0123), "0.012");
        assert_eq!(super::p_value(3.3888e-6), "3.4e-6");
        assert_eq!(super::p_value(0.25), "0.250");
    }

    use super::*;

    #[test]
    fn wilson_matches_reference_values() {
        // 8 of 10: the textbook interval is (0.490, 0.943).
        let (lo, hi) = wilson95(8, 10);
        assert!((lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3, "{lo} {hi}");
        // 184 of 200 (92%): (0.8736, 0.9501).
        let (lo, hi) = wilson95(184, 200);
        assert!((lo - 0.8736).abs() < 1e-3 && (hi - 0.9501).abs() < 1e-3, "{lo} {hi}");
        assert_eq!(wilson95(0, 0), (0.0, 1.0));
        let (lo, hi) = wilson95(0, 50);
        assert!(lo.abs() < 1e-12);
        assert!(hi > 0.05 && hi < 0.08);
    }

    #[test]
    fn mcnemar_matches_the_binomial() {
        // b = 1, c = 9: 2 * (1 + 10) / 1024 = 0.021484375.
        assert!((mcnemar_exact(1, 9) - 0.021484375).abs() < 1e-12);
        assert!((mcnemar_exact(9, 1) - 0.021484375).abs() < 1e-12);
        assert_eq!(mcnemar_exact(5, 5), 1.0);
        assert_eq!(mcnemar_exact(0, 0), 1.0);
        // b = 0, c = 6: 2 / 64.
        assert!((mcnemar_exact(0, 6) - 0.03125).abs() < 1e-12);
        assert_eq!(discordant(&[true, false, true, false], &[true, true, false, false]), (1, 1));
    }
}
