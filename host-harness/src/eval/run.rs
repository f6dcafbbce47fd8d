//! An evaluation, checked before it runs: [`EvalRequest`] says what to run,
//! [`EvalPlan::prepare`] loads and validates every input (ACT, task, each
//! policy's image or flash binary, the seeds, the output file and what it
//! already holds), and [`EvalPlan::run`] runs the episodes, saving as it goes.
//! A sharded run writes its own file ([`Shard`]); `merge` combines them.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use selector_core::encode::AlignedImage;

use super::executor::{run_episode, Executor, Rule, IMAGE_LIMITS};
use super::schema::{
    adaptive_renamed, mcu_name, numerics_differences, CutRule, EvalDoc, Numbers, PolicyIdentity, PolicyKind,
    SelectorSite, ShardInfo, ACT_M,
};
pub use super::shard::Shard;
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::hil::{Mcu, McuOptions};
use crate::numerics::Fingerprint;
use crate::sim::env::{AlohaEnv, EarlyTermination, EnvConfig};
use crate::sim::task::TaskId;
use crate::weights;
use selector_core::Execution;

/// Seeds below this are demonstration seeds: `record` starts at 0 and a
/// task needs a few thousand attempts at most, so evaluation starts here.
pub const DEMO_SEEDS_END: u64 = 100_000;

/// Most episodes one evaluation may ask for.
pub const MAX_EPISODES: usize = 1_000_000;

/// Episodes saved to the output file at least this often, so that a killed
/// run loses at most this many.
pub const SAVE_EVERY: usize = 10;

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

/// A `--policies` entry: a name and, for the adaptive ones, a file.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySpec {
    /// The result's name (see [`PolicyKind::of_name`]).
    pub name: String,
    /// What the name means.
    pub kind: PolicyKind,
    /// The selector image (`.ksel`) or flash binary.
    pub file: Option<PathBuf>,
}

impl PolicySpec {
    /// Parses a comma-separated `--policies` list. With `site` = MCU the
    /// host adaptive policies run on the firmware and are renamed
    /// `adaptive_mcu[_q8][_label]`.
    ///
    /// # Errors
    /// An empty list, an unknown name, a file missing or superfluous, or a
    /// name given twice.
    pub fn parse_list(text: &str, site: SelectorSite) -> Result<Vec<Self>> {
        let mut specs: Vec<Self> = Vec::new();
        for entry in text.split(',').map(str::trim) {
            ensure!(!entry.is_empty(), "--policies {text:?} has an empty entry");
            let (name, file) = entry.split_once('=').map_or((entry, None), |(n, f)| (n.trim(), Some(f.trim())));
            let mut kind = PolicyKind::of_name(name)?;
            let mut name = name.to_string();
            match (kind, file) {
                (k, None | Some("")) if k.needs_file() => bail!("policy {name} needs a file: {name}=PATH"),
                (k, Some(file)) if !k.needs_file() => bail!("policy {name} takes no file: remove `={file}`"),
                _ => {}
            }
            match (kind, site) {
                (PolicyKind::Adaptive { numbers, site: SelectorSite::Host, execution, stale }, SelectorSite::Mcu) => {
                    kind = PolicyKind::Adaptive { numbers, site: SelectorSite::Mcu, execution, stale };
                    name = mcu_name(&name);
                }
                (PolicyKind::Stale { threshold, k, execution, site: SelectorSite::Host }, SelectorSite::Mcu) => {
                    kind = PolicyKind::Stale { threshold, k, execution, site: SelectorSite::Mcu };
                    name = mcu_name(&name);
                }
                _ => {}
            }
            ensure!(!specs.iter().any(|s| s.name == name), "policy {name} is given twice in --policies");
            specs.push(Self { name, kind, file: file.map(PathBuf::from) });
        }
        Ok(specs)
    }
}

/// What to evaluate (the command line, parsed).
#[derive(Debug, Clone)]
pub struct EvalRequest {
    /// Task id.
    pub task: TaskId,
    /// ACT checkpoint folder.
    pub act: PathBuf,
    /// Run an ACT trained for another task.
    pub allow_task_mismatch: bool,
    /// Run selector images trained for another task or ACT.
    pub allow_selector_mismatch: bool,
    /// The policies, in order.
    pub policies: Vec<PolicySpec>,
    /// The seeds.
    pub seeds: SeedRange,
    /// Temporal-ensembling weight decay m.
    pub ensemble_m: f64,
    /// The eval file (a shard writes beside it).
    pub out: PathBuf,
    /// Keep recorded episodes and run only the missing seeds.
    pub resume: bool,
    /// Allow replacing a policy's recorded episodes.
    pub replace: bool,
    /// This process's share of the seeds.
    pub shard: Option<Shard>,
    /// Let this run's policies share the file with policies recorded under
    /// other numerics (the file is then marked `mixed_numerics`).
    pub allow_mixed_numerics: bool,
    /// Show progress bars.
    pub progress: bool,
}

/// The firmware's configuration for the stale-plan trigger with `threshold`
/// (never before [`super::schema::MIN_CUT`] steps): k' capped at `max_k`
/// (0: uncapped), and ensembled execution without an image if asked.
fn trigger_config(max_k: u16, threshold: f32, ensembled_fallback: bool) -> selector_core::link::ExecutorConfig {
    selector_core::link::ExecutorConfig {
        max_k,
        stale_threshold: Some(threshold),
        stale_min_steps: super::schema::MIN_CUT as u16,
        ensembled_fallback,
    }
}

/// How a prepared policy executes.
enum Source {
    Fixed(usize, Execution),
    Cut(CutRule, f32, Execution),
    /// The stale-plan trigger (threshold) over at most k actions per chunk.
    Stale(f32, usize, Execution),
    /// The same trigger on the firmware (no selector image).
    McuStale(f32, usize, Execution),
    TemporalEnsemble(f32),
    /// The rollout oracle with base rule `fixed_k<N>_te`.
    Oracle(usize),
    /// A selector image on the host, with the stale-plan trigger's threshold
    /// when it may end chunks early.
    HostImage(AlignedImage, Option<f32>),
    /// A selector image the firmware runs (flashed at run time), with the
    /// trigger's threshold.
    McuImage(AlignedImage, PathBuf, Option<f32>),
    /// A flash binary, checked, with the trigger's threshold.
    McuFlash(PathBuf, Option<f32>),
}

/// A policy whose inputs have been checked.
struct PreparedPolicy {
    name: String,
    source: Source,
    hashes: PolicyIdentity,
    /// Seeds already recorded for it (with `--resume`).
    recorded: usize,
}

/// An evaluation whose inputs are all checked.
pub struct EvalPlan {
    request: EvalRequest,
    /// Held until the run ends: no second command writes the same file.
    _lock: crate::lock::OutputLock,
    /// The numerics this process runs under, recorded with every policy.
    numerics: Fingerprint,
    act: ActPolicy,
    policies: Vec<PreparedPolicy>,
    /// The file written: `out`, or the shard's file beside it.
    file: PathBuf,
    doc: EvalDoc,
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
        anyhow::anyhow!(
            "{}: not a valid selector image for policy {name}: {e} (the host and the firmware run images of at \
             most {max_input} inputs and {max_hidden} hidden units)",
            path.display()
        )
    })?;
    let kind = match header.kind {
        selector_core::Kind::F32 => Numbers::F32,
        selector_core::Kind::Q8 => Numbers::Q8,
    };
    ensure!(
        kind == numbers,
        "{} is a {kind} selector image but policy {name} runs {numbers} images: name it {}",
        path.display(),
        adaptive_renamed(name, kind, execution)
    );
    let trained = header.profile.execution;
    ensure!(
        trained == execution,
        "{} was trained for {trained:?} execution but policy {name} runs {execution:?}: name it {}",
        path.display(),
        adaptive_renamed(name, kind, trained)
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
struct TrainedFor<'a> {
    task: TaskId,
    act_sha256: &'a str,
    allow_mismatch: bool,
}

impl TrainedFor<'_> {
    /// Refuses an image that records another task or ACT (unless allowed);
    /// says so when the image records neither (a format before version 4).
    fn check(&self, header: &selector_core::image::Header, path: &Path, name: &str) -> Result<()> {
        // Images from before format version 4 record nothing; a shipped one
        // is known by where it is shipped.
        let (trained_task, trained_act) = match &header.provenance {
            Some(p) => (p.task.as_str().to_string(), crate::weights::sha256_hex(&p.act_sha256)),
            None => match crate::weights::shipped_selector_trained_for(path)? {
                Some(shipped) => shipped,
                None => {
                    eprintln!(
                        "note: policy {name}: {} records no task or ACT (an image from before format version 4), \
                         so eval cannot check what it was trained for",
                        path.display()
                    );
                    return Ok(());
                }
            },
        };
        let task = self.task.to_string();
        let mut differences = Vec::new();
        if trained_task != task {
            differences.push(format!("task {trained_task} (this run: {task})"));
        }
        if trained_act != self.act_sha256 {
            differences.push(format!("the ACT whose weights hash to {trained_act} (this run's: {})", self.act_sha256));
        }
        if differences.is_empty() {
            return Ok(());
        }
        if self.allow_mismatch {
            eprintln!(
                "note: policy {name}: {} was trained for {}; running it anyway (--allow-selector-mismatch)",
                path.display(),
                differences.join(" and ")
            );
            return Ok(());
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

/// Checks that `dir` can take new files, before any work is done.
fn check_writable(file: &Path) -> Result<()> {
    let dir = file.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the output folder {}", dir.display()))?;
    let probe = dir.join(format!(".write-probe-{}", std::process::id()));
    std::fs::write(&probe, b"").with_context(|| format!("the output folder {} is not writable", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    if file.exists() {
        let meta = std::fs::metadata(file).with_context(|| format!("cannot stat {}", file.display()))?;
        ensure!(!meta.permissions().readonly(), "{} is read-only", file.display());
    }
    Ok(())
}

impl EvalPlan {
    /// Loads and checks everything the evaluation needs; nothing runs yet.
    ///
    /// # Errors
    /// The first input that is wrong, naming the file and the policy.
    pub fn prepare(request: EvalRequest) -> Result<Self> {
        ensure!(request.ensemble_m.is_finite() && request.ensemble_m >= 0.0, "--ensemble-m must be finite and >= 0");
        ensure!(!request.policies.is_empty(), "--policies names no policy");
        ensure!(!(request.shard.is_some() && request.replace), "--replace applies to whole runs, not to a shard");
        let act = weights::load_act(&request.act, request.task, request.allow_task_mismatch)?;
        let file = match request.shard {
            Some(shard) => shard.file(&request.out),
            None => request.out.clone(),
        };
        check_writable(&file)?;
        let lock = crate::lock::OutputLock::acquire(&file)?;
        let task = request.task.to_string();
        let mut doc = EvalDoc::load_or_new(&file, &task, request.seeds.start)?;
        if let Some(shard) = request.shard {
            let info = ShardInfo { index: shard.index, count: shard.count, episodes: request.seeds.episodes };
            ensure!(
                doc.shard.is_none_or(|s| s == info) && (doc.shard.is_some() || doc.policies.is_empty()),
                "{} holds {}, not {info}; use another --out",
                file.display(),
                doc.shard.map_or("a whole evaluation".to_string(), |s| s.to_string())
            );
            doc.shard = Some(info);
        } else {
            ensure!(
                doc.shard.is_none(),
                "{} is a shard file; merge the shards with `host-harness merge` and evaluate into another --out",
                file.display()
            );
        }

        let numerics = Fingerprint::this_process();
        let trained_for =
            TrainedFor { task: request.task, act_sha256: &act.sha256, allow_mismatch: request.allow_selector_mismatch };
        let mut policies = Vec::new();
        for spec in &request.policies {
            let name = spec.name.clone();
            // Rules and temporal ensembling run --ensemble-m; a selector image
            // runs the firmware's m (ACT's), whatever the flag says.
            let ensemble_m = spec.kind.ensembled().then_some(match spec.kind {
                PolicyKind::Adaptive { .. } => ACT_M,
                _ => request.ensemble_m,
            });
            let mut hashes = PolicyIdentity { act: Some(act.sha256.clone()), selector: None, ensemble_m };
            let source = match (spec.kind, &spec.file) {
                (PolicyKind::Fixed { k, execution }, _) => {
                    let chunk = act.policy.config().chunk_size as usize;
                    ensure!(k <= chunk, "policy {name}: k = {k} is longer than ACT's chunk ({chunk} actions)");
                    Source::Fixed(k, execution)
                }
                (PolicyKind::Cut { rule, threshold, execution }, _) => Source::Cut(rule, threshold, execution),
                (PolicyKind::Stale { threshold, k, execution, site }, _) => {
                    let chunk = act.policy.config().chunk_size as usize;
                    ensure!(k <= chunk, "policy {name}: N = {k} is longer than ACT's chunk ({chunk} actions)");
                    match site {
                        SelectorSite::Host => Source::Stale(threshold, k, execution),
                        SelectorSite::Mcu => {
                            let fallback = selector_core::limits::FIRMWARE_MAX_CHUNK;
                            ensure!(
                                chunk == fallback,
                                "policy {name}: the firmware runs a rule on chunks of {fallback} actions, ACT's has \
                                 {chunk}"
                            );
                            Source::McuStale(threshold, k, execution)
                        }
                    }
                }
                (PolicyKind::TemporalEnsemble, _) => Source::TemporalEnsemble(request.ensemble_m as f32),
                (PolicyKind::Oracle { base }, _) => {
                    let chunk = act.policy.config().chunk_size as usize;
                    ensure!(base <= chunk, "policy {name}: N = {base} is longer than ACT's chunk ({chunk} actions)");
                    Source::Oracle(base)
                }
                (PolicyKind::Adaptive { numbers, site, execution, stale }, Some(path)) => {
                    ensure!(path.is_file(), "policy {name}: the file {} does not exist", path.display());
                    hashes.selector = Some(weights::verified_sha256(path).with_context(|| format!("policy {name}"))?);
                    let is_flash = path.extension().is_some_and(|e| e == "bin");
                    match (site, is_flash) {
                        (SelectorSite::Mcu, true) => {
                            let header = check_flash(path, &name, (numbers, execution), &act.policy)?;
                            trained_for.check(&header, path, &name)?;
                            Source::McuFlash(path.clone(), stale)
                        }
                        (SelectorSite::Host, true) => bail!(
                            "policy {name}: {} is a flash binary; run it as adaptive_mcu={}",
                            path.display(),
                            path.display()
                        ),
                        (_, false) => {
                            let image = AlignedImage::read(path).with_context(|| {
                                format!("cannot read policy {name}'s selector image {}", path.display())
                            })?;
                            let header = check_image(image.as_bytes(), path, &name, (numbers, execution), &act.policy)?;
                            trained_for.check(&header, path, &name)?;
                            if site == SelectorSite::Mcu {
                                Source::McuImage(image, path.clone(), stale)
                            } else {
                                Source::HostImage(image, stale)
                            }
                        }
                    }
                }
                (PolicyKind::Adaptive { .. }, None) => bail!("policy {name} needs a file"),
            };
            let recorded = match doc.policies.get(&name) {
                None => 0,
                Some(old) if request.resume => {
                    let old_hashes = PolicyIdentity::of(&name, old);
                    ensure!(
                        old_hashes.ensemble_m == hashes.ensemble_m,
                        "{}: policy {name} was recorded with ensembling decay m = {} and this run uses m = {}; its \
                         episodes would mix two policies under one name. Pass --ensemble-m {}, use another --out, \
                         or --replace without --resume",
                        file.display(),
                        old_hashes
                            .ensemble_m
                            .map_or("unrecorded (a file from before m was recorded)".into(), |m| m.to_string()),
                        hashes.ensemble_m.map_or("-".into(), |m| m.to_string()),
                        old_hashes.ensemble_m.map_or("<m>".into(), |m| m.to_string()),
                    );
                    ensure!(
                        old_hashes.act.is_some(),
                        "{}: policy {name} was recorded without weight hashes, so --resume cannot check that it \
                         ran the same weights; rerun it with --replace, or use another --out",
                        file.display()
                    );
                    ensure!(
                        old_hashes == hashes,
                        "{}: policy {name} was recorded with other weights (ACT {}, selector {}) than this run's \
                         (ACT {}, selector {}); use another --out, or --replace without --resume",
                        file.display(),
                        old_hashes.act.as_deref().unwrap_or("-"),
                        old_hashes.selector.as_deref().unwrap_or("-"),
                        hashes.act.as_deref().unwrap_or("-"),
                        hashes.selector.as_deref().unwrap_or("-")
                    );
                    let why = numerics_differences(old.numerics.as_ref(), Some(&numerics));
                    ensure!(
                        why.is_empty(),
                        "{}: policy {name} was recorded under other numerics than this run's ({}); its episodes \
                         would not be paired runs. Use another --out, or --replace without --resume",
                        file.display(),
                        why.join("; ")
                    );
                    old.episodes
                }
                Some(old) => {
                    ensure!(
                        request.replace,
                        "{} already holds {} episodes of policy {name}; pass --resume to keep them and run the \
                         missing seeds, --replace to discard them, or another --out",
                        file.display(),
                        old.episodes
                    );
                    0
                }
            };
            policies.push(PreparedPolicy { name, source, hashes, recorded });
        }
        let ours: BTreeSet<&str> = policies.iter().map(|p| p.name.as_str()).collect();
        let conflicts = doc.numerics_conflicts(Some(&numerics), &ours);
        if !conflicts.is_empty() {
            ensure!(
                request.allow_mixed_numerics,
                "{} holds policies recorded under other numerics than this run's ({}): {}. Their episodes and \
                 this run's would not be paired runs. Evaluate into another --out, rerun them here, or pass \
                 --allow-mixed-numerics to pair them on purpose (the table then says so)",
                file.display(),
                numerics.summary(),
                conflicts.join(", ")
            );
            doc.mixed_numerics = true;
        }
        Ok(Self { request, _lock: lock, numerics, act: act.policy, policies, file, doc })
    }

    /// The file the run writes.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Boots the firmware without a selector image and configures its
    /// stale-plan trigger over at most `k` actions per chunk.
    fn spawn_mcu_stale(
        &self,
        policy: &PreparedPolicy,
        threshold: f32,
        k: usize,
        execution: Execution,
    ) -> Result<Executor> {
        let console = self.file.with_file_name(format!("{}.console.log", policy.name));
        let options = McuOptions { console_log: Some(console), ..McuOptions::default() };
        let flash = crate::hil::checks::write_flash(None, "eval-stale")?;
        let mut mcu = Mcu::spawn(&flash, options)?;
        mcu.configure(trigger_config(u16::try_from(k)?, threshold, execution == Execution::Ensembled))?;
        Ok(Executor::mcu_measured(mcu))
    }

    /// Boots the firmware for a policy.
    fn spawn_mcu(&self, policy: &PreparedPolicy) -> Result<Executor> {
        let console = self.file.with_file_name(format!("{}.console.log", policy.name));
        let options = McuOptions { console_log: Some(console), ..McuOptions::default() };
        let (flash, stale) = match &policy.source {
            Source::McuImage(image, path, stale) => {
                let stem = path.file_stem().map_or("selector".into(), |s| s.to_string_lossy());
                (crate::hil::checks::write_flash(Some(image.as_bytes()), &format!("eval-{stem}"))?, *stale)
            }
            Source::McuFlash(path, stale) => (path.clone(), *stale),
            _ => unreachable!("only MCU sources boot the firmware"),
        };
        let mut mcu = Mcu::spawn(&flash, options)?;
        if mcu.boot.mode != selector_core::link::Mode::Adaptive {
            bail!(
                "policy {}: the firmware rejected the selector image in {} (error {}); it would run in fallback",
                policy.name,
                flash.display(),
                selector_core::Error::code_name(mcu.boot.image_error)
            );
        }
        if let PolicyKind::Adaptive { execution, .. } = PolicyKind::of_name(&policy.name)? {
            ensure!(
                mcu.profile().execution == execution,
                "policy {}: the firmware runs its image with {:?} execution, the policy name asks for {:?}",
                policy.name,
                mcu.profile().execution,
                execution
            );
        }
        match stale {
            None => Ok(Executor::mcu(mcu)),
            Some(threshold) => {
                // The selector's k' uncapped; the trigger may end its chunks early.
                mcu.configure(trigger_config(0, threshold, false))?;
                Ok(Executor::mcu_measured(mcu))
            }
        }
    }

    /// Runs every policy's missing episodes, saving the file every
    /// [`SAVE_EVERY`] episodes and after each policy; returns the document.
    ///
    /// # Errors
    /// A failed episode or write; what was saved before it stays.
    pub fn run(mut self) -> Result<EvalDoc> {
        let config = self.act.config();
        let render = config.render_settings();
        let task = self.request.task;
        let env_config =
            EnvConfig { episode_len: task.episode_len(), early_termination: EarlyTermination::Never, render };
        let mut env = AlohaEnv::new(task.task, env_config)?;
        println!("numerics: {}", self.numerics.summary());
        let policies = std::mem::take(&mut self.policies);
        for policy in &policies {
            let m = self.request.ensemble_m as f32;
            let mut executor = match &policy.source {
                Source::Fixed(k, execution) => Executor::chunked(Rule::Fixed(*k), ChunkStream::exact(*execution, m)?),
                Source::Cut(rule, threshold, execution) => {
                    Executor::chunked(Rule::Cut(*rule, *threshold), ChunkStream::exact(*execution, m)?)
                }
                Source::Stale(threshold, k, execution) => {
                    Executor::chunked(Rule::Stale { k: *k, threshold: *threshold }, ChunkStream::exact(*execution, m)?)
                }
                Source::TemporalEnsemble(m) => Executor::temporal_ensemble(*m)?,
                Source::Oracle(base) => Executor::oracle(*base, m)?,
                Source::HostImage(image, stale) => Executor::selector(image.clone(), *stale)?,
                Source::McuImage(..) | Source::McuFlash(..) => self.spawn_mcu(policy)?,
                Source::McuStale(threshold, k, execution) => {
                    self.spawn_mcu_stale(policy, *threshold, *k, *execution)?
                }
            };
            let mut episodes = match self.doc.policies.get(&policy.name) {
                Some(old) if self.request.resume => old.per_episode.clone(),
                _ => Vec::new(),
            };
            let done: BTreeSet<u64> = episodes.iter().map(|e| e.seed).collect();
            let seeds = self.request.seeds;
            let shard = self.request.shard;
            let todo: Vec<u64> = (0..seeds.episodes)
                .filter(|&i| shard.is_none_or(|s| s.owns(i)))
                .map(|i| seeds.seed(i))
                .filter(|s| !done.contains(s))
                .collect();
            if self.request.resume {
                println!("{}: {} episodes recorded, {} to run", policy.name, policy.recorded, todo.len());
            }
            let bar = self.progress_bar(&policy.name, todo.len());
            let mut successes = 0usize;
            for (i, &seed) in todo.iter().enumerate() {
                let record = run_episode(&self.act, &mut env, seed, &mut executor)
                    .with_context(|| format!("policy {}, seed {seed}", policy.name))?;
                successes += usize::from(record.success);
                episodes.push(record);
                bar.set_message(format!("success {successes}/{}", i + 1));
                bar.inc(1);
                if bar.is_hidden() && self.request.progress && (i + 1) % 25 == 0 {
                    eprintln!("eval {}: {}/{} episodes, success {successes}", policy.name, i + 1, todo.len());
                }
                if (i + 1) % SAVE_EVERY == 0 {
                    self.doc.set_policy(
                        &policy.name,
                        episodes.clone(),
                        policy.hashes.clone(),
                        Some(self.numerics.clone()),
                    );
                    self.doc.save(&self.file)?;
                }
            }
            bar.finish_and_clear();
            self.doc.set_policy(&policy.name, episodes, policy.hashes.clone(), Some(self.numerics.clone()));
            self.doc.save(&self.file)?;
            let p = &self.doc.policies[&policy.name];
            println!(
                "{:>18}: {}/{} success ({:.1}%, Wilson 95% [{:.1}, {:.1}]), {} ACT queries/episode",
                policy.name,
                p.successes,
                p.episodes,
                100.0 * p.success_rate,
                100.0 * p.wilson95[0],
                100.0 * p.wilson95[1],
                p.mean_act_queries.map_or("-".to_string(), |q| format!("{q:.1}"))
            );
        }
        Ok(self.doc)
    }

    fn progress_bar(&self, name: &str, len: usize) -> ProgressBar {
        if !self.request.progress {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::new(len as u64);
        bar.set_style(
            ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} {msg} ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_prefix(name.to_string());
        bar
    }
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
        assert_eq!(specs[1].name, "adaptive_q8_x");
        assert_eq!(specs[1].file.as_deref(), Some(Path::new("a.ksel")));
        let mcu = PolicySpec::parse_list("adaptive_f32=a.ksel", SelectorSite::Mcu).unwrap();
        assert_eq!(mcu[0].name, "adaptive_mcu");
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
