//! How xtask's commands open what they write: every file and folder goes
//! through [`guarded_io::Output`], so a link is never written through, a
//! folder never stands where a file goes, and two commands never write one
//! output at once.
//!
//! * [`result_file`]: a committed result (`results/bench/peers.json`,
//!   `weights/manifest.json`) that its command is documented to regenerate.
//! * [`owned_file`]: a file xtask alone reads back (a venv's install stamp,
//!   a scratch input for a peer script), replaced each time.
//! * [`fresh_folder`]: a folder the command starts empty each run (a run
//!   folder under `target/`, documented as fresh), swapped in atomically.

use std::path::Path;

use anyhow::Result;
use guarded_io::Output;

/// The name outputs that no flag chose carry in messages.
const FLAG: &str = "output";

/// Opens the result file `path`, which its command is documented to
/// regenerate: it is replaced, under the one-writer lock.
///
/// # Errors
/// A link, a folder or a read-only file at `path`, or another writer.
pub fn result_file(path: &Path) -> Result<Output> {
    Output::file(path).flag(FLAG).replace(true).open()
}

/// Writes `bytes` to `path`, a file only xtask reads back (a stamp, a
/// scratch input), replacing what was there.
///
/// # Errors
/// As [`result_file`], or when the file cannot be written.
pub fn owned_file(path: &Path, bytes: &[u8]) -> Result<()> {
    Output::file(path).flag(FLAG).replace(true).open()?.write(bytes)
}

/// Replaces the folder `path` with an empty one (created when missing) and
/// returns it open: the lock keeps a second xtask out while it lives.
/// Commands started meanwhile may write inside it (their outputs have
/// their own locks); drop it before one of them writes `path` itself.
///
/// # Errors
/// A link or a file at `path`, another writer, or a failed swap (the old
/// folder then stays).
pub fn fresh_folder(path: &Path) -> Result<Output> {
    let out = Output::folder(path).flag(FLAG).replace(true).open()?;
    out.replace_folder(|_| Ok(()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fresh_folder_is_empty_and_locked_and_results_are_replaced() {
        let root = std::env::temp_dir().join(format!("xtask-outputs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let run = root.join("run");
        std::fs::create_dir_all(run.join("old")).unwrap();
        std::fs::write(run.join("eval.json"), b"{}").unwrap();
        let out = fresh_folder(&run).unwrap();
        assert_eq!(std::fs::read_dir(&run).unwrap().count(), 0, "the old entries are gone");
        let err = fresh_folder(&run).unwrap_err().to_string();
        assert!(err.contains(&std::process::id().to_string()), "a second writer is refused: {err}");
        drop(out);
        let file = root.join("results/peers.json");
        owned_file(&file, b"1").unwrap();
        result_file(&file).unwrap().write_json(&serde_json::json!({"a": 1})).unwrap();
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "{\n  \"a\": 1\n}\n");
        std::os::unix::fs::symlink(&file, root.join("link.json")).unwrap();
        let err = result_file(&root.join("link.json")).unwrap_err().to_string();
        assert!(err.contains("symbolic link"), "{err}");
        let names: Vec<_> = std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 3, "no lock or temporary stays: {names:?}");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
