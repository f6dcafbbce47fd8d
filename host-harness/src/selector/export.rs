//! tch actor -> selector-core parameters -> `.ksel` images.

use anyhow::{anyhow, Result};
use selector_core::encode::{
    calibrate, encode_f32, encode_q8, AlignedImage, DenseParams, NormalizationParams, SelectorParams,
};
use selector_core::image::{Provenance, MAX_TASK_LEN};
use tch::Tensor;

use super::network::SelectorNet;

fn to_vec(t: &Tensor) -> Result<Vec<f32>> {
    Vec::<f32>::try_from(t.detach().to_kind(tch::Kind::Float).flatten(0, -1))
        .map_err(|e| anyhow!("reading a tensor: {e}"))
}

/// What an image records it was trained for: the run's task and the
/// SHA-256 (hex) of its ACT's weights.
///
/// # Errors
/// A task name longer than the format holds, or a hash that is not 64 hex digits.
pub fn provenance(task: &str, act_sha256_hex: &str) -> Result<Provenance> {
    let task = heapless::String::try_from(task)
        .map_err(|_| anyhow!("task name {task:?} is longer than an image holds ({MAX_TASK_LEN} bytes)"))?;
    Ok(Provenance { task, act_sha256: crate::weights::sha256_bytes(act_sha256_hex)? })
}

/// The actor's weights in selector-core's form (row-major [out][in], as
/// torch), recording `provenance`.
pub fn selector_params(net: &SelectorNet, provenance: Option<Provenance>) -> Result<SelectorParams> {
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
        profile: net.config.profile(),
        provenance,
    })
}

/// An f32 image of the actor, recording `provenance`.
pub fn export_f32(net: &SelectorNet, provenance: Option<Provenance>) -> Result<AlignedImage> {
    Ok(encode_f32(&selector_params(net, provenance)?)?)
}

/// A q8 image of the actor, its scales calibrated on `features` (recorded
/// from rollouts), recording `provenance`.
pub fn export_q8(net: &SelectorNet, features: &[Vec<f32>], provenance: Option<Provenance>) -> Result<AlignedImage> {
    let params = selector_params(net, provenance)?;
    let calibration = calibrate(&params, features.iter().map(Vec::as_slice))?;
    Ok(encode_q8(&params, &calibration)?)
}

/// Number format of an exported image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ImageFormat {
    /// IEEE f32 weights.
    F32,
    /// int8 weights, int16 activations.
    Q8,
}

/// How an exported image agrees with the trained network.
#[derive(Debug, Clone, Copy)]
pub struct ExportReport {
    /// Recorded decisions compared.
    pub decisions: usize,
    /// Share where selector-core's f32 image picks the tch actor's k'.
    pub f32_agrees_with_tch: f64,
    /// Share where the written image picks the f32 image's k'.
    pub image_agrees_with_f32: f64,
    /// Bytes written.
    pub bytes: usize,
}

/// Writes the selector checkpoint `selector` as a `format` image to `out`
/// (atomically) and measures the greedy agreement between the tch actor,
/// the f32 image and the written image on the checkpoint's recorded
/// rollout features.
///
/// # Errors
/// A checkpoint without recorded features, a run still training unless
/// `while_training`, an existing `out` unless `replace`, or a failed
/// encode or write.
pub fn export_to_file(
    selector: &std::path::Path,
    format: ImageFormat,
    out: &std::path::Path,
    replace: bool,
    while_training: bool,
) -> Result<ExportReport> {
    use anyhow::{bail, ensure, Context};
    let output = guarded_io::Output::file(out).replace(replace).open()?;
    if let Some(trainer) = guarded_io::lock::held_by(selector) {
        ensure!(
            while_training,
            "{} is still being trained ({trainer}); its weights change every iteration. Wait for the run to \
             finish, or pass --while-training to export its latest checkpoint anyway",
            selector.display()
        );
        eprintln!("note: exporting {} while it trains ({trainer}): its latest checkpoint", selector.display());
    }
    if output.existed() {
        // --replace replaces only a selector image, never another file.
        let old = std::fs::read(out).with_context(|| format!("cannot read {}", out.display()))?;
        let old = selector_core::encode::AlignedImage::from_bytes(&old);
        ensure!(
            selector_core::image::decode(old.as_bytes(), usize::MAX, usize::MAX).is_ok(),
            "{} is not a selector image, so --replace does not replace it; choose another --out",
            out.display()
        );
    }
    let (_vs, net, state, features) = super::checkpoint::load(selector)?;
    if features.is_empty() {
        bail!("{} has no recorded rollout features (features.safetensors)", selector.display());
    }
    // A run from before ACT hashes were recorded cannot say what it was
    // trained on: its image is written without a provenance, as before.
    let provenance = match &state.act_sha256 {
        Some(sha) => Some(provenance(&state.task, sha)?),
        None => {
            eprintln!(
                "warning: {} does not record its ACT's hash, so the image records no task or ACT (eval cannot check                  them)",
                selector.display()
            );
            None
        }
    };
    let f32_image = export_f32(&net, provenance.clone())?;
    let image = match format {
        ImageFormat::F32 => f32_image.clone(),
        ImageFormat::Q8 => export_q8(&net, &features, provenance)?,
    };
    let f32_model = selector_core::PaperModel::decode(f32_image.as_bytes())?;
    let model = selector_core::PaperModel::decode(image.as_bytes())?;
    let mut scratch = Box::new(selector_core::PaperScratch::new());
    let d = net.config.input_dim as i64;
    let x = Tensor::from_slice(&features.concat()).reshape([features.len() as i64, d]);
    let tch_choice = Vec::<i64>::try_from(net.logits(&x, false).argmax(-1, false))?;
    let (mut same_tch, mut same_f32) = (0usize, 0usize);
    for (f, &t) in features.iter().zip(&tch_choice) {
        let f32_index = f32_model.select(f, &mut scratch)?.index;
        let index = model.select(f, &mut scratch)?.index;
        same_tch += usize::from(f32_index as i64 == t);
        same_f32 += usize::from(index == f32_index);
    }
    let n = features.len() as f64;
    output.write(image.as_bytes())?;
    Ok(ExportReport {
        decisions: features.len(),
        f32_agrees_with_tch: same_tch as f64 / n,
        image_agrees_with_f32: same_f32 as f64 / n,
        bytes: image.as_bytes().len(),
    })
}
