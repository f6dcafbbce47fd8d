//! Time-boxed fuzzer for the image decoder and the link decoder, both
//! directions: `cargo run --release -p selector-core --features std --example
//! fuzz_decode -- SECONDS [SEED]` (or `cargo xtask fuzz`).
//!
//! Images: random bytes and mutated valid images, half of them with the CRC
//! re-sealed so the mutation reaches the checks behind it. Any image that
//! decodes is then run on random and hostile inputs.
//!
//! Link: valid frames of both sides' messages, mutated before or after
//! framing (half of them re-sealed with a fresh CRC and COBS, so mutations of
//! the direction byte and the message reach the decoder), and random byte
//! streams through a `FrameReceiver`; each frame is decoded as a host and as
//! an MCU message. A frame sealed by one side must never decode as the
//! other's, and a decoded message must round-trip.
//!
//! A panic or a broken property fails the run; the input counts are printed.

use std::time::{Duration, Instant};

use selector_core::encode::{
    calibrate, encode_f32, encode_q8, AlignedImage, DenseParams, NormalizationParams, SelectorParams,
};
use selector_core::image::CRC;
use selector_core::link::{
    decode_frame, encode_frame, ChunkPart, Counters, FrameReceiver, HostMessage, McuMessage, Mode, Received,
    HOST_TO_MCU, MCU_TO_HOST,
};
use selector_core::{Execution, FeatureSet, Logits, Model, Profile};

type SmallModel<'a> = Model<'a, 64, 32>;
type SmallScratch = selector_core::Scratch<64, 32>;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
}

fn random_params(rng: &mut Rng) -> SelectorParams {
    let d = 1 + rng.below(40);
    let h = 1 + rng.below(24);
    let mut candidates: Vec<u16> = (1..=100).filter(|_| rng.below(8) == 0).collect();
    if candidates.is_empty() {
        candidates.push(100);
    }
    candidates.truncate(16);
    let c = candidates.len();
    let mut dense = |out_dim: usize, in_dim: usize| DenseParams {
        out_dim,
        in_dim,
        weight: (0..out_dim * in_dim).map(|_| rng.f32()).collect(),
        bias: (0..out_dim).map(|_| rng.f32() * 0.1).collect(),
    };
    let layers = [dense(h, d), dense(h, h), dense(h, h), dense(c, h)];
    let normalization = (rng.below(2) == 0).then(|| NormalizationParams {
        mean: (0..d).map(|_| rng.f32()).collect(),
        std: (0..d).map(|_| 0.5 + rng.f32().abs()).collect(),
    });
    SelectorParams { chunk_len: 100, candidates, normalization, layers, profile: Default::default(), provenance: None }
}

fn valid_image(rng: &mut Rng) -> AlignedImage {
    if rng.below(2) == 0 {
        return encode_f32(&random_params(rng)).expect("encode f32");
    }
    loop {
        let params = random_params(rng);
        let feats: Vec<Vec<f32>> = (0..8).map(|_| (0..params.input_dim()).map(|_| rng.f32()).collect()).collect();
        let cal = calibrate(&params, feats.iter().map(Vec::as_slice)).expect("calibrate");
        // The encoder rightly refuses parameters whose bias does not fit
        // int32 accumulator units (a row of tiny weights next to a large
        // bias); draw again.
        match encode_q8(&params, &cal) {
            Ok(image) => return image,
            Err(selector_core::Error::InvalidRequantization { .. }) => continue,
            Err(e) => panic!("encode q8: {e:?}"),
        }
    }
}

fn mutate(rng: &mut Rng, bytes: &mut Vec<u8>) {
    for _ in 0..1 + rng.below(4) {
        match rng.below(5) {
            0 if !bytes.is_empty() => {
                let i = rng.below(bytes.len());
                bytes[i] ^= 1 << rng.below(8);
            }
            1 if !bytes.is_empty() => {
                let i = rng.below(bytes.len());
                bytes[i] = rng.next() as u8;
            }
            2 => bytes.truncate(rng.below(bytes.len() + 1)),
            3 => {
                let i = rng.below(bytes.len() + 1);
                bytes.insert(i, rng.next() as u8);
            }
            _ if bytes.len() > 8 => {
                // Hit the header, where the interesting fields are.
                let i = rng.below(bytes.len().min(64));
                bytes[i] = [0u8, 1, 0x7f, 0x80, 0xff][rng.below(5)];
            }
            _ => {}
        }
    }
}

fn reseal(bytes: &mut [u8]) {
    if bytes.len() >= 4 {
        let n = bytes.len() - 4;
        let crc = CRC.checksum(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }
}

fn exercise(bytes: &[u8], rng: &mut Rng, scratch: &mut SmallScratch) -> bool {
    let image = AlignedImage::from_bytes(bytes);
    let Ok(model) = SmallModel::decode(image.as_bytes()) else { return false };
    let d = model.header().input_dim;
    let mut x: Vec<f32> = (0..d).map(|_| rng.f32() * 1e3).collect();
    let _ = model.select(&x, scratch);
    let _ = model.select_sampled(&x, rng.f32().abs(), scratch);
    x[rng.below(d)] = [f32::NAN, f32::INFINITY, f32::MAX, -f32::MAX][rng.below(4)];
    let _ = model.select(&x, scratch);
    true
}

/// Link fuzzing counts.
#[derive(Default)]
struct LinkCounts {
    frames: u64,
    host_decoded: u64,
    mcu_decoded: u64,
    streams: u64,
}

fn random_host<'a>(rng: &mut Rng, features: &'a [u8], actions: &'a [u8]) -> HostMessage<'a> {
    match rng.below(5) {
        0 => HostMessage::Chunk {
            seq: rng.next() as u32,
            first_of_episode: rng.below(2) == 0,
            features: &features[..rng.below(features.len() + 1)],
            actions: &actions[..rng.below(actions.len() + 1)],
        },
        1 => HostMessage::Tick { step: rng.next() as u32, joints: &[] },
        2 => HostMessage::Late { step: rng.next() as u32 },
        3 => HostMessage::Sync,
        _ => HostMessage::Report,
    }
}

fn random_mcu(rng: &mut Rng) -> McuMessage {
    let q = core::array::from_fn(|_| rng.f32());
    match rng.below(7) {
        0 => McuMessage::Boot(selector_core::link::BootInfo {
            mode: if rng.below(2) == 0 { Mode::Fallback } else { Mode::Adaptive },
            kind: rng.next() as u8,
            dims: core::array::from_fn(|_| rng.next() as u32),
            image_error: rng.next() as u16,
            chunk_len: rng.next() as u16,
            profile: Profile {
                execution: if rng.below(2) == 0 { Execution::Plain } else { Execution::Ensembled },
                features: if rng.below(2) == 0 { FeatureSet::Encoder } else { FeatureSet::EncoderAndChunk },
            },
        }),
        1 => McuMessage::NeedChunk { seq: rng.next() as u32 },
        2 => {
            let mut logits = Logits::new();
            for _ in 0..rng.below(17) {
                let _ = logits.push(rng.f32());
            }
            McuMessage::Decision {
                seq: rng.next() as u32,
                index: rng.next() as u8,
                k: rng.next() as u16,
                logits,
                ticks: rng.next() as u32,
            }
        }
        3 => McuMessage::Target { seq: rng.next() as u32, index: rng.next() as u16, step: rng.next() as u32, q },
        4 => McuMessage::Starved { seq: rng.next() as u32, index: rng.next() as u16, step: rng.next() as u32, q },
        5 => McuMessage::Report(Counters {
            frames_ok: rng.next() as u32,
            select_ticks: rng.next(),
            ..Counters::default()
        }),
        _ => McuMessage::Rejected {
            seq: rng.next() as u32,
            error: rng.next() as u16,
            part: if rng.below(2) == 0 { ChunkPart::Features } else { ChunkPart::Actions },
            index: rng.next() as u32,
        },
    }
}

/// The unframed bytes (direction, postcard, CRC) of a frame, COBS-framed
/// again after `mutate`, with a fresh CRC when `reseal`.
fn reframe(unframed: &mut Vec<u8>, reseal: bool) -> Vec<u8> {
    if reseal && unframed.len() >= 4 {
        let n = unframed.len() - 4;
        let crc = CRC.checksum(&unframed[..n]);
        unframed[n..].copy_from_slice(&crc.to_le_bytes());
    }
    let mut out = vec![0u8; unframed.len() + unframed.len() / 254 + 2];
    let n = cobs::encode(unframed, &mut out);
    out.truncate(n);
    out
}

/// Decodes `frame` both ways and checks the properties; returns (host ok, mcu ok).
fn decode_both(frame: &[u8], sealed_by: Option<u8>) -> (bool, bool) {
    let mut a = frame.to_vec();
    let host = decode_frame::<HostMessage<'_>>(&mut a);
    let host_ok = match host {
        Ok(m) => {
            assert_ne!(sealed_by, Some(MCU_TO_HOST), "an MCU frame decoded as the host message {m:?}");
            round_trip_host(&m);
            true
        }
        Err(_) => false,
    };
    let mut b = frame.to_vec();
    let mcu_ok = match decode_frame::<McuMessage>(&mut b) {
        Ok(m) => {
            assert_ne!(sealed_by, Some(HOST_TO_MCU), "a host frame decoded as the MCU message {m:?}");
            round_trip(&m);
            true
        }
        Err(_) => false,
    };
    assert!(!(host_ok && mcu_ok), "a frame decoded as both sides' messages");
    (host_ok, mcu_ok)
}

fn round_trip(m: &McuMessage) {
    let (mut scratch, mut out) = (vec![0u8; 1 << 14], vec![0u8; (1 << 14) + 128]);
    let frame = encode_frame(m, &mut scratch, &mut out).expect("a decoded message re-encodes").to_vec();
    let mut again = frame[..frame.len() - 1].to_vec();
    let back: McuMessage = decode_frame(&mut again).expect("a re-encoded message decodes");
    // NaN payloads compare unequal; compare the frames instead.
    let (mut s2, mut o2) = (vec![0u8; 1 << 14], vec![0u8; (1 << 14) + 128]);
    assert_eq!(encode_frame(&back, &mut s2, &mut o2).unwrap(), &frame[..], "round trip of {m:?}");
}

fn round_trip_host(m: &HostMessage<'_>) {
    let (mut scratch, mut out) = (vec![0u8; 1 << 14], vec![0u8; (1 << 14) + 128]);
    let frame = encode_frame(m, &mut scratch, &mut out).expect("a decoded message re-encodes").to_vec();
    let mut again = frame[..frame.len() - 1].to_vec();
    let back: HostMessage<'_> = decode_frame(&mut again).expect("a re-encoded message decodes");
    assert_eq!(&back, m, "round trip");
}

fn fuzz_link_once(rng: &mut Rng, counts: &mut LinkCounts) {
    let features: Vec<u8> = (0..64).map(|_| rng.next() as u8).collect();
    let actions: Vec<u8> = (0..128).map(|_| rng.next() as u8).collect();
    let (mut scratch, mut out) = (vec![0u8; 4096], vec![0u8; 4200]);
    let sealed_by = if rng.below(2) == 0 { HOST_TO_MCU } else { MCU_TO_HOST };
    let framed = if sealed_by == HOST_TO_MCU {
        encode_frame(&random_host(rng, &features, &actions), &mut scratch, &mut out)
    } else {
        encode_frame(&random_mcu(rng), &mut scratch, &mut out)
    }
    .expect("encode")
    .to_vec();
    let mut frame = framed[..framed.len() - 1].to_vec();
    // The intact frame decodes on its own side only.
    let (h, m) = decode_both(&frame, Some(sealed_by));
    assert!(h == (sealed_by == HOST_TO_MCU) && m == (sealed_by == MCU_TO_HOST), "an intact frame must decode");
    counts.frames += 1;
    let (frame, sealed) = match rng.below(3) {
        // Mutate the COBS bytes.
        0 => {
            mutate(rng, &mut frame);
            (frame, None)
        }
        // Mutate the unframed bytes (direction, message, CRC), then frame again.
        _ => {
            let mut unframed = frame.clone();
            let n = cobs::decode_in_place(&mut unframed).expect("own frame");
            unframed.truncate(n);
            let touched_tag = {
                let before = unframed.first().copied();
                mutate(rng, &mut unframed);
                unframed.first().copied() != before
            };
            let reseal = rng.below(2) == 0;
            // After a reseal the frame's first byte says who it claims to be from.
            let claimed = if reseal && !touched_tag { Some(sealed_by) } else { None };
            (reframe(&mut unframed, reseal), claimed)
        }
    };
    if frame.contains(&0) {
        // A delimiter inside splits it: feed it through a receiver like the firmware does.
        let mut rx = FrameReceiver::<512>::new();
        for &b in frame.iter().chain([&0u8]) {
            if let Received::Frame(len) = rx.push(b) {
                let part = rx.frame(len).to_vec();
                let (h, m) = decode_both(&part, None);
                counts.host_decoded += h as u64;
                counts.mcu_decoded += m as u64;
            }
        }
        counts.streams += 1;
    } else {
        let (h, m) = decode_both(&frame, sealed);
        counts.host_decoded += h as u64;
        counts.mcu_decoded += m as u64;
    }
    counts.frames += 1;
    // A random byte stream, split by a small receiver.
    if rng.below(8) == 0 {
        let mut rx = FrameReceiver::<64>::new();
        for _ in 0..rng.below(300) {
            let b = if rng.below(16) == 0 { 0 } else { rng.next() as u8 };
            if let Received::Frame(len) = rx.push(b) {
                let part = rx.frame(len).to_vec();
                let (h, m) = decode_both(&part, None);
                counts.host_decoded += h as u64;
                counts.mcu_decoded += m as u64;
            }
        }
        counts.streams += 1;
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let seed: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(0x5eed_cafe);
    let mut rng = Rng(seed | 1);
    let mut scratch = SmallScratch::new();
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let (mut runs, mut decoded) = (0u64, 0u64);
    let mut link = LinkCounts::default();
    let mut seeds: Vec<Vec<u8>> = (0..32).map(|_| valid_image(&mut rng).as_bytes().to_vec()).collect();
    while Instant::now() < deadline {
        // Link frames are cheap; a few per image keep both decoders busy.
        for _ in 0..4 {
            fuzz_link_once(&mut rng, &mut link);
        }
        let mut bytes = match rng.below(8) {
            0 => (0..rng.below(600)).map(|_| rng.next() as u8).collect(),
            _ => seeds[rng.below(seeds.len())].clone(),
        };
        mutate(&mut rng, &mut bytes);
        if rng.below(2) == 0 {
            reseal(&mut bytes);
        }
        if exercise(&bytes, &mut rng, &mut scratch) {
            decoded += 1;
        }
        runs += 1;
        if runs % 4096 == 0 {
            let i = rng.below(seeds.len());
            seeds[i] = valid_image(&mut rng).as_bytes().to_vec();
        }
    }
    println!("fuzz_decode: {runs} image inputs in {seconds} s, {decoded} decoded, no panics");
    println!(
        "fuzz_decode: {} link frames and {} byte streams, decoded {} as host messages and {} as MCU messages, no panics, no frame decoded by the wrong side",
        link.frames, link.streams, link.host_decoded, link.mcu_decoded
    );
}
