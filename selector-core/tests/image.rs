//! The `.ksel` format: round trips, corruption, and each validation error.

mod common;

use common::{features, params, Rng, PAPER};
use proptest::prelude::*;
use selector_core::encode::{calibrate, encode_f32, encode_q8, AlignedImage, SelectorParams};
use selector_core::error::{Dim, Section};
use selector_core::image::layout::{blocked_index, q8_index, q8_row_len, q8_weight_len, q8_weight_of};
use selector_core::image::{CRC, FORMAT_VERSION, FORMAT_VERSION_PAPER};
use selector_core::model::Weights;
use selector_core::{Error, Kind, Model};

type TestModel<'a> = Model<'a, 128, 64>;

fn q8_image(p: &SelectorParams, rng: &mut Rng) -> AlignedImage {
    let feats = features(rng, p, 32);
    let cal = calibrate(p, feats.iter().map(Vec::as_slice)).unwrap();
    encode_q8(p, &cal).unwrap()
}

fn reseal(image: &mut AlignedImage) {
    let bytes = image.as_bytes_mut();
    let n = bytes.len() - 4;
    let crc = CRC.checksum(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

/// Byte offset of the first element of `section`, found by decoding.
fn offset_of(image: &AlignedImage, pick: impl Fn(&selector_core::image::Layout) -> usize) -> usize {
    let decoded = selector_core::image::decode(image.as_bytes(), usize::MAX, usize::MAX).unwrap();
    pick(&decoded.layout)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn round_trip(d in 1usize..=96, h in 1usize..=48, cands in proptest::collection::btree_set(1u16..=100, 1..=16),
                  norm in any::<bool>(), seed in any::<u64>()) {
        let cands: Vec<u16> = cands.into_iter().collect();
        let mut rng = Rng(seed | 1);
        let p = params(&mut rng, d, h, &cands, norm);
        for image in [encode_f32(&p).unwrap(), q8_image(&p, &mut rng)] {
            let model = TestModel::decode(image.as_bytes()).unwrap();
            let hd = model.header();
            prop_assert_eq!(hd.input_dim, d);
            prop_assert_eq!(hd.hidden_dim, h);
            prop_assert_eq!(hd.chunk_len, 100);
            prop_assert_eq!(&hd.candidates[..], &cands[..]);
            prop_assert_eq!(hd.normalization, norm);
            match model.weights() {
                Weights::F32 { layers } => {
                    prop_assert_eq!(hd.kind, Kind::F32);
                    for (got, want) in layers.iter().zip(&p.layers) {
                        for r in 0..want.out_dim {
                            for j in 0..want.in_dim {
                                let g = got.weight[blocked_index(r, j, want.out_dim, want.in_dim)];
                                prop_assert_eq!(g.to_bits(), want.weight[r * want.in_dim + j].to_bits());
                            }
                        }
                        prop_assert_eq!(got.bias, &want.bias[..]);
                    }
                }
                Weights::Q8 { hidden, head, .. } => {
                    prop_assert_eq!(hd.kind, Kind::Q8);
                    prop_assert_eq!(head.weight.len(), q8_weight_len(cands.len(), h));
                    for (layer, want) in hidden.iter().zip(&p.layers) {
                        let (row_len, rows) = (q8_row_len(want.in_dim), want.out_dim.div_ceil(4) * 4);
                        let weight = |r: usize, c: usize| {
                            let byte = layer.weight[q8_index(r, c, want.in_dim)] as u8;
                            q8_weight_of(r, byte)
                        };
                        for r in 0..want.out_dim {
                            // Each row's largest weight maps to +-127 and keeps its sign...
                            let (at, _) = want.weight[r * want.in_dim..(r + 1) * want.in_dim]
                                .iter().enumerate().fold((0, 0f32), |(bi, bv), (i, &v)| if v.abs() > bv { (i, v.abs()) } else { (bi, bv) });
                            let stored = weight(r, at);
                            prop_assert_eq!(stored.unsigned_abs(), 127);
                            prop_assert_eq!(stored > 0, want.weight[r * want.in_dim + at] > 0.0);
                            // ...and the padding columns hold zero weights.
                            prop_assert!((want.in_dim..row_len).all(|c| weight(r, c) == 0));
                        }
                        // So do the padding rows of the last quad.
                        for r in want.out_dim..rows {
                            prop_assert!((0..row_len).all(|c| weight(r, c) == 0));
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let image = AlignedImage::from_bytes(&bytes);
        prop_assert!(TestModel::decode(image.as_bytes()).is_err());
    }
}

/// Every single-byte change (all 255 other values at every offset) and every
/// truncation of a valid image is an error, and none panics.
#[test]
fn every_flip_and_truncation_is_rejected() {
    let mut rng = Rng(42);
    let p = params(&mut rng, 9, 5, &[1, 50, 100], true);
    for image in [encode_f32(&p).unwrap(), q8_image(&p, &mut rng)] {
        let len = image.as_bytes().len();
        assert!(TestModel::decode(image.as_bytes()).is_ok());
        for at in 0..len {
            for delta in 1..=255u8 {
                let mut bad = image.clone();
                bad.as_bytes_mut()[at] ^= delta;
                assert!(TestModel::decode(bad.as_bytes()).is_err(), "flip {delta:#x} at {at} of {len} accepted");
            }
        }
        for cut in 0..len {
            let bad = AlignedImage::from_bytes(&image.as_bytes()[..cut]);
            assert!(TestModel::decode(bad.as_bytes()).is_err(), "truncation to {cut} accepted");
        }
        let mut longer = image.as_bytes().to_vec();
        longer.push(0);
        assert!(TestModel::decode(AlignedImage::from_bytes(&longer).as_bytes()).is_err());
    }
}

#[test]
fn each_failure_has_its_own_error() {
    let mut rng = Rng(9);
    let p = params(&mut rng, 8, 4, &PAPER, true);
    let good = encode_f32(&p).unwrap();
    let decode = |img: &AlignedImage| TestModel::decode(img.as_bytes()).map(|_| ());

    let mut bad = good.clone();
    bad.as_bytes_mut()[0] = b'X';
    assert_eq!(decode(&bad), Err(Error::BadMagic));

    // Version is a postcard varint right after the magic.
    let mut bad = good.clone();
    bad.as_bytes_mut()[4] = (FORMAT_VERSION + 1) as u8;
    assert_eq!(decode(&bad), Err(Error::UnsupportedVersion { found: FORMAT_VERSION + 1, supported: FORMAT_VERSION }));

    // The kind byte follows.
    let mut bad = good.clone();
    bad.as_bytes_mut()[5] = 7;
    assert_eq!(decode(&bad), Err(Error::UnknownKind(7)));

    // Payload length: the CRC and length both catch a truncation; length first.
    let bad = AlignedImage::from_bytes(&good.as_bytes()[..good.as_bytes().len() - 8]);
    assert!(matches!(decode(&bad), Err(Error::LengthMismatch { .. })));

    let mut bad = good.clone();
    let n = bad.as_bytes().len();
    bad.as_bytes_mut()[n - 1] ^= 1;
    assert!(matches!(decode(&bad), Err(Error::CrcMismatch { .. })));

    // A NaN weight with a valid CRC.
    let mut bad = good.clone();
    let at = offset_of(&good, |l| l.layers[1].weight.start + 4 * 3);
    bad.as_bytes_mut()[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal(&mut bad);
    assert_eq!(decode(&bad), Err(Error::NonFiniteWeight { section: Section::Weight(1), index: 3 }));

    // A zero normalisation std.
    let mut bad = good.clone();
    let at = offset_of(&good, |l| l.norm_std.start + 4 * 2);
    bad.as_bytes_mut()[at..at + 4].copy_from_slice(&0f32.to_le_bytes());
    reseal(&mut bad);
    assert_eq!(decode(&bad), Err(Error::NonPositiveScale { section: Section::NormStd, index: 2 }));

    // Padding must be zero.
    let mut bad = good.clone();
    let at = offset_of(&good, |l| l.payload_start) - 1;
    bad.as_bytes_mut()[at] = 1;
    reseal(&mut bad);
    assert_eq!(decode(&bad), Err(Error::NonZeroReserved));

    // Dims over the const-generic limits.
    let big = params(&mut rng, 129, 4, &PAPER, false);
    let img = encode_f32(&big).unwrap();
    assert_eq!(decode(&img), Err(Error::DimensionOutOfRange { dim: Dim::Input, value: 129, max: 128 }));
    let wide = params(&mut rng, 8, 65, &PAPER, false);
    let img = encode_f32(&wide).unwrap();
    assert_eq!(decode(&img), Err(Error::DimensionOutOfRange { dim: Dim::Hidden, value: 65, max: 64 }));

    // Candidate lists: the encoder applies the same rules as the decoder.
    let mut cp = p.clone();
    cp.candidates = vec![1, 50, 50, 70, 90, 100];
    assert_eq!(encode_f32(&cp).unwrap_err(), Error::CandidatesNotIncreasing { index: 2 });
    cp.candidates = vec![1, 30, 50, 70, 90, 101];
    assert_eq!(encode_f32(&cp).unwrap_err(), Error::CandidateOutOfRange { candidate: 101, chunk_len: 100 });
    cp.candidates = vec![0, 30, 50, 70, 90, 100];
    assert_eq!(encode_f32(&cp).unwrap_err(), Error::CandidateOutOfRange { candidate: 0, chunk_len: 100 });
    let mut empty = params(&mut rng, 8, 4, &[5], false);
    empty.candidates.clear();
    empty.layers[3].out_dim = 0;
    empty.layers[3].weight.clear();
    empty.layers[3].bias.clear();
    assert_eq!(encode_f32(&empty).unwrap_err(), Error::NoCandidates);

    // Wrong shapes are refused by the encoder, naming the array.
    let mut sp = p.clone();
    sp.layers[2].bias.pop();
    assert!(matches!(encode_f32(&sp), Err(Error::ShapeMismatch { section: Section::Bias(2), .. })));

    // Misaligned buffers are refused rather than read.
    let mut shifted = vec![0u8];
    shifted.extend_from_slice(good.as_bytes());
    let padded = AlignedImage::from_bytes(&shifted);
    assert_eq!(TestModel::decode(&padded.as_bytes()[1..]).map(|_| ()), Err(Error::Misaligned { required: 4 }));
}

#[test]
fn q8_specific_checks() {
    let mut rng = Rng(13);
    let p = params(&mut rng, 8, 4, &PAPER, false);
    let good = q8_image(&p, &mut rng);
    let decode = |img: &AlignedImage| TestModel::decode(img.as_bytes()).map(|_| ());
    assert_eq!(decode(&good), Ok(()));

    let mut bad = good.clone();
    let at = offset_of(&good, |l| l.layers[0].multiplier.start);
    bad.as_bytes_mut()[at..at + 4].copy_from_slice(&5i32.to_le_bytes());
    reseal(&mut bad);
    assert_eq!(decode(&bad), Err(Error::InvalidRequantization { section: Section::Multiplier(0), index: 0 }));

    let mut bad = good.clone();
    let at = offset_of(&good, |l| l.layers[2].shift.start + 4);
    bad.as_bytes_mut()[at..at + 4].copy_from_slice(&40i32.to_le_bytes());
    reseal(&mut bad);
    assert_eq!(decode(&bad), Err(Error::InvalidRequantization { section: Section::Shift(2), index: 1 }));

    let mut bad = good.clone();
    let at = offset_of(&good, |l| l.layers[3].output_scale.start);
    bad.as_bytes_mut()[at..at + 4].copy_from_slice(&(-1f32).to_le_bytes());
    reseal(&mut bad);
    assert_eq!(decode(&bad), Err(Error::NonPositiveScale { section: Section::OutputScale, index: 0 }));
}

/// Postcard reads a varint with a redundant continuation byte (2 written as
/// `82 00`) as the same value; the decoder must reject such a header so that
/// an image has one encoding. The canonical image decodes.
#[test]
fn non_canonical_varints_are_rejected() {
    use selector_core::image::Preamble;
    // postcard alone accepts the long form: the decoder's own check is what rejects it.
    let long = [b'K', b'S', b'E', b'L', 0x82, 0x00];
    let preamble: Preamble = postcard::from_bytes(&long).unwrap();
    assert_eq!(preamble.version, FORMAT_VERSION_PAPER);

    let mut rng = Rng(21);
    let p = params(&mut rng, 8, 4, &PAPER, true);
    let good = encode_f32(&p).unwrap();
    let decoded = selector_core::image::decode(good.as_bytes(), 128, 64).unwrap();
    let payload_start = decoded.layout.payload_start;
    // The header's first byte past the preamble is the kind; D follows as a varint.
    for (at, what) in [(4usize, "version"), (6, "input_dim")] {
        let bytes = good.as_bytes();
        assert!(bytes[at] < 0x80, "{what} is a one-byte varint");
        // Write the value as two bytes, taking one byte of header padding so
        // the payload stays where it was; the CRC is recomputed.
        assert_eq!(bytes[payload_start - 1], 0, "header padding available");
        let mut long = bytes[..at].to_vec();
        long.extend_from_slice(&[bytes[at] | 0x80, 0x00]);
        long.extend_from_slice(&bytes[at + 1..payload_start - 1]);
        long.extend_from_slice(&bytes[payload_start..]);
        assert_eq!(long.len(), bytes.len());
        let mut bad = AlignedImage::from_bytes(&long);
        reseal(&mut bad);
        assert_eq!(TestModel::decode(bad.as_bytes()).map(|_| ()), Err(Error::NonCanonicalHeader), "{what}");
    }
    assert!(TestModel::decode(good.as_bytes()).is_ok());
}

/// q8 padding weights (columns past D in a row, rows past H in the last row
/// quad) are multiplied by zero activations, so a non-zero one would be a
/// second encoding of the same selector: rejected. Zero padding decodes.
#[test]
fn non_zero_q8_padding_weights_are_rejected() {
    use selector_core::image::layout::q8_stored_byte;
    let mut rng = Rng(22);
    // D = 7 pads each layer-0 row by one column; H = 5 pads the last quad by 3 rows.
    let p = params(&mut rng, 7, 5, &PAPER, true);
    let good = q8_image(&p, &mut rng);
    assert!(TestModel::decode(good.as_bytes()).is_ok());
    let weight0 = offset_of(&good, |l| l.layers[0].weight.start);
    let head = offset_of(&good, |l| l.layers[3].weight.start);
    // (layer weight offset, row, col, out_dim, in_dim): layer 0 is 5 x 7, the head 6 x 5.
    let cases =
        [(weight0, 0usize, 7usize, 5usize, 7usize), (weight0, 2, 7, 5, 7), (weight0, 6, 3, 5, 7), (head, 7, 0, 6, 5)];
    for (start, row, col, out_dim, in_dim) in cases {
        assert!(col >= in_dim || row >= out_dim, "a padding position");
        assert!(col < q8_row_len(in_dim) && row < out_dim.div_ceil(4) * 4);
        let mut bad = good.clone();
        let at = start + q8_index(row, col, in_dim);
        assert_eq!(bad.as_bytes()[at], q8_stored_byte(row, 0), "padding is stored as zero weights");
        bad.as_bytes_mut()[at] = q8_stored_byte(row, 1);
        reseal(&mut bad);
        assert_eq!(TestModel::decode(bad.as_bytes()).map(|_| ()), Err(Error::NonZeroReserved), "row {row} col {col}");
    }
    // A real weight may be anything: changing one still decodes.
    let mut other = good.clone();
    let at = weight0 + q8_index(1, 6, 7);
    other.as_bytes_mut()[at] = q8_stored_byte(1, 5);
    reseal(&mut other);
    assert!(TestModel::decode(other.as_bytes()).is_ok());
}

/// The encoder reports a header field that does not fit instead of writing
/// a corrupt image.
#[test]
fn a_header_field_that_does_not_fit_is_an_error() {
    let mut rng = Rng(23);
    let p = params(&mut rng, 8, 4, &PAPER, false);
    let good = encode_f32(&p).unwrap();
    let mut header = selector_core::image::decode(good.as_bytes(), 128, 64).unwrap().header;
    assert!(header.to_body().is_ok());
    header.input_dim = u32::MAX as usize + 1;
    assert_eq!(header.to_body().map(|_| ()), Err(Error::SizeOverflow));
}

/// An image with a provenance is written in version 4 and reads back with
/// it; the same network without one is still written (and read) in the
/// version it had before, so older images keep their bytes.
#[test]
fn provenance_round_trips_in_version_4_and_older_versions_read_without_it() {
    use selector_core::image::{Preamble, Provenance, FORMAT_VERSION_PROFILE};
    use selector_core::profile::{Execution, Profile};
    let mut rng = Rng(33);
    let mut p = params(&mut rng, 8, 4, &PAPER, true);
    let without = encode_f32(&p).unwrap();
    let version = |img: &AlignedImage| postcard::from_bytes::<Preamble>(&img.as_bytes()[..6]).unwrap().version;
    assert_eq!(version(&without), FORMAT_VERSION_PAPER);
    let read = selector_core::image::decode(without.as_bytes(), 128, 64).unwrap();
    assert_eq!(read.header.provenance, None);

    let provenance = Provenance { task: "sim_insertion_scripted".try_into().unwrap(), act_sha256: [0xab; 32] };
    p.provenance = Some(provenance.clone());
    let with = encode_f32(&p).unwrap();
    assert_eq!(version(&with), FORMAT_VERSION);
    let read = selector_core::image::decode(with.as_bytes(), 128, 64).unwrap();
    assert_eq!(read.header.provenance, Some(provenance.clone()));
    // The weights are the same numbers.
    let x = features(&mut rng, &p, 1).remove(0);
    let mut s = selector_core::Scratch::<128, 64>::new();
    let (a, b) = (TestModel::decode(without.as_bytes()).unwrap(), TestModel::decode(with.as_bytes()).unwrap());
    assert_eq!(a.select(&x, &mut s).unwrap(), b.select(&x, &mut s).unwrap());

    p.profile = Profile { execution: Execution::Ensembled, ..Profile::PAPER };
    p.provenance = None;
    assert_eq!(version(&encode_f32(&p).unwrap()), FORMAT_VERSION_PROFILE);

    // A task name longer than a provenance holds does not decode.
    let mut long = with.clone();
    let name = b"sim_insertion_scripted";
    let at = long.as_bytes().windows(name.len()).position(|w| w == name).unwrap();
    assert_eq!(long.as_bytes()[at - 1], name.len() as u8, "the name's length varint");
    long.as_bytes_mut()[at - 1] = (selector_core::image::MAX_TASK_LEN + 1) as u8;
    reseal(&mut long);
    assert_eq!(selector_core::image::decode(long.as_bytes(), 128, 64).unwrap_err(), Error::MalformedHeader);
}

/// Rewriting an image from before version 4 with a provenance gives, byte
/// for byte, the image the encoder writes for the same network with that
/// provenance, and back: f32 and q8, from version 2 (the paper's profile)
/// and 3.
#[test]
fn an_older_image_rewritten_with_a_provenance_is_the_version_4_image_of_the_same_network() {
    use selector_core::encode::with_provenance;
    use selector_core::image::Provenance;
    use selector_core::profile::{Execution, Profile};
    let provenance = Provenance { task: "sim_transfer_cube_human".try_into().unwrap(), act_sha256: [0x5c; 32] };
    let mut rng = Rng(71);
    for profile in [Profile::PAPER, Profile { execution: Execution::Ensembled, ..Profile::PAPER }] {
        let mut p = params(&mut rng, 24, 16, &PAPER, true);
        p.profile = profile;
        let feats = features(&mut rng, &p, 32);
        let cal = calibrate(&p, feats.iter().map(Vec::as_slice)).unwrap();
        let older = [encode_f32(&p).unwrap(), encode_q8(&p, &cal).unwrap()];
        p.provenance = Some(provenance.clone());
        let expected = [encode_f32(&p).unwrap(), encode_q8(&p, &cal).unwrap()];
        for (old, want) in older.iter().zip(&expected) {
            assert_ne!(old.as_bytes(), want.as_bytes());
            let rewritten = with_provenance(old.as_bytes(), Some(provenance.clone())).unwrap();
            assert_eq!(rewritten.as_bytes(), want.as_bytes());
            // Without it, the older image comes back byte for byte.
            assert_eq!(with_provenance(want.as_bytes(), None).unwrap().as_bytes(), old.as_bytes());
        }
    }
    // A corrupt image is refused with the decoder's error, not rewritten.
    let mut bad = encode_f32(&params(&mut rng, 8, 4, &PAPER, false)).unwrap();
    let last = bad.as_bytes().len() - 1;
    bad.as_bytes_mut()[last] ^= 1;
    assert!(matches!(with_provenance(bad.as_bytes(), Some(provenance)), Err(Error::CrcMismatch { .. })));
}
