//! A selector training run's checkpoint: the folder `--out`, replaced
//! atomically after every iteration (see [`crate::checkpoint`]), holding
//!
//! - `selector.safetensors`: the actor-critic weights and normalisation;
//! - `optimizer.safetensors`: Adam's moments and step count;
//! - `features.safetensors`: the newest decisions' features (q8
//!   calibration and export's agreement checks);
//! - `selector.json`: the configuration and the per-iteration log.
//!
//! A resumed run continues bit for bit where the killed one stopped.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};
use guarded_io::Output;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Tensor};

use super::config::SelectorTrainConfig;
use super::network::SelectorNet;
use crate::optim::AdamW;

/// The weights file.
pub const WEIGHTS: &str = "selector.safetensors";
/// The run's state file.
pub const STATE: &str = "selector.json";
/// The recorded features file.
pub const FEATURES: &str = "features.safetensors";
/// The optimiser state file.
pub const OPTIMIZER: &str = "optimizer.safetensors";
/// Decisions whose features a checkpoint keeps (the newest; about 6 KB each
/// at D = 1536): enough that export's agreement checks resolve 0.1%.
pub const FEATURE_MEMORY: usize = 2048;

/// What is saved next to the weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SelectorCheckpoint {
    /// The run's configuration.
    pub config: SelectorTrainConfig,
    /// The task id.
    pub task: String,
    /// The ACT checkpoint the selector sits on.
    pub act: PathBuf,
    /// Iterations completed.
    pub iteration: usize,
    /// Per-iteration log lines.
    pub log: Vec<IterationLog>,
    /// SHA-256 of the ACT weights the selector trains on (absent in runs
    /// from before it was recorded); a resume must use the same.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub act_sha256: Option<String>,
    /// The numerics the run trains under (absent in runs from before
    /// fingerprints); a resume must run under the same.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub numerics: Option<crate::numerics::Fingerprint>,
    /// Under a query budget, the cost per query the next iteration pays
    /// (dual ascent's state); absent without a budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub query_cost: Option<f32>,
}

impl SelectorCheckpoint {
    /// The state of a new run: no iteration done yet, on the ACT in
    /// `act_dir` (weights hash `act_sha256`), under `numerics` (its policy's).
    pub fn fresh(
        config: SelectorTrainConfig,
        task: &str,
        act_dir: &Path,
        act_sha256: &str,
        numerics: crate::numerics::Fingerprint,
    ) -> Self {
        Self {
            config,
            task: task.to_string(),
            act: act_dir.to_path_buf(),
            iteration: 0,
            log: Vec::new(),
            act_sha256: Some(act_sha256.to_string()),
            numerics: Some(numerics),
            query_cost: None,
        }
    }
}

/// The state file of the run in `out`, without its tensors.
///
/// # Errors
/// A missing or corrupt file, named.
pub fn read_state(out: &Path) -> Result<SelectorCheckpoint> {
    guarded_io::input::read_json(&out.join(STATE), "a selector run's state")
}

/// One iteration's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IterationLog {
    /// Iteration (1-based).
    pub iteration: usize,
    /// Mean undiscounted episode return.
    pub mean_return: f64,
    /// Successful episodes / episodes.
    pub success_rate: f64,
    /// Mean k'.
    pub mean_k: f64,
    /// Share of decisions per candidate index.
    pub k_share: Vec<f64>,
    /// Policy entropy after the update.
    pub entropy: f64,
    /// Approximate KL of the update.
    pub approx_kl: f64,
    /// Under a query budget: the cost per query this iteration paid.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub query_cost: Option<f32>,
    /// Under a query budget: ACT queries per episode at this iteration's
    /// query rate (what dual ascent compares with the budget).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queries_per_episode: Option<f64>,
}

/// Writes the checkpoint folder `out` atomically: weights, optimiser,
/// features and state.
///
/// # Errors
/// When a file cannot be written.
pub fn save(
    out: &Output,
    vs: &nn::VarStore,
    opt: &AdamW,
    memory: &VecDeque<Vec<f32>>,
    input_dim: usize,
    state: &SelectorCheckpoint,
) -> Result<()> {
    save_with(out, vs, opt, memory, input_dim, state, |_| Ok(()))
}

/// [`save`], with `extra` writing more files into the folder before it is
/// swapped in (a distilled run's log).
///
/// # Errors
/// When a file cannot be written.
pub fn save_with(
    out: &Output,
    vs: &nn::VarStore,
    opt: &AdamW,
    memory: &VecDeque<Vec<f32>>,
    input_dim: usize,
    state: &SelectorCheckpoint,
    extra: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    out.replace_folder(|tmp| {
        vs.save(tmp.join(WEIGHTS)).with_context(|| format!("cannot write {}", tmp.join(WEIGHTS).display()))?;
        opt.save(&tmp.join(OPTIMIZER))?;
        let flat: Vec<f32> = memory.iter().flatten().copied().collect();
        let feats = Tensor::from_slice(&flat).reshape([memory.len() as i64, input_dim as i64]);
        Tensor::write_safetensors(&[("features", feats)], tmp.join(FEATURES))
            .with_context(|| format!("cannot write {}", tmp.join(FEATURES).display()))?;
        Output::folder(tmp).continues().open()?.write_json_in(STATE, state)?;
        extra(tmp)
    })
}

/// True when `out` holds a run (after finishing a swap a kill interrupted).
///
/// # Errors
/// When the interrupted swap cannot be finished.
pub fn exists(out: &Path) -> Result<bool> {
    guarded_io::folder::recover_dir(out)?;
    Ok(out.join(STATE).exists())
}

/// Reads the state, weights and optimiser of the run in `out` into `vs`
/// and `opt`; returns the state and the recorded features.
///
/// # Errors
/// A missing or corrupt file, named.
pub fn resume(out: &Path, vs: &mut nn::VarStore, opt: &mut AdamW) -> Result<(SelectorCheckpoint, VecDeque<Vec<f32>>)> {
    let state = read_state(out)?;
    vs.load(out.join(WEIGHTS)).with_context(|| format!("loading {}", out.join(WEIGHTS).display()))?;
    let optimizer = out.join(OPTIMIZER);
    ensure!(
        optimizer.exists(),
        "{} is missing: the run in {} was written before optimiser state was saved, so it cannot be resumed exactly; \
         start a new --out",
        optimizer.display(),
        out.display()
    );
    opt.load(&optimizer)?;
    let features = read_features(&out.join(FEATURES), state.config.selector.input_dim)?;
    Ok((state, features.into()))
}

/// Loads a trained selector checkpoint: the network and its recorded features.
pub fn load(dir: &Path) -> Result<(nn::VarStore, SelectorNet, SelectorCheckpoint, Vec<Vec<f32>>)> {
    guarded_io::folder::recover_dir(dir)?;
    let state = read_state(dir)?;
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = SelectorNet::new(&vs.root(), state.config.selector.clone())?;
    vs.load(dir.join(WEIGHTS)).with_context(|| format!("loading {}", dir.join(WEIGHTS).display()))?;
    let d = state.config.selector.input_dim;
    // No features file (a run killed before its first iteration) means no
    // features; an unreadable one is an error.
    let path = dir.join(FEATURES);
    let features = if path.exists() { read_features(&path, d)? } else { Vec::new() };
    Ok((vs, net, state, features))
}

/// Reads a checkpoint's recorded features: an `[N, d]` f32 tensor.
pub fn read_features(path: &Path, d: usize) -> Result<Vec<Vec<f32>>> {
    let tensors = Tensor::read_safetensors(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, t) = tensors
        .into_iter()
        .find(|(n, _)| n == "features")
        .with_context(|| format!("{} has no `features` tensor", path.display()))?;
    ensure!(
        t.dim() == 2 && t.size()[1] == d as i64,
        "{}: features have shape {:?}, expected [N, {d}]",
        path.display(),
        t.size()
    );
    let flat =
        Vec::<f32>::try_from(t.flatten(0, -1)).with_context(|| format!("{}: features are not f32", path.display()))?;
    Ok(flat.chunks_exact(d).map(<[f32]>::to_vec).collect())
}
