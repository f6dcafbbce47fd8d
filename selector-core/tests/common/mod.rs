//! Random selector parameters for the tests.
#![allow(dead_code)]

use selector_core::encode::{DenseParams, NormalizationParams, SelectorParams};

/// Small deterministic RNG (xorshift64*), so failures reproduce.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = (self.uniform() as f64).max(1e-12);
        let u2 = self.uniform() as f64;
        ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
    }
}

/// A linear layer with PyTorch's default init, U(-1/sqrt(in), 1/sqrt(in)), scaled.
pub fn dense(rng: &mut Rng, out_dim: usize, in_dim: usize, gain: f32) -> DenseParams {
    let bound = gain / (in_dim as f32).sqrt();
    DenseParams {
        out_dim,
        in_dim,
        weight: (0..out_dim * in_dim).map(|_| (rng.uniform() * 2.0 - 1.0) * bound).collect(),
        bias: (0..out_dim).map(|_| (rng.uniform() * 2.0 - 1.0) * bound).collect(),
    }
}

/// A selector with random weights; `gain` sqrt(6) keeps activations O(1) (Kaiming-uniform for ReLU).
pub fn params(rng: &mut Rng, d: usize, h: usize, candidates: &[u16], normalization: bool) -> SelectorParams {
    let g = 6f32.sqrt();
    let layers = [dense(rng, h, d, g), dense(rng, h, h, g), dense(rng, h, h, g), dense(rng, candidates.len(), h, g)];
    let normalization = normalization.then(|| NormalizationParams {
        mean: (0..d).map(|_| rng.normal() * 0.5).collect(),
        std: (0..d).map(|_| 0.2 + rng.uniform() * 2.0).collect(),
    });
    SelectorParams {
        chunk_len: 100,
        candidates: candidates.to_vec(),
        normalization,
        layers,
        profile: Default::default(),
        provenance: None,
    }
}

/// Feature vectors shaped like ACT encoder outputs under `params`' normalisation:
/// per-feature mean and std, Gaussian, with a shared latent factor so that
/// features correlate as real embeddings do.
pub fn features(rng: &mut Rng, params: &SelectorParams, n: usize) -> Vec<Vec<f32>> {
    let d = params.input_dim();
    (0..n)
        .map(|_| {
            let shared = rng.normal();
            (0..d)
                .map(|i| {
                    let z = 0.8 * rng.normal() + 0.6 * shared * if i % 2 == 0 { 1.0 } else { -1.0 };
                    match &params.normalization {
                        Some(nm) => nm.mean[i] + nm.std[i] * z,
                        None => z,
                    }
                })
                .collect()
        })
        .collect()
}

pub const PAPER: [u16; 6] = [1, 30, 50, 70, 90, 100];
