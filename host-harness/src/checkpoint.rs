//! Checkpoint folders replaced atomically, for both trainers: a folder is
//! written beside its target, marked complete, and swapped in by two
//! renames; [`recover_dir`] finishes a swap that a kill interrupted, so a
//! killed run always finds either its previous checkpoint or the new one.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The marker `write_dir_atomically` leaves in a complete temporary folder.
const COMPLETE_MARKER: &str = ".complete";

/// The temporary and the previous folder of `dir`: `.NAME.partial`, `.NAME.old`.
fn siblings(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let name = dir.file_name().context("checkpoint folder has no name")?.to_string_lossy().to_string();
    Ok((dir.with_file_name(format!(".{name}.partial")), dir.with_file_name(format!(".{name}.old"))))
}

/// Writes `dir` via a temporary sibling folder: `write` fills
/// `.NAME.partial`, a marker says it is complete, the old folder moves to
/// `.NAME.old`, the new one into place, and the old one is removed. A kill
/// between the two renames leaves no `dir`; [`recover_dir`] then puts the
/// complete new folder (or else the old one) in place.
///
/// # Errors
/// When `write` fails or a rename fails.
pub fn write_dir_atomically(dir: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    recover_dir(dir)?;
    let (tmp, old) = siblings(dir)?;
    let _ = std::fs::remove_dir_all(&tmp);
    write(&tmp)?;
    std::fs::write(tmp.join(COMPLETE_MARKER), b"")?;
    if dir.exists() {
        let _ = std::fs::remove_dir_all(&old);
        std::fs::rename(dir, &old)?;
    }
    std::fs::rename(&tmp, dir)?;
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

/// Checks a trainer's `--out` before any work: a file there is refused (it
/// would be moved aside), and a new run (`resume` false) writes only into a
/// folder that does not exist or is empty, so that no file a user keeps
/// there is replaced. `what` names the run (`a selector run`).
///
/// # Errors
/// `out` is a file, or a new run's `out` holds anything.
pub fn check_output_folder(out: &Path, resume: bool, what: &str) -> Result<()> {
    if out.exists() && !out.is_dir() {
        anyhow::bail!(
            "--out {} is a file, not a folder; {what} writes a folder, so choose another --out",
            out.display()
        );
    }
    if resume || !out.is_dir() {
        return Ok(());
    }
    let mut entries: Vec<String> = std::fs::read_dir(out)
        .with_context(|| format!("cannot read --out {}", out.display()))?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().to_string()))
        .collect();
    if !entries.is_empty() {
        entries.sort();
        let shown = entries.iter().take(3).cloned().collect::<Vec<_>>().join(", ");
        anyhow::bail!(
            "--out {} already holds {} entries ({shown}{}); {what} starts only in a new or empty folder, so \
             nothing there is replaced. Choose another --out, or pass --resume to continue the run it holds",
            out.display(),
            entries.len(),
            if entries.len() > 3 { ", ..." } else { "" }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_run_writes_only_into_a_new_or_empty_folder() {
        let root = std::env::temp_dir().join(format!("hh-out-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("empty")).unwrap();
        check_output_folder(&root.join("absent"), false, "a run").unwrap();
        check_output_folder(&root.join("empty"), false, "a run").unwrap();
        std::fs::write(root.join("notes.txt"), b"mine").unwrap();
        let err = check_output_folder(&root, false, "a run").unwrap_err().to_string();
        assert!(err.contains("already holds 2 entries (empty, notes.txt)"), "{err}");
        check_output_folder(&root, true, "a run").unwrap();
        let err = check_output_folder(&root.join("notes.txt"), true, "a run").unwrap_err().to_string();
        assert!(err.contains("is a file"), "{err}");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_kill_between_the_two_renames_is_recovered() {
        let root = std::env::temp_dir().join(format!("hh-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let dir = root.join("last");
        write_dir_atomically(&dir, |d| Ok(std::fs::create_dir_all(d).and_then(|_| std::fs::write(d.join("f"), b"1"))?))
            .unwrap();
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
        std::fs::remove_dir_all(&root).unwrap();
    }
}
