//! The x86-64 AVX2 q8 kernel gives the same bits as the SSE2 baseline one
//! (the Cortex-M4 runs neither, so both must match it through the shared
//! summation order: f32 row order, exact integer sums).

#![cfg(target_arch = "x86_64")]

mod common;

use common::{features, params, Rng, PAPER};
use selector_core::encode::{calibrate, encode_f32, encode_q8};
use selector_core::mlp::cpu::set_avx2;
use selector_core::{PaperModel, PaperScratch};

#[test]
fn avx2_and_sse2_kernels_give_identical_logits() {
    let mut rng = Rng(77);
    // D and H that leave partial row blocks and quads.
    for (d, h) in [(1536usize, 512usize), (771, 250)] {
        let p = params(&mut rng, d, h, &PAPER, true);
        let inputs = features(&mut rng, &p, 64);
        let cal = calibrate(&p, inputs.iter().map(Vec::as_slice)).unwrap();
        for image in [encode_f32(&p).unwrap(), encode_q8(&p, &cal).unwrap()] {
            let model = PaperModel::decode(image.as_bytes()).unwrap();
            let mut scratch = Box::new(PaperScratch::new());
            for x in &inputs {
                set_avx2(true);
                let fast = model.logits(x, &mut scratch).unwrap();
                set_avx2(false);
                let base = model.logits(x, &mut scratch).unwrap();
                set_avx2(true);
                let same = fast.iter().zip(&base).all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{:?} {d}x{h}: {fast:?} vs {base:?}", model.header().kind);
            }
        }
    }
}
