//! tch actor -> selector-core parameters -> `.ksel` images.

use anyhow::{anyhow, Result};
use selector_core::encode::{
    calibrate, encode_f32, encode_q8, AlignedImage, DenseParams, NormalizationParams, SelectorParams,
};
use tch::Tensor;

use super::network::SelectorNet;

fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    Vec::<f32>::try_from(t.detach().to_kind(tch::Kind::Float).flatten(0, -1))
        .map_err(|e| anyhow!("reading a tensor: {e}"))
}

/// The actor's weights in selector-core's form (row-major [out][in], as torch).
pub fn selector_params(net: &SelectorNet) -> Result<SelectorParams> {
    let layers: Vec<DenseParams> = net
        .actor_layers()
        .iter()
        .map(|(w, b)| {
            let size = w.size();
            Ok(DenseParams {
                out_dim: size[0] as usize,
                in_dim: size[1] as usize,
                weight: to_vec(w)?,
                bias: to_vec(b)?,
            })
        })
        .collect::<Result<_>>()?;
    let layers: [DenseParams; 4] = layers.try_into().map_err(|_| anyhow!("the actor must have 4 linear layers"))?;
    let (mean, std) = net.normalization();
    Ok(SelectorParams {
        chunk_len: net.config.chunk_len,
        candidates: net.config.candidates.clone(),
        normalization: Some(NormalizationParams { mean: to_vec(&mean)?, std: to_vec(&std)? }),
        layers,
    })
}

/// An f32 image of the actor.
pub fn export_f32(net: &SelectorNet) -> Result<AlignedImage> {
    Ok(encode_f32(&selector_params(net)?)?)
}

/// A q8 image of the actor, its scales calibrated on `features` (recorded
/// from rollouts).
pub fn export_q8(net: &SelectorNet, features: &[Vec<f32>]) -> Result<AlignedImage> {
    let params = selector_params(net)?;
    let calibration = calibrate(&params, features.iter().map(Vec::as_slice))?;
    Ok(encode_q8(&params, &calibration)?)
}
