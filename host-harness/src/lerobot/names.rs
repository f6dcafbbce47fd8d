//! LeRobot ACT state-dict names <-> this project's variable names.
//!
//! | this project | LeRobot (`ACTPolicy.state_dict()`) |
//! |---|---|
//! | `backbone.*` | `model.backbone.*` (torchvision names) |
//! | `input_proj` | `model.encoder_img_feat_input_proj` |
//! | `latent_proj` | `model.encoder_latent_input_proj` |
//! | `state_proj` | `model.encoder_robot_state_input_proj` |
//! | `token_pos` | `model.encoder_1d_feature_pos_embed.weight` |
//! | `queries` | `model.decoder_pos_embed.weight` |
//! | `action_head` | `model.action_head` |
//! | `encoder.layer{i}` | `model.encoder.layers.{i}` |
//! | `decoder.layer{i}`, `decoder.norm` | `model.decoder.layers.{i}`, `model.decoder.norm` |
//! | `vae.cls`, `vae.state_proj`, `vae.action_proj`, `vae.latent_out` | `model.vae_encoder_cls_embed.weight`, `..._robot_state_input_proj`, `..._action_input_proj`, `..._latent_output_proj` |
//! | `vae.layer{i}` | `model.vae_encoder.layers.{i}` |
//!
//! Inside a transformer layer: `self_attn.{q,k,v}` are the three row blocks
//! of `self_attn.in_proj_{weight,bias}` (`cross_attn` likewise of
//! `multihead_attn`), `*.out` is `*.out_proj`, `ff.fc1` / `ff.fc2` are
//! `linear1` / `linear2`, and `norm{1,2,3}` keep their names.

use anyhow::{bail, Context, Result};

/// LeRobot's fixed sinusoid table of the CVAE encoder: a buffer in its
/// state dict, computed (not stored) here.
pub const VAE_POSITION_TABLE: &str = "model.vae_encoder_pos_enc";

/// Where one of this project's variables lives in a LeRobot state dict.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Source {
    /// The LeRobot tensor name.
    pub name: String,
    /// For q, k and v: which of the packed `in_proj` tensor's three equal
    /// row blocks (0: q, 1: k, 2: v).
    pub block: Option<i64>,
}

impl Source {
    fn whole(name: String) -> Self {
        Self { name, block: None }
    }
}

/// Splits `layer{i}.rest` into (i, rest).
fn layer_index<'a>(ours: &str, part: &'a str) -> Result<(&'a str, &'a str)> {
    let (layer, rest) = part.split_once('.').with_context(|| format!("{ours}: no tensor after the layer"))?;
    let index = layer.strip_prefix("layer").with_context(|| format!("{ours}: expected layer<i>"))?;
    index.parse::<usize>().with_context(|| format!("{ours}: bad layer index"))?;
    Ok((index, rest))
}

/// The LeRobot name of a tensor inside a transformer layer.
fn layer_tensor(ours: &str, prefix: &str, rest: &str) -> Result<Source> {
    let (module, param) = rest.rsplit_once('.').with_context(|| format!("{ours}: no parameter name"))?;
    let attention = |lerobot: &str, proj: &str| -> Result<Source> {
        Ok(match proj {
            "q" | "k" | "v" => Source {
                name: format!("{prefix}.{lerobot}.in_proj_{param}"),
                block: Some(match proj {
                    "q" => 0,
                    "k" => 1,
                    _ => 2,
                }),
            },
            "out" => Source::whole(format!("{prefix}.{lerobot}.out_proj.{param}")),
            _ => bail!("{ours}: unknown attention projection {proj}"),
        })
    };
    match module.split_once('.') {
        Some(("self_attn", proj)) => attention("self_attn", proj),
        Some(("cross_attn", proj)) => attention("multihead_attn", proj),
        Some(("ff", "fc1")) => Ok(Source::whole(format!("{prefix}.linear1.{param}"))),
        Some(("ff", "fc2")) => Ok(Source::whole(format!("{prefix}.linear2.{param}"))),
        None if matches!(module, "norm1" | "norm2" | "norm3") => {
            Ok(Source::whole(format!("{prefix}.{module}.{param}")))
        }
        _ => bail!("{ours}: no LeRobot counterpart"),
    }
}

/// The LeRobot tensor that holds this project's variable `ours`.
///
/// # Errors
/// When `ours` is not a variable of the ResNet18 ACT.
pub fn lerobot_source(ours: &str) -> Result<Source> {
    let (head, rest) = ours.split_once('.').unwrap_or((ours, ""));
    let whole = |name: &str| Ok(Source::whole(name.to_string()));
    match head {
        "backbone" => whole(&format!("model.backbone.{rest}")),
        "input_proj" => whole(&format!("model.encoder_img_feat_input_proj.{rest}")),
        "latent_proj" => whole(&format!("model.encoder_latent_input_proj.{rest}")),
        "state_proj" => whole(&format!("model.encoder_robot_state_input_proj.{rest}")),
        "action_head" => whole(&format!("model.action_head.{rest}")),
        "token_pos" if rest.is_empty() => whole("model.encoder_1d_feature_pos_embed.weight"),
        "queries" if rest.is_empty() => whole("model.decoder_pos_embed.weight"),
        "encoder" => {
            let (i, inner) = layer_index(ours, rest)?;
            layer_tensor(ours, &format!("model.encoder.layers.{i}"), inner)
        }
        "decoder" => match rest.strip_prefix("norm.") {
            Some(param) => whole(&format!("model.decoder.norm.{param}")),
            None => {
                let (i, inner) = layer_index(ours, rest)?;
                layer_tensor(ours, &format!("model.decoder.layers.{i}"), inner)
            }
        },
        "vae" => {
            let (module, param) = rest.split_once('.').unwrap_or((rest, ""));
            match module {
                "cls" if param.is_empty() => whole("model.vae_encoder_cls_embed.weight"),
                "state_proj" => whole(&format!("model.vae_encoder_robot_state_input_proj.{param}")),
                "action_proj" => whole(&format!("model.vae_encoder_action_input_proj.{param}")),
                "latent_out" => whole(&format!("model.vae_encoder_latent_output_proj.{param}")),
                _ => {
                    let (i, inner) = layer_index(ours, rest)?;
                    layer_tensor(ours, &format!("model.vae_encoder.layers.{i}"), inner)
                }
            }
        }
        _ => bail!("{ours}: no LeRobot counterpart"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_table() {
        let s = |n: &str| lerobot_source(n).unwrap();
        assert_eq!(
            s("backbone.layer2.0.downsample.1.running_var").name,
            "model.backbone.layer2.0.downsample.1.running_var"
        );
        assert_eq!(s("token_pos").name, "model.encoder_1d_feature_pos_embed.weight");
        assert_eq!(
            s("encoder.layer3.self_attn.k.bias"),
            Source { name: "model.encoder.layers.3.self_attn.in_proj_bias".into(), block: Some(1) }
        );
        assert_eq!(
            s("decoder.layer0.cross_attn.v.weight"),
            Source { name: "model.decoder.layers.0.multihead_attn.in_proj_weight".into(), block: Some(2) }
        );
        assert_eq!(
            s("decoder.layer1.cross_attn.out.weight").name,
            "model.decoder.layers.1.multihead_attn.out_proj.weight"
        );
        assert_eq!(s("decoder.norm.bias").name, "model.decoder.norm.bias");
        assert_eq!(s("vae.layer0.ff.fc2.weight").name, "model.vae_encoder.layers.0.linear2.weight");
        assert_eq!(s("vae.layer0.norm2.weight").name, "model.vae_encoder.layers.0.norm2.weight");
        assert_eq!(s("vae.cls").name, "model.vae_encoder_cls_embed.weight");
        assert!(lerobot_source("backbone_extra").is_err());
        assert!(lerobot_source("encoder.layerX.ff.fc1.weight").is_err());
    }
}
