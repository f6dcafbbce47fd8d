//! Checkpoints of an ACT training run: `OUT/last/` (weights, config,
//! optimiser moments, [`TrainState`]) every `checkpoint_every` steps and
//! `OUT/best/` whenever the validation loss improves. Each folder is
//! replaced atomically by [`crate::checkpoint`].

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use tch::nn;

use super::config::{Preset, TrainConfig};
use super::data::DataSet;
use super::kernels::ActKernels;
use super::policy::{ActPolicy, CheckpointConfig, WeightStorage};
use super::train::StepLosses;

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
    /// The numerics the run trains under (absent in runs from before
    /// fingerprints); a resume must run under the same.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numerics: Option<crate::numerics::Fingerprint>,
}

impl TrainState {
    /// The state of a run that has not taken a step, on `kernels`.
    pub fn new(preset: Preset, data_hash: String, init_from: Option<String>, kernels: ActKernels) -> Self {
        Self {
            step: 0,
            best_val_loss: None,
            best_step: None,
            preset,
            data_hash,
            train_history: Vec::new(),
            val_history: Vec::new(),
            init_from,
            numerics: Some(crate::act::fingerprint::of(kernels)),
        }
    }
}

/// Sub-folder of the resumable checkpoint.
pub const LAST_DIR: &str = "last";
/// Sub-folder of the best-validation checkpoint.
pub const BEST_DIR: &str = "best";
/// File of the optimiser moments in [`LAST_DIR`].
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// File of the [`TrainState`] in [`LAST_DIR`].
pub const STATE_FILE: &str = "train_state.json";

/// The config saved with the weights at `state`.
pub fn checkpoint_info(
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
