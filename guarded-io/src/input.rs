//! The one way in for JSON: strict reading. A key that appears twice in one
//! object is refused (serde would keep the last one silently), and every
//! error names the file, the field and what the file should have been.

use std::collections::HashSet;
use std::fmt;
use std::path::Path;

use anyhow::{anyhow, Context, Result};
use serde::de::{self, DeserializeOwned, DeserializeSeed, MapAccess, SeqAccess, Visitor};

/// Reads and parses the JSON file `path` as `T`. `what` names what the
/// file should be ("an eval file"), for the message when it is not JSON at all.
///
/// # Errors
/// The file is missing or unreadable; it is not JSON; a key repeats; or it
/// does not parse as `T` (the message names the field).
pub fn read_json<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(anyhow!("{} does not exist (it should be {what})", path.display()))
        }
        Err(e) => return Err(e).with_context(|| format!("cannot read {} ({what})", path.display())),
    };
    parse_json(&text, path, what)
}

/// Parses `text`, read from `path`, as `T` (see [`read_json`]).
///
/// # Errors
/// See [`read_json`].
pub fn parse_json<T: DeserializeOwned>(text: &str, path: &Path, what: &str) -> Result<T> {
    let mut de = serde_json::Deserializer::from_str(text);
    if let Err(e) = (UniqueKeys { at: "" }).deserialize(&mut de).and_then(|()| de.end()) {
        return Err(if e.is_syntax() || e.is_eof() {
            anyhow!("{} is not {what}: it is not valid JSON ({e})", path.display())
        } else {
            anyhow!("{}: {e}", path.display())
        });
    }
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        if field == "." {
            anyhow!("{} is not {what}: {inner}", path.display())
        } else {
            anyhow!("{}: field `{field}`: {inner}", path.display())
        }
    })
}

/// Walks a JSON value and fails on the first object with a repeated key.
struct UniqueKeys<'a> {
    /// Where the walk is, for the message (`policies.fixed_k50`).
    at: &'a str,
}

impl<'de> DeserializeSeed<'de> for UniqueKeys<'_> {
    type Value = ();

    fn deserialize<D: de::Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for UniqueKeys<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut seen = HashSet::new();
        while let Some(key) = map.next_key::<String>()? {
            let at = if self.at.is_empty() { key.clone() } else { format!("{}.{key}", self.at) };
            if !seen.insert(key.clone()) {
                let object =
                    if self.at.is_empty() { "the top-level object".to_string() } else { format!("`{}`", self.at) };
                return Err(de::Error::custom(format!(
                    "key `{key}` appears twice in {object}; a file this project wrote never repeats a key, so \
                     the file was edited: keep one of the two"
                )));
            }
            map.next_value_seed(UniqueKeys { at: &at })?;
        }
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut i = 0usize;
        loop {
            let at = format!("{}[{i}]", self.at);
            if seq.next_element_seed(UniqueKeys { at: &at })?.is_none() {
                return Ok(());
            }
            i += 1;
        }
    }

    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        Ok(())
    }
    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        Ok(())
    }
    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        Ok(())
    }
    fn visit_f64<E>(self, _: f64) -> Result<(), E> {
        Ok(())
    }
    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        Ok(())
    }
    fn visit_unit<E>(self) -> Result<(), E> {
        Ok(())
    }
}

/// `value` as pretty JSON with every object's keys sorted, plus a newline:
/// the layout of the committed result files.
///
/// # Errors
/// When `value` does not serialise.
pub fn to_sorted_text<T: serde::Serialize + ?Sized>(value: &T) -> Result<String> {
    // serde_json's `Value` map is a BTreeMap: a round trip sorts every key.
    let value = serde_json::to_value(value)?;
    Ok(serde_json::to_string_pretty(&value)? + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[allow(dead_code)]
    struct Outer {
        inner: std::collections::BTreeMap<String, u32>,
    }

    #[test]
    fn a_repeated_key_is_refused_with_where_it_is() {
        let err = parse_json::<Outer>(r#"{"inner": {"a": 1, "a": 2}}"#, Path::new("f.json"), "a test file")
            .unwrap_err()
            .to_string();
        assert!(err.contains("f.json") && err.contains("key `a` appears twice in `inner`"), "{err}");
        let err = parse_json::<serde_json::Value>(
            r#"[{"x": 1}, {"x": 1, "y": [1, {"z": 1, "z": 1}]}]"#,
            Path::new("f.json"),
            "t",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("key `z` appears twice in `[1].y[1]`"), "{err}");
        parse_json::<Outer>(r#"{"inner": {"a": 1, "b": 2}}"#, Path::new("f.json"), "t").unwrap();
    }

    #[test]
    fn errors_say_what_the_file_should_be_and_name_the_field() {
        let err = parse_json::<Outer>("hello", Path::new("notes.txt"), "an eval file").unwrap_err().to_string();
        assert!(err.starts_with("notes.txt is not an eval file: it is not valid JSON"), "{err}");
        let err = parse_json::<Outer>(r#"{"inner": {"a": "x"}}"#, Path::new("f.json"), "t").unwrap_err().to_string();
        assert!(err.contains("field `inner.a`"), "{err}");
        let err = parse_json::<Outer>(r#"{}"#, Path::new("f.json"), "t").unwrap_err().to_string();
        assert!(err.contains("missing field `inner`"), "{err}");
        let err = read_json::<Outer>(Path::new("/nonexistent/x.json"), "an eval file").unwrap_err().to_string();
        assert!(err.contains("does not exist (it should be an eval file)"), "{err}");
    }
}
