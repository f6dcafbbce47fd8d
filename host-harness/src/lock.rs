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

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// A held lock on one output; released on drop.
#[derive(Debug)]
pub struct OutputLock {
    file: File,
    path: PathBuf,
}

/// The lock file of `output`: `.NAME.lock` beside it.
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
    /// the message names it. Or the lock file cannot be created.
    pub fn acquire(output: &Path) -> Result<Self> {
        let path = lock_path(output)?;
        loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .with_context(|| format!("cannot create the lock file {}", path.display()))?;
            // SAFETY: flock on a file descriptor this File owns; LOCK_NB never blocks.
            let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if rc != 0 {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                bail!(
                    "{} is being written by another command ({}); wait for it to finish, or write to another output",
                    output.display(),
                    if holder.is_empty() { "holder unknown" } else { holder }
                );
            }
            // The holder before us may have unlinked the file between our
            // open and our lock: then this lock guards nothing; start again.
            let ours = file.metadata()?;
            match std::fs::metadata(&path) {
                Ok(now) if (now.dev(), now.ino()) == (ours.dev(), ours.ino()) => {}
                _ => continue,
            }
            let command: Vec<String> = std::env::args().collect();
            file.set_len(0)?;
            file.rewind()?;
            writeln!(file, "process {}: {}", std::process::id(), command.join(" "))?;
            file.flush()?;
            return Ok(Self { file, path });
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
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

    #[test]
    fn a_second_writer_is_refused_with_the_first_named_until_it_is_done() {
        let dir = std::env::temp_dir().join(format!("hh-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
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
}
