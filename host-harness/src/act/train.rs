//! Training ACT (`host-harness train-act`): the loss of a batch and the
//! loop. The parts live beside it:
//!
//! - [`super::data`]: the episodes, the split by episode and seeded batches;
//! - [`crate::optim`]: AdamW with checkpointable moments;
//! - [`super::checkpoint`]: `OUT/last/` and `OUT/best/`, written atomically.
//!
//! Dropout uses torch's global generator, seeded per step, so a resumed run
//! repeats the uninterrupted one. `--resume` restarts from `OUT/last/`, so a
//! killed run loses at most the steps since it was written; without it, an
//! output folder that holds a run is refused.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use tch::Device;

pub use super::checkpoint::{
    checkpoint_info, copy_weights, TrainState, BEST_DIR, LAST_DIR, OPTIMIZER_FILE, STATE_FILE,
};
use super::config::{Preset, TrainConfig};
pub use super::data::{
    batch_rng, make_batch, sample_batch, sample_batch_from, split_episodes, standard_normal, Batch, DataSet,
    EarlyStarts,
};
use super::kernels::{ActKernels, Pass};
use super::policy::{load_weights, ActPolicy};
pub use crate::optim::{adamw_update, AdamW, BETA1, BETA2, EPS};
use guarded_io::folder::recover_dir;
use guarded_io::Output;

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

/// The loss terms of `batch` under `policy` (normalising inputs and targets):
/// a training pass when `train`, else an evaluation on the policy's kernels.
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
    let pass = if train { Pass::Train } else { Pass::Eval(policy.kernels()) };
    let out = policy.model().forward_train(&qpos, &batch.images.to_device(device), &actions, &is_pad, &noise, pass)?;
    Ok(policy.model().loss(&out, &actions, &is_pad))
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
    /// The kernels of the validation loss (training runs ATen's layers).
    pub kernels: ActKernels,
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

/// ACT's AdamW: the backbone at its own learning rate.
pub fn act_optimizer(policy: &ActPolicy, tc: &TrainConfig) -> AdamW {
    AdamW::new(policy.var_store(), tc.lr, tc.lr_backbone, tc.weight_decay, Some(super::model::BACKBONE_PREFIX))
}

/// `--init`: copies the weights of the checkpoint `init` into `policy`;
/// returns the note kept in the run's state.
fn start_from(policy: &ActPolicy, init: &Path, preset: &Preset, device: Device) -> Result<String> {
    let (source, info) = ActPolicy::load(init, device)
        .with_context(|| format!("--init: cannot load the checkpoint {}", init.display()))?;
    // Dropout changes no shape, and coordinate channels only widen the
    // first convolution (see `copy_weights`).
    let shapes = |c: &super::ActConfig| super::ActConfig { dropout: 0.0, coord_channels: false, ..c.clone() };
    ensure!(
        shapes(source.config()) == shapes(&preset.model),
        "--init: {} has another architecture than the preset's [model]",
        init.display()
    );
    copy_weights(policy.var_store(), source.var_store())
        .with_context(|| format!("--init: cannot start from {}", init.display()))?;
    Ok(format!("{} (step {}, data {})", init.display(), info.step, info.data_hash))
}

/// `--resume`: loads the run in `last` into `policy` and `opt` and returns
/// its state, after checking that only the training length changed.
fn resume_from(
    last: &Path,
    policy: &ActPolicy,
    opt: &mut AdamW,
    preset: &Preset,
    data: &DataSet,
    device: Device,
) -> Result<TrainState> {
    recover_dir(last)?;
    let state_path = last.join(STATE_FILE);
    if !state_path.exists() {
        bail!("cannot resume: {} does not exist (no checkpoint written yet)", state_path.display());
    }
    let mut saved: TrainState = guarded_io::input::read_json(&state_path, "an ACT training state")?;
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
    let (loaded, _) = ActPolicy::load(last, device)?;
    ensure!(loaded.normalization() == policy.normalization(), "cannot resume: the normalisation differs");
    crate::act::fingerprint::check_resume(saved.numerics.as_ref(), last, policy.kernels())?;
    load_weights(policy.var_store(), &last.join(super::policy::WEIGHTS_FILE))?;
    opt.load(&last.join(OPTIMIZER_FILE))?;
    saved.preset = preset.clone();
    Ok(saved)
}

/// Writes `OUT/last/`: weights, config, optimiser moments and state.
fn save_last(
    out: &Output,
    policy: &ActPolicy,
    opt: &AdamW,
    data: &DataSet,
    tc: &TrainConfig,
    state: &TrainState,
    val: Option<f64>,
) -> Result<()> {
    let info = checkpoint_info(policy, data, tc, state, val);
    out.replace_folder_in(LAST_DIR, |tmp| {
        policy.save(tmp, &info)?;
        opt.save(&tmp.join(OPTIMIZER_FILE))?;
        Output::folder(tmp).continues().open()?.write_json_in(STATE_FILE, state)
    })
}

/// Checks the preset against the data and the output folder against the
/// run (a fresh run into a new or empty folder), and opens the folder.
/// Returns it and the last checkpoint's folder.
fn prepare_output(data: &DataSet, options: &TrainOptions) -> Result<(Option<Output>, Option<std::path::PathBuf>)> {
    let (mc, tc) = (&options.preset.model, &options.preset.train);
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
    let out = match &options.out_dir {
        Some(dir) => Some(Output::folder(dir).resume(options.resume).open()?),
        None => None,
    };
    let last_dir = options.out_dir.as_ref().map(|d| d.join(LAST_DIR));
    if let (Some(last), false) = (&last_dir, options.resume) {
        recover_dir(last)?;
        ensure!(
            !last.join(STATE_FILE).exists(),
            "{} already holds a training run; pass --resume to continue it, or choose another --out",
            options.out_dir.as_ref().map_or(String::new(), |d| d.display().to_string())
        );
    }
    Ok((out, last_dir))
}

/// Trains ACT on `data` as `options` say (see the module docs).
///
/// # Errors
/// Fails on invalid settings, on a `--resume` whose preset or data differ
/// from the run's or that finds no run, on an output folder that holds a
/// run without `--resume`, or when a checkpoint cannot be written.
pub fn train(data: &DataSet, options: &TrainOptions) -> Result<TrainReport> {
    let preset = &options.preset;
    let (mc, tc) = (&preset.model, &preset.train);
    // Held until training ends: a second run into the folder is refused, naming this one.
    let (out, last_dir) = prepare_output(data, options)?;
    let (train_eps, val_eps) = split_episodes(data.episodes.len(), tc.val_fraction, tc.seed);
    let val_set = if val_eps.is_empty() { train_eps.clone() } else { val_eps.clone() };
    let k = mc.chunk_size as usize;
    let total = tc.total_steps(train_eps.len());

    tch::manual_seed(tc.seed as i64);
    let policy = ActPolicy::new(mc, data.normalization(&train_eps)?, options.device)?.with_kernels(options.kernels);
    let init_from = match (&options.init_from, options.resume) {
        (Some(init), false) => Some(start_from(&policy, init, preset, options.device)?),
        _ => None,
    };
    let mut opt = act_optimizer(&policy, tc);
    let mut state = match &last_dir {
        Some(last) if options.resume => resume_from(last, &policy, &mut opt, preset, data, options.device)?,
        None if options.resume => bail!("--resume needs an output folder"),
        _ => TrainState::new(preset.clone(), data.hash.clone(), init_from, options.kernels),
    };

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
                if let Some(out) = &out {
                    let info = checkpoint_info(&policy, data, tc, &state, Some(val));
                    out.replace_folder_in(BEST_DIR, |tmp| policy.save(tmp, &info))?;
                }
            }
        }
        if let (Some(out), true) = (&out, state.step % tc.checkpoint_every == 0 || state.step == total) {
            save_last(out, &policy, &opt, data, tc, &state, last_val)?;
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
