//! `upgrade-image`: a selector image from before format version 4 given the
//! provenance it lacks (the task and the ACT it was trained for), its
//! weights byte for byte.

use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use selector_core::encode::{with_provenance, AlignedImage};
use selector_core::image::{decode, FORMAT_MAX_DIM};

use crate::sim::task::TaskId;
use crate::weights;

/// What [`upgrade_image`] wrote.
#[derive(Debug, Clone)]
pub struct Upgraded {
    /// The input's format version.
    pub from_version: u16,
    /// SHA-256 of the input.
    pub from_sha256: String,
    /// SHA-256 of the version-4 image written.
    pub to_sha256: String,
    /// Its length.
    pub bytes: usize,
}

/// Writes `image` to `out` as version 4, recording `task` and the ACT in
/// `act_dir` (which must be `task`'s unless `allow_task_mismatch`). Checked
/// before anything is written: the image decodes, records no provenance
/// yet, and fits the ACT (chunk length and encoder features); the image
/// written decodes to the same network, and without its provenance gives
/// the input back byte for byte.
///
/// # Errors
/// Any of the checks above, an existing `out` unless `replace` (and then
/// only a selector image), or a failed read or write.
pub fn upgrade_image(
    image: &Path,
    task: TaskId,
    act_dir: &Path,
    allow_task_mismatch: bool,
    out: &Path,
    replace: bool,
) -> Result<Upgraded> {
    let output = guarded_io::Output::file(out).replace(replace).open()?;
    let from_sha256 = weights::verified_sha256(image)?;
    let raw = std::fs::read(image).with_context(|| format!("cannot read the selector image {}", image.display()))?;
    let old = AlignedImage::from_bytes(&raw);
    let max = FORMAT_MAX_DIM as usize;
    let header = decode(old.as_bytes(), max, max)
        .with_context(|| format!("{} is not a valid selector image", image.display()))?
        .header;
    if let Some(p) = &header.provenance {
        bail!(
            "{} is already format version 4 and records task {} and the ACT whose weights hash to {}; nothing to \
             upgrade",
            image.display(),
            p.task,
            weights::sha256_hex(&p.act_sha256)
        );
    }
    if output.existed() {
        let existing =
            AlignedImage::from_bytes(&std::fs::read(out).with_context(|| format!("reading {}", out.display()))?);
        ensure!(
            decode(existing.as_bytes(), max, max).is_ok(),
            "{} is not a selector image, so --replace does not replace it; choose another --out",
            out.display()
        );
    }
    let act = weights::load_act(act_dir, task, allow_task_mismatch)?;
    let config = act.policy.config();
    ensure!(
        header.chunk_len as i64 == config.chunk_size && header.encoder_dim() == config.feature_dim() as usize,
        "{} was built for chunks of {} actions and {} encoder features; the ACT in {} gives {} and {}, so it was not \
         trained on that ACT",
        image.display(),
        header.chunk_len,
        header.encoder_dim(),
        act_dir.display(),
        config.chunk_size,
        config.feature_dim()
    );
    let provenance = super::export::provenance(&task.to_string(), &act.sha256)?;
    let upgraded = with_provenance(old.as_bytes(), Some(provenance))?;
    let back = with_provenance(upgraded.as_bytes(), None)?;
    ensure!(back.as_bytes() == old.as_bytes(), "the rewritten image does not give {} back", image.display());
    output.write(upgraded.as_bytes())?;
    Ok(Upgraded {
        from_version: header.to_body()?.format_version(),
        from_sha256,
        to_sha256: weights::sha256_of(upgraded.as_bytes()),
        bytes: upgraded.as_bytes().len(),
    })
}
