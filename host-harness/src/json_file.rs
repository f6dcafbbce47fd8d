//! Reading and writing the JSON files every command produces, in one place.
//!
//! A write goes to a temporary sibling that is flushed to disk and then
//! renamed over the target, so a killed writer leaves either the old file or
//! the new one, never half of one.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// The temporary sibling `write_atomic` writes before renaming.
fn temporary_sibling(path: &Path) -> PathBuf {
    let name = path.file_name().map_or("out".into(), |n| n.to_string_lossy().to_string());
    path.with_file_name(format!(".{name}.partial"))
}

/// Writes `bytes` to `path` atomically (temporary sibling, fsync, rename),
/// creating the parent folder.
///
/// # Errors
/// Names the file that cannot be created, written or renamed.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let tmp = temporary_sibling(path);
    let mut file = std::fs::File::create(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    file.write_all(bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    file.sync_all().with_context(|| format!("cannot flush {}", tmp.display()))?;
    drop(file);
    std::fs::rename(&tmp, path).with_context(|| format!("cannot rename {} to {}", tmp.display(), path.display()))
}

/// Writes `value` as pretty JSON plus a final newline to `path`, atomically.
///
/// Keys of maps come out in the order `value` serialises them; serialise
/// through [`serde_json::Value`] first for sorted keys (see [`to_sorted_text`]).
///
/// # Errors
/// As [`write_bytes_atomic`], or when `value` does not serialise.
pub fn write_atomic<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).with_context(|| format!("cannot serialise {}", path.display()))?;
    write_bytes_atomic(path, (text + "\n").as_bytes())
}

/// `value` as pretty JSON with every object's keys sorted, plus a newline:
/// the layout of the committed result files.
///
/// # Errors
/// When `value` does not serialise.
pub fn to_sorted_text<T: Serialize + ?Sized>(value: &T) -> Result<String> {
    // serde_json's `Value` map is a BTreeMap: a round trip sorts every key.
    let value = serde_json::to_value(value)?;
    Ok(serde_json::to_string_pretty(&value)? + "\n")
}

/// Reads and parses the JSON file `path`.
///
/// # Errors
/// Names the file when it is missing or unreadable, and the file with
/// serde's path to the offending field when it does not parse as `T`.
pub fn read<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse(&text, path)
}

/// Parses `text`, read from `path`, as `T`; errors name the file and the field.
///
/// # Errors
/// See [`read`].
pub fn parse<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let value: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        if field == "." {
            anyhow::anyhow!("{}: {inner}", path.display())
        } else {
            anyhow::anyhow!("{}: field `{field}`: {inner}", path.display())
        }
    })?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("hh-json-file-{}", std::process::id()));
        let path = dir.join("sub").join("a.json");
        write_atomic(&path, &serde_json::json!({"b": 1, "a": [1, 2]})).unwrap();
        write_atomic(&path, &serde_json::json!({"c": true})).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "{\n  \"c\": true\n}\n");
        let names: Vec<_> =
            std::fs::read_dir(path.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.json")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn parse_errors_name_the_file_and_the_field() {
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Inner {
            count: u32,
        }
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Outer {
            inner: Inner,
        }
        let err = parse::<Outer>(r#"{"inner": {"count": "x"}}"#, Path::new("f.json")).unwrap_err().to_string();
        assert!(err.contains("f.json") && err.contains("inner.count"), "{err}");
        let err = parse::<Outer>(r#"{"inner": {}}"#, Path::new("f.json")).unwrap_err().to_string();
        assert!(err.contains("missing field `count`"), "{err}");
    }
}
