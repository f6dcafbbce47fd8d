//! `import-lerobot` and `export-lerobot`: a LeRobot ACT policy folder
//! (`config.json`, `model.safetensors`, the two processor pipelines and
//! their statistics) <-> this project's ACT checkpoint folder.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use serde_json::Value;
use tch::{Device, Kind, Tensor};

use super::config::{self, LeRobotConfig};
use super::names::{lerobot_source, VAE_POSITION_TABLE};
use super::stats::{self, POSTPROCESSOR_FILE, PREPROCESSOR_FILE};
use super::{Origin, SOURCE_DIR};
use crate::act::model::sine_position_table_1d;
use crate::act::policy::{CheckpointConfig, CONFIG_FILE, WEIGHTS_FILE};
use crate::act::{ActConfig, ActPolicy};

/// Largest difference allowed between LeRobot's stored CVAE sinusoid table
/// and this project's (both computed in f64 and rounded to f32).
const POSITION_TABLE_TOLERANCE: f64 = 1e-5;

/// What [`import`] read and wrote.
#[derive(Debug)]
pub struct Imported {
    /// The architecture, image statistics included.
    pub model: ActConfig,
    /// Feature keys and execution settings.
    pub origin: Origin,
    /// Normalisation mode per feature type, as the pre-processor applies it.
    pub norm_map: BTreeMap<String, String>,
    /// Values copied: parameters and batch-norm statistics.
    pub values: i64,
}

/// A LeRobot policy folder's model: its config and processors, read.
fn read_lerobot(dir: &Path) -> Result<(LeRobotConfig, stats::Processors)> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut parsed = config::parse(&text).with_context(|| format!("{}", path.display()))?;
    let processors = stats::read(dir, &parsed.origin)?;
    parsed.model.image_mean = processors.image_mean;
    parsed.model.image_std = processors.image_std;
    parsed.model.validate().with_context(|| format!("{}: the image statistics", dir.display()))?;
    Ok((parsed, processors))
}

/// Copies LeRobot's state dict `weights` (read from `path`) into `policy`.
fn copy_into(policy: &ActPolicy, weights: HashMap<String, Tensor>, path: &Path) -> Result<i64> {
    let mut used = HashSet::new();
    let mut values = 0;
    let mut vars: Vec<(String, Tensor)> = policy.var_store().variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| -> Result<()> {
        for (name, var) in &vars {
            let source = lerobot_source(name)?;
            let t = weights.get(&source.name).with_context(|| {
                format!("{}: tensor {} (this project's {name}) is missing", path.display(), source.name)
            })?;
            ensure!(
                matches!(t.kind(), Kind::Float | Kind::Half | Kind::BFloat16 | Kind::Double),
                "{}: tensor {} has element type {:?}, expected a float type",
                path.display(),
                source.name,
                t.kind()
            );
            let t = match source.block {
                Some(b) => {
                    let rows = var.size()[0];
                    ensure!(
                        t.size()[0] == 3 * rows,
                        "{}: tensor {} has {} rows, expected 3 x {rows} (q, k, v)",
                        path.display(),
                        source.name,
                        t.size()[0]
                    );
                    t.narrow(0, b * rows, rows)
                }
                None => t.shallow_clone(),
            };
            ensure!(
                t.size() == var.size(),
                "{}: tensor {} has shape {:?}; the config's model needs {:?} for {name}",
                path.display(),
                source.name,
                t.size(),
                var.size()
            );
            let mut target = var.shallow_clone();
            target.copy_(&t.to_kind(Kind::Float));
            values += t.numel() as i64;
            used.insert(source.name);
        }
        Ok(())
    })?;
    let c = policy.config();
    if let Some(table) = weights.get(VAE_POSITION_TABLE) {
        let ours = sine_position_table_1d(c.chunk_size + 2, c.d_model).unsqueeze(0);
        ensure!(
            table.size() == ours.size(),
            "{}: {VAE_POSITION_TABLE} has shape {:?}, expected {:?}",
            path.display(),
            table.size(),
            ours.size()
        );
        let diff = (table.to_kind(Kind::Float) - ours).abs().max().double_value(&[]);
        ensure!(
            diff <= POSITION_TABLE_TOLERANCE,
            "{}: {VAE_POSITION_TABLE} differs from the sinusoid table by {diff:e}; this project computes that table",
            path.display()
        );
        used.insert(VAE_POSITION_TABLE.to_string());
    }
    let mut extra: Vec<&String> = weights.keys().filter(|k| !used.contains(*k)).collect();
    extra.sort();
    if let Some(first) = extra.first() {
        bail!(
            "{}: tensor {first} ({} unused in all) has no place in this project's ACT; the config and the weights disagree",
            path.display(),
            extra.len()
        );
    }
    Ok(values)
}

fn refuse_existing(out: &Path) -> Result<guarded_io::Output> {
    guarded_io::Output::folder(out).open()
}

/// Imports the LeRobot policy folder `src` into the checkpoint folder `out`
/// (written atomically; refused when `out` holds files).
///
/// # Errors
/// Names the file, field or tensor this project cannot represent.
pub fn import(src: &Path, out: &Path) -> Result<Imported> {
    let output = refuse_existing(out)?;
    let (parsed, processors) = read_lerobot(src)?;
    let policy = ActPolicy::new(&parsed.model, processors.normalization.clone(), Device::Cpu)
        .with_context(|| format!("{}: the normalisation", src.display()))?;
    let weights_path = src.join(WEIGHTS_FILE);
    ensure!(weights_path.exists(), "{} is missing", weights_path.display());
    let weights: HashMap<String, Tensor> = Tensor::read_safetensors(&weights_path)
        .map_err(|e| {
            anyhow::anyhow!("{}: cannot read as safetensors (corrupt or truncated?): {e}", weights_path.display())
        })?
        .into_iter()
        .collect();
    let values = copy_into(&policy, weights, &weights_path)?;
    let mut info = CheckpointConfig::new(parsed.model.clone(), processors.normalization.clone());
    info.lerobot = Some(parsed.origin.clone());
    info.init_from = Some(format!("lerobot:{}", src.display()));
    output.replace_folder(|dir| {
        policy.save(dir, &info)?;
        let dir = guarded_io::Output::folder(dir).continues().open()?;
        for file in lerobot_files(src)? {
            dir.copy_in(&format!("{SOURCE_DIR}/{file}"), &src.join(&file))?;
        }
        Ok(())
    })?;
    Ok(Imported { model: parsed.model, origin: parsed.origin, norm_map: processors.norm_map, values })
}

/// LeRobot's files in a policy folder other than the weights: the config,
/// the two pipelines and their state files.
fn lerobot_files(dir: &Path) -> Result<Vec<String>> {
    let mut files = vec![CONFIG_FILE.to_string(), PREPROCESSOR_FILE.to_string(), POSTPROCESSOR_FILE.to_string()];
    for pipeline in [PREPROCESSOR_FILE, POSTPROCESSOR_FILE] {
        let p = dir.join(pipeline);
        let v: Value =
            serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?)
                .with_context(|| format!("{}: not JSON", p.display()))?;
        for step in v["steps"].as_array().into_iter().flatten() {
            if let Some(f) = step["state_file"].as_str() {
                ensure!(!f.contains('/') && !f.contains('\\'), "{}: state_file {f:?} is not a file name", p.display());
                files.push(f.to_string());
            }
        }
    }
    Ok(files)
}

/// LeRobot's state dict of `policy`: this project's variables under
/// LeRobot's names, q, k and v packed into `in_proj`, plus the CVAE
/// sinusoid table LeRobot keeps as a buffer.
fn state_dict(policy: &ActPolicy) -> Result<Vec<(String, Tensor)>> {
    let mut whole: BTreeMap<String, Tensor> = BTreeMap::new();
    let mut packed: BTreeMap<String, [Option<Tensor>; 3]> = BTreeMap::new();
    for (name, var) in policy.var_store().variables() {
        let source = lerobot_source(&name)?;
        let t = var.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
        match source.block {
            Some(b) => packed.entry(source.name).or_default()[b as usize] = Some(t),
            None => {
                whole.insert(source.name, t);
            }
        }
    }
    for (name, blocks) in packed {
        let [Some(q), Some(k), Some(v)] = blocks else { bail!("{name}: q, k or v is missing") };
        whole.insert(name, Tensor::cat(&[q, k, v], 0));
    }
    let c = policy.config();
    whole.insert(VAE_POSITION_TABLE.to_string(), sine_position_table_1d(c.chunk_size + 2, c.d_model).unsqueeze(0));
    Ok(whole.into_iter().collect())
}

/// Exports the checkpoint folder `act` as a LeRobot policy folder `out`
/// (written atomically; refused when `out` holds files). A policy that
/// `import-lerobot` made and whose normalisation is unchanged gets its
/// LeRobot config and processor files back verbatim; any other gets
/// MEAN_STD processors for its normalisation and LeRobot's defaults for
/// the fields this project does not model.
///
/// # Errors
/// Names the field LeRobot cannot represent (the small CNN backbone, the
/// coordinate channels), or the file that cannot be read or written.
pub fn export(act: &Path, out: &Path) -> Result<()> {
    let output = refuse_existing(out)?;
    let (policy, info) = ActPolicy::load(act, Device::Cpu)?;
    let model = policy.config().clone();
    config::check_exportable(&model).with_context(|| format!("{}", act.join(CONFIG_FILE).display()))?;
    let origin = info.lerobot.clone().unwrap_or_else(|| Origin {
        state_key: "observation.state".into(),
        image_key: config::TOP_CAMERA_KEY.into(),
        action_key: "action".into(),
        n_action_steps: model.chunk_size,
        temporal_ensemble_coeff: None,
    });
    // The imported files still describe this checkpoint when they fold into
    // exactly its normalisation.
    let kept = act.join(SOURCE_DIR);
    let verbatim = info.lerobot.is_some()
        && stats::read(&kept, &origin).is_ok_and(|p| {
            p.normalization == *policy.normalization()
                && p.image_mean == model.image_mean
                && p.image_std == model.image_std
        });
    let tensors = state_dict(&policy)?;
    output.replace_folder(|tmp| {
        let dir = guarded_io::Output::folder(tmp).continues().open()?;
        dir.write_in_with(WEIGHTS_FILE, |w| Ok(Tensor::write_safetensors(&tensors, w)?))?;
        let (base, norm_map) = if verbatim {
            for file in lerobot_files(&kept)? {
                if file != CONFIG_FILE {
                    dir.copy_in(&file, &kept.join(&file))?;
                }
            }
            let base: Value = guarded_io::input::read_json(&kept.join(CONFIG_FILE), "a LeRobot policy config")?;
            let map = config::parse(&base.to_string())?.normalization_mapping;
            (Some(base), map)
        } else {
            stats::write(
                &dir,
                &origin,
                policy.normalization(),
                model.image_mean,
                model.image_std,
                [3, model.image_height, model.image_width],
            )?;
            let map = ["VISUAL", "STATE", "ACTION"].map(|k| (k.to_string(), "MEAN_STD".to_string())).into();
            (None, map)
        };
        let json = config::to_json(&model, &origin, &norm_map, base)?;
        dir.write_json_in(CONFIG_FILE, &json)
    })
}
