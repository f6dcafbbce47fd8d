//! The house rules a reader relies on: no source file of host-harness,
//! selector-core, guarded-io or xtask is over 500 lines before its tests, no function
//! over 100 lines, so that each reads top to bottom; and host-harness's
//! layers import only downwards (docs/design.md).

use std::path::{Path, PathBuf};

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The lines of `text` before its test module.
fn before_tests(text: &str) -> Vec<&str> {
    text.lines().take_while(|l| !l.starts_with("#[cfg(test)]")).collect()
}

/// (name, lines) of every function longer than `limit` lines: from its
/// `fn` line to the closing brace at the same indentation.
fn long_functions(lines: &[&str], limit: usize) -> Vec<(String, usize)> {
    let mut long = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i];
        let trimmed = line.trim_start();
        let indent = line.len() - trimmed.len();
        let head = trimmed.trim_start_matches("pub(crate) ").trim_start_matches("pub ").trim_start_matches("const ");
        if head.starts_with("fn ") && !line.trim_end().ends_with(';') {
            let name: String = head[3..].chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            let end = (i + 1..lines.len())
                .find(|&j| {
                    let l = lines[j];
                    l.len() > indent && l[..indent].trim().is_empty() && l[indent..].starts_with('}')
                })
                .unwrap_or(lines.len());
            if end - i > limit {
                long.push((name, end - i));
            }
            i = end;
        }
        i += 1;
    }
    long
}

#[test]
fn no_file_over_500_lines_and_no_function_over_100() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    for dir in ["host-harness/src", "selector-core/src", "xtask/src", "guarded-io/src"] {
        sources(&root.join(dir), &mut files);
    }
    let mut broken = Vec::new();
    // A module's `tests.rs` (its `#[cfg(test)] mod tests;`) is all tests.
    for file in files.iter().filter(|f| !f.ends_with("tests.rs")) {
        let text = std::fs::read_to_string(file).unwrap();
        let lines = before_tests(&text);
        let name = file.strip_prefix(&root).unwrap().display().to_string();
        if lines.len() > 500 {
            broken.push(format!("{name}: {} lines before its tests", lines.len()));
        }
        for (f, n) in long_functions(&lines, 100) {
            broken.push(format!("{name}: fn {f} is {n} lines"));
        }
    }
    assert!(files.len() > 100, "only {} source files found", files.len());
    assert!(broken.is_empty(), "split these:\n{}", broken.join("\n"));
}

#[test]
fn the_rule_sees_a_long_function() {
    let body: Vec<String> = (0..120).map(|i| format!("    let x{i} = {i};")).collect();
    let text = format!("fn short() {{\n}}\n\npub fn long() {{\n{}\n}}\n", body.join("\n"));
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(long_functions(&lines, 100), vec![("long".to_string(), 121)]);
}

/// The `crate::<module>` paths a host-harness module's code (not its
/// comments, not its tests) names.
fn imports_of(dir: &Path) -> std::collections::BTreeSet<String> {
    let mut files = Vec::new();
    if dir.is_dir() {
        sources(dir, &mut files);
    } else {
        files.push(dir.with_extension("rs"));
    }
    let mut names = std::collections::BTreeSet::new();
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        for line in before_tests(&text).into_iter().filter(|l| !l.trim_start().starts_with("//")) {
            for (at, _) in line.match_indices("crate::") {
                let rest = &line[at + "crate::".len()..];
                let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                names.insert(name);
            }
        }
    }
    names
}

#[test]
fn the_layers_import_only_downwards() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    for (module, above) in [
        ("numerics", &["act", "sim", "policy", "selector", "eval", "experiment", "commands", "hil"][..]),
        ("sim", &["demos", "act", "policy", "selector", "eval", "experiment", "commands"][..]),
        ("act", &["lerobot", "policy", "selector", "eval", "experiment", "commands"][..]),
        ("hil", &["policy", "selector", "eval", "experiment", "commands"][..]),
        ("policy", &["selector", "eval", "experiment", "commands"][..]),
        ("selector", &["eval", "experiment", "commands"][..]),
        ("eval", &["experiment", "commands"][..]),
        ("experiment", &["commands"][..]),
    ] {
        let imports = imports_of(&src.join(module));
        let upward: Vec<&&str> = above.iter().filter(|m| imports.contains(**m)).collect();
        assert!(upward.is_empty(), "{module} imports {upward:?}, which sit above it (docs/design.md)");
    }
}
