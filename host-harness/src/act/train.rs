//! Training ACT (`host-harness train-act`).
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
//!   `--resume`; dropout uses torch's global generator, seeded per step.
//! - **Optimiser.** AdamW written here ([`AdamW`]) so its moments can be
//!   checkpointed; the backbone has its own learning rate.
//! - **Checkpoints.** `OUT/last/` every `checkpoint_every` steps (weights,
//!   config, optimiser moments, `train_state.json`), `OUT/best/` whenever the
//!   validation loss improves. `--resume` restarts from `OUT/last/`, so a
//!   killed run loses at most the steps since it was written.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{nn, Device, Tensor};

use super::config::{Preset, TrainConfig, ACTION_DIM};
use super::model::BACKBONE_PREFIX;
use super::policy::{load_weights, ActPolicy, CheckpointConfig, Normalization, WeightStorage};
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

/// Loss values of one batch.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepLosses {
    /// `l1 + kl_weight * kl`.
    pub loss: f64,
    /// Masked L1 on normalised actions.
    pub l1: f64,
    /// KL term.
    pub kl: f64,
}

/// The loss terms of `batch` under `policy` (normalising inputs and targets).
///
/// # Errors
/// Fails on shape mismatches.
pub fn batch_loss(policy: &ActPolicy, batch: &Batch, train: bool) -> Result<super::model::LossTerms> {
    let device = policy.device();
    let norm = policy.normalization();
    let qpos = norm.normalize_qpos(&batch.qpos.to_device(device));
    let actions = norm.normalize_actions(&batch.actions.to_device(device));
    let is_pad = batch.is_pad.to_device(device);
    let noise = batch.noise.to_device(device);
    let out = policy.model().forward_train(&qpos, &batch.images.to_device(device), &actions, &is_pad, &noise, train)?;
    Ok(policy.model().loss(&out, &actions, &is_pad))
}

/// AdamW with decoupled weight decay (Loshchilov and Hutter), written out so
/// that its moments can be saved and restored. Variables whose name starts
/// with [`BACKBONE_PREFIX`] use `lr_backbone`.
#[derive(Debug)]
pub struct AdamW {
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// One block per variable for [`adamw_update`]'s intermediate values
    /// (not part of the optimiser's state).
    scratch: Vec<Tensor>,
    steps: i64,
    /// Learning rate of the non-backbone variables.
    pub lr: f64,
    /// Learning rate of the backbone variables.
    pub lr_backbone: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

/// One AdamW update of `p` with gradient `g`, in place: `lr` the learning
/// rate, `wd` the decoupled weight decay, `c1` and `c2` the bias corrections
/// `1 - beta^t`, `scratch` a block of `p`'s shape that nothing else reads
/// (the optimiser keeps one per variable). The formula
///
/// ```text
/// m = beta1 m + (1 - beta1) g
/// v = beta2 v + (1 - beta2) g^2
/// p = p (1 - lr wd) - lr (m / c1) / (sqrt(v / c2) + eps)
/// ```
///
/// is evaluated as `p (1 - lr wd) + m / s` with
/// `s = -(c1 / lr) (sqrt(v) / sqrt(c2) + eps)`, so that each line below is
/// one pass over the variable and nothing is allocated: 8 passes, against
/// 15 passes and 4 fresh blocks written out one operation at a time (and
/// PyTorch's single-tensor AdamW: 8 passes, 2 fresh blocks). The values
/// equal the formula's up to rounding (tested against it in f64).
#[allow(clippy::too_many_arguments)]
pub fn adamw_update(
    p: &mut Tensor,
    m: &mut Tensor,
    v: &mut Tensor,
    scratch: &mut Tensor,
    g: &Tensor,
    lr: f64,
    wd: f64,
    c1: f64,
    c2: f64,
) {
    let _ = m.lerp_(g, 1.0 - BETA1); // m + (1 - beta1) (g - m)
    let _ = g.mul_out(scratch, g); // g^2
    let _ = v.lerp_(scratch, 1.0 - BETA2);
    if lr == 0.0 {
        return; // p (1 - 0) - 0: unchanged (and s would divide by zero)
    }
    let _ = v.sqrt_out(scratch);
    *scratch *= -c1 / (lr * c2.sqrt());
    *scratch += -EPS * c1 / lr; // s
    *p *= 1.0 - lr * wd;
    let _ = p.addcdiv_(m, scratch);
}

/// AdamW's first-moment decay.
pub const BETA1: f64 = 0.9;
/// AdamW's second-moment decay.
pub const BETA2: f64 = 0.999;
/// AdamW's denominator epsilon.
pub const EPS: f64 = 1e-8;

impl AdamW {
    /// An optimiser over the trainable variables of `policy`.
    pub fn new(policy: &ActPolicy, lr: f64, lr_backbone: f64, weight_decay: f64) -> Self {
        let mut params: Vec<(String, Tensor)> =
            policy.var_store().variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let scratch = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { params, m, v, scratch, steps: 0, lr, lr_backbone, weight_decay }
    }

    /// Optimiser steps taken.
    pub fn steps(&self) -> i64 {
        self.steps
    }

    /// Backpropagates `loss` and applies one update. The gradients come
    /// straight from the autograd engine rather than being summed into each
    /// variable's zeroed `.grad` (like PyTorch's `zero_grad(set_to_none=True)`):
    /// no clearing pass and no extra add, and the same values, since the
    /// engine sums a variable's contributions before either path sees them.
    pub fn backward_step(&mut self, loss: &Tensor) {
        let vars: Vec<&Tensor> = self.params.iter().map(|(_, p)| p).collect();
        let grads = Tensor::run_backward(&[loss], &vars, false, false);
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        tch::no_grad(|| {
            for (i, ((name, p), g)) in self.params.iter_mut().zip(&grads).enumerate() {
                if !g.defined() {
                    continue; // not used by this loss
                }
                let lr = if name.starts_with(BACKBONE_PREFIX) { self.lr_backbone } else { self.lr };
                adamw_update(p, &mut self.m[i], &mut self.v[i], &mut self.scratch[i], g, lr, self.weight_decay, c1, c2);
            }
        });
    }

    /// Writes the moments to a safetensors file (`m.<var>`, `v.<var>`).
    ///
    /// # Errors
    /// Fails when the file cannot be written.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            tensors.push((format!("m.{name}"), self.m[i].to_device(Device::Cpu)));
            tensors.push((format!("v.{name}"), self.v[i].to_device(Device::Cpu)));
        }
        tensors.push(("steps".to_string(), Tensor::from_slice(&[self.steps])));
        Tensor::write_safetensors(&tensors, path).with_context(|| format!("cannot write {}", path.display()))
    }

    /// Restores the moments written by [`AdamW::save`].
    ///
    /// # Errors
    /// Fails, naming the tensor, when one is missing or of another shape.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let mut map: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| anyhow::anyhow!("{}: cannot read optimiser state: {e}", path.display()))?
            .into_iter()
            .collect();
        for (i, (name, p)) in self.params.iter().enumerate() {
            for (prefix, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("{prefix}.{name}");
                let t = map
                    .remove(&key)
                    .with_context(|| format!("{}: optimiser tensor {key} is missing", path.display()))?;
                ensure!(
                    t.size() == p.size(),
                    "{}: optimiser tensor {key} has shape {:?}, expected {:?}",
                    path.display(),
                    t.size(),
                    p.size()
                );
                *slot = t.to_device(p.device());
            }
        }
        let steps =
            map.remove("steps").with_context(|| format!("{}: optimiser tensor steps is missing", path.display()))?;
        self.steps = steps.int64_value(&[0]);
        Ok(())
    }
}

/// Progress of a run, stored as `train_state.json` beside the last checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps done.
    pub step: usize,
    /// Best validation loss so far.
    pub best_val_loss: Option<f64>,
    /// Step of the best validation loss.
    pub best_step: Option<usize>,
    /// The preset the run uses (a resumed run must use the same one).
    pub preset: Preset,
    /// Hash of the data (a resumed run must use the same data).
    pub data_hash: String,
    /// (step, train losses) every step.
    pub train_history: Vec<(usize, StepLosses)>,
    /// (step, validation loss) at each validation.
    pub val_history: Vec<(usize, f64)>,
    /// The checkpoint the run started from (`--init`), when not from scratch.
    #[serde(default)]
    pub init_from: Option<String>,
}

/// Options of [`train`].
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Architecture and optimisation.
    pub preset: Preset,
    /// Where `last/` and `best/` go (`None`: keep nothing on disk).
    pub out_dir: Option<PathBuf>,
    /// Continue from `out_dir/last/`.
    pub resume: bool,
    /// Where to train.
    pub device: Device,
    /// Show a progress bar.
    pub progress: bool,
    /// Start from the weights of this checkpoint folder (same architecture)
    /// instead of a fresh initialisation; the normalisation still comes from
    /// `data`. Ignored on `resume`.
    pub init_from: Option<PathBuf>,
}

/// What [`train`] returns.
#[derive(Debug)]
pub struct TrainReport {
    /// The trained policy (weights of the last step).
    pub policy: ActPolicy,
    /// The run's state at the end (histories, best validation loss).
    pub state: TrainState,
    /// Training episodes (indices into the data).
    pub train_episodes: Vec<usize>,
    /// Validation episodes (empty: validation used the training episodes).
    pub val_episodes: Vec<usize>,
    /// Mean wall time of the steps run by this call, seconds.
    pub seconds_per_step: f64,
}

/// Sub-folder of the resumable checkpoint.
pub const LAST_DIR: &str = "last";
/// Sub-folder of the best-validation checkpoint.
pub const BEST_DIR: &str = "best";
/// File of the optimiser moments in [`LAST_DIR`].
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// File of the [`TrainState`] in [`LAST_DIR`].
pub const STATE_FILE: &str = "train_state.json";

/// Mean loss over the fixed validation batches (no dropout, fixed noise).
fn validation_loss(policy: &ActPolicy, data: &DataSet, episodes: &[usize], cfg: &TrainConfig, k: usize) -> Result<f64> {
    let mut sum = 0.0;
    for i in 0..cfg.val_batches {
        let latent = policy.config().latent_dim as usize;
        let batch =
            sample_batch(data, episodes, cfg.batch_size, k, latent, &mut batch_rng(cfg.seed ^ 0x5641_4c49, i as u64));
        tch::manual_seed((cfg.seed ^ 0x5641_4c49).wrapping_add(i as u64) as i64);
        let terms = tch::no_grad(|| batch_loss(policy, &batch, false))?;
        sum += terms.total.double_value(&[]);
    }
    Ok(sum / cfg.val_batches as f64)
}

fn checkpoint_info(
    policy: &ActPolicy,
    data: &DataSet,
    cfg: &TrainConfig,
    state: &TrainState,
    val_loss: Option<f64>,
) -> CheckpointConfig {
    let step = state.step;
    let mut info = CheckpointConfig::new(policy.config().clone(), policy.normalization().clone());
    info.weights = if cfg.f16_weights { WeightStorage::F16 } else { WeightStorage::F32 };
    info.task = data.task.clone();
    info.data_hash = data.hash.clone();
    info.data_seeds = data.seeds.clone();
    info.seed = cfg.seed;
    info.step = step;
    info.val_loss = val_loss;
    info.init_from = state.init_from.clone();
    info
}

/// Copies every variable of `src` into `dst` by name. A convolution that
/// `dst` has widened along its input channels (a backbone's first layer with
/// coordinate channels: [C, 5, k, k] from [C, 3, k, k]) keeps the source's
/// filters on the first channels and starts the new ones at zero, so the
/// widened network computes exactly what the source did.
///
/// # Errors
/// Names a tensor `src` lacks or whose shape cannot be carried over.
pub fn copy_weights(dst: &nn::VarStore, src: &nn::VarStore) -> Result<()> {
    let source = src.variables();
    tch::no_grad(|| {
        for (name, mut target) in dst.variables() {
            let from = source.get(&name).with_context(|| format!("the checkpoint has no tensor {name}"))?;
            let (want, have) = (target.size(), from.size());
            if want == have {
                target.copy_(from);
            } else if want.len() == 4
                && have.len() == 4
                && want[0] == have[0]
                && want[2..] == have[2..]
                && want[1] > have[1]
            {
                let _ = target.zero_();
                target.narrow(1, 0, have[1]).copy_(from);
            } else {
                bail!("tensor {name} is {have:?} in the checkpoint but {want:?} in the model");
            }
        }
        Ok(())
    })
}

/// Writes `dir` via a temporary sibling folder renamed into place.
fn write_dir_atomically(dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = dir.file_name().context("checkpoint folder has no name")?.to_string_lossy().to_string();
    let tmp = dir.with_file_name(format!(".{name}.partial"));
    let old = dir.with_file_name(format!(".{name}.old"));
    let _ = std::fs::remove_dir_all(&tmp);
    write(&tmp)?;
    if dir.exists() {
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(dir, &old)?;
    }
    std::fs::rename(&tmp, dir)?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Trains ACT on `data` as `options` say (see the module docs).
///
/// # Errors
/// Fails on invalid settings, on a `--resume` whose preset or data differ
/// from the run's, or when a checkpoint cannot be written.
pub fn train(data: &DataSet, options: &TrainOptions) -> Result<TrainReport> {
    let preset = &options.preset;
    let (mc, tc) = (&preset.model, &preset.train);
    mc.validate()?;
    tc.validate()?;
    let e0 = &data.episodes[0];
    ensure!(
        (e0.height as i64, e0.width as i64) == (mc.image_height, mc.image_width),
        "the data has {}x{} images but the model takes {}x{}",
        e0.height,
        e0.width,
        mc.image_height,
        mc.image_width
    );
    let (train_eps, val_eps) = split_episodes(data.episodes.len(), tc.val_fraction, tc.seed);
    let val_set = if val_eps.is_empty() { train_eps.clone() } else { val_eps.clone() };
    let k = mc.chunk_size as usize;
    let total = tc.total_steps(train_eps.len());

    tch::manual_seed(tc.seed as i64);
    let policy = ActPolicy::new(mc, data.normalization(&train_eps)?, options.device)?;
    let mut init_note = None;
    if let (Some(init), false) = (&options.init_from, options.resume) {
        let (source, info) = ActPolicy::load(init, options.device)
            .with_context(|| format!("--init: cannot load the checkpoint {}", init.display()))?;
        // Dropout changes no shape, and coordinate channels only widen the
        // first convolution (see `copy_weights`).
        let shapes = |c: &super::ActConfig| super::ActConfig { dropout: 0.0, coord_channels: false, ..c.clone() };
        ensure!(
            shapes(source.config()) == shapes(mc),
            "--init: {} has another architecture than the preset's [model]",
            init.display()
        );
        copy_weights(policy.var_store(), source.var_store())
            .with_context(|| format!("--init: cannot start from {}", init.display()))?;
        init_note = Some(format!("{} (step {}, data {})", init.display(), info.step, info.data_hash));
    }
    let mut opt = AdamW::new(&policy, tc.lr, tc.lr_backbone, tc.weight_decay);
    let mut state = TrainState {
        step: 0,
        best_val_loss: None,
        best_step: None,
        preset: preset.clone(),
        data_hash: data.hash.clone(),
        train_history: Vec::new(),
        val_history: Vec::new(),
        init_from: init_note,
    };
    let last_dir = options.out_dir.as_ref().map(|d| d.join(LAST_DIR));
    let best_dir = options.out_dir.as_ref().map(|d| d.join(BEST_DIR));
    if options.resume {
        let last = last_dir.as_ref().context("--resume needs an output folder")?;
        let state_path = last.join(STATE_FILE);
        if !state_path.exists() {
            bail!("cannot resume: {} does not exist (no checkpoint written yet)", state_path.display());
        }
        let saved: TrainState = serde_json::from_str(&std::fs::read_to_string(&state_path)?)
            .with_context(|| format!("{}: bad training state", state_path.display()))?;
        // Only the training length may change: extending a finished run is a
        // continuation, anything else would be a different run.
        let same_length = |p: &Preset| {
            let mut p = p.clone();
            (p.train.epochs, p.train.max_steps) = (preset.train.epochs, preset.train.max_steps);
            p
        };
        ensure!(
            same_length(&saved.preset) == *preset,
            "cannot resume: the run in {} used another preset (only --steps may change)",
            last.display()
        );
        ensure!(
            saved.data_hash == data.hash,
            "cannot resume: the run in {} used other data (hash {})",
            last.display(),
            saved.data_hash
        );
        let (loaded, _) = ActPolicy::load(last, options.device)?;
        ensure!(loaded.normalization() == policy.normalization(), "cannot resume: the normalisation differs");
        load_weights(policy.var_store(), &last.join(super::policy::WEIGHTS_FILE))?;
        opt.load(&last.join(OPTIMIZER_FILE))?;
        state = saved;
        state.preset = preset.clone();
    }

    let bar = if options.progress { ProgressBar::new(total as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("train-act [{bar:30}] {pos}/{len} ({elapsed}, eta {eta}) {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_position(state.step as u64);
    let started = Instant::now();
    let first_step = state.step;
    let mut last_val = state.val_history.last().map(|v| v.1);
    while state.step < total {
        let batch = sample_batch_from(
            data,
            &train_eps,
            tc.batch_size,
            k,
            mc.latent_dim as usize,
            EarlyStarts { fraction: tc.early_start_fraction, steps: tc.early_start_steps },
            &mut batch_rng(tc.seed, state.step as u64),
        );
        tch::manual_seed(tc.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(state.step as u64) as i64);
        let terms = batch_loss(&policy, &batch, true)?;
        let scale = tc.lr_scale(state.step, total);
        (opt.lr, opt.lr_backbone) = (tc.lr * scale, tc.lr_backbone * scale);
        opt.backward_step(&terms.total);
        let losses = StepLosses {
            loss: terms.total.double_value(&[]),
            l1: terms.l1.double_value(&[]),
            kl: terms.kl.double_value(&[]),
        };
        ensure!(losses.loss.is_finite(), "step {}: the loss is not finite ({})", state.step, losses.loss);
        state.step += 1;
        state.train_history.push((state.step, losses));

        if state.step % tc.validate_every == 0 || state.step == total {
            let val = validation_loss(&policy, data, &val_set, tc, k)?;
            state.val_history.push((state.step, val));
            last_val = Some(val);
            if state.best_val_loss.is_none_or(|b| val < b) {
                state.best_val_loss = Some(val);
                state.best_step = Some(state.step);
                if let Some(dir) = &best_dir {
                    let info = checkpoint_info(&policy, data, tc, &state, Some(val));
                    write_dir_atomically(dir, |tmp| policy.save(tmp, &info))?;
                }
            }
        }
        if state.step % tc.checkpoint_every == 0 || state.step == total {
            if let Some(dir) = &last_dir {
                let info = checkpoint_info(&policy, data, tc, &state, last_val);
                write_dir_atomically(dir, |tmp| {
                    policy.save(tmp, &info)?;
                    opt.save(&tmp.join(OPTIMIZER_FILE))?;
                    std::fs::write(tmp.join(STATE_FILE), serde_json::to_string(&state)?)?;
                    Ok(())
                })?;
            }
        }
        let val_text = last_val.map_or("-".to_string(), |v| format!("{v:.4}"));
        let summary =
            format!("loss {:.4} l1 {:.4} kl {:.4} val {val_text} lr {:.1e}", losses.loss, losses.l1, losses.kl, opt.lr);
        // Without a terminal (a background run's log) the bar is hidden: log
        // one line per checkpoint instead.
        if options.progress && bar.is_hidden() && state.step % tc.checkpoint_every == 0 {
            let rate = started.elapsed().as_secs_f64() / (state.step - first_step) as f64;
            eprintln!("train-act step {}/{total} {summary} ({rate:.3} s/step)", state.step);
        }
        bar.set_message(summary);
        bar.inc(1);
    }
    bar.finish();
    let ran = state.step - first_step;
    let seconds_per_step = if ran > 0 { started.elapsed().as_secs_f64() / ran as f64 } else { 0.0 };
    Ok(TrainReport { policy, state, train_episodes: train_eps, val_episodes: val_eps, seconds_per_step })
}

/// Loads the data of `dir` at the preset's image size and trains.
///
/// # Errors
/// See [`DataSet::load`] and [`train`].
pub fn train_from_dir(data_dir: &Path, options: &TrainOptions) -> Result<TrainReport> {
    let m = &options.preset.model;
    let data = DataSet::load(data_dir, m.image_height as usize, m.image_width as usize)?;
    train(&data, options)
}
