//! Decisions over the candidate chunk lengths, and the categorical's statistics.

use crate::error::Error;
use crate::math;
use crate::MAX_CANDIDATES;

/// One logit per candidate.
pub type Logits = heapless::Vec<f32, MAX_CANDIDATES>;

/// The selector's choice at one decision point.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Index of the chosen candidate.
    pub index: usize,
    /// The chosen chunk length k'.
    pub k: u16,
    /// The head's logits.
    pub logits: Logits,
}

impl Decision {
    /// log pi(index) under the softmax of the logits.
    pub fn log_prob(&self) -> f32 {
        log_prob(&self.logits, self.index)
    }

    /// Entropy of the softmax of the logits, in nats.
    pub fn entropy(&self) -> f32 {
        entropy(&self.logits)
    }
}

/// Index of the largest logit; ties go to the smaller index.
pub fn argmax(logits: &[f32]) -> usize {
    let mut best = 0;
    for (i, &l) in logits.iter().enumerate().skip(1) {
        if l > logits[best] {
            best = i;
        }
    }
    best
}

/// `max(l) + ln(sum(exp(l - max)))`, the log of the softmax normaliser.
pub fn log_sum_exp(logits: &[f32]) -> f32 {
    let m = logits[argmax(logits)];
    let mut sum = 0.0f32;
    for &l in logits {
        sum = sum + math::exp(l - m);
    }
    m + math::ln(sum)
}

/// log softmax(logits)[index].
pub fn log_prob(logits: &[f32], index: usize) -> f32 {
    logits[index] - log_sum_exp(logits)
}

/// Entropy of softmax(logits).
pub fn entropy(logits: &[f32]) -> f32 {
    let lse = log_sum_exp(logits);
    let mut h = 0.0f32;
    for &l in logits {
        let lp = l - lse;
        h = h - math::exp(lp) * lp;
    }
    h
}

/// Samples an index from softmax(logits) by inverting the CDF at `uniform`,
/// a number in [0, 1) supplied by the caller (the core has no RNG).
pub fn sample(logits: &[f32], uniform: f32) -> Result<usize, Error> {
    if !(uniform.is_finite() && (0.0..1.0).contains(&uniform)) {
        return Err(Error::InvalidUniform);
    }
    let lse = log_sum_exp(logits);
    let mut cumulative = 0.0f32;
    let mut last_possible = 0;
    for (i, &l) in logits.iter().enumerate() {
        let p = math::exp(l - lse);
        if p > 0.0 {
            last_possible = i;
        }
        cumulative = cumulative + p;
        if uniform < cumulative {
            return Ok(i);
        }
    }
    // Rounding left the total just under 1: the mass belongs to the last
    // candidate with any probability.
    Ok(last_possible)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_breaks_ties_low() {
        assert_eq!(argmax(&[1.0, 3.0, 3.0, 2.0]), 1);
        assert_eq!(argmax(&[5.0]), 0);
    }

    #[test]
    fn uniform_logits_have_log_c_entropy() {
        let l = [0.3f32; 6];
        assert!((entropy(&l) - 6f32.ln()).abs() < 1e-6);
        assert!((log_prob(&l, 2) + 6f32.ln()).abs() < 1e-6);
    }

    #[test]
    fn sampling_inverts_the_cdf() {
        let l = [0.0f32, 0.0f32.ln_1p(), (3.0f32).ln()]; // p = 0.2, 0.2, 0.6
        assert_eq!(sample(&l, 0.0).unwrap(), 0);
        assert_eq!(sample(&l, 0.19).unwrap(), 0);
        assert_eq!(sample(&l, 0.21).unwrap(), 1);
        assert_eq!(sample(&l, 0.41).unwrap(), 2);
        assert_eq!(sample(&l, 0.999_999).unwrap(), 2);
        assert_eq!(sample(&l, 1.0), Err(Error::InvalidUniform));
        assert_eq!(sample(&l, f32::NAN), Err(Error::InvalidUniform));
        assert_eq!(sample(&l, -0.1), Err(Error::InvalidUniform));
    }
}
