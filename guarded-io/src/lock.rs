//! Advisory locks on outputs: one writer per output. A second command that
//! would write the same eval file or run folder is refused with a message
//! naming the first (its process id and command line), instead of the two
//! replacing each other's results.
//!
//! The lock is `flock(2)` on a sibling file `.NAME.lock`, held while the
//! [`OutputLock`] lives and removed when it is dropped (the holder unlinks
//! it before unlocking; an acquirer that locked a file already unlinked
//! retries, so two writers never hold two files of one name). The kernel
//! releases the lock of a killed writer; its file then stays, unlocked, and
//! the next writer takes it.
//!
//! A lock file starts with [`LOCK_HEADER`]. A file of that name that does
//! not is a user's, and is neither taken nor removed.

use std::fs::{File, OpenOptions};
use std::io::{ErrorKind, Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// The first line of every lock file this crate writes.
pub const LOCK_HEADER: &str = "ksel output lock";

/// A held lock on one output; released on drop.
#[derive(Debug)]
pub struct OutputLock {
    file: File,
    path: PathBuf,
}

/// The lock file of `output`: `.NAME.lock` beside it.
///
/// # Errors
/// `output` has no file name (`/`, `..`).
pub fn lock_path(output: &Path) -> Result<PathBuf> {
    let name = output.file_name().with_context(|| format!("{} has no file name", output.display()))?;
    Ok(output.with_file_name(format!(".{}.lock", name.to_string_lossy())))
}

impl OutputLock {
    /// Takes the lock of `output` (a file or folder, which need not exist;
    /// its parent folder must), or refuses when another writer holds it.
    ///
    /// # Errors
    /// Another process (or another command in this one) writes `output`;
    /// the message names it. Or a file of the lock's name is not a lock, or
    /// the lock file cannot be created (the folder is not writable).
    pub fn acquire(output: &Path) -> Result<Self> {
        let path = lock_path(output)?;
        loop {
            let (mut file, created) = open_lock_file(&path)?;
            // SAFETY: flock on a file descriptor this File owns; LOCK_NB never blocks.
            let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if rc != 0 {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.lines().nth(1).unwrap_or("").trim().to_string();
                bail!(
                    "{} is being written by another command ({}); wait for it to finish, or write to another output",
                    output.display(),
                    if holder.is_empty() { "holder unknown" } else { &holder }
                );
            }
            // The holder before us may have unlinked the file between our
            // open and our lock: then this lock guards nothing; start again.
            let ours = file.metadata()?;
            match std::fs::metadata(&path) {
                Ok(now) if (now.dev(), now.ino()) == (ours.dev(), ours.ino()) => {}
                _ => continue,
            }
            if !created {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                if !text.starts_with(LOCK_HEADER) {
                    // SAFETY: as above; we release what we just took and keep the file.
                    unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_UN) };
                    bail!(
                        "{} exists and is not a lock this project wrote, so it is left as it is; it stands where \
                         the lock of {} goes: move it away, or write to another output",
                        path.display(),
                        output.display()
                    );
                }
            }
            let command: Vec<String> = std::env::args().collect();
            file.set_len(0)?;
            file.rewind()?;
            writeln!(file, "{LOCK_HEADER}\nprocess {}: {}", std::process::id(), command.join(" "))?;
            file.flush()?;
            return Ok(Self { file, path });
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Who holds the lock of `output` (the holder's process and command line),
/// or `None` when no one does. Takes nothing and creates nothing.
pub fn held_by(output: &Path) -> Option<String> {
    let path = lock_path(output).ok()?;
    let mut file = OpenOptions::new().read(true).open(&path).ok()?;
    // SAFETY: flock on a file descriptor this File owns; LOCK_NB never blocks.
    let held = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) } != 0;
    if !held {
        // SAFETY: as above; we release what we just took.
        unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_UN) };
        return None;
    }
    let mut text = String::new();
    let _ = file.read_to_string(&mut text);
    Some(text.lines().nth(1).unwrap_or("holder unknown").trim().to_string())
}

/// Opens the lock file, creating it when absent; true when this call created it.
fn open_lock_file(path: &Path) -> Result<(File, bool)> {
    let not_writable = || {
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        format!("cannot create the lock file {} (is the folder {} writable?)", path.display(), dir.display())
    };
    match OpenOptions::new().read(true).write(true).create_new(true).open(path) {
        Ok(file) => Ok((file, true)),
        Err(e) if e.kind() == ErrorKind::AlreadyExists => {
            let meta = std::fs::symlink_metadata(path).with_context(not_writable)?;
            if !meta.is_file() {
                bail!("{} exists and is not a lock file; move it away, or write to another output", path.display());
            }
            let file = OpenOptions::new().read(true).write(true).open(path).with_context(not_writable)?;
            Ok((file, false))
        }
        Err(e) => Err(e).with_context(not_writable),
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Unlink while still holding the lock (see the module docs).
        let _ = std::fs::remove_file(&self.path);
        // SAFETY: as in `acquire`; closing the file would release it too.
        unsafe { libc::flock(self.file.as_raw_fd(), libc::LOCK_UN) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("gio-lock-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_second_writer_is_refused_with_the_first_named_until_it_is_done() {
        let dir = scratch("second");
        let out = dir.join("eval.json");
        let first = OutputLock::acquire(&out).unwrap();
        let err = OutputLock::acquire(&out).unwrap_err().to_string();
        assert!(err.contains("is being written by another command"), "{err}");
        assert!(err.contains(&format!("process {}", std::process::id())), "{err}");
        drop(first);
        assert!(!lock_path(&out).unwrap().exists(), "a released lock leaves no file");
        let second = OutputLock::acquire(&out).unwrap();
        assert!(second.path().exists());
        drop(second);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_users_file_of_the_locks_name_is_neither_taken_nor_removed() {
        let dir = scratch("user");
        let out = dir.join("eval.json");
        let user = lock_path(&out).unwrap();
        std::fs::write(&user, b"my notes").unwrap();
        let err = OutputLock::acquire(&out).unwrap_err().to_string();
        assert!(err.contains("is not a lock this project wrote"), "{err}");
        assert_eq!(std::fs::read(&user).unwrap(), b"my notes");
        // A killed writer's lock (header, unlocked) is taken and removed.
        std::fs::write(&user, format!("{LOCK_HEADER}\nprocess 1: old")).unwrap();
        drop(OutputLock::acquire(&out).unwrap());
        assert!(!user.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
