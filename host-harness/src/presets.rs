//! Presets: the shipped TOML files, embedded in the binary, and the one
//! TOML reader both preset kinds use.
//!
//! A preset is named on the command line (`smoke`, `cpu`, `paper`) or given
//! as a path to a TOML file (anything ending in `.toml`, or an existing file).

use anyhow::{bail, Context, Result};

/// Which presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// ACT's (`presets/act/*.toml`).
    Act,
    /// The selector's (`presets/selector/*.toml`).
    Selector,
}

/// The shipped ACT presets, by name.
const ACT: [(&str, &str); 3] = [
    ("smoke", include_str!("../presets/act/smoke.toml")),
    ("cpu", include_str!("../presets/act/cpu.toml")),
    ("paper", include_str!("../presets/act/paper.toml")),
];

/// The shipped selector presets, by name.
const SELECTOR: [(&str, &str); 3] = [
    ("smoke", include_str!("../presets/selector/smoke.toml")),
    ("cpu", include_str!("../presets/selector/cpu.toml")),
    ("paper", include_str!("../presets/selector/paper.toml")),
];

/// The text of preset `name_or_path` of `family`, and where it came from
/// (for error messages).
///
/// # Errors
/// An unknown name (the error lists the shipped ones) or an unreadable file.
pub fn text(family: Family, name_or_path: &str) -> Result<(String, String)> {
    let path = std::path::Path::new(name_or_path);
    if path.extension().is_some_and(|e| e == "toml") || path.exists() {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read preset {}", path.display()))?;
        return Ok((text, path.display().to_string()));
    }
    let (shipped, folder) = match family {
        Family::Act => (&ACT, "act"),
        Family::Selector => (&SELECTOR, "selector"),
    };
    match shipped.iter().find(|(n, _)| *n == name_or_path) {
        Some((name, text)) => Ok((text.to_string(), format!("presets/{folder}/{name}.toml"))),
        None => {
            let names: Vec<&str> = shipped.iter().map(|(n, _)| *n).collect();
            bail!("unknown {folder} preset {name_or_path:?}: use {} or a path to a .toml file", names.join(", "))
        }
    }
}

/// Parses TOML text into JSON (so serde can read it); `origin` names the
/// text in errors.
///
/// # Errors
/// Fails on bad TOML or on dates (nothing here uses them).
pub fn toml_to_json(text: &str, origin: &str) -> Result<serde_json::Value> {
    let doc: toml_edit::DocumentMut = text.parse().with_context(|| format!("{origin}: not valid TOML"))?;
    table_to_json(doc.as_table()).with_context(|| format!("{origin}: unsupported TOML value"))
}

/// Converts a TOML table to JSON (for serde).
fn table_to_json(table: &toml_edit::Table) -> Result<serde_json::Value> {
    let mut map = serde_json::Map::new();
    for (key, item) in table.iter() {
        map.insert(key.to_string(), item_to_json(item).with_context(|| format!("key {key}"))?);
    }
    Ok(serde_json::Value::Object(map))
}

fn item_to_json(item: &toml_edit::Item) -> Result<serde_json::Value> {
    match item {
        toml_edit::Item::Value(v) => value_to_json(v),
        toml_edit::Item::Table(t) => table_to_json(t),
        toml_edit::Item::None => Ok(serde_json::Value::Null),
        toml_edit::Item::ArrayOfTables(a) => {
            Ok(serde_json::Value::Array(a.iter().map(table_to_json).collect::<Result<_>>()?))
        }
    }
}

fn value_to_json(value: &toml_edit::Value) -> Result<serde_json::Value> {
    use serde_json::Value as J;
    Ok(match value {
        toml_edit::Value::String(s) => J::String(s.value().clone()),
        toml_edit::Value::Integer(i) => J::from(*i.value()),
        toml_edit::Value::Float(f) => J::from(*f.value()),
        toml_edit::Value::Boolean(b) => J::Bool(*b.value()),
        toml_edit::Value::Array(a) => J::Array(a.iter().map(value_to_json).collect::<Result<_>>()?),
        toml_edit::Value::InlineTable(t) => {
            let mut map = serde_json::Map::new();
            for (k, v) in t.iter() {
                map.insert(k.to_string(), value_to_json(v)?);
            }
            J::Object(map)
        }
        toml_edit::Value::Datetime(_) => bail!("dates are not used in presets"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_presets_are_embedded_and_unknown_names_listed() {
        for family in [Family::Act, Family::Selector] {
            for name in ["smoke", "cpu", "paper"] {
                let (text, origin) = text(family, name).unwrap();
                assert!(!text.is_empty() && origin.ends_with(&format!("{name}.toml")));
                toml_to_json(&text, &origin).unwrap();
            }
        }
        let err = text(Family::Act, "smok").unwrap_err().to_string();
        assert!(err.contains("smoke, cpu, paper"), "{err}");
    }
}
