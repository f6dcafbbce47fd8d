//! Folders replaced atomically (checkpoints, imported policies): a folder is
//! written beside its target, marked complete, and swapped in by two
//! renames; [`recover_dir`] finishes a swap that a kill interrupted, so a
//! killed run always finds either its previous folder or the new one.
//!
//! Use it through [`crate::Output::replace_folder`] and
//! [`crate::Output::replace_folder_in`], which check and lock the target first.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The marker `write_dir_atomically` leaves in a complete temporary folder.
const COMPLETE_MARKER: &str = ".complete";

/// The temporary and the previous folder of `dir`: `.NAME.partial`, `.NAME.old`.
fn siblings(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let name = dir.file_name().context("the folder has no name")?.to_string_lossy().to_string();
    Ok((dir.with_file_name(format!(".{name}.partial")), dir.with_file_name(format!(".{name}.old"))))
}

/// Writes `dir` via a temporary sibling folder: `write` fills
/// `.NAME.partial` (created empty), a marker says it is complete, the old
/// folder moves to `.NAME.old`, the new one into place, and the old one is
/// removed. A kill between the two renames leaves no `dir`; [`recover_dir`]
/// then puts the complete new folder (or else the old one) in place. When
/// `write` fails the temporary folder is removed.
///
/// # Errors
/// When `write` fails or a rename fails.
pub(crate) fn write_dir_atomically(dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    recover_dir(dir)?;
    let (tmp, old) = siblings(dir)?;
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    std::fs::write(tmp.join(COMPLETE_MARKER), b"")?;
    if dir.exists() {
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(dir, &old).with_context(|| format!("cannot move {} aside", dir.display()))?;
    }
    std::fs::rename(&tmp, dir).with_context(|| format!("cannot rename {} to {}", tmp.display(), dir.display()))?;
    std::fs::remove_file(dir.join(COMPLETE_MARKER))?;
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Completes a replacement that [`write_dir_atomically`] did not finish:
/// when `dir` is missing, the complete `.NAME.partial` (or else `.NAME.old`)
/// becomes `dir`. An incomplete `.NAME.partial` is never used.
///
/// # Errors
/// When a rename fails.
pub fn recover_dir(dir: &Path) -> Result<()> {
    if dir.exists() {
        return Ok(());
    }
    let (tmp, old) = siblings(dir)?;
    if tmp.join(COMPLETE_MARKER).exists() {
        std::fs::rename(&tmp, dir)?;
        std::fs::remove_file(dir.join(COMPLETE_MARKER))?;
        let _ = std::fs::remove_dir_all(&old);
    } else if old.exists() {
        std::fs::rename(&old, dir)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kill_between_the_two_renames_is_recovered() {
        let root = std::env::temp_dir().join(format!("gio-folder-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let dir = root.join("last");
        write_dir_atomically(&dir, |d| Ok(std::fs::write(d.join("f"), b"1")?)).unwrap();
        let (tmp, old) = siblings(&dir).unwrap();
        // Killed after the old folder moved away, before the new one moved in.
        std::fs::create_dir_all(&tmp).unwrap();
        std::fs::write(tmp.join("f"), b"2").unwrap();
        std::fs::write(tmp.join(COMPLETE_MARKER), b"").unwrap();
        std::fs::rename(&dir, &old).unwrap();
        recover_dir(&dir).unwrap();
        assert_eq!(std::fs::read(dir.join("f")).unwrap(), b"2");
        assert!(!old.exists() && !tmp.exists() && !dir.join(COMPLETE_MARKER).exists());
        // Killed while writing: the incomplete folder is ignored, the old one returns.
        std::fs::create_dir_all(&tmp).unwrap();
        std::fs::rename(&dir, &old).unwrap();
        recover_dir(&dir).unwrap();
        assert_eq!(std::fs::read(dir.join("f")).unwrap(), b"2");
        // A failed write leaves the old folder and no temporary.
        let err = write_dir_atomically(&dir, |_| anyhow::bail!("no")).unwrap_err();
        assert_eq!(err.to_string(), "no");
        assert!(!tmp.exists());
        assert_eq!(std::fs::read(dir.join("f")).unwrap(), b"2");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
