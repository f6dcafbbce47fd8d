//! q8 against f32 on inputs drawn like real features, after calibration.

mod common;

use common::{features, params, Rng, PAPER};
use selector_core::decision::argmax;
use selector_core::encode::{calibrate, encode_f32, encode_q8};
use selector_core::{PaperModel, PaperScratch};

/// Paper size (D = 1536, H = 512, C = 6): calibrate on 256 vectors, then
/// compare greedy choices on 2000 fresh ones. Prints the agreement and the
/// largest logit error relative to the logit range.
#[test]
fn q8_agrees_with_f32_on_calibrated_features() {
    let mut rng = Rng(2024);
    let p = params(&mut rng, 1536, 512, &PAPER, true);
    let calibration_set = features(&mut rng, &p, 256);
    let cal = calibrate(&p, calibration_set.iter().map(Vec::as_slice)).unwrap();
    let f32_image = encode_f32(&p).unwrap();
    let q8_image = encode_q8(&p, &cal).unwrap();
    assert!(q8_image.as_bytes().len() < 1_400_000, "q8 image is {} bytes", q8_image.as_bytes().len());
    let f32_model = PaperModel::decode(f32_image.as_bytes()).unwrap();
    let q8_model = PaperModel::decode(q8_image.as_bytes()).unwrap();
    let mut scratch = Box::new(PaperScratch::new());

    let test_set = features(&mut rng, &p, 2000);
    let (mut agree, mut max_err, mut max_rel) = (0usize, 0f32, 0f32);
    for x in &test_set {
        let a = f32_model.logits(x, &mut scratch).unwrap();
        let b = q8_model.logits(x, &mut scratch).unwrap();
        if argmax(&a) == argmax(&b) {
            agree += 1;
        }
        let range =
            a.iter().cloned().fold(f32::NEG_INFINITY, f32::max) - a.iter().cloned().fold(f32::INFINITY, f32::min);
        let err = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        max_err = max_err.max(err);
        max_rel = max_rel.max(err / range.max(1e-6));
    }
    let rate = agree as f64 / test_set.len() as f64;
    println!(
        "q8 vs f32: argmax agreement {agree}/{} = {:.2}%, max logit error {max_err:.4} ({:.2}% of the logit range)",
        test_set.len(),
        100.0 * rate,
        100.0 * max_rel
    );
    assert!(rate >= 0.99, "agreement {rate}");
}
