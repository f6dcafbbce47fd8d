//! `uncertainty_cut_<x>[_te]`, AAC / ChunkTrust-like: cut the chunk where
//! the spread of [`UNCERTAINTY_SAMPLES`](crate::policy::episode::UNCERTAINTY_SAMPLES) chunks decoded from latents
//! z ~ N(0, I) (the mean over joints of their standard deviation) first
//! exceeds x. The executed chunk is ACT's z = 0; each query costs 1 + M
//! decoded samples, which `act_samples` counts.

use std::any::Any;

use anyhow::{Context, Result};

use super::{first_cut, CutParams};
use crate::policy::episode::Strategy;
use crate::policy::name::{PolicyRule, Setup, Traits};
use crate::policy::registry::Family;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "uncertainty_cut_<x>[_te]",
    takes_file: false,
    summary: "cut each chunk where the spread of 8 latent samples' chunks first exceeds x (AAC-like)",
    parse: |name| CutParams::parse(name, "uncertainty_cut_", UncertaintyCut),
};

/// The uncertainty cut.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UncertaintyCut(pub CutParams);

/// k' for a chunk of `k_max` actions whose per-step spread is `spread`, in 1..=K.
pub fn cut(x: f32, k_max: usize, spread: &[f32]) -> usize {
    (first_cut(k_max)..k_max.min(spread.len())).find(|&t| spread[t] > x).unwrap_or(k_max).clamp(1, k_max)
}

impl PolicyRule for UncertaintyCut {
    fn traits(&self) -> Traits {
        self.0.traits()
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        let x = self.0.threshold;
        self.0.runner(setup, true, move |q| {
            let spread = q.spread.as_deref().context("a sampled query gives the spread")?;
            Ok(cut(x, q.chunk.len(), spread))
        })
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::super::MIN_CUT;
    use super::*;

    #[test]
    fn uncertainty_cut_stops_where_the_spread_first_exceeds_the_threshold() {
        let spread: Vec<f32> = (0..100).map(|t| t as f32 / 100.0).collect();
        assert_eq!(cut(0.25, 100, &spread), 26);
        assert_eq!(cut(0.001, 100, &spread), MIN_CUT);
        assert_eq!(cut(5.0, 100, &spread), 100);
    }
}
