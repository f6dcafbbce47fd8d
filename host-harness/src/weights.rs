//! Which weights a command runs, and proof that they are the ones shipped.
//!
//! - [`sha256_file`], [`verified_sha256`]: the identity recorded with every
//!   result (the second also checks the manifest, hashing the file once).
//! - [`verify_if_shipped`]: a file under a `weights/` folder that holds a
//!   `manifest.json` must match its entry there, byte for byte.
//! - [`load_act`]: an ACT checkpoint, verified, checked against the task,
//!   and hashed.
//! - [`default_act`], [`default_selector`]: the shipped files for a task,
//!   relative to the current folder.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, ensure, Context, Result};
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::act::policy::{ActPolicy, CheckpointConfig, CONFIG_FILE, WEIGHTS_FILE};
use crate::sim::task::TaskId;

/// The manifest file inside a `weights/` folder.
pub const MANIFEST: &str = "manifest.json";

/// The SHA-256 of the file at `path`, in lowercase hex.
///
/// # Errors
/// Names the file when it cannot be read.
pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(sha256_of(&bytes))
}

/// The SHA-256 of `bytes`, in lowercase hex.
pub fn sha256_of(bytes: &[u8]) -> String {
    sha256_hex(&Sha256::digest(bytes).into())
}

/// A SHA-256 written as 64 hex digits, as bytes.
///
/// # Errors
/// Anything but 64 hex digits.
pub fn sha256_bytes(hex: &str) -> Result<[u8; 32]> {
    let bad = || anyhow!("{hex:?} is not a SHA-256 (64 hex digits)");
    if hex.len() != 64 || !hex.is_ascii() {
        return Err(bad());
    }
    let mut out = [0u8; 32];
    for (i, byte) in out.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    Ok(out)
}

/// A SHA-256 as 64 lowercase hex digits.
pub fn sha256_hex(bytes: &[u8; 32]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// One row of `weights/manifest.json`.
#[derive(Debug, Deserialize)]
struct ManifestEntry {
    path: String,
    bytes: u64,
    sha256: String,
}

/// A shipped file rewritten without changing what it computes (a selector
/// image from before format version 4 given its provenance by
/// `host-harness upgrade-image`): rows recorded with `from_sha256` ran the
/// same weights as the file that now hashes to `to_sha256`.
#[derive(Debug, Deserialize)]
pub struct Rewrite {
    /// SHA-256 of the file before the rewrite.
    pub from_sha256: String,
    /// SHA-256 of the file the rewrite wrote.
    pub to_sha256: String,
    /// The command that rewrote it.
    pub command: String,
}

/// `weights/manifest.json` (its `notes` are for people, not checked).
#[derive(Debug, Deserialize)]
struct Manifest {
    files: Vec<ManifestEntry>,
    /// By path relative to `weights/`.
    #[serde(default)]
    rewrites: std::collections::BTreeMap<String, Rewrite>,
}

/// The manifest's rewrites (by path relative to `weights_dir`).
///
/// # Errors
/// An unreadable manifest.
pub fn rewrites(weights_dir: &Path) -> Result<std::collections::BTreeMap<String, Rewrite>> {
    let manifest: Manifest = guarded_io::input::read_json(&weights_dir.join(MANIFEST), "the weights manifest")?;
    Ok(manifest.rewrites)
}

/// The earlier SHA-256 of the shipped file `path`, which hashes to `sha256`,
/// when the manifest records a rewrite that kept its meaning: eval's resume
/// takes rows recorded with it as the same weights. `None` for a file
/// outside a shipped folder or never rewritten.
///
/// # Errors
/// An unreadable manifest.
pub fn earlier_sha256(path: &Path, sha256: &str) -> Result<Option<String>> {
    let Some((weights, relative)) = shipped_location(path)? else { return Ok(None) };
    Ok(rewrites(&weights)?.remove(&relative).filter(|r| r.to_sha256 == sha256).map(|r| r.from_sha256))
}

/// The `weights/` folder holding a manifest that `path` lies in, and the
/// path relative to it; `None` for a file outside such a folder.
fn shipped_location(path: &Path) -> Result<Option<(PathBuf, String)>> {
    let full = path.canonicalize().with_context(|| format!("cannot find {}", path.display()))?;
    for dir in full.ancestors().skip(1) {
        if dir.file_name().is_some_and(|n| n == "weights") && dir.join(MANIFEST).is_file() {
            let relative = full.strip_prefix(dir).expect("an ancestor is a prefix");
            return Ok(Some((dir.to_path_buf(), relative.to_string_lossy().replace('\\', "/"))));
        }
        // A shipped folder (weights/act, weights/selector) without its
        // manifest cannot be checked: never load it unchecked.
        let shipped_folder = dir.parent().and_then(Path::file_name).is_some_and(|n| n == "weights")
            && dir.file_name().is_some_and(|n| n == "act" || n == "selector");
        let weights = dir.parent().unwrap_or(dir);
        if shipped_folder && !weights.join(MANIFEST).is_file() {
            bail!(
                "{} lies in the shipped folder {}, but {} is missing, so it cannot be checked. Restore the \
                 manifest (`git checkout -- {}`), or keep your own files outside a `weights/act` or \
                 `weights/selector` folder",
                path.display(),
                weights.display(),
                weights.join(MANIFEST).display(),
                weights.join(MANIFEST).display()
            );
        }
    }
    Ok(None)
}

/// Checks a file under a shipped `weights/` folder against the folder's
/// manifest; a file outside such a folder passes unchecked.
///
/// # Errors
/// As [`verified_sha256`].
pub fn verify_if_shipped(path: &Path) -> Result<()> {
    verified_sha256(path).map(|_| ())
}

/// The SHA-256 of `path` (hashed once), after checking it against the
/// manifest when it lies in a shipped `weights/` folder.
///
/// # Errors
/// Names the file when it cannot be read, is not listed, or when its size
/// or SHA-256 differs from the manifest's.
pub fn verified_sha256(path: &Path) -> Result<String> {
    let sha = sha256_file(path)?;
    let Some((weights, relative)) = shipped_location(path)? else { return Ok(sha) };
    let manifest_path = weights.join(MANIFEST);
    let manifest: Manifest = guarded_io::input::read_json(&manifest_path, "the weights manifest")?;
    let entry = manifest.files.iter().find(|e| e.path == relative).with_context(|| {
        format!(
            "{} lies in {} but {} does not list it: ship files with `cargo xtask manifest`",
            path.display(),
            weights.display(),
            manifest_path.display()
        )
    })?;
    let bytes = std::fs::metadata(path).with_context(|| format!("cannot stat {}", path.display()))?.len();
    if bytes != entry.bytes || sha != entry.sha256 {
        bail!(
            "{} does not match {}: {bytes} bytes with SHA-256 {sha}, the manifest says {} bytes with {}. The \
             shipped file was changed or corrupted: restore it (`git checkout -- {}`)",
            path.display(),
            manifest_path.display(),
            entry.bytes,
            entry.sha256,
            path.display()
        );
    }
    Ok(sha)
}

/// An ACT checkpoint loaded for a command.
pub struct LoadedAct {
    /// The policy.
    pub policy: ActPolicy,
    /// Its `config.json`.
    pub config: CheckpointConfig,
    /// SHA-256 of its weights file.
    pub sha256: String,
}

/// Loads the ACT checkpoint `dir` on the CPU: verified against the manifest
/// when shipped, and trained for `task` unless `allow_task_mismatch`.
///
/// # Errors
/// A missing, corrupt or altered checkpoint, or one of another task.
pub fn load_act(dir: &Path, task: TaskId, allow_task_mismatch: bool) -> Result<LoadedAct> {
    if dir.is_file() {
        let folder = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        anyhow::bail!(
            "--act {} is a file; --act takes the checkpoint folder that holds it ({}, with {CONFIG_FILE} and \
             {WEIGHTS_FILE})",
            dir.display(),
            folder.display()
        );
    }
    ensure!(dir.is_dir(), "ACT checkpoint folder {} not found", dir.display());
    check_act_folder(dir)?;
    verify_if_shipped(&dir.join(CONFIG_FILE))?;
    let sha256 = verified_sha256(&dir.join(WEIGHTS_FILE))?;
    let (policy, config) = ActPolicy::load(dir, tch::Device::Cpu)?;
    check_task(dir, &config.task, task, allow_task_mismatch)?;
    Ok(LoadedAct { policy, config, sha256 })
}

/// Says what to pass instead when `dir` is a folder one level off an ACT
/// checkpoint: a `train-act` run (its checkpoints are `best/` and `last/`),
/// a selector run, or a folder without the checkpoint's files.
///
/// # Errors
/// When `dir` lacks the checkpoint's config or weights.
pub fn check_act_folder(dir: &Path) -> Result<()> {
    let has = |name: &str| dir.join(name).is_file();
    if has(CONFIG_FILE) && has(WEIGHTS_FILE) {
        return Ok(());
    }
    for sub in [crate::act::checkpoint::BEST_DIR, crate::act::checkpoint::LAST_DIR] {
        if dir.join(sub).join(WEIGHTS_FILE).is_file() {
            bail!(
                "{} is a train-act run folder, not a checkpoint: pass its best checkpoint, --act {}, (or {} for \
                 the last one)",
                dir.display(),
                dir.join(crate::act::checkpoint::BEST_DIR).display(),
                dir.join(crate::act::checkpoint::LAST_DIR).display()
            );
        }
    }
    if has("selector.json") {
        bail!(
            "{} is a selector run (train-selector's output), not an ACT checkpoint: pass the ACT it was trained on \
             as --act and this folder's exported image as the policy's file",
            dir.display()
        );
    }
    let missing: Vec<&str> = [CONFIG_FILE, WEIGHTS_FILE].into_iter().filter(|f| !has(f)).collect();
    bail!(
        "{} is not an ACT checkpoint: it has no {} (a checkpoint folder holds {CONFIG_FILE} and {WEIGHTS_FILE}, as \
         weights/act/<task>/ or a train-act run's best/ does; a LeRobot policy folder needs `host-harness \
         import-lerobot` first)",
        dir.display(),
        missing.join(" and ")
    )
}

/// Checks that a checkpoint trained on `trained` (empty when unknown) may
/// run `task`.
///
/// # Errors
/// When the tasks differ and no override is given.
pub fn check_task(dir: &Path, trained: &str, task: TaskId, allow_task_mismatch: bool) -> Result<()> {
    if trained.is_empty() || trained == task.to_string() || allow_task_mismatch {
        return Ok(());
    }
    bail!(
        "the ACT checkpoint {} was trained for {trained}, not {task}; pass --allow-task-mismatch to run it anyway",
        dir.display()
    )
}

/// `weights/act/<task>` when it exists in the current folder.
pub fn default_act(task: TaskId) -> Option<PathBuf> {
    let dir = Path::new("weights").join("act").join(task.to_string());
    dir.join(WEIGHTS_FILE).is_file().then_some(dir)
}

/// `weights/selector/<task>.f32.ksel` when it exists in the current folder.
pub fn default_selector(task: TaskId) -> Option<PathBuf> {
    let file = Path::new("weights").join("selector").join(format!("{task}.f32.ksel"));
    file.is_file().then_some(file)
}

/// The ACT folder a command uses: `given`, or the shipped one for `task`.
///
/// # Errors
/// When neither exists.
pub fn act_dir_or_default(given: Option<&Path>, task: TaskId) -> Result<PathBuf> {
    match given {
        Some(dir) => Ok(dir.to_path_buf()),
        None => default_act(task)
            .with_context(|| format!("--act is needed: there is no shipped weights/act/{task} in the current folder")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped_folder(name: &str) -> PathBuf {
        let root = std::env::temp_dir().join(format!("hh-weights-{name}-{}", std::process::id()));
        let weights = root.join("weights");
        std::fs::create_dir_all(weights.join("selector")).unwrap();
        std::fs::write(weights.join("selector/a.ksel"), b"0123456789").unwrap();
        let sha = sha256_file(&weights.join("selector/a.ksel")).unwrap();
        let manifest = serde_json::json!({
            "files": [{"path": "selector/a.ksel", "bytes": 10, "sha256": sha}], "notes": {}
        });
        std::fs::write(weights.join(MANIFEST), manifest.to_string()).unwrap();
        root
    }

    #[test]
    fn shipped_files_must_match_the_manifest() {
        let root = shipped_folder("match");
        let file = root.join("weights/selector/a.ksel");
        verify_if_shipped(&file).unwrap();
        std::fs::write(&file, b"0123456788").unwrap();
        let err = verify_if_shipped(&file).unwrap_err().to_string();
        assert!(err.contains("a.ksel") && err.contains("does not match"), "{err}");
        std::fs::write(root.join("weights/selector/b.ksel"), b"x").unwrap();
        let err = verify_if_shipped(&root.join("weights/selector/b.ksel")).unwrap_err().to_string();
        assert!(err.contains("does not list it"), "{err}");
        std::fs::write(root.join("outside.ksel"), b"x").unwrap();
        verify_if_shipped(&root.join("outside.ksel")).unwrap();
        // Without its manifest, a shipped file is refused, never loaded unchecked.
        std::fs::remove_file(root.join("weights").join(MANIFEST)).unwrap();
        let err = verify_if_shipped(&file).unwrap_err().to_string();
        assert!(err.contains("manifest.json is missing, so it cannot be checked"), "{err}");
        verify_if_shipped(&root.join("outside.ksel")).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_checkpoint_runs_only_its_task_unless_overridden() {
        let id: TaskId = "sim_transfer_cube_scripted".parse().unwrap();
        let dir = Path::new("ckpt");
        check_task(dir, "sim_transfer_cube_scripted", id, false).unwrap();
        check_task(dir, "", id, false).unwrap();
        let err = check_task(dir, "sim_insertion_scripted", id, false).unwrap_err().to_string();
        assert!(err.contains("--allow-task-mismatch"), "{err}");
        check_task(dir, "sim_insertion_scripted", id, true).unwrap();
    }

    /// The committed manifest verifies the committed weights.
    #[test]
    fn the_shipped_weights_verify() {
        let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights");
        let manifest: Manifest = guarded_io::input::read_json(&weights.join(MANIFEST), "the weights manifest").unwrap();
        for entry in &manifest.files {
            verify_if_shipped(&weights.join(&entry.path)).unwrap();
        }
    }

    /// Every shipped selector image records the task of its name and the
    /// shipped ACT of that task; each rewrite in the manifest is of a file
    /// that, stripped of its provenance again, hashes to the earlier SHA-256
    /// (so rows recorded with it ran these weights).
    #[test]
    fn every_shipped_image_records_its_provenance_and_each_rewrite_gives_the_earlier_bytes_back() {
        use selector_core::encode::{with_provenance, AlignedImage};
        let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights");
        let manifest: Manifest = guarded_io::input::read_json(&weights.join(MANIFEST), "the weights manifest").unwrap();
        let sha_of = |path: &str| &manifest.files.iter().find(|e| e.path == path).unwrap().sha256;
        let images: Vec<&ManifestEntry> = manifest.files.iter().filter(|e| e.path.ends_with(".ksel")).collect();
        assert!(images.len() >= 17, "{} shipped images", images.len());
        for entry in images {
            let image = AlignedImage::read(&weights.join(&entry.path)).unwrap();
            let header = selector_core::image::decode(image.as_bytes(), 65_535, 65_535).unwrap().header;
            let p = header.provenance.unwrap_or_else(|| panic!("{} records no provenance", entry.path));
            let task = entry.path.strip_prefix("selector/").unwrap().split('.').next().unwrap();
            assert_eq!(p.task.as_str(), task, "{}", entry.path);
            assert_eq!(&sha256_hex(&p.act_sha256), sha_of(&format!("act/{task}/{WEIGHTS_FILE}")), "{}", entry.path);
            if let Some(rewrite) = manifest.rewrites.get(&entry.path) {
                assert_eq!(rewrite.to_sha256, entry.sha256, "{}", entry.path);
                let earlier = with_provenance(image.as_bytes(), None).unwrap();
                assert_eq!(sha256_of(earlier.as_bytes()), rewrite.from_sha256, "{}", entry.path);
                assert!(rewrite.command.contains("upgrade-image"), "{}", entry.path);
            }
        }
        for path in manifest.rewrites.keys() {
            assert!(manifest.files.iter().any(|e| &e.path == path), "a rewrite of unshipped {path}");
        }
    }
}
