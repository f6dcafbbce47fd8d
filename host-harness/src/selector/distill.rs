//! `host-harness distill-selector`: a selector trained on the rollout
//! oracle's branch outcomes ([`super::labels`]) instead of PPO returns.
//!
//! At each labelled decision every candidate k' was tried from the same
//! state with the same continuation, so the label is, per candidate,
//! whether its branch succeeded. The actor learns those success odds:
//!
//! ```text
//! logit_c(x) ~ log P(branch c succeeds | x) - log P(it fails | x)
//! target_c   = eps + (1 - 2 eps) * success_c       (label smoothing eps)
//! loss       = mean over decisions and candidates of BCE(logit_c(x), target_c)
//! ```
//!
//! Smoothing bounds the logits near +-log((1 - eps) / eps), so candidates
//! that all succeed get about the same logit and the length bias below,
//! not training noise, decides between them.
//!
//! The image then picks `argmax_c logit_c(x) + length_bias * k'_c / K`:
//! the candidate most likely to succeed, and where several are about as
//! likely (free space), the longest, which spends fewer queries. The bias
//! sets the query budget, like a Lagrangian price; it is added to the
//! head's bias, so the image is an ordinary selector image that the host and
//! the firmware run unchanged.
//!
//! The network is the PPO actor's (three Linear -> ReLU -> Dropout blocks,
//! a categorical head, the features normalised by their training mean and
//! std). Every fifth episode is held out; the epoch with the lowest
//! held-out loss is kept. The run folder is a selector checkpoint, so
//! `host-harness export` writes its image, plus `distill.json` (the
//! settings and the per-epoch log).

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Reduction, Tensor};

use super::checkpoint::{SelectorCheckpoint, FEATURE_MEMORY};
use super::config::SelectorTrainConfig;
use super::labels::LabelsDoc;
use super::network::{feature_moments, SelectorNet};
use crate::execution::ExecutionMode;
use crate::optim::AdamW;

/// The distillation's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillConfig {
    /// Hidden width H.
    pub hidden_dim: usize,
    /// Dropout in the hidden blocks while training.
    pub dropout: f64,
    /// Passes over the training decisions.
    pub epochs: usize,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// Decisions per minibatch.
    pub batch_size: usize,
    /// Label smoothing eps: targets eps and 1 - eps instead of 0 and 1.
    pub label_smoothing: f32,
    /// Added to candidate c's logit in the image: `length_bias * k'_c / K`.
    pub length_bias: f32,
    /// Whether the input adds the chunk features after the encoder features.
    pub chunk_features: bool,
    /// Seeds the initialisation, dropout and minibatch order.
    pub seed: u64,
}

impl Default for DistillConfig {
    fn default() -> Self {
        DistillConfig {
            hidden_dim: 64,
            dropout: 0.1,
            epochs: 200,
            learning_rate: 1e-3,
            weight_decay: 1e-2,
            batch_size: 64,
            label_smoothing: 0.05,
            length_bias: 0.5,
            chunk_features: false,
            seed: 1,
        }
    }
}

/// One epoch's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean training loss over the epoch's minibatches.
    pub train_loss: f64,
    /// Loss on the held-out decisions (dropout off), if any are held out.
    pub holdout_loss: Option<f64>,
    /// Held-out decisions where some branch succeeded but the image's pick
    /// (bias included) failed, over those where some branch succeeded.
    pub holdout_miss_rate: Option<f64>,
}

/// `distill.json`: what the run was trained from and how.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DistillLog {
    /// The settings.
    pub config: DistillConfig,
    /// The labels files.
    pub labels: Vec<PathBuf>,
    /// Training and held-out decisions.
    pub decisions: (usize, usize),
    /// The epoch whose weights were kept.
    pub kept_epoch: usize,
    /// The baseline a state-dependent pick must beat: the one candidate
    /// that succeeds most often on the training decisions, and its held-out
    /// miss rate (as [`EpochLog::holdout_miss_rate`]).
    pub constant_choice: (u16, Option<f64>),
    /// Per-epoch numbers.
    pub epochs: Vec<EpochLog>,
}

/// The distilled run's file beside the checkpoint's.
pub const LOG: &str = "distill.json";

/// Decisions as tensors: inputs `[N, D]` and per-candidate success `[N, C]`.
struct Decisions {
    x: Vec<f32>,
    y: Vec<f32>,
    n: usize,
}

impl Decisions {
    fn tensors(&self, d: usize, c: usize) -> (Tensor, Tensor) {
        let x = Tensor::from_slice(&self.x).reshape([self.n as i64, d as i64]);
        let y = Tensor::from_slice(&self.y).reshape([self.n as i64, c as i64]);
        (x, y)
    }
}

/// Splits the labels into training and held-out decisions (every fifth
/// episode by seed order held out); targets smoothed by `eps`.
fn split(docs: &[LabelsDoc], chunk_features: bool, eps: f32) -> (Decisions, Decisions) {
    let mut episodes: Vec<_> = docs.iter().flat_map(|d| &d.episodes).collect();
    episodes.sort_by_key(|e| e.record.seed);
    let mut parts =
        [Decisions { x: Vec::new(), y: Vec::new(), n: 0 }, Decisions { x: Vec::new(), y: Vec::new(), n: 0 }];
    for (i, e) in episodes.iter().enumerate() {
        let part = &mut parts[usize::from(i % 5 == 4)];
        for d in &e.decisions {
            part.x.extend_from_slice(&d.features);
            if chunk_features {
                part.x.extend_from_slice(&d.chunk_features);
            }
            part.y.extend(d.outcomes.iter().map(|o| if o.success { 1.0 - eps } else { eps }));
            part.n += 1;
        }
    }
    let [train, holdout] = parts;
    (train, holdout)
}

/// The image's per-candidate bias: `length_bias * k'_c / K`.
fn length_bias(config: &DistillConfig, candidates: &[u16], chunk_len: u16) -> Vec<f32> {
    candidates.iter().map(|&k| config.length_bias * k as f32 / chunk_len as f32).collect()
}

/// Of the decisions where some branch succeeded (`success` `[N, C]`, 0 or
/// 1), the share where the pick failed (`picked` `[N]`: the pick's success).
fn miss_rate(success: &Tensor, picked: &Tensor) -> f64 {
    let solvable = success.amax(-1, false);
    let failed = picked.ones_like() - picked;
    let misses = (&solvable * failed).sum(Kind::Double).double_value(&[]);
    let solvable = solvable.sum(Kind::Double).double_value(&[]);
    if solvable > 0.0 {
        misses / solvable
    } else {
        0.0
    }
}

/// Held-out loss and miss rate of `net` (dropout off), the bias included in the pick.
fn evaluate(net: &SelectorNet, x: &Tensor, y: &Tensor, bias: &Tensor) -> (f64, f64) {
    tch::no_grad(|| {
        let logits = net.logits(x, false);
        let loss = logits.binary_cross_entropy_with_logits::<Tensor>(y, None, None, Reduction::Mean).double_value(&[]);
        let success = y.gt(0.5).to_kind(Kind::Float);
        let pick = (&logits + bias).argmax(-1, true);
        (loss, miss_rate(&success, &success.gather(-1, &pick, false).squeeze_dim(-1)))
    })
}

/// The candidate with the most training successes, and its held-out miss
/// rate (`None` without held-out decisions).
fn constant_choice(y: &Tensor, hy: &Tensor, holdout: usize) -> (usize, Option<f64>) {
    tch::no_grad(|| {
        let index = y.gt(0.5).to_kind(Kind::Float).sum_dim_intlist(0, false, Kind::Float).argmax(0, false);
        let c = index.int64_value(&[]) as usize;
        let miss = (holdout > 0).then(|| {
            let success = hy.gt(0.5).to_kind(Kind::Float);
            miss_rate(&success, &success.select(1, c as i64))
        });
        (c, miss)
    })
}

/// Checks that the label files are of one task, ACT and candidate set,
/// with no seed in two files and features of ACT's width. Returns the
/// candidates.
fn check_labels(
    task: &str,
    act_dir: &Path,
    act_sha256: &str,
    encoder_dim: usize,
    labels: &[LabelsDoc],
    paths: &[PathBuf],
) -> Result<Vec<u16>> {
    let candidates = labels[0].candidates.clone();
    // A seed in two files would count twice and could sit on both sides of the held-out split.
    let mut seen = std::collections::BTreeMap::new();
    for (doc, path) in labels.iter().zip(paths) {
        ensure!(doc.task == task, "{} holds labels of task {}, not {task}", path.display(), doc.task);
        ensure!(
            doc.act_sha256 == act_sha256,
            "{} was recorded on another ACT (weights SHA-256 {}) than {} ({act_sha256})",
            path.display(),
            doc.act_sha256,
            act_dir.display()
        );
        ensure!(
            doc.candidates == candidates,
            "{} tries candidates {:?}, {} tries {:?}",
            path.display(),
            doc.candidates,
            paths[0].display(),
            candidates
        );
        for e in &doc.episodes {
            if let Some(first) = seen.insert(e.record.seed, path) {
                bail!("seed {} is labelled in both {} and {}", e.record.seed, first.display(), path.display());
            }
            for d in &e.decisions {
                ensure!(
                    d.features.len() == encoder_dim,
                    "{}: seed {} holds {} encoder features, the ACT gives {encoder_dim}",
                    path.display(),
                    e.record.seed,
                    d.features.len()
                );
            }
        }
    }
    Ok(candidates)
}

/// The selector a distillation trains: ensembled execution over the
/// labels' candidates, with the distillation's width, dropout, inputs and seed.
fn selector_config(
    encoder_dim: usize,
    chunk_len: u16,
    candidates: &[u16],
    config: &DistillConfig,
) -> SelectorTrainConfig {
    let mut cfg = SelectorTrainConfig::new(encoder_dim, 0, 0);
    cfg.selector.hidden_dim = config.hidden_dim;
    cfg.selector.dropout = config.dropout;
    cfg.selector.candidates = candidates.to_vec();
    cfg.selector.chunk_len = chunk_len;
    cfg.selector.execution = ExecutionMode::Ensembled;
    cfg.selector.chunk_features = config.chunk_features;
    cfg.selector.input_dim = encoder_dim + cfg.selector.profile().features.chunk_inputs(candidates.len());
    cfg.seed = config.seed;
    cfg
}

/// Trains a selector on `labels` (files `paths`) for `task` over the ACT in
/// `act_dir` (weights hash `act_sha256`, `chunk_len` actions, `encoder_dim`
/// features) and writes the run folder `out`, which must not hold anything.
///
/// # Errors
/// Labels of another task or ACT, of other candidates, with no decisions,
/// or with feature sizes other than the ACT's; an `out` that holds files; a
/// failed write.
#[allow(clippy::too_many_arguments)]
pub fn distill(
    task: &str,
    act_dir: &Path,
    act_sha256: &str,
    (encoder_dim, chunk_len): (usize, u16),
    labels: &[LabelsDoc],
    paths: &[PathBuf],
    config: DistillConfig,
    out: &Path,
) -> Result<DistillLog> {
    ensure!(!labels.is_empty(), "distill-selector needs at least one --labels file");
    ensure!(config.epochs >= 1 && config.batch_size >= 1 && config.hidden_dim >= 1, "epochs, batch and H must be >= 1");
    ensure!(config.length_bias.is_finite(), "--length-bias must be finite");
    ensure!((0.0..0.5).contains(&config.label_smoothing), "label smoothing must be in [0, 0.5)");
    let candidates = check_labels(task, act_dir, act_sha256, encoder_dim, labels, paths)?;
    let output = guarded_io::Output::folder(out).open()?;

    let c = candidates.len();
    let cfg = selector_config(encoder_dim, chunk_len, &candidates, &config);
    let d = cfg.selector.input_dim;

    let (train, holdout) = split(labels, config.chunk_features, config.label_smoothing);
    ensure!(train.n > 0, "the labels hold no training decisions (the oracle branches only until the path succeeds)");
    tch::manual_seed(config.seed as i64);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let mut net = SelectorNet::new(&vs.root(), cfg.selector.clone())?;
    let (mean, std) = feature_moments(train.x.chunks_exact(d), d);
    net.set_normalization(&mean, &std)?;
    // Only the actor learns here; the critic stays as initialised.
    for (name, t) in vs.variables() {
        if name.starts_with("critic") {
            let _ = t.set_requires_grad(false);
        }
    }
    let mut opt = AdamW::new(&vs, config.learning_rate, config.learning_rate, config.weight_decay, None);
    let mut best_vs = nn::VarStore::new(Device::Cpu);
    let _best_net = SelectorNet::new(&best_vs.root(), cfg.selector.clone())?;
    best_vs.copy(&vs)?;

    let (x, y) = train.tensors(d, c);
    let (hx, hy) = holdout.tensors(d, c);
    let head_bias = length_bias(&config, &candidates, chunk_len);
    let bias = Tensor::from_slice(&head_bias);
    let constant = constant_choice(&y, &hy, holdout.n);
    let constant_choice = (candidates[constant.0], constant.1);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut order: Vec<i64> = (0..train.n as i64).collect();
    let (mut log, mut best) = (Vec::new(), (f64::INFINITY, config.epochs));
    let bar = crate::progress::bar(config.epochs as u64, "distill-selector");
    for epoch in 1..=config.epochs {
        order.shuffle(&mut rng);
        let mut losses = Vec::new();
        for batch in order.chunks(config.batch_size) {
            let index = Tensor::from_slice(batch);
            let logits = net.logits(&x.index_select(0, &index), true); // [B, C]
            let target = y.index_select(0, &index); // [B, C]
            let loss = logits.binary_cross_entropy_with_logits::<Tensor>(&target, None, None, Reduction::Mean);
            losses.push(loss.double_value(&[]));
            opt.backward_step(&loss);
        }
        let train_loss = losses.iter().sum::<f64>() / losses.len() as f64;
        let (holdout_loss, holdout_miss_rate) = if holdout.n > 0 {
            let (loss, miss) = evaluate(&net, &hx, &hy, &bias);
            (Some(loss), Some(miss))
        } else {
            (None, None)
        };
        // Without held-out decisions the last epoch is kept.
        let score = holdout_loss.unwrap_or(-(epoch as f64));
        if score < best.0 {
            best = (score, epoch);
            best_vs.copy(&vs)?;
        }
        bar.set_message(format!("distill-selector: loss {train_loss:.4}, held out {holdout_loss:.4?}"));
        bar.inc(1);
        log.push(EpochLog { epoch, train_loss, holdout_loss, holdout_miss_rate });
    }
    bar.finish();

    vs.copy(&best_vs)?;
    net.add_to_head_bias(&head_bias)?;
    let memory: std::collections::VecDeque<Vec<f32>> =
        train.x.chunks_exact(d).take(FEATURE_MEMORY).map(<[f32]>::to_vec).collect();
    // Its inputs are the labels' features: it records their numerics.
    let state = SelectorCheckpoint::fresh(cfg, task, act_dir, act_sha256, labels[0].numerics.clone());
    let report = DistillLog {
        config,
        labels: paths.to_vec(),
        decisions: (train.n, holdout.n),
        kept_epoch: best.1,
        constant_choice,
        epochs: log,
    };
    super::checkpoint::save_with(&output, &vs, &opt, &memory, d, &state, |dir| {
        guarded_io::Output::folder(dir).continues().open()?.write_json_in(LOG, &report)
    })?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_length_bias_grows_with_k_and_vanishes_at_zero() {
        let config = DistillConfig { length_bias: 0.5, ..DistillConfig::default() };
        assert_eq!(length_bias(&config, &[1, 50, 100], 100), vec![0.005, 0.25, 0.5]);
        let off = DistillConfig { length_bias: 0.0, ..DistillConfig::default() };
        assert!(length_bias(&off, &[1, 50, 100], 100).iter().all(|&b| b == 0.0));
    }

    #[test]
    fn moments_are_per_feature() {
        let (mean, std) = feature_moments([1.0, 10.0, 3.0, 10.0].chunks_exact(2), 2);
        assert_eq!(mean, vec![2.0, 10.0]);
        assert_eq!(std, vec![1.0, 0.0]);
    }
}
