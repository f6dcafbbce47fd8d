//! Test fixtures (feature `testkit`): random selector images shaped like
//! trained ones, and their inputs, from a reproducible generator. The host
//! and firmware tests and the firmware report use them; nothing else should.

use crate::encode::{calibrate, encode_f32, encode_q8, AlignedImage, DenseParams, NormalizationParams, SelectorParams};
use crate::Kind;
use std::vec::Vec;

/// xorshift64* RNG, so every run is reproducible.
pub struct Rng(pub u64);

impl Rng {
    /// Next raw value.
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
    /// Standard normal.
    pub fn normal(&mut self) -> f32 {
        let u1 = (self.uniform() as f64).max(1e-12);
        let u2 = self.uniform() as f64;
        ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
    }
}

fn dense(rng: &mut Rng, out_dim: usize, in_dim: usize) -> DenseParams {
    let bound = 6f32.sqrt() / (in_dim as f32).sqrt();
    DenseParams {
        out_dim,
        in_dim,
        weight: (0..out_dim * in_dim).map(|_| (rng.uniform() * 2.0 - 1.0) * bound).collect(),
        bias: (0..out_dim).map(|_| (rng.uniform() * 2.0 - 1.0) * bound).collect(),
    }
}

/// Random selector parameters with normalisation (Kaiming-uniform layers).
pub fn random_params(rng: &mut Rng, d: usize, h: usize, candidates: &[u16], chunk_len: u16) -> SelectorParams {
    SelectorParams {
        chunk_len,
        candidates: candidates.to_vec(),
        normalization: Some(NormalizationParams {
            mean: (0..d).map(|_| rng.normal() * 0.5).collect(),
            std: (0..d).map(|_| 0.2 + rng.uniform() * 2.0).collect(),
        }),
        layers: [dense(rng, h, d), dense(rng, h, h), dense(rng, h, h), dense(rng, candidates.len(), h)],
        profile: Default::default(),
        provenance: None,
    }
}

/// Feature vectors distributed like the normalisation expects.
pub fn features(rng: &mut Rng, params: &SelectorParams, n: usize) -> Vec<Vec<f32>> {
    let norm = params.normalization.as_ref();
    (0..n)
        .map(|_| {
            (0..params.input_dim())
                .map(|i| {
                    let z = rng.normal();
                    norm.map_or(z, |nm| nm.mean[i] + nm.std[i] * z)
                })
                .collect()
        })
        .collect()
}

/// Encodes `params` as `kind`, calibrating q8 on `calibration`.
pub fn encode(params: &SelectorParams, kind: Kind, calibration: &[Vec<f32>]) -> AlignedImage {
    match kind {
        Kind::F32 => encode_f32(params).expect("encode f32"),
        Kind::Q8 => {
            let cal = calibrate(params, calibration.iter().map(Vec::as_slice)).expect("calibrate");
            encode_q8(params, &cal).expect("encode q8")
        }
    }
}
