//! The ACT policy: a model plus the normalisation of qpos and actions, the
//! batched inference call the selector builds on, and checkpoints
//! (safetensors weights + a JSON config).
//!
//! A checkpoint is a folder holding
//! - `model.safetensors`: every variable of the model's [`nn::VarStore`]
//!   (f32, or f16 when saved with [`WeightStorage::F16`]);
//! - `config.json`: a [`CheckpointConfig`] (architecture, normalisation,
//!   data hash and seeds, training seed and step, validation loss).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::Mutex;

use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};

use super::config::{ActConfig, STATE_DIM};
use super::kernels::ActKernels;
use super::model::{ActModel, InferenceForward};
use super::openvino::OpenVinoAct;

/// Smallest standard deviation used to normalise a dimension.
pub const MIN_STD: f32 = 1e-2;
/// File name of the weights inside a checkpoint folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of the config inside a checkpoint folder.
pub const CONFIG_FILE: &str = "config.json";

/// Per-dimension mean and standard deviation of qpos and actions; inputs are
/// normalised as `(x - mean) / std`, predictions de-normalised as `x * std + mean`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Mean of each qpos dimension.
    pub qpos_mean: [f32; 14],
    /// Standard deviation of each qpos dimension (>= [`MIN_STD`]).
    pub qpos_std: [f32; 14],
    /// Mean of each action dimension.
    pub action_mean: [f32; 14],
    /// Standard deviation of each action dimension (>= [`MIN_STD`]).
    pub action_std: [f32; 14],
}

impl Normalization {
    /// The identity normalisation (mean 0, std 1).
    pub fn identity() -> Self {
        Self { qpos_mean: [0.0; 14], qpos_std: [1.0; 14], action_mean: [0.0; 14], action_std: [1.0; 14] }
    }

    /// Statistics over all rows of `qpos` and `action`; each std is clipped
    /// at [`MIN_STD`].
    ///
    /// # Errors
    /// Fails when there are no rows or a value is not finite.
    pub fn from_rows<'a>(
        qpos: impl Iterator<Item = &'a [f32; 14]>,
        action: impl Iterator<Item = &'a [f32; 14]>,
    ) -> Result<Self> {
        let stats = |rows: Vec<&[f32; 14]>, what: &str| -> Result<([f32; 14], [f32; 14])> {
            ensure!(!rows.is_empty(), "no {what} rows to normalise");
            let n = rows.len() as f64;
            let mut mean = [0f64; 14];
            for r in &rows {
                for i in 0..14 {
                    ensure!(r[i].is_finite(), "{what} has a non-finite value in dimension {i}");
                    mean[i] += f64::from(r[i]) / n;
                }
            }
            let mut var = [0f64; 14];
            for r in &rows {
                for i in 0..14 {
                    var[i] += (f64::from(r[i]) - mean[i]).powi(2) / n;
                }
            }
            Ok((mean.map(|m| m as f32), var.map(|v| (v.sqrt() as f32).max(MIN_STD))))
        };
        let (qpos_mean, qpos_std) = stats(qpos.collect(), "qpos")?;
        let (action_mean, action_std) = stats(action.collect(), "action")?;
        Ok(Self { qpos_mean, qpos_std, action_mean, action_std })
    }

    fn vector(values: &[f32; 14], device: Device) -> Tensor {
        Tensor::from_slice(values).to_device(device)
    }

    /// qpos [B, 14] -> normalised [B, 14].
    pub fn normalize_qpos(&self, qpos: &Tensor) -> Tensor {
        let d = qpos.device();
        (qpos.to_kind(Kind::Float) - Self::vector(&self.qpos_mean, d)) / Self::vector(&self.qpos_std, d)
    }

    /// actions [..., 14] -> normalised.
    pub fn normalize_actions(&self, actions: &Tensor) -> Tensor {
        let d = actions.device();
        (actions.to_kind(Kind::Float) - Self::vector(&self.action_mean, d)) / Self::vector(&self.action_std, d)
    }

    /// normalised actions [..., 14] -> actions.
    pub fn denormalize_actions(&self, actions: &Tensor) -> Tensor {
        let d = actions.device();
        actions * Self::vector(&self.action_std, d) + Self::vector(&self.action_mean, d)
    }

    fn validate(&self) -> Result<()> {
        for (name, std) in [("qpos_std", &self.qpos_std), ("action_std", &self.action_std)] {
            ensure!(std.iter().all(|s| s.is_finite() && *s > 0.0), "normalisation {name} must be finite and positive");
        }
        Ok(())
    }
}

/// The LeRobot feature keys and execution settings of an imported policy,
/// kept in its checkpoint config so that `export-lerobot` writes them back.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LerobotOrigin {
    /// The joint-state input key (LeRobot: `observation.state`).
    pub state_key: String,
    /// The camera input key (`observation.images.top`).
    pub image_key: String,
    /// The action output key (`action`).
    pub action_key: String,
    /// Actions LeRobot's `select_action` executes per chunk (`n_action_steps`);
    /// this project's `fixed_k<N>` policy executes the same.
    pub n_action_steps: i64,
    /// LeRobot's temporal-ensembling coefficient, when the policy was saved
    /// with it (this project's `temporal_ensemble` policy takes it as
    /// `eval --ensemble-m`; its default is ACT's 0.01).
    pub temporal_ensemble_coeff: Option<f64>,
}

/// How checkpoint weights are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightStorage {
    /// 32-bit floats (exact).
    #[default]
    F32,
    /// 16-bit floats (half the size; loaded back as f32).
    F16,
}

/// What a checkpoint's `config.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    /// The architecture.
    pub model: ActConfig,
    /// The normalisation the model was trained with.
    pub normalization: Normalization,
    /// How `model.safetensors` stores the weights.
    pub weights: WeightStorage,
    /// Task id the data came from (empty when unknown).
    #[serde(default)]
    pub task: String,
    /// SHA-256 (hex) of the training data (see `train::DataSet::hash`).
    #[serde(default)]
    pub data_hash: String,
    /// Seeds of the demonstrations the data was recorded from, when known.
    #[serde(default)]
    pub data_seeds: Vec<u64>,
    /// Training seed.
    #[serde(default)]
    pub seed: u64,
    /// Optimiser steps taken when saved.
    #[serde(default)]
    pub step: usize,
    /// Validation loss of these weights (`None` when not validated).
    #[serde(default)]
    pub val_loss: Option<f64>,
    /// The checkpoint training started from (`train-act --init`), when the
    /// run did not start from scratch.
    #[serde(default)]
    pub init_from: Option<String>,
    /// The LeRobot feature keys and execution settings, for a policy made
    /// by `import-lerobot` (its LeRobot files are kept in the `lerobot/`
    /// sub-folder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lerobot: Option<LerobotOrigin>,
}

impl CheckpointConfig {
    /// A config with just the architecture and normalisation.
    pub fn new(model: ActConfig, normalization: Normalization) -> Self {
        Self {
            model,
            normalization,
            weights: WeightStorage::F32,
            task: String::new(),
            data_hash: String::new(),
            data_seeds: Vec::new(),
            seed: 0,
            step: 0,
            val_loss: None,
            init_from: None,
            lerobot: None,
        }
    }
}

/// The output of one [`ActPolicy::infer`] call for B environments.
#[derive(Debug)]
pub struct ActInference {
    /// De-normalised action chunks [B, K, 14] (f32): row `i` of env `b` is
    /// the joint target `i` control steps after the observation.
    pub chunks: Tensor,
    /// Selector features [B, 3 d_model] (f32): per env, the mean of the
    /// encoder outputs at the N image-token positions, then the encoder
    /// output at the joint-state token, then the encoder output at the style
    /// token (z = 0). See [`ActModel::selector_features`].
    pub features: Tensor,
}

impl ActInference {
    /// Env `b`'s chunk as K rows of 14 f64 values (ready for `AlohaEnv::step`).
    pub fn chunk(&self, b: usize) -> Vec<[f64; 14]> {
        let rows = self.chunks.get(b as i64).to_kind(Kind::Double).to_device(Device::Cpu).contiguous();
        let flat: Vec<f64> = Vec::try_from(rows.view([-1])).expect("f64 chunk");
        flat.chunks_exact(14).map(|r| std::array::from_fn(|i| r[i])).collect()
    }

    /// Env `b`'s selector features (3 d_model values).
    pub fn features_of(&self, b: usize) -> Vec<f32> {
        Vec::try_from(self.features.get(b as i64).to_kind(Kind::Float).to_device(Device::Cpu).contiguous())
            .expect("f32 features")
    }
}

/// A trained (or fresh) ACT policy: the model, its variables, its
/// normalisation and the kernels its inference runs on.
#[derive(Debug)]
pub struct ActPolicy {
    vs: nn::VarStore,
    model: ActModel,
    normalization: Normalization,
    /// Where inference runs: [`ActKernels::DEFAULT`] unless told.
    kernels: ActKernels,
    /// The network compiled for OpenVINO, once an inference under
    /// [`ActKernels::Openvino`] asked for it; dropped when the weights may change.
    openvino: Mutex<Option<OpenVinoAct>>,
}

impl ActPolicy {
    /// A freshly initialised policy on `device` (seed with
    /// [`tch::manual_seed`] first for a reproducible initialisation).
    ///
    /// # Errors
    /// Fails when the config or the normalisation is invalid.
    pub fn new(config: &ActConfig, normalization: Normalization, device: Device) -> Result<Self> {
        normalization.validate()?;
        let vs = nn::VarStore::new(device);
        let model = ActModel::new(&vs.root(), config)?;
        Ok(Self { vs, model, normalization, kernels: ActKernels::DEFAULT, openvino: Mutex::new(None) })
    }

    /// The network.
    pub fn model(&self) -> &ActModel {
        &self.model
    }

    /// The architecture.
    pub fn config(&self) -> &ActConfig {
        self.model.config()
    }

    /// The variables.
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The variables, mutably (for optimisers). Drops the OpenVINO graphs,
    /// which hold a copy of the weights.
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        *self.openvino.get_mut().unwrap_or_else(|poisoned| poisoned.into_inner()) = None;
        &mut self.vs
    }

    /// The kernels its inference runs on.
    pub fn kernels(&self) -> ActKernels {
        self.kernels
    }

    /// Runs its inference on `kernels` from now on.
    pub fn set_kernels(&mut self, kernels: ActKernels) {
        self.kernels = kernels;
    }

    /// This policy on `kernels`.
    pub fn with_kernels(mut self, kernels: ActKernels) -> Self {
        self.kernels = kernels;
        self
    }

    /// The numerics fingerprint of its inference: this process's
    /// environment and its kernels (runs the probe: a few milliseconds).
    pub fn fingerprint(&self) -> crate::numerics::Fingerprint {
        super::fingerprint::of(self.kernels)
    }

    /// The normalisation.
    pub fn normalization(&self) -> &Normalization {
        &self.normalization
    }

    /// The device of the variables.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// One decision for B environments: `qpos` [B, 14] (any float kind, raw
    /// joint units as `AlohaEnv` reports them) and `images` [B, H, W, 3]
    /// uint8 `top` frames at the model's image size. No gradients, no
    /// dropout, z = 0.
    ///
    /// # Errors
    /// Fails when a shape, kind or size does not match the model.
    pub fn infer(&self, qpos: &Tensor, images: &Tensor) -> Result<ActInference> {
        let qs = qpos.size();
        ensure!(qs.len() == 2 && qs[1] == STATE_DIM, "qpos must be [B, {STATE_DIM}], got {qs:?}");
        tch::no_grad(|| {
            let q = self.normalization.normalize_qpos(&qpos.to_device(self.device()));
            let out = match self.kernels {
                ActKernels::Openvino => self.forward_openvino(&q, images)?,
                kernels @ (ActKernels::Aten | ActKernels::Onednn) => {
                    self.model.forward_inference(&q, images, kernels)?
                }
            };
            Ok(ActInference {
                chunks: self.normalization.denormalize_actions(&out.actions),
                features: ActModel::selector_features(&out.memory),
            })
        })
    }

    /// The inference forward on OpenVINO (compiled and checked on first use).
    fn forward_openvino(&self, qpos: &Tensor, images: &Tensor) -> Result<InferenceForward> {
        let mut runtime = self.openvino.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if runtime.is_none() {
            *runtime = Some(OpenVinoAct::new(tch::get_num_threads())?);
        }
        let runtime = runtime.as_mut().expect("set above");
        let out = runtime.forward(self, qpos, images)?;
        Ok(InferenceForward {
            actions: out.actions.to_device(self.device()),
            memory: out.memory.to_device(self.device()),
        })
    }

    /// [`ActPolicy::infer`] from plain values: one qpos and one packed
    /// `H * W * 3` RGB frame (top row first, as `AlohaEnv::render_top`
    /// returns) per environment.
    ///
    /// # Errors
    /// Fails when the counts differ or a frame has the wrong size.
    pub fn infer_frames(&self, qpos: &[[f64; 14]], frames: &[&[u8]]) -> Result<ActInference> {
        ensure!(!qpos.is_empty(), "need at least one environment");
        ensure!(qpos.len() == frames.len(), "{} qpos rows but {} frames", qpos.len(), frames.len());
        let (h, w) = (self.config().image_height, self.config().image_width);
        let frame_len = (h * w * 3) as usize;
        let mut pixels = Vec::with_capacity(frames.len() * frame_len);
        for (i, f) in frames.iter().enumerate() {
            ensure!(f.len() == frame_len, "frame {i} has {} bytes, the model takes {h}x{w}x3 = {frame_len}", f.len());
            pixels.extend_from_slice(f);
        }
        let b = qpos.len() as i64;
        let q: Vec<f32> = qpos.iter().flatten().map(|&v| v as f32).collect();
        let q = Tensor::from_slice(&q).view([b, STATE_DIM]);
        let images = Tensor::from_slice(&pixels).view([b, h, w, 3]);
        self.infer(&q, &images)
    }

    /// One observation's chunks under several latents: `qpos` and the packed
    /// `top` frame as in [`ActPolicy::infer_frames`], `z` [S, L] (row 0 is
    /// usually z = 0, ACT's own chunk). Returns the de-normalised chunks
    /// [S, K, 14] (f32). One backbone pass, S transformer passes.
    ///
    /// # Errors
    /// Fails when a shape or size does not match the model.
    pub fn infer_latents(&self, qpos: &[f64; 14], frame: &[u8], z: &Tensor) -> Result<Tensor> {
        let (h, w) = (self.config().image_height, self.config().image_width);
        ensure!(frame.len() == (h * w * 3) as usize, "the frame has {} bytes, the model takes {h}x{w}x3", frame.len());
        let q: Vec<f32> = qpos.iter().map(|&v| v as f32).collect();
        let q = Tensor::from_slice(&q).view([1, STATE_DIM]);
        let images = Tensor::from_slice(frame).view([1, h, w, 3]);
        tch::no_grad(|| {
            let q = self.normalization.normalize_qpos(&q.to_device(self.device()));
            let actions = self.model.forward_latents(&q, &images, z, self.kernels)?;
            Ok(self.normalization.denormalize_actions(&actions))
        })
    }

    /// Writes the checkpoint folder `dir` (created if needed; the caller
    /// decided it may be written): the weights (stored as `info.weights`
    /// says) and `info` with this policy's architecture and normalisation.
    /// Other files there are kept. Files are written under temporary names
    /// and renamed, so a killed save leaves the old files.
    ///
    /// # Errors
    /// Fails when a file cannot be written.
    pub fn save(&self, dir: &Path, info: &CheckpointConfig) -> Result<()> {
        let out = guarded_io::Output::folder(dir).continues().open()?;
        let mut config = info.clone();
        config.model = self.config().clone();
        config.normalization = self.normalization.clone();
        let kind = match config.weights {
            WeightStorage::F32 => Kind::Float,
            WeightStorage::F16 => Kind::Half,
        };
        let named: BTreeMap<String, Tensor> = self.vs.variables().into_iter().collect();
        let tensors: Vec<(String, Tensor)> = named
            .into_iter()
            .map(|(name, t)| (name, t.detach().to_device(Device::Cpu).to_kind(kind).contiguous()))
            .collect();
        out.write_in_with(WEIGHTS_FILE, |tmp| Ok(Tensor::write_safetensors(&tensors, tmp)?))?;
        out.write_json_in(CONFIG_FILE, &config)
    }

    /// Loads the checkpoint folder `dir` onto `device`.
    ///
    /// # Errors
    /// Fails, naming the file, when a file is missing or unreadable, and,
    /// naming the tensor, when a tensor the config's model needs is
    /// missing, has another shape, or the file holds a tensor the model
    /// does not have.
    pub fn load(dir: &Path, device: Device) -> Result<(Self, CheckpointConfig)> {
        let config_path = dir.join(CONFIG_FILE);
        let config: CheckpointConfig = guarded_io::input::read_json(&config_path, "an ACT checkpoint config")?;
        let policy = Self::new(&config.model, config.normalization.clone(), device)
            .with_context(|| format!("{}: invalid checkpoint config", config_path.display()))?;
        let weights_path = dir.join(WEIGHTS_FILE);
        load_weights(&policy.vs, &weights_path)?;
        Ok((policy, config))
    }
}

/// Copies every tensor of the safetensors file `path` into the variables of
/// `vs`, converting the element type to the variable's.
///
/// # Errors
/// Fails when the file is unreadable or corrupt, and names the tensor when
/// one is missing, extra, or of another shape.
pub fn load_weights(vs: &nn::VarStore, path: &Path) -> Result<()> {
    ensure!(path.exists(), "checkpoint weights {} are missing", path.display());
    let tensors = Tensor::read_safetensors(path)
        .map_err(|e| anyhow::anyhow!("{}: cannot read as safetensors (corrupt or truncated?): {e}", path.display()))?;
    let mut from_file: HashMap<String, Tensor> = tensors.into_iter().collect();
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, var) in &vars {
        let Some(t) = from_file.remove(name) else {
            bail!("{}: tensor {name} (shape {:?}) is missing from the checkpoint", path.display(), var.size());
        };
        ensure!(
            t.size() == var.size(),
            "{}: tensor {name} has shape {:?} in the checkpoint but the config's model needs {:?}",
            path.display(),
            t.size(),
            var.size()
        );
        ensure!(
            matches!(t.kind(), Kind::Float | Kind::Half | Kind::BFloat16 | Kind::Double),
            "{}: tensor {name} has element type {:?}, expected a float type",
            path.display(),
            t.kind()
        );
        tch::no_grad(|| {
            let mut target = var.shallow_clone();
            target.copy_(&t.to_kind(var.kind()).to_device(var.device()));
        });
    }
    if let Some(extra) = from_file.keys().min() {
        bail!("{}: tensor {extra} is in the checkpoint but not in the config's model", path.display());
    }
    Ok(())
}
