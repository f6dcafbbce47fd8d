//! Time-boxed fuzzer for the image decoder: `cargo run --release -p selector-core
//! --features std --example fuzz_decode -- SECONDS [SEED]` (or `cargo xtask fuzz`).
//!
//! Feeds the decoder random bytes and mutated valid images, half of them with the
//! CRC re-sealed so the mutation reaches the checks behind it. Any image that
//! decodes is then run on random and hostile inputs. A panic fails the run.

use std::time::{Duration, Instant};

use selector_core::encode::{
    calibrate, encode_f32, encode_q8, AlignedImage, DenseParams, NormalizationParams, SelectorParams,
};
use selector_core::image::CRC;
use selector_core::Model;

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
    SelectorParams { chunk_len: 100, candidates, normalization, layers }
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

fn main() {
    let mut args = std::env::args().skip(1);
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let seed: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(0x5eed_cafe);
    let mut rng = Rng(seed | 1);
    let mut scratch = SmallScratch::new();
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let (mut runs, mut decoded) = (0u64, 0u64);
    let mut seeds: Vec<Vec<u8>> = (0..32).map(|_| valid_image(&mut rng).as_bytes().to_vec()).collect();
    while Instant::now() < deadline {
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
    println!("fuzz_decode: {runs} inputs in {seconds} s, {decoded} decoded, no panics");
}
