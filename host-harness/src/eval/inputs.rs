//! The inputs of an evaluation, each checked before anything runs: the
//! seeds ([`SeedRange`]), the `--policies` list ([`PolicySpec`]), each
//! selector's image or flash binary (decoded, against ACT and what it was
//! trained for), and the output folder.

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use selector_core::encode::AlignedImage;
use selector_core::Execution;

use crate::act::policy::ActPolicy;
use crate::policy::name::{Numbers, PolicyFile, SelectorSite, SelectorUse};
use crate::policy::strategies::selector::{renamed, IMAGE_LIMITS};
use crate::policy::Policy;
use crate::sim::task::TaskId;
use crate::weights;

/// Seeds below this are demonstration seeds: `record` starts at 0 and a
/// task needs a few thousand attempts at most, so evaluation starts here.
pub const DEMO_SEEDS_END: u64 = 100_000;

/// Most episodes one evaluation may ask for.
pub const MAX_EPISODES: usize = 1_000_000;

/// The seeds of an evaluation: `start .. start + episodes`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeedRange {
    /// First seed.
    pub start: u64,
    /// Number of episodes.
    pub episodes: usize,
}

impl SeedRange {
    /// A checked range: 1 to [`MAX_EPISODES`] episodes, no overflow, and
    /// clear of the demonstration seeds unless `allow_demo_seeds`.
    ///
    /// # Errors
    /// Says which rule the range breaks.
    pub fn new(start: u64, episodes: usize, allow_demo_seeds: bool) -> Result<Self> {
        ensure!(episodes >= 1, "--episodes must be at least 1");
        ensure!(
            episodes <= MAX_EPISODES,
            "--episodes {episodes} is more than the {MAX_EPISODES} one evaluation may run"
        );
        ensure!(
            start.checked_add(episodes as u64).is_some(),
            "--seed-start {start} plus {episodes} episodes runs past the largest seed ({})",
            u64::MAX
        );
        ensure!(
            allow_demo_seeds || start >= DEMO_SEEDS_END,
            "--seed-start {start} is a demonstration seed (0..{DEMO_SEEDS_END}); evaluate from {DEMO_SEEDS_END} up \
             (test seeds 100000+, validation seeds 200000+), or pass --allow-demo-seeds"
        );
        Ok(Self { start, episodes })
    }

    /// Seed of episode `i`.
    pub fn seed(self, i: usize) -> u64 {
        self.start + i as u64
    }
}

/// A `--policies` entry: a policy and, for the selectors, a file.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySpec {
    /// The policy (its name is the result's name).
    pub policy: Policy,
    /// The selector image (`.ksel`) or flash binary.
    pub file: Option<PathBuf>,
}

impl PolicySpec {
    /// The result's name.
    pub fn name(&self) -> &str {
        self.policy.name()
    }

    /// Parses a comma-separated `--policies` list. With `site` = MCU the
    /// policies with a firmware form run on the firmware, under its name
    /// (`adaptive_mcu[_q8][_label]`, `stale_mcu_cut_*`).
    ///
    /// # Errors
    /// An empty list, an unknown name, a file missing or superfluous, or a
    /// name given twice.
    pub fn parse_list(text: &str, site: SelectorSite) -> Result<Vec<Self>> {
        let mut specs: Vec<Self> = Vec::new();
        for entry in text.split(',').map(str::trim) {
            ensure!(!entry.is_empty(), "--policies {text:?} has an empty entry");
            let (name, file) = entry.split_once('=').map_or((entry, None), |(n, f)| (n.trim(), Some(f.trim())));
            let mut policy = Policy::parse(name)?;
            match (policy.is_selector(), file) {
                (true, None | Some("")) => bail!("policy {name} needs a file: {name}=PATH"),
                (false, Some(file)) => bail!("policy {name} takes no file: remove `={file}`"),
                _ => {}
            }
            if site == SelectorSite::Mcu {
                policy = policy.on_mcu()?;
            }
            let name = policy.name();
            ensure!(!specs.iter().any(|s| s.name() == name), "policy {name} is given twice in --policies");
            specs.push(Self { policy, file: file.map(PathBuf::from) });
        }
        Ok(specs)
    }
}

/// Reads and checks a selector policy's file: an image, or a flash binary
/// for a policy on the firmware. Returns it with its SHA-256, and what it
/// was trained for when that differs from this run and the mismatch is allowed.
///
/// # Errors
/// The file is missing, of the wrong kind, fails to decode, does not fit
/// ACT, or was trained for another task or ACT (unless allowed).
pub fn checked_file(
    name: &str,
    selector: SelectorUse,
    execution: Execution,
    path: &Path,
    act: &ActPolicy,
    trained_for: &TrainedFor<'_>,
) -> Result<(PolicyFile, String, Option<String>)> {
    ensure!(path.is_file(), "policy {name}: the file {} does not exist", path.display());
    let sha = weights::verified_sha256(path).with_context(|| format!("policy {name}"))?;
    let kind = (selector.numbers, execution);
    let is_flash = path.extension().is_some_and(|e| e == "bin");
    let mismatch;
    let file = match (selector.site, is_flash) {
        (SelectorSite::Mcu, true) => {
            let header = check_flash(path, name, kind, act)?;
            mismatch = trained_for.check(&header, path, name)?;
            PolicyFile::Flash(path.to_path_buf())
        }
        (SelectorSite::Host, true) => {
            bail!("policy {name}: {} is a flash binary; run it as adaptive_mcu={}", path.display(), path.display())
        }
        (_, false) => {
            let image = AlignedImage::read(path)
                .with_context(|| format!("cannot read policy {name}'s selector image {}", path.display()))?;
            let header = check_image(image.as_bytes(), path, name, kind, act)?;
            mismatch = trained_for.check(&header, path, name)?;
            PolicyFile::Image { image, path: path.to_path_buf() }
        }
    };
    Ok((file, sha, mismatch))
}

/// Decodes the selector image `bytes` (from `path`) and checks it against the
/// policy's number format and ACT's chunk length and feature size.
fn check_image(
    bytes: &[u8],
    path: &Path,
    name: &str,
    (numbers, execution): (Numbers, Execution),
    act: &ActPolicy,
) -> Result<selector_core::image::Header> {
    let (max_input, max_hidden) = IMAGE_LIMITS;
    let header = selector_core::image::decode(bytes, max_input, max_hidden).map(|d| d.header).map_err(|e| {
        // The size limits explain only a dimension out of range.
        let limits = match e {
            selector_core::Error::DimensionOutOfRange { .. } => format!(
                " (the host and the firmware run images of at most {max_input} inputs and {max_hidden} hidden units)"
            ),
            _ => String::new(),
        };
        anyhow::anyhow!("{}: not a valid selector image for policy {name}: {e}{limits}", path.display())
    })?;
    let kind = match header.kind {
        selector_core::Kind::F32 => Numbers::F32,
        selector_core::Kind::Q8 => Numbers::Q8,
    };
    ensure!(
        kind == numbers,
        "{} is a {kind} selector image but policy {name} runs {numbers} images: name it {}",
        path.display(),
        renamed(name, kind, execution)
    );
    let trained = header.profile.execution;
    ensure!(
        trained == execution,
        "{} was trained for {trained:?} execution but policy {name} runs {execution:?}: name it {}",
        path.display(),
        renamed(name, kind, trained)
    );
    let config = act.config();
    let chunk_len = config.chunk_size as u16;
    if let Some(&k) = header.candidates.iter().find(|&&k| k > chunk_len) {
        bail!(
            "{}: policy {name}'s candidate k' = {k} is longer than ACT's chunk ({chunk_len} actions); the image \
             was built for chunks of {}",
            path.display(),
            header.chunk_len
        );
    }
    ensure!(
        header.encoder_dim() == config.feature_dim() as usize,
        "{}: policy {name}'s selector takes {} encoder features, this ACT gives {}",
        path.display(),
        header.encoder_dim(),
        config.feature_dim()
    );
    Ok(header)
}

/// What a selector image must have been trained for: `task` and the ACT
/// whose weights hash to `act_sha256`, unless `allow_mismatch`.
pub struct TrainedFor<'a> {
    /// The run's task.
    pub task: TaskId,
    /// SHA-256 of the run's ACT weights.
    pub act_sha256: &'a str,
    /// Run images trained for another task or ACT, with a note.
    pub allow_mismatch: bool,
}

impl TrainedFor<'_> {
    /// Refuses an image that records another task or ACT (unless allowed:
    /// then the differences are returned, for the eval file); says so when
    /// the image records neither (a format before version 4).
    fn check(&self, header: &selector_core::image::Header, path: &Path, name: &str) -> Result<Option<String>> {
        // Images from before format version 4 record nothing, shipped or not.
        let Some(trained) = &header.provenance else {
            eprintln!(
                "note: policy {name}: {} records no task or ACT (an image from before format version 4), so eval \
                 cannot check what it was trained for; `host-harness upgrade-image` records them",
                path.display()
            );
            return Ok(None);
        };
        let (trained_task, trained_act) =
            (trained.task.as_str().to_string(), crate::weights::sha256_hex(&trained.act_sha256));
        let task = self.task.to_string();
        let mut differences = Vec::new();
        if trained_task != task {
            differences.push(format!("task {trained_task} (this run: {task})"));
        }
        if trained_act != self.act_sha256 {
            differences.push(format!("the ACT whose weights hash to {trained_act} (this run's: {})", self.act_sha256));
        }
        if differences.is_empty() {
            return Ok(None);
        }
        if self.allow_mismatch {
            eprintln!(
                "note: policy {name}: {} was trained for {}; running it anyway (--allow-selector-mismatch)",
                path.display(),
                differences.join(" and ")
            );
            return Ok(Some(format!("trained for {}", differences.join(" and "))));
        }
        bail!(
            "policy {name}: {} was trained for {}. Pass the selector trained for this task and ACT, or \
             --allow-selector-mismatch for a deliberate transfer experiment",
            path.display(),
            differences.join(" and ")
        )
    }
}

/// Checks a flash binary's layout before QEMU boots it: a firmware region of
/// [`crate::hil::flash::IMAGE_SLOT_OFFSET`] bytes, then a valid selector image.
fn check_flash(
    path: &Path,
    name: &str,
    numbers: (Numbers, Execution),
    act: &ActPolicy,
) -> Result<selector_core::image::Header> {
    use crate::hil::flash::IMAGE_SLOT_OFFSET;
    let bytes =
        std::fs::read(path).with_context(|| format!("cannot read policy {name}'s flash binary {}", path.display()))?;
    ensure!(
        bytes.len() > IMAGE_SLOT_OFFSET,
        "{} ({} bytes) is not a flash binary with a selector: the firmware region alone is {IMAGE_SLOT_OFFSET} \
         bytes. Pass a .ksel image as adaptive_f32=/adaptive_q8= (with --executor mcu to run it on the firmware), \
         or build a flash binary with `cargo xtask flash-image`",
        path.display(),
        bytes.len()
    );
    // The vector table: initial stack pointer in SRAM, a Thumb reset handler.
    let word = |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    let (sp, reset) = (word(0), word(4));
    ensure!(
        (0x2000_0000..0x2100_0000).contains(&sp) && reset & 1 == 1 && (reset as usize) < IMAGE_SLOT_OFFSET,
        "{} does not start with the firmware's vector table (stack {sp:#x}, reset {reset:#x})",
        path.display()
    );
    let slot = AlignedImage::from_bytes(&bytes[IMAGE_SLOT_OFFSET..]);
    let len = selector_core::image::image_len(slot.as_bytes(), IMAGE_LIMITS.0, IMAGE_LIMITS.1).map_err(|e| {
        anyhow::anyhow!("{}: the selector slot at {IMAGE_SLOT_OFFSET:#x} holds no valid image ({e})", path.display())
    })?;
    check_image(&slot.as_bytes()[..len.min(slot.as_bytes().len())], path, name, numbers, act)
        .with_context(|| format!("the selector slot at {IMAGE_SLOT_OFFSET:#x} of {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_ranges_stay_clear_of_demonstrations_and_overflow() {
        assert!(SeedRange::new(100_000, 200, false).is_ok());
        for (start, episodes, why) in [
            (0, 10, "demonstration seed"),
            (99_999, 10, "demonstration seed"),
            (u64::MAX - 3, 10, "past the largest seed"),
            (100_000, 0, "at least 1"),
            (100_000, usize::MAX, "more than"),
        ] {
            let err = SeedRange::new(start, episodes, false).unwrap_err().to_string();
            assert!(err.contains(why), "{start} + {episodes}: {err}");
        }
        assert!(SeedRange::new(40, 3, true).is_ok());
    }

    #[test]
    fn policy_lists_are_checked_whole() {
        let specs = PolicySpec::parse_list("fixed_k100, adaptive_q8_x=a.ksel", SelectorSite::Host).unwrap();
        assert_eq!(specs[1].name(), "adaptive_q8_x");
        assert_eq!(specs[1].file.as_deref(), Some(Path::new("a.ksel")));
        let mcu = PolicySpec::parse_list("adaptive_f32=a.ksel", SelectorSite::Mcu).unwrap();
        assert_eq!(mcu[0].name(), "adaptive_mcu");
        for (bad, why) in [
            ("", "empty entry"),
            ("fixed_k100,,fixed_k30", "empty entry"),
            ("fixed_k100,fixed_k100", "twice"),
            ("fixed_k100,fixed_k30,fixd_k50", "unknown policy"),
            ("adaptive_f32", "needs a file"),
            ("temporal_ensemble=x", "takes no file"),
        ] {
            let err = PolicySpec::parse_list(bad, SelectorSite::Host).unwrap_err().to_string();
            assert!(err.contains(why), "{bad:?}: {err}");
        }
    }
}
