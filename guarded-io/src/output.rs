//! The one way out: every file or folder a command writes goes through an
//! [`Output`].
//!
//! Opening one checks the destination before any work is done:
//! - a path ending in `/` names a folder, never a file;
//! - a symbolic link is refused, never followed or replaced;
//! - a folder where a file goes, or a file where a folder goes, is refused;
//! - missing parent folders are created, and a parent that is a file is refused;
//! - an existing output is refused unless the command was told to replace
//!   it (`--replace`) or to continue it (`--resume`, or a command such as
//!   eval that adds to its own files and checks what it reads);
//! - the one-writer lock ([`crate::lock::OutputLock`]) is taken, which also
//!   proves the folder writable.
//!
//! Every write goes to a temporary sibling (`.NAME.partial/NAME`), is
//! flushed, and is renamed over its target; the temporary is removed on
//! every error path. Side files (a console log beside an eval file) are reserved when
//! the output opens, under the same checks. The names `.NAME.partial`,
//! `.NAME.old` and `.NAME.lock` beside an output are the project's.

use std::os::unix::ffi::OsStrExt as _;
use std::path::{Component, Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

pub use crate::error::OutputError;
use crate::lock::OutputLock;

/// What a command does with an output that already exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Refuse it: nothing a user keeps is replaced (the default).
    Refuse,
    /// Replace it (`--replace`).
    Replace,
    /// Continue it: the command reads it as its own and writes it again
    /// (`--resume`, or eval adding policies to an eval file).
    Continue,
}

/// Whether an output is one file or a folder of files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// One file.
    File,
    /// A folder the command fills.
    Folder,
}

/// How to open an output: built by [`Output::file`] or [`Output::folder`],
/// opened by [`OutputRequest::open`].
#[derive(Debug, Clone)]
#[must_use = "an output request does nothing until it is opened"]
pub struct OutputRequest {
    path: PathBuf,
    kind: Kind,
    flag: String,
    /// `Some(chosen)` when the command offers `--replace`.
    replace: Option<bool>,
    /// `Some(chosen)` when the command offers `--resume`.
    resume: Option<bool>,
    /// The command always continues an existing output (and checks it).
    continues: bool,
    sides: Vec<String>,
}

impl OutputRequest {
    /// The flag the user named the output with (`--out` unless told).
    pub fn flag(mut self, flag: &str) -> Self {
        self.flag = flag.to_string();
        self
    }

    /// The command offers `--replace`; `chosen` says whether the user passed it.
    pub fn replace(mut self, chosen: bool) -> Self {
        self.replace = Some(chosen);
        self
    }

    /// The command offers `--resume`; `chosen` says whether the user passed it.
    pub fn resume(mut self, chosen: bool) -> Self {
        self.resume = Some(chosen);
        self
    }

    /// The command adds to an existing output of its own kind (eval adding
    /// policies), and checks what it reads there.
    pub fn continues(mut self) -> Self {
        self.continues = true;
        self
    }

    /// Reserves the side file `NAME` beside the output (a console log), under
    /// the same checks; [`Output::side`] gives its path.
    pub fn side(mut self, file_name: &str) -> Self {
        self.sides.push(file_name.to_string());
        self
    }

    fn existing(&self) -> Existing {
        if self.resume == Some(true) || self.continues {
            Existing::Continue
        } else if self.replace == Some(true) {
            Existing::Replace
        } else {
            Existing::Refuse
        }
    }

    /// What is done with an existing side file: a command that continues
    /// its own output (eval adding policies) still replaces a side file only
    /// when told (`--replace`, `--resume`), since the name may be a user's.
    fn side_existing(&self) -> Existing {
        match self.existing() {
            Existing::Continue if self.continues && self.resume != Some(true) && self.replace != Some(true) => {
                Existing::Refuse
            }
            other => other,
        }
    }

    /// What to tell a user whose output exists.
    fn advice(&self) -> String {
        let mut ways = Vec::new();
        if self.replace.is_some() {
            ways.push("pass --replace to replace it".to_string());
        }
        if self.resume.is_some() {
            let pass = if ways.is_empty() { "pass " } else { "" };
            ways.push(format!("{pass}--resume to continue it"));
        }
        let another = format!("choose another {}", self.flag);
        if ways.is_empty() {
            format!("{another}, or move it away")
        } else {
            format!("{}, or {another}", ways.join(", "))
        }
    }

    /// Checks the destination and its side files as [`OutputRequest::open`]
    /// does, without creating or locking anything: for a command that
    /// checks its output before loading its inputs and opens it later.
    ///
    /// # Errors
    /// As [`OutputRequest::open`], less the lock's.
    pub fn check(&self) -> Result<()> {
        let path = checked_path(&self.path, self.kind, &self.flag)?;
        self.check_targets(&path).map(drop)
    }

    /// Checks what stands at `path` and at its side files: whether
    /// something stood at `path`, and the side files' paths.
    fn check_targets(&self, path: &Path) -> Result<(bool, Vec<PathBuf>)> {
        let existed = check_target(path, self.kind, self.existing(), &self.flag, || self.advice())?;
        let what = format!("{}'s side file", self.flag);
        let mut sides = Vec::new();
        for name in &self.sides {
            let side = path.with_file_name(name);
            check_target(&side, Kind::File, self.side_existing(), &what, || self.advice())?;
            sides.push(side);
        }
        Ok((existed, sides))
    }

    /// Checks the destination and its side files, creates missing parent
    /// folders and takes the lock. Nothing is written yet.
    ///
    /// # Errors
    /// An [`OutputError`] saying what is wrong and what to do, or the lock's
    /// refusal (another writer, an unwritable folder).
    pub fn open(self) -> Result<Output> {
        let path = checked_path(&self.path, self.kind, &self.flag)?;
        let (existed, sides) = self.check_targets(&path)?;
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create the folder {}", parent.display()))?;
        }
        let lock = OutputLock::acquire(&path)?;
        Ok(Output { path, kind: self.kind, existing: self.existing(), existed, sides, _lock: lock })
    }
}

/// The path with a trailing `/` resolved; a parent that is a file refused.
fn checked_path(raw: &Path, kind: Kind, flag: &str) -> Result<PathBuf> {
    let slash = raw.as_os_str().as_bytes().ends_with(b"/");
    if slash && kind == Kind::File {
        return Err(OutputError::TrailingSlash { flag: flag.into(), path: raw.into() }.into());
    }
    let path: PathBuf = raw.components().collect();
    if path.file_name().is_none() || matches!(path.components().next_back(), Some(Component::ParentDir)) {
        return Err(OutputError::NoFileName { flag: flag.into(), path: raw.into() }.into());
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        for ancestor in parent.ancestors().filter(|a| !a.as_os_str().is_empty()) {
            if ancestor.exists() && !ancestor.is_dir() {
                return Err(OutputError::ParentNotFolder {
                    flag: flag.into(),
                    path: path.clone(),
                    parent: ancestor.into(),
                }
                .into());
            }
        }
    }
    Ok(path)
}

/// Refuses `path` when `meta` says it is a symbolic link.
fn refuse_link(meta: &std::fs::Metadata, path: &Path, flag: &str) -> Result<()> {
    if !meta.file_type().is_symlink() {
        return Ok(());
    }
    // The message names the target; a link whose target cannot be read says so.
    let target = std::fs::read_link(path).unwrap_or_else(|_| PathBuf::from("a target that cannot be read"));
    Err(OutputError::Symlink { flag: flag.into(), path: path.into(), target }.into())
}

/// Checks what stands at `path`; true when something does.
fn check_target(path: &Path, kind: Kind, existing: Existing, flag: &str, advice: impl Fn() -> String) -> Result<bool> {
    let Ok(meta) = std::fs::symlink_metadata(path) else { return Ok(false) };
    let flag = flag.to_string();
    refuse_link(&meta, path, &flag)?;
    match (kind, meta.is_dir()) {
        (Kind::File, true) => return Err(OutputError::FolderWhereFileGoes { flag, path: path.into() }.into()),
        (Kind::Folder, false) => return Err(OutputError::FileWhereFolderGoes { flag, path: path.into() }.into()),
        _ => {}
    }
    if kind == Kind::File {
        if existing == Existing::Refuse {
            return Err(OutputError::Exists { flag, path: path.into(), advice: advice() }.into());
        }
        if meta.permissions().readonly() {
            return Err(OutputError::ReadOnly { flag, path: path.into() }.into());
        }
    } else if existing == Existing::Refuse {
        let mut entries: Vec<String> = std::fs::read_dir(path)
            .with_context(|| format!("cannot read {flag} {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().to_string()))
            .collect();
        if !entries.is_empty() {
            entries.sort();
            return Err(OutputError::NotEmpty { flag, path: path.into(), entries, advice: advice() }.into());
        }
    }
    Ok(true)
}

/// An open output: checked, locked, and written only through its methods.
#[derive(Debug)]
pub struct Output {
    path: PathBuf,
    kind: Kind,
    existing: Existing,
    existed: bool,
    sides: Vec<PathBuf>,
    _lock: OutputLock,
}

impl Output {
    /// A request for the file output `path`.
    pub fn file(path: &Path) -> OutputRequest {
        Self::request(path, Kind::File)
    }

    /// A request for the folder output `path`.
    pub fn folder(path: &Path) -> OutputRequest {
        Self::request(path, Kind::Folder)
    }

    fn request(path: &Path, kind: Kind) -> OutputRequest {
        OutputRequest {
            path: path.to_path_buf(),
            kind,
            flag: "--out".into(),
            replace: None,
            resume: None,
            continues: false,
            sides: Vec::new(),
        }
    }

    /// The output's path (a trailing `/` removed).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True when something stood at the path when the output opened (which
    /// the command was told to replace or continue).
    pub fn existed(&self) -> bool {
        self.existed
    }

    /// What the command was told to do with an existing output.
    pub fn existing(&self) -> Existing {
        self.existing
    }

    /// The reserved side file `file_name` (see [`OutputRequest::side`]).
    ///
    /// # Errors
    /// It was not reserved.
    pub fn side(&self, file_name: &str) -> Result<PathBuf> {
        let path = self.path.with_file_name(file_name);
        if self.sides.contains(&path) {
            Ok(path)
        } else {
            Err(OutputError::NotReserved { path }.into())
        }
    }

    /// Writes the file output's `bytes` atomically.
    ///
    /// # Errors
    /// Names the file that cannot be written.
    pub fn write(&self, bytes: &[u8]) -> Result<()> {
        debug_assert_eq!(self.kind, Kind::File, "write() is for file outputs; use write_in()");
        write_bytes(&self.path, bytes)
    }

    /// Writes `value` as pretty JSON and a final newline, keys in their
    /// serialised order.
    ///
    /// # Errors
    /// As [`Output::write`], or when `value` does not serialise.
    pub fn write_json<T: Serialize + ?Sized>(&self, value: &T) -> Result<()> {
        self.write(pretty_json(value, &self.path)?.as_bytes())
    }

    /// Lets `write` (a library that writes to a path: HDF5, libtorch, an
    /// image encoder) fill a temporary file, then renames it into place.
    ///
    /// # Errors
    /// When `write` fails (the temporary is removed) or the rename fails.
    pub fn write_with(&self, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        write_file(&self.path, write)
    }

    /// Writes the reserved side file `side` atomically.
    ///
    /// # Errors
    /// `side` was not reserved, or it cannot be written.
    pub fn write_side(&self, side: &Path, bytes: &[u8]) -> Result<()> {
        if !self.sides.iter().any(|s| s == side) {
            return Err(OutputError::NotReserved { path: side.into() }.into());
        }
        write_bytes(side, bytes)
    }

    /// The path of `name` (a relative path of plain names) inside the
    /// folder output, with its folders created.
    ///
    /// # Errors
    /// `name` leaves the folder, or stands on a link.
    pub fn file_in(&self, name: &str) -> Result<PathBuf> {
        debug_assert_eq!(self.kind, Kind::Folder, "file_in() is for folder outputs");
        let rel = Path::new(name);
        if name.is_empty() || !rel.components().all(|c| matches!(c, Component::Normal(_))) {
            return Err(OutputError::Outside { path: self.path.clone(), name: name.into() }.into());
        }
        let path = self.path.join(rel);
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            refuse_link(&meta, &path, "output")?;
        }
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
        }
        Ok(path)
    }

    /// Writes `bytes` to `name` inside the folder output, atomically.
    ///
    /// # Errors
    /// As [`Output::file_in`], or when the file cannot be written.
    pub fn write_in(&self, name: &str, bytes: &[u8]) -> Result<()> {
        write_bytes(&self.file_in(name)?, bytes)
    }

    /// Writes `value` as pretty JSON to `name` inside the folder output.
    ///
    /// # Errors
    /// As [`Output::write_in`], or when `value` does not serialise.
    pub fn write_json_in<T: Serialize + ?Sized>(&self, name: &str, value: &T) -> Result<()> {
        let path = self.file_in(name)?;
        let text = pretty_json(value, &path)?;
        write_bytes(&path, text.as_bytes())
    }

    /// Lets `write` fill a temporary file for `name` inside the folder
    /// output, then renames it into place.
    ///
    /// # Errors
    /// As [`Output::file_in`], or when `write` or the rename fails.
    pub fn write_in_with(&self, name: &str, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        write_file(&self.file_in(name)?, write)
    }

    /// Copies the file `from` to `name` inside the folder output, atomically.
    ///
    /// # Errors
    /// As [`Output::file_in`], or when `from` cannot be read.
    pub fn copy_in(&self, name: &str, from: &Path) -> Result<()> {
        self.write_in_with(name, |tmp| {
            std::fs::copy(from, tmp).with_context(|| format!("cannot copy {}", from.display()))?;
            Ok(())
        })
    }

    /// Replaces the whole folder output atomically: `write` fills an empty
    /// temporary folder, which is then swapped in (see [`crate::folder`]).
    ///
    /// # Errors
    /// When `write` or a rename fails; the old folder then stays.
    pub fn replace_folder(&self, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        debug_assert_eq!(self.kind, Kind::Folder, "replace_folder() is for folder outputs");
        crate::folder::write_dir_atomically(&self.path, write)
    }

    /// Replaces the folder `name` inside the folder output atomically (a
    /// checkpoint inside a run folder).
    ///
    /// # Errors
    /// As [`Output::file_in`] and [`Output::replace_folder`].
    pub fn replace_folder_in(&self, name: &str, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        crate::folder::write_dir_atomically(&self.file_in(name)?, write)
    }

    /// Finishes a folder replacement inside the output that a kill
    /// interrupted (see [`crate::folder::recover_dir`]).
    ///
    /// # Errors
    /// When a rename fails.
    pub fn recover_folder_in(&self, name: &str) -> Result<()> {
        crate::folder::recover_dir(&self.file_in(name)?)
    }
}

/// Pretty JSON of `value` with a final newline.
fn pretty_json<T: Serialize + ?Sized>(value: &T, path: &Path) -> Result<String> {
    Ok(serde_json::to_string_pretty(value).with_context(|| format!("cannot serialise {}", path.display()))? + "\n")
}

/// A temporary folder removed when dropped.
struct Partial(PathBuf);

impl Drop for Partial {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes `bytes` to `path` through [`write_file`].
fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_file(path, |tmp| Ok(std::fs::write(tmp, bytes)?))
}

/// `write` fills `.NAME.partial/NAME` beside `path` (the file keeps its
/// name, so a library that goes by the extension writes the right format);
/// it is flushed and renamed over `path`, and the folder removed.
fn write_file(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path.file_name().context("the output has no file name")?;
    let folder = Partial(path.with_file_name(format!(".{}.partial", name.to_string_lossy())));
    let _ = std::fs::remove_dir_all(&folder.0);
    let _ = std::fs::remove_file(&folder.0);
    std::fs::create_dir(&folder.0).with_context(|| format!("cannot create {}", folder.0.display()))?;
    let tmp = folder.0.join(name);
    write(&tmp).with_context(|| format!("cannot write {}", path.display()))?;
    let file = std::fs::File::open(&tmp).with_context(|| format!("{} was not written", tmp.display()))?;
    file.sync_all().with_context(|| format!("cannot flush {}", tmp.display()))?;
    drop(file);
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

#[cfg(test)]
mod tests;
