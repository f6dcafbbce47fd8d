//! Training data of ACT: the episodes of a folder, the split by episode,
//! and seeded batch sampling.
//!
//! - **Data.** All `episode_{i}.hdf5` of a folder, images resized to the
//!   model's size on load ([`DataSet`]); a SHA-256 over qpos, actions and the
//!   resized images identifies the data in the checkpoint.
//! - **Split.** By episode: a seeded shuffle, `val_fraction` of the episodes
//!   (at least one when there are two or more) held out ([`split_episodes`]).
//! - **Samples.** Each sample picks a training episode and a start step t
//!   uniformly; its target is actions t .. t + K, padded with zeros past the
//!   episode end and marked in the padding mask ([`sample_batch`]). Batch
//!   `s` is drawn from ChaCha8 seeded with the training seed, stream `s`,
//!   so the same seed gives the same batches (and CVAE noise), also after
//!   `--resume`.

use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};
use tch::Tensor;

use super::config::ACTION_DIM;
use super::policy::Normalization;
use crate::dataset::{read_episode, Episode};

/// Episodes loaded for training, with their identity.
#[derive(Debug)]
pub struct DataSet {
    /// The episodes, in file index order.
    pub episodes: Vec<Episode>,
    /// Demonstration seeds from the episodes' metadata (where present).
    pub seeds: Vec<u64>,
    /// Task id from the metadata of the first episode (empty when absent).
    pub task: String,
    /// SHA-256 (hex) over every episode's qpos, actions and images.
    pub hash: String,
}

impl DataSet {
    /// Wraps in-memory episodes (all at the same image size).
    ///
    /// # Errors
    /// Fails when there are no episodes or one is inconsistent.
    pub fn from_episodes(episodes: Vec<Episode>) -> Result<Self> {
        ensure!(!episodes.is_empty(), "no episodes to train on");
        let mut hasher = Sha256::new();
        for (i, e) in episodes.iter().enumerate() {
            e.validate().with_context(|| format!("episode {i}"))?;
            ensure!(
                (e.height, e.width) == (episodes[0].height, episodes[0].width),
                "episode {i} has {}x{} images, episode 0 {}x{}",
                e.height,
                e.width,
                episodes[0].height,
                episodes[0].width
            );
            hasher.update((e.len() as u64).to_le_bytes());
            for rows in [&e.qpos, &e.action] {
                for r in rows.iter() {
                    for v in r {
                        hasher.update(v.to_le_bytes());
                    }
                }
            }
            hasher.update(&e.images);
        }
        let hash = format!("{:x}", hasher.finalize());
        let seeds = episodes.iter().filter_map(|e| e.metadata.as_ref().map(|m| m.seed)).collect();
        let task = episodes[0].metadata.as_ref().map(|m| m.task_id.clone()).unwrap_or_default();
        Ok(Self { episodes, seeds, task, hash })
    }

    /// Loads `episode_0.hdf5`, `episode_1.hdf5`, ... of `dir` (in index
    /// order) with images resized to `height` x `width`.
    ///
    /// # Errors
    /// Fails when the folder has no episodes or one cannot be read.
    pub fn load(dir: &Path, height: usize, width: usize) -> Result<Self> {
        let mut files: Vec<(usize, PathBuf)> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot list {}", dir.display()))?
            .filter_map(|entry| {
                let path = entry.ok()?.path();
                let name = path.file_name()?.to_str()?;
                let index = name.strip_prefix("episode_")?.strip_suffix(".hdf5")?.parse().ok()?;
                Some((index, path))
            })
            .collect();
        ensure!(!files.is_empty(), "{} holds no episode_<i>.hdf5 files", dir.display());
        files.sort();
        let episodes = files.iter().map(|(_, p)| read_episode(p, Some((height, width)))).collect::<Result<Vec<_>>>()?;
        Self::from_episodes(episodes)
    }

    /// The normalisation over the given episodes' steps.
    ///
    /// # Errors
    /// See [`Normalization::from_rows`].
    pub fn normalization(&self, episodes: &[usize]) -> Result<Normalization> {
        let eps: Vec<&Episode> = episodes.iter().map(|&i| &self.episodes[i]).collect();
        Normalization::from_rows(eps.iter().flat_map(|e| e.qpos.iter()), eps.iter().flat_map(|e| e.action.iter()))
    }
}

/// Splits episode indices 0..n into (train, validation) by a seeded shuffle:
/// `round(n * val_fraction)` validation episodes, at least 1 when
/// `val_fraction > 0` and n >= 2, none when n < 2. Both lists are sorted.
pub fn split_episodes(n: usize, val_fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let n_val =
        if n < 2 || val_fraction <= 0.0 { 0 } else { ((n as f64 * val_fraction).round() as usize).clamp(1, n - 1) };
    let (mut val, mut train) = (order[..n_val].to_vec(), order[n_val..].to_vec());
    val.sort_unstable();
    train.sort_unstable();
    (train, val)
}

/// One batch, in raw (not normalised) units.
#[derive(Debug)]
pub struct Batch {
    /// qpos at the start steps [B, 14] f32.
    pub qpos: Tensor,
    /// `top` frames at the start steps [B, H, W, 3] uint8.
    pub images: Tensor,
    /// Target actions [B, K, 14] f32 (zeros where padded).
    pub actions: Tensor,
    /// Padding mask [B, K] bool: true past the episode end.
    pub is_pad: Tensor,
    /// Standard-normal noise of the CVAE's latent sample [B, L] f32.
    pub noise: Tensor,
    /// (episode, start step) of each sample.
    pub samples: Vec<(usize, usize)>,
}

/// `n` standard-normal values from `rng` (Box-Muller).
pub fn standard_normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let u1: f64 = 1.0 - rng.gen::<f64>(); // (0, 1]
            let u2: f64 = rng.gen();
            ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
        })
        .collect()
}

/// The RNG of batch `stream` for `seed` (ChaCha8, one stream per batch).
pub fn batch_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Draws `batch_size` samples from `episodes` (indices into `data`): a
/// uniform episode, then a uniform start step, targets padded to `k` steps;
/// then `latent_dim` standard-normal values per sample (the CVAE's noise),
/// all from `rng`.
pub fn sample_batch(
    data: &DataSet,
    episodes: &[usize],
    batch_size: usize,
    k: usize,
    latent_dim: usize,
    rng: &mut ChaCha8Rng,
) -> Batch {
    sample_batch_from(data, episodes, batch_size, k, latent_dim, EarlyStarts::default(), rng)
}

/// How often a sample starts near its episode's beginning (see
/// [`TrainConfig::early_start_fraction`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EarlyStarts {
    /// Share of samples whose start step is drawn from the first `steps`.
    pub fraction: f64,
    /// How many first steps count as early.
    pub steps: usize,
}

/// [`sample_batch`] with a share of early start steps. With
/// `early.fraction == 0` it draws exactly what [`sample_batch`] draws.
pub fn sample_batch_from(
    data: &DataSet,
    episodes: &[usize],
    batch_size: usize,
    k: usize,
    latent_dim: usize,
    early: EarlyStarts,
    rng: &mut ChaCha8Rng,
) -> Batch {
    let samples: Vec<(usize, usize)> = (0..batch_size)
        .map(|_| {
            let e = episodes[rng.gen_range(0..episodes.len())];
            let len = data.episodes[e].len();
            let early_start = early.fraction > 0.0 && early.steps > 0 && rng.gen_bool(early.fraction.min(1.0));
            let end = if early_start { early.steps.min(len) } else { len };
            (e, rng.gen_range(0..end))
        })
        .collect();
    let noise = standard_normal(rng, batch_size * latent_dim);
    make_batch(data, &samples, k, &noise)
}

/// The batch of the given (episode, start step) samples with `k`-step
/// targets and latent `noise` (B * L values, row-major).
///
/// # Panics
/// When `noise` is not a whole number of rows per sample.
pub fn make_batch(data: &DataSet, samples: &[(usize, usize)], k: usize, noise: &[f32]) -> Batch {
    assert_eq!(noise.len() % samples.len().max(1), 0, "noise must hold the same number of values per sample");
    let first = &data.episodes[samples[0].0];
    let (h, w) = (first.height as i64, first.width as i64);
    let b = samples.len();
    let mut qpos = Vec::with_capacity(b * 14);
    let mut images = Vec::with_capacity(b * (h * w * 3) as usize);
    let mut actions = vec![0f32; b * k * 14];
    let mut is_pad = vec![true; b * k];
    for (i, &(e, t)) in samples.iter().enumerate() {
        let ep = &data.episodes[e];
        qpos.extend_from_slice(&ep.qpos[t]);
        images.extend_from_slice(ep.frame(t));
        for (j, row) in ep.action[t..].iter().take(k).enumerate() {
            actions[(i * k + j) * 14..(i * k + j + 1) * 14].copy_from_slice(row);
            is_pad[i * k + j] = false;
        }
    }
    let (b, k) = (b as i64, k as i64);
    Batch {
        qpos: Tensor::from_slice(&qpos).view([b, 14]),
        images: Tensor::from_slice(&images).view([b, h, w, 3]),
        actions: Tensor::from_slice(&actions).view([b, k, ACTION_DIM]),
        is_pad: Tensor::from_slice(&is_pad).view([b, k]),
        noise: Tensor::from_slice(noise).view([b, -1]),
        samples: samples.to_vec(),
    }
}
