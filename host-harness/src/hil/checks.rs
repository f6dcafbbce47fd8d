//! Host-vs-firmware checks shared by the tests and `cargo xtask fw-report`.
// direct-writes: flash binaries in the system temp dir, named by process id, for QEMU to boot

use std::path::PathBuf;

use super::{firmware, flash::build_flash_image, Mcu, McuOptions};
use anyhow::{bail, Result};
use selector_core::encode::AlignedImage;
use selector_core::limits::{FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT, PAPER_CANDIDATES, PAPER_CHUNK_LEN};
use selector_core::link::ACTION_DIM;
use selector_core::{Execution, FeatureSet, Kind, Model, Profile, Scratch};

use selector_core::testkit::{encode, features, random_params, Rng};

/// A flash binary on disk: firmware plus an optional image.
pub fn write_flash(image: Option<&[u8]>, name: &str) -> Result<PathBuf> {
    let elf = firmware::elf("firmware-sim")?;
    let bytes = build_flash_image(&elf, image)?;
    let dir = std::env::temp_dir().join(format!("ksel-hil-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join(format!("{name}.bin"));
    std::fs::write(&path, bytes)?;
    Ok(path)
}

/// Result of a bit-exactness run.
#[derive(Debug, Clone, Copy, Default)]
pub struct BitExact {
    /// Feature vectors compared.
    pub vectors: usize,
    /// Vectors whose logits differed in any bit.
    pub mismatches: usize,
    /// Vectors whose greedy k' differed.
    pub decision_mismatches: usize,
    /// Mean SysTick ticks per decision on the MCU.
    pub mean_ticks: f64,
    /// Multiply-accumulates per decision.
    pub macs: u64,
    /// Image bytes.
    pub image_bytes: usize,
    /// The firmware's stack high-water mark after the run, in bytes.
    pub stack_high_water: u32,
}

/// Candidate lengths for bit-exactness runs, with K = 6: each vector then
/// costs a short chunk and at most 6 ticks on the link. Logits do not depend
/// on the candidate values or K.
pub const SHORT_CANDIDATES: [u16; 6] = [1, 2, 3, 4, 5, 6];

/// Sends `n` random feature vectors through the firmware and the host core and
/// compares every logit bit for bit.
pub fn bit_exact(kind: Kind, d: usize, h: usize, n: usize, seed: u64) -> Result<BitExact> {
    let mut rng = Rng(seed | 1);
    let chunk_len = 6u16;
    let params = random_params(&mut rng, d, h, &SHORT_CANDIDATES, chunk_len);
    let calibration = features(&mut rng, &params, 128);
    let image = encode(&params, kind, &calibration);
    let vectors = features(&mut rng, &params, n);
    bit_exact_on(&image, &vectors, &format!("bitexact-{kind:?}-{d}x{h}"))
}

/// Sends the given feature vectors (for instance ones recorded from ACT
/// rollouts) through the firmware booted with `image` and through the host
/// core (with the firmware's limits), and compares every logit bit for bit.
pub fn bit_exact_on(image: &AlignedImage, vectors: &[Vec<f32>], name: &str) -> Result<BitExact> {
    let host = Model::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::decode(image.as_bytes())?;
    let mut scratch = Box::new(Scratch::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::new());
    let flash = write_flash(Some(image.as_bytes()), name)?;
    let mut mcu = Mcu::spawn(&flash, McuOptions::default())?;
    if mcu.boot.mode != selector_core::link::Mode::Adaptive {
        bail!("firmware refused the image: {:?}", mcu.boot);
    }
    let actions = vec![[0.25f32; ACTION_DIM]; host.header().chunk_len as usize];
    let mut out = BitExact { macs: host.header().macs(), image_bytes: image.as_bytes().len(), ..Default::default() };
    let mut ticks = 0u64;
    for (seq, x) in vectors.iter().enumerate() {
        let want = host.select(x, &mut scratch)?;
        let got = mcu.chunk(seq as u32, seq == 0, x, &actions)?;
        out.vectors += 1;
        ticks += got.ticks as u64;
        let same = got.logits.len() == want.logits.len()
            && got.logits.iter().zip(&want.logits).all(|(a, b)| a.to_bits() == b.to_bits());
        if !same {
            out.mismatches += 1;
        }
        if got.k != want.k {
            out.decision_mismatches += 1;
        }
        mcu.finish_chunk(got.target.step)?;
    }
    out.stack_high_water = mcu.report()?.stack_high_water;
    out.mean_ticks = ticks as f64 / out.vectors.max(1) as f64;
    Ok(out)
}

/// Runs `chunks` random K = 100 chunks through the firmware booted with a
/// random ensembled image on encoder and chunk features (`kind`, the paper's
/// candidates, D = `encoder_dim` + 18, H = `h`) and returns the firmware's
/// stack high-water mark: the executor's other path (chunk features from the
/// wire bytes, ensembled targets), beside the plain one [`bit_exact`]
/// measures.
///
/// # Errors
/// A link or image failure, or a decision whose logits differ from the host's.
pub fn ensembled_stack(kind: Kind, encoder_dim: usize, h: usize, chunks: usize, seed: u64) -> Result<u32> {
    let mut rng = Rng(seed | 1);
    let profile = Profile { execution: Execution::Ensembled, features: FeatureSet::EncoderAndChunk };
    let d = encoder_dim + profile.features.chunk_inputs(PAPER_CANDIDATES.len());
    let mut params = random_params(&mut rng, d, h, &PAPER_CANDIDATES, PAPER_CHUNK_LEN);
    params.profile = profile;
    let calibration = features(&mut rng, &params, 128);
    let image = encode(&params, kind, &calibration);
    let host = Model::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::decode(image.as_bytes())?;
    let mut scratch = Box::new(Scratch::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::new());
    let flash = write_flash(Some(image.as_bytes()), &format!("stack-ensembled-{kind:?}"))?;
    let mut mcu = Mcu::spawn(&flash, McuOptions::default())?;
    mcu.expect_profile(profile)?;
    let mut input = vec![0.0f32; d];
    for seq in 0..chunks {
        let rows: Vec<[f32; ACTION_DIM]> =
            (0..PAPER_CHUNK_LEN).map(|_| std::array::from_fn(|_| rng.normal())).collect();
        let encoder = features(&mut rng, &params, 1).remove(0)[..encoder_dim].to_vec();
        let want = host.select(host.input_for(&encoder, &rows, &mut input)?, &mut scratch)?;
        let got = mcu.chunk(seq as u32, seq == 0, &encoder, &rows)?;
        if got.logits.iter().zip(&want.logits).any(|(a, b)| a.to_bits() != b.to_bits()) || got.k != want.k {
            bail!("ensembled {kind:?} chunk {seq}: the MCU decided {:?}, the host {:?}", got.logits, want.logits);
        }
        mcu.finish_chunk(got.target.step)?;
    }
    Ok(mcu.report()?.stack_high_water)
}

/// Reads recorded selector inputs: the `features` tensor [N, D] f32 of a
/// safetensors file (as `train-selector` writes it).
///
/// # Errors
/// Fails, naming the file, when it is unreadable or has no 2-D f32 `features`.
pub fn read_features(path: &std::path::Path) -> Result<Vec<Vec<f32>>> {
    use anyhow::Context;
    let tensors = tch::Tensor::read_safetensors(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, t) = tensors
        .into_iter()
        .find(|(n, _)| n == "features")
        .with_context(|| format!("{} has no `features` tensor", path.display()))?;
    let size = t.size();
    if size.len() != 2 || t.kind() != tch::Kind::Float {
        bail!("{}: `features` must be [N, D] f32, found {size:?} {:?}", path.display(), t.kind());
    }
    let flat = Vec::<f32>::try_from(t.flatten(0, -1))?;
    Ok(flat.chunks_exact(size[1] as usize).map(<[f32]>::to_vec).collect())
}
