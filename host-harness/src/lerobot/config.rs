//! LeRobot's ACT `config.json` (lerobot 0.6.1, `type = "act"`) <-> this
//! project's [`ActConfig`] and [`Origin`].
//!
//! Each field LeRobot writes is in exactly one of three groups: mapped onto
//! the architecture, required to hold a value this project's ACT computes
//! the same way (`pre_norm = false`, ...), or about training and the hub
//! only (`optimizer_lr`, `push_to_hub`, ...). A field in none of them is an
//! error that names it, since nothing can tell whether it changes the
//! network.

use std::collections::BTreeMap;

use anyhow::{bail, ensure, Context, Result};
use serde_json::{json, Map, Value};

use super::Origin;
use crate::act::config::{ActConfig, BackboneKind, ACTION_DIM, IMAGENET_MEAN, IMAGENET_STD, STATE_DIM};

/// Fields that only concern training, devices or the hub.
const NOT_ARCHITECTURE: &[&str] = &[
    "device",
    "use_amp",
    "use_peft",
    "push_to_hub",
    "repo_id",
    "private",
    "tags",
    "license",
    "pretrained_path",
    "pretrained_revision",
    "optimizer_lr",
    "optimizer_weight_decay",
    "optimizer_lr_backbone",
    // The weights come from model.safetensors, whatever initialised them.
    "pretrained_backbone_weights",
];

/// Fields this module reads.
const MAPPED: &[&str] = &[
    "type",
    "n_obs_steps",
    "input_features",
    "output_features",
    "chunk_size",
    "n_action_steps",
    "normalization_mapping",
    "vision_backbone",
    "replace_final_stride_with_dilation",
    "pre_norm",
    "dim_model",
    "n_heads",
    "dim_feedforward",
    "feedforward_activation",
    "n_encoder_layers",
    "n_decoder_layers",
    "use_vae",
    "latent_dim",
    "n_vae_encoder_layers",
    "temporal_ensemble_coeff",
    "dropout",
    "kl_weight",
];

/// The camera this project's simulation renders.
pub const TOP_CAMERA_KEY: &str = "observation.images.top";

/// What a LeRobot ACT config says, in this project's terms.
#[derive(Clone, Debug, PartialEq)]
pub struct LeRobotConfig {
    /// The architecture (image statistics still ImageNet's: they live in
    /// the processor files, see [`super::stats`]).
    pub model: ActConfig,
    /// Feature keys and execution settings.
    pub origin: Origin,
    /// `normalization_mapping`: feature type (`STATE`, `VISUAL`, `ACTION`) -> mode.
    pub normalization_mapping: BTreeMap<String, String>,
}

/// A feature of `input_features` / `output_features`: its type and shape.
struct Feature {
    key: String,
    kind: String,
    shape: Vec<i64>,
}

fn features(config: &Map<String, Value>, field: &str) -> Result<Vec<Feature>> {
    let map = config
        .get(field)
        .and_then(Value::as_object)
        .with_context(|| format!("field `{field}` is missing or not an object"))?;
    map.iter()
        .map(|(key, f)| {
            let kind = f["type"].as_str().with_context(|| format!("field `{field}.{key}.type` is not a string"))?;
            let shape = f["shape"]
                .as_array()
                .and_then(|a| a.iter().map(Value::as_i64).collect::<Option<Vec<i64>>>())
                .with_context(|| format!("field `{field}.{key}.shape` is not a list of integers"))?;
            Ok(Feature { key: key.clone(), kind: kind.to_string(), shape })
        })
        .collect()
}

/// The state, camera (with its height and width) and action keys of the
/// config's `input_features` and `output_features`: one STATE of ALOHA's
/// joints, the `top` camera, one ACTION.
fn feature_keys(c: &serde_json::Map<String, Value>) -> Result<(String, (String, i64, i64), String)> {
    let inputs = features(c, "input_features")?;
    let cameras: Vec<&str> = inputs.iter().filter(|f| f.kind == "VISUAL").map(|f| f.key.as_str()).collect();
    ensure!(
        cameras.len() <= 1,
        "field `input_features` has more than one camera ({cameras:?}); this project's ACT takes one ({TOP_CAMERA_KEY})"
    );
    let mut state = None;
    let mut image = None;
    for f in &inputs {
        match f.kind.as_str() {
            "STATE" => {
                ensure!(state.is_none(), "field `input_features` has two STATE features");
                ensure!(
                    f.shape == [STATE_DIM],
                    "field `input_features.{}.shape` is {:?}; ALOHA's joint state has {STATE_DIM} dimensions",
                    f.key,
                    f.shape
                );
                state = Some(f.key.clone());
            }
            "VISUAL" => {
                ensure!(
                    f.key == TOP_CAMERA_KEY,
                    "field `input_features.{}`: the simulation renders only the `top` camera ({TOP_CAMERA_KEY})",
                    f.key
                );
                ensure!(
                    f.shape.len() == 3 && f.shape[0] == 3,
                    "field `input_features.{}.shape` is {:?}; expected [3, height, width]",
                    f.key,
                    f.shape
                );
                image = Some((f.key.clone(), f.shape[1], f.shape[2]));
            }
            other => {
                bail!("field `input_features.{}` has type {other}; only STATE and VISUAL inputs can be imported", f.key)
            }
        }
    }
    let state_key = state.context("field `input_features` has no STATE feature")?;
    let (image_key, image_height, image_width) = image.context("field `input_features` has no VISUAL feature")?;
    let outputs = features(c, "output_features")?;
    ensure!(outputs.len() == 1, "field `output_features` has {} features; expected one ACTION", outputs.len());
    let action = &outputs[0];
    ensure!(
        action.kind == "ACTION",
        "field `output_features.{}` has type {}; expected ACTION",
        action.key,
        action.kind
    );
    ensure!(
        action.shape == [ACTION_DIM],
        "field `output_features.{}.shape` is {:?}; ALOHA's action has {ACTION_DIM} dimensions",
        action.key,
        action.shape
    );
    Ok((state_key, (image_key, image_height, image_width), action.key.clone()))
}

/// The config's `normalization_mapping`: feature kind -> mode.
fn normalization_mapping(c: &serde_json::Map<String, Value>) -> Result<BTreeMap<String, String>> {
    c.get("normalization_mapping")
        .and_then(Value::as_object)
        .context("field `normalization_mapping` is missing or not an object")?
        .iter()
        .map(|(k, v)| {
            let mode = v.as_str().with_context(|| format!("field `normalization_mapping.{k}` is not a string"))?;
            Ok((k.clone(), mode.to_string()))
        })
        .collect()
}

/// Parses the `config.json` text of a LeRobot ACT policy.
///
/// # Errors
/// Names the field whose value this project cannot represent, and any
/// field it does not know.
pub fn parse(text: &str) -> Result<LeRobotConfig> {
    let value: Value = serde_json::from_str(text).context("not JSON")?;
    let c = value.as_object().context("not a JSON object")?;
    if let Some(unknown) = c.keys().find(|k| !MAPPED.contains(&k.as_str()) && !NOT_ARCHITECTURE.contains(&k.as_str())) {
        bail!("field `{unknown}` is not one lerobot 0.6.1's ACT writes; this project cannot tell whether it changes the network");
    }
    let int = |field: &str| -> Result<i64> {
        c.get(field).and_then(Value::as_i64).with_context(|| format!("field `{field}` is missing or not an integer"))
    };
    let float = |field: &str| -> Result<f64> {
        c.get(field).and_then(Value::as_f64).with_context(|| format!("field `{field}` is missing or not a number"))
    };
    let string = |field: &str| -> Result<&str> {
        c.get(field).and_then(Value::as_str).with_context(|| format!("field `{field}` is missing or not a string"))
    };
    let boolean = |field: &str| -> Result<bool> {
        c.get(field).and_then(Value::as_bool).with_context(|| format!("field `{field}` is missing or not a boolean"))
    };

    ensure!(string("type")? == "act", "field `type` is {:?}; only ACT policies (\"act\") can be imported", c["type"]);
    ensure!(
        int("n_obs_steps")? == 1,
        "field `n_obs_steps` is {}; this project's ACT sees one observation",
        c["n_obs_steps"]
    );
    ensure!(
        string("vision_backbone")? == "resnet18",
        "field `vision_backbone` is {:?}; only \"resnet18\" can be imported",
        c["vision_backbone"]
    );
    let dilation =
        c.get("replace_final_stride_with_dilation").context("field `replace_final_stride_with_dilation` is missing")?;
    ensure!(
        matches!(dilation, Value::Bool(false)) || dilation.as_i64() == Some(0),
        "field `replace_final_stride_with_dilation` is {dilation}; this project's ResNet18 keeps the final stride"
    );
    ensure!(!boolean("pre_norm")?, "field `pre_norm` is true; this project's transformer layers are post-norm");
    ensure!(
        string("feedforward_activation")? == "relu",
        "field `feedforward_activation` is {:?}; this project's feed-forward blocks use \"relu\"",
        c["feedforward_activation"]
    );
    ensure!(boolean("use_vae")?, "field `use_vae` is false; this project's ACT always has the CVAE encoder");

    let (state_key, (image_key, image_height, image_width), action_key) = feature_keys(c)?;

    let chunk_size = int("chunk_size")?;
    let n_action_steps = int("n_action_steps")?;
    ensure!(
        (1..=chunk_size).contains(&n_action_steps),
        "field `n_action_steps` is {n_action_steps}; it must lie in 1..=chunk_size ({chunk_size})"
    );
    let temporal_ensemble_coeff = match c.get("temporal_ensemble_coeff") {
        None | Some(Value::Null) => None,
        Some(v) => Some(v.as_f64().context("field `temporal_ensemble_coeff` is not a number")?),
    };
    let normalization_mapping = normalization_mapping(c)?;

    let model = ActConfig {
        chunk_size,
        d_model: int("dim_model")?,
        n_heads: int("n_heads")?,
        dim_feedforward: int("dim_feedforward")?,
        n_encoder_layers: int("n_encoder_layers")?,
        n_decoder_layers: int("n_decoder_layers")?,
        n_vae_encoder_layers: int("n_vae_encoder_layers")?,
        latent_dim: int("latent_dim")?,
        dropout: float("dropout")?,
        backbone: BackboneKind::Resnet18,
        cnn_channels: Vec::new(),
        image_height,
        image_width,
        kl_weight: float("kl_weight")?,
        coord_channels: false,
        image_mean: IMAGENET_MEAN,
        image_std: IMAGENET_STD,
        frozen_batch_norm: true,
        // LeRobot's ALOHA policies see gym-aloha's pictures.
        render_as_shipped: true,
    };
    model.validate().context("the architecture it describes is invalid")?;
    Ok(LeRobotConfig {
        model,
        origin: Origin { state_key, image_key, action_key, n_action_steps, temporal_ensemble_coeff },
        normalization_mapping,
    })
}

/// Checks that LeRobot's ACT can represent `model`.
///
/// # Errors
/// Names the field it cannot represent.
pub fn check_exportable(model: &ActConfig) -> Result<()> {
    ensure!(
        model.backbone == BackboneKind::Resnet18,
        "field `model.backbone` is {:?}; LeRobot's ACT has only the ResNet18 backbone",
        model.backbone
    );
    ensure!(!model.coord_channels, "field `model.coord_channels` is true; LeRobot's ACT has no coordinate channels");
    Ok(())
}

/// The `config.json` of a LeRobot ACT policy for `model`. `base`, the
/// imported policy's own config when there is one, keeps the fields this
/// project does not model (optimiser, hub); otherwise they get LeRobot's
/// defaults and `pretrained_backbone_weights` is null (the weights are in
/// the file).
///
/// # Errors
/// When LeRobot cannot represent `model` (see [`check_exportable`]).
pub fn to_json(
    model: &ActConfig,
    origin: &Origin,
    normalization_mapping: &BTreeMap<String, String>,
    base: Option<Value>,
) -> Result<Value> {
    check_exportable(model)?;
    let defaults = || {
        json!({
            "device": "cpu",
            "use_amp": false,
            "use_peft": false,
            "push_to_hub": false,
            "repo_id": null,
            "private": null,
            "tags": null,
            "license": null,
            "pretrained_path": null,
            "pretrained_revision": null,
            "pretrained_backbone_weights": null,
            "optimizer_lr": 1e-5,
            "optimizer_weight_decay": 1e-4,
            "optimizer_lr_backbone": 1e-5,
        })
    };
    let Value::Object(mut c) = base.filter(Value::is_object).unwrap_or_else(defaults) else {
        unreachable!("both sides are objects")
    };
    let mut set = |k: &str, v: Value| {
        c.insert(k.to_string(), v);
    };
    set("type", json!("act"));
    set("n_obs_steps", json!(1));
    let mut inputs = Map::new();
    inputs.insert(origin.state_key.clone(), json!({"type": "STATE", "shape": [STATE_DIM]}));
    inputs.insert(
        origin.image_key.clone(),
        json!({"type": "VISUAL", "shape": [3, model.image_height, model.image_width]}),
    );
    set("input_features", Value::Object(inputs));
    let mut outputs = Map::new();
    outputs.insert(origin.action_key.clone(), json!({"type": "ACTION", "shape": [ACTION_DIM]}));
    set("output_features", Value::Object(outputs));
    set("chunk_size", json!(model.chunk_size));
    set("n_action_steps", json!(origin.n_action_steps));
    set("normalization_mapping", json!(normalization_mapping));
    set("vision_backbone", json!("resnet18"));
    set("replace_final_stride_with_dilation", json!(false));
    set("pre_norm", json!(false));
    set("dim_model", json!(model.d_model));
    set("n_heads", json!(model.n_heads));
    set("dim_feedforward", json!(model.dim_feedforward));
    set("feedforward_activation", json!("relu"));
    set("n_encoder_layers", json!(model.n_encoder_layers));
    set("n_decoder_layers", json!(model.n_decoder_layers));
    set("use_vae", json!(true));
    set("latent_dim", json!(model.latent_dim));
    set("n_vae_encoder_layers", json!(model.n_vae_encoder_layers));
    set("temporal_ensemble_coeff", json!(origin.temporal_ensemble_coeff));
    set("dropout", json!(model.dropout));
    set("kl_weight", json!(model.kl_weight));
    Ok(Value::Object(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> Value {
        json!({
            "type": "act", "n_obs_steps": 1,
            "input_features": {
                "observation.state": {"type": "STATE", "shape": [14]},
                "observation.images.top": {"type": "VISUAL", "shape": [3, 480, 640]}
            },
            "output_features": {"action": {"type": "ACTION", "shape": [14]}},
            "device": "cpu", "use_amp": false, "push_to_hub": false,
            "chunk_size": 100, "n_action_steps": 100,
            "normalization_mapping": {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"},
            "vision_backbone": "resnet18", "pretrained_backbone_weights": null,
            "replace_final_stride_with_dilation": false, "pre_norm": false,
            "dim_model": 512, "n_heads": 8, "dim_feedforward": 3200, "feedforward_activation": "relu",
            "n_encoder_layers": 4, "n_decoder_layers": 1, "use_vae": true, "latent_dim": 32,
            "n_vae_encoder_layers": 4, "temporal_ensemble_coeff": null, "dropout": 0.1, "kl_weight": 10.0,
            "optimizer_lr": 1e-5
        })
    }

    fn with(field: &str, value: Value) -> String {
        let mut c = fixture();
        c[field] = value;
        c.to_string()
    }

    #[test]
    fn lerobot_defaults_map_onto_the_architecture() {
        let parsed = parse(&fixture().to_string()).unwrap();
        assert_eq!((parsed.model.d_model, parsed.model.dim_feedforward, parsed.model.n_decoder_layers), (512, 3200, 1));
        assert_eq!((parsed.model.image_height, parsed.model.image_width), (480, 640));
        assert!(parsed.model.frozen_batch_norm && parsed.model.render_as_shipped);
        assert_eq!(parsed.origin.image_key, TOP_CAMERA_KEY);
        let back = to_json(&parsed.model, &parsed.origin, &parsed.normalization_mapping, Some(fixture())).unwrap();
        assert_eq!(back, fixture());
    }

    #[test]
    fn a_config_this_project_cannot_run_names_the_field() {
        let cases = [
            (with("pre_norm", json!(true)), "`pre_norm`"),
            (with("n_obs_steps", json!(2)), "`n_obs_steps`"),
            (with("feedforward_activation", json!("gelu")), "`feedforward_activation`"),
            (with("vision_backbone", json!("resnet34")), "`vision_backbone`"),
            (with("use_vae", json!(false)), "`use_vae`"),
            (with("n_action_steps", json!(101)), "`n_action_steps`"),
            (with("replace_final_stride_with_dilation", json!(true)), "`replace_final_stride_with_dilation`"),
            (with("some_new_field", json!(1)), "`some_new_field`"),
            (with("dim_model", json!("wide")), "`dim_model`"),
        ];
        for (text, field) in cases {
            let err = format!("{:#}", parse(&text).unwrap_err());
            assert!(err.contains(field), "{field}: {err}");
        }
        let mut env = fixture();
        env["input_features"]["observation.environment_state"] = json!({"type": "ENV", "shape": [14]});
        let err = format!("{:#}", parse(&env.to_string()).unwrap_err());
        assert!(err.contains("input_features.observation.environment_state"), "{err}");
        let mut cam = fixture();
        cam["input_features"]["observation.images.left_wrist"] = json!({"type": "VISUAL", "shape": [3, 480, 640]});
        assert!(format!("{:#}", parse(&cam.to_string()).unwrap_err()).contains("more than one camera"));
    }
}
