//! LeRobot's processor files <-> this project's normalisation.
//!
//! lerobot 0.6.1 saves two pipelines beside the policy:
//! `policy_preprocessor.json` (rename, batch, device, then
//! `normalizer_processor`) and `policy_postprocessor.json`
//! (`unnormalizer_processor`, device), each normaliser with a safetensors
//! `state_file` of statistics named `<feature key>.<mean|std|min|max|q01|...>`.
//!
//! Every mode is affine per dimension, so it folds into a (mean, std) pair
//! that this project applies as `(x - mean) / std` and `x * std + mean`:
//!
//! | mode | normalise (inputs) | de-normalise (actions) |
//! |---|---|---|
//! | `MEAN_STD` | mean, std + eps | mean, std |
//! | `MIN_MAX` | d = max - min (eps if 0): min + d/2, d/2 | the same |
//! | `QUANTILES` / `QUANTILE10` | as `MIN_MAX` with q01, q99 / q10, q90 | the same |
//! | `IDENTITY`, or no statistics | 0, 1 | 0, 1 |
//!
//! The folding is exact up to f32 rounding (measured on the fixture:
//! see `host-harness/tests/lerobot.rs`).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Value};
use tch::{Kind, Tensor};

use super::Origin;
use crate::act::Normalization;

/// File of the pre-processor pipeline.
pub const PREPROCESSOR_FILE: &str = "policy_preprocessor.json";
/// File of the post-processor pipeline.
pub const POSTPROCESSOR_FILE: &str = "policy_postprocessor.json";
/// The statistics file `export-lerobot` writes for the normaliser (step 3).
pub const PREPROCESSOR_STATS_FILE: &str = "policy_preprocessor_step_3_normalizer_processor.safetensors";
/// The statistics file `export-lerobot` writes for the de-normaliser (step 0).
pub const POSTPROCESSOR_STATS_FILE: &str = "policy_postprocessor_step_0_unnormalizer_processor.safetensors";
/// LeRobot's default epsilon of the normalisers.
pub const DEFAULT_EPS: f64 = 1e-8;

/// A LeRobot normalisation mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// No change.
    Identity,
    /// `(x - mean) / (std + eps)`.
    MeanStd,
    /// `2 (x - min) / (max - min) - 1`.
    MinMax,
    /// As `MinMax` between the 1st and 99th percentiles.
    Quantiles,
    /// As `MinMax` between the 10th and 90th percentiles.
    Quantile10,
}

impl Mode {
    fn parse(name: &str, field: &str) -> Result<Self> {
        Ok(match name {
            "IDENTITY" => Mode::Identity,
            "MEAN_STD" => Mode::MeanStd,
            "MIN_MAX" => Mode::MinMax,
            "QUANTILES" => Mode::Quantiles,
            "QUANTILE10" => Mode::Quantile10,
            other => {
                bail!("field `{field}` is {other:?}; known modes: IDENTITY, MEAN_STD, MIN_MAX, QUANTILES, QUANTILE10")
            }
        })
    }

    /// The statistics of the range modes: (low, high).
    fn range_stats(self) -> Option<(&'static str, &'static str)> {
        match self {
            Mode::MinMax => Some(("min", "max")),
            Mode::Quantiles => Some(("q01", "q99")),
            Mode::Quantile10 => Some(("q10", "q90")),
            Mode::Identity | Mode::MeanStd => None,
        }
    }
}

/// One normaliser step: its epsilon, the type of each feature, the mode of
/// each type, and the statistics.
struct NormalizerStep {
    eps: f32,
    feature_types: BTreeMap<String, String>,
    norm_map: BTreeMap<String, String>,
    stats: HashMap<String, Tensor>,
    origin: String,
}

impl NormalizerStep {
    /// The (mean, std) that this step's transform of `key` folds into, for
    /// `n` dimensions; `inverse` for de-normalisation.
    fn affine(&self, key: &str, n: usize, inverse: bool) -> Result<(Vec<f32>, Vec<f32>)> {
        let identity = (vec![0.0; n], vec![1.0; n]);
        let Some(kind) = self.feature_types.get(key) else { return Ok(identity) };
        let Some(mode) = self.norm_map.get(kind) else { return Ok(identity) };
        let mode = Mode::parse(mode, &format!("{}: norm_map.{kind}", self.origin))?;
        let has_stats = self.stats.keys().any(|k| k.strip_prefix(key).is_some_and(|s| s.starts_with('.')));
        if mode == Mode::Identity || !has_stats {
            return Ok(identity);
        }
        let stat = |name: &str| -> Result<Vec<f32>> {
            let full = format!("{key}.{name}");
            let t = self.stats.get(&full).with_context(|| {
                format!(
                    "{}: mode {mode:?} of {key} needs the statistic {full}, which the state file lacks",
                    self.origin
                )
            })?;
            ensure!(t.numel() == n, "{}: statistic {full} has {} values, expected {n}", self.origin, t.numel());
            let v = Vec::<f32>::try_from(t.to_kind(Kind::Float).contiguous().view([-1]))?;
            ensure!(v.iter().all(|x| x.is_finite()), "{}: statistic {full} is not finite", self.origin);
            Ok(v)
        };
        if mode == Mode::MeanStd {
            let (mean, std) = (stat("mean")?, stat("std")?);
            let std = if inverse { std } else { std.iter().map(|s| s + self.eps).collect() };
            ensure!(std.iter().all(|s| *s > 0.0), "{}: {key}.std is not positive", self.origin);
            return Ok((mean, std));
        }
        let (lo, hi) = mode.range_stats().expect("range mode");
        let (low, high) = (stat(lo)?, stat(hi)?);
        let mut mean = Vec::with_capacity(n);
        let mut scale = Vec::with_capacity(n);
        for (l, h) in low.iter().zip(&high) {
            let d = if h - l == 0.0 { self.eps } else { h - l };
            ensure!(d > 0.0, "{}: {key}.{hi} is below {key}.{lo}", self.origin);
            scale.push(d / 2.0);
            mean.push(l + d / 2.0);
        }
        Ok((mean, scale))
    }
}

/// Reads a pipeline file and its normaliser step (`registry`); the other
/// steps must be among `harmless`.
fn read_pipeline(dir: &Path, file: &str, registry: &str, harmless: &[&str]) -> Result<NormalizerStep> {
    let path = dir.join(file);
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let pipeline: Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let steps =
        pipeline["steps"].as_array().with_context(|| format!("{}: field `steps` is not a list", path.display()))?;
    let mut found = None;
    for (i, step) in steps.iter().enumerate() {
        let name = step["registry_name"]
            .as_str()
            .with_context(|| format!("{}: field `steps[{i}].registry_name` is not a string", path.display()))?;
        if name == registry {
            found = Some(step);
        } else if name == "rename_observations_processor" {
            let renames = step["config"]["rename_map"].as_object().map_or(0, |m| m.len());
            ensure!(
                renames == 0,
                "{}: field `steps[{i}].config.rename_map` renames observation keys; import a policy whose features use the keys it was saved with",
                path.display()
            );
        } else if !harmless.contains(&name) {
            bail!(
                "{}: field `steps[{i}].registry_name` is {name:?}, a step this project does not run (it runs {registry} and {harmless:?})",
                path.display()
            );
        }
    }
    let step = found.with_context(|| format!("{}: no {registry} step", path.display()))?;
    let origin = format!("{}: {registry}", path.display());
    let config = &step["config"];
    let eps = config["eps"].as_f64().unwrap_or(DEFAULT_EPS) as f32;
    let feature_types = config["features"]
        .as_object()
        .with_context(|| format!("{origin}: field `config.features` is not an object"))?
        .iter()
        .map(|(k, f)| {
            Ok((k.clone(), f["type"].as_str().with_context(|| format!("{origin}: features.{k}.type"))?.to_string()))
        })
        .collect::<Result<BTreeMap<_, _>>>()?;
    let norm_map = config["norm_map"]
        .as_object()
        .with_context(|| format!("{origin}: field `config.norm_map` is not an object"))?
        .iter()
        .map(|(k, m)| Ok((k.clone(), m.as_str().with_context(|| format!("{origin}: norm_map.{k}"))?.to_string())))
        .collect::<Result<BTreeMap<_, _>>>()?;
    let stats = match step["state_file"].as_str() {
        None => HashMap::new(),
        Some(name) => {
            let p = dir.join(name);
            ensure!(p.exists(), "{origin}: its state file {} is missing", p.display());
            Tensor::read_safetensors(&p)
                .map_err(|e| anyhow::anyhow!("{}: cannot read as safetensors: {e}", p.display()))?
                .into_iter()
                .collect()
        }
    };
    Ok(NormalizerStep { eps, feature_types, norm_map, stats, origin })
}

/// The normalisation a LeRobot policy folder's processors apply.
#[derive(Clone, Debug, PartialEq)]
pub struct Processors {
    /// qpos and action (mean, std) pairs.
    pub normalization: Normalization,
    /// Per-channel image mean (images in [0, 1]).
    pub image_mean: [f64; 3],
    /// Per-channel image std.
    pub image_std: [f64; 3],
    /// The normaliser's mode per feature type.
    pub norm_map: BTreeMap<String, String>,
}

fn array<const N: usize>(v: &[f32]) -> [f32; N] {
    std::array::from_fn(|i| v[i])
}

/// Reads the processors of the LeRobot policy folder `dir`.
///
/// # Errors
/// Names the file and field that is missing, malformed, or a step this
/// project does not run.
pub fn read(dir: &Path, origin: &Origin) -> Result<Processors> {
    let pre =
        read_pipeline(dir, PREPROCESSOR_FILE, "normalizer_processor", &["to_batch_processor", "device_processor"])?;
    let post = read_pipeline(dir, POSTPROCESSOR_FILE, "unnormalizer_processor", &["device_processor"])?;
    let (qpos_mean, qpos_std) = pre.affine(&origin.state_key, 14, false)?;
    let (image_mean, image_std) = pre.affine(&origin.image_key, 3, false)?;
    let (action_mean, action_std) = post.affine(&origin.action_key, 14, true)?;
    Ok(Processors {
        normalization: Normalization {
            qpos_mean: array(&qpos_mean),
            qpos_std: array(&qpos_std),
            action_mean: array(&action_mean),
            action_std: array(&action_std),
        },
        image_mean: array::<3>(&image_mean).map(f64::from),
        image_std: array::<3>(&image_std).map(f64::from),
        norm_map: pre.norm_map,
    })
}

/// The normaliser's JSON step config for `features` (key -> (type, shape)).
fn normalizer_step(registry: &str, features: &[(&str, &str, Vec<i64>)], state_file: &str) -> Value {
    let feats: serde_json::Map<String, Value> =
        features.iter().map(|(k, t, s)| (k.to_string(), json!({"type": t, "shape": s}))).collect();
    json!({
        "registry_name": registry,
        "config": {
            "eps": DEFAULT_EPS,
            "features": feats,
            "norm_map": {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"},
        },
        "state_file": state_file,
    })
}

/// Writes MEAN_STD processors for `normalization` and the image statistics
/// into the folder output `out` (LeRobot's file names and step layout). The normaliser's
/// epsilon (1e-8) is not taken off the stored std: its effect is below f32
/// resolution for stds above 1e-1 and under 1e-6 relative above 1e-2.
///
/// # Errors
/// When a file cannot be written.
pub fn write(
    out: &guarded_io::Output,
    origin: &Origin,
    normalization: &Normalization,
    image_mean: [f64; 3],
    image_std: [f64; 3],
    image_shape: [i64; 3],
) -> Result<()> {
    let state_shape = vec![14];
    let device = json!({"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": null}});
    let pre = json!({
        "name": "policy_preprocessor",
        "steps": [
            {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
            {"registry_name": "to_batch_processor", "config": {}},
            device.clone(),
            normalizer_step(
                "normalizer_processor",
                &[
                    (&origin.state_key, "STATE", state_shape.clone()),
                    (&origin.image_key, "VISUAL", image_shape.to_vec()),
                    (&origin.action_key, "ACTION", state_shape.clone()),
                ],
                PREPROCESSOR_STATS_FILE,
            ),
        ],
    });
    let post = json!({
        "name": "policy_postprocessor",
        "steps": [
            normalizer_step("unnormalizer_processor", &[(&origin.action_key, "ACTION", state_shape)], POSTPROCESSOR_STATS_FILE),
            device,
        ],
    });
    let n = normalization;
    let v = |x: &[f32]| Tensor::from_slice(x);
    let image = |x: [f64; 3]| Tensor::from_slice(&x.map(|c| c as f32)).view([3, 1, 1]);
    let action = vec![
        (format!("{}.mean", origin.action_key), v(&n.action_mean)),
        (format!("{}.std", origin.action_key), v(&n.action_std)),
    ];
    let mut inputs = vec![
        (format!("{}.mean", origin.state_key), v(&n.qpos_mean)),
        (format!("{}.std", origin.state_key), v(&n.qpos_std)),
        (format!("{}.mean", origin.image_key), image(image_mean)),
        (format!("{}.std", origin.image_key), image(image_std)),
    ];
    inputs.extend(action.iter().map(|(k, t)| (k.clone(), t.shallow_clone())));
    out.write_in_with(PREPROCESSOR_STATS_FILE, |tmp| Ok(Tensor::write_safetensors(&inputs, tmp)?))?;
    out.write_in_with(POSTPROCESSOR_STATS_FILE, |tmp| Ok(Tensor::write_safetensors(&action, tmp)?))?;
    out.write_json_in(PREPROCESSOR_FILE, &pre)?;
    out.write_json_in(POSTPROCESSOR_FILE, &post)
}
