//! The f32 forward pass against plain references.

mod common;

use common::{features, params, Rng};
use proptest::prelude::*;
use selector_core::encode::{encode_f32, SelectorParams};
use selector_core::{Error, Model, Scratch};

type TestModel<'a> = Model<'a, 128, 64>;

/// f64 reference, written independently of the crate.
fn reference_f64(p: &SelectorParams, x: &[f32]) -> Vec<f64> {
    let mut a: Vec<f64> = match &p.normalization {
        Some(n) => x.iter().zip(&n.mean).zip(&n.std).map(|((&v, &m), &s)| (v as f64 - m as f64) / s as f64).collect(),
        None => x.iter().map(|&v| v as f64).collect(),
    };
    for (l, layer) in p.layers.iter().enumerate() {
        a = (0..layer.out_dim)
            .map(|r| {
                let row = &layer.weight[r * layer.in_dim..(r + 1) * layer.in_dim];
                let v = row.iter().zip(&a).map(|(&w, &x)| w as f64 * x).sum::<f64>() + layer.bias[r] as f64;
                if l < 3 {
                    v.max(0.0)
                } else {
                    v
                }
            })
            .collect();
    }
    a
}

fn shape() -> impl Strategy<Value = (usize, usize, Vec<u16>, bool, u64)> {
    (1usize..=128, 1usize..=64, proptest::collection::btree_set(1u16..=100, 1..=16), any::<bool>(), any::<u64>())
        .prop_map(|(d, h, c, norm, seed)| (d, h, c.into_iter().collect(), norm, seed))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Within 1e-5 (relative to the logits' scale) of an f64 reference, and
    /// bit-identical to a plain row-major f32 sum in index order: the blocked,
    /// row-vectorised kernel must not change any row's order of summation.
    #[test]
    fn f32_matches_references((d, h, cands, norm, seed) in shape()) {
        let mut rng = Rng(seed | 1);
        let p = params(&mut rng, d, h, &cands, norm);
        let image = encode_f32(&p).unwrap();
        let model = TestModel::decode(image.as_bytes()).unwrap();
        let mut scratch = Scratch::new();
        for x in features(&mut rng, &p, 8) {
            let got = model.logits(&x, &mut scratch).unwrap();
            let want = reference_f64(&p, &x);
            let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (g, w) in got.iter().zip(&want) {
                prop_assert!((*g as f64 - w).abs() <= 1e-5 * scale, "logit {} vs {} (scale {})", g, w, scale);
            }
            let plain = p.logits(&x);
            let same_bits = got.iter().zip(&plain).all(|(a, b)| a.to_bits() == b.to_bits());
            prop_assert!(same_bits, "blocked kernel {:?} != sequential {:?}", got, plain);
        }
    }
}

#[test]
fn decisions_are_greedy_with_low_ties() {
    let mut rng = Rng(7);
    let p = params(&mut rng, 12, 8, &common::PAPER, true);
    let image = encode_f32(&p).unwrap();
    let model = TestModel::decode(image.as_bytes()).unwrap();
    let mut scratch = Scratch::new();
    for x in features(&mut rng, &p, 50) {
        let d = model.select(&x, &mut scratch).unwrap();
        let max = d.logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let first = d.logits.iter().position(|&l| l == max).unwrap();
        assert_eq!(d.index, first);
        assert_eq!(d.k, common::PAPER[d.index]);
        let lp = d.log_prob();
        assert!(lp <= 0.0 && lp > -20.0);
        let h = d.entropy();
        assert!(h >= 0.0 && h <= (6f32).ln() + 1e-5);
    }
}

#[test]
fn sampled_decisions_follow_the_softmax() {
    let mut rng = Rng(11);
    let p = params(&mut rng, 10, 6, &[10, 20, 30], false);
    let image = encode_f32(&p).unwrap();
    let model = TestModel::decode(image.as_bytes()).unwrap();
    let mut scratch = Scratch::new();
    let x = &features(&mut rng, &p, 1)[0];
    let logits = model.logits(x, &mut scratch).unwrap();
    let probs: Vec<f64> = {
        let m = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
        let e: Vec<f64> = logits.iter().map(|&l| (l as f64 - m).exp()).collect();
        let s: f64 = e.iter().sum();
        e.iter().map(|v| v / s).collect()
    };
    let n = 20_000;
    let mut counts = [0usize; 3];
    for i in 0..n {
        let u = (i as f32 + 0.5) / n as f32;
        counts[model.select_sampled(x, u, &mut scratch).unwrap().index] += 1;
    }
    for (c, p) in counts.iter().zip(&probs) {
        assert!((*c as f64 / n as f64 - p).abs() < 1e-3, "{counts:?} vs {probs:?}");
    }
}

#[test]
fn bad_inputs_are_errors_not_decisions() {
    let mut rng = Rng(3);
    let p = params(&mut rng, 16, 8, &common::PAPER, true);
    let image = encode_f32(&p).unwrap();
    let model = TestModel::decode(image.as_bytes()).unwrap();
    let mut scratch = Scratch::new();
    let mut x = features(&mut rng, &p, 1).remove(0);
    assert_eq!(model.select(&x[..15], &mut scratch), Err(Error::InputLength { expected: 16, found: 15 }));
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        x[5] = bad;
        assert_eq!(model.select(&x, &mut scratch), Err(Error::NonFiniteInput { index: 5 }));
    }
    x[5] = f32::MAX; // finite, but normalisation overflows
    let r = model.select(&x, &mut scratch);
    assert!(matches!(r, Err(Error::NonFiniteActivation { .. })), "{r:?}");
    x[5] = 0.0;
    assert_eq!(model.select_sampled(&x, 1.0, &mut scratch), Err(Error::InvalidUniform));
}

#[test]
fn paper_size_fits_the_paper_limits() {
    let mut rng = Rng(5);
    let p = params(&mut rng, 1536, 512, &common::PAPER, true);
    let image = encode_f32(&p).unwrap();
    assert!(image.as_bytes().len() > 5_200_000);
    let model = selector_core::PaperModel::decode(image.as_bytes()).unwrap();
    assert_eq!(model.header().macs(), 1536 * 512 + 2 * 512 * 512 + 512 * 6);
    let mut scratch = Box::new(selector_core::PaperScratch::new());
    let x = &features(&mut rng, &p, 1)[0];
    let d = model.select(x, &mut scratch).unwrap();
    assert!(common::PAPER.contains(&d.k));
    // One past the limit is refused.
    let too_big = params(&mut rng, 1537, 8, &common::PAPER, false);
    let image = encode_f32(&too_big).unwrap();
    assert!(matches!(
        selector_core::PaperModel::decode(image.as_bytes()),
        Err(Error::DimensionOutOfRange { value: 1537, max: 1536, .. })
    ));
}
