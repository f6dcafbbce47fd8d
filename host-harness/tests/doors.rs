//! One door out: no source file of host-harness, its examples or xtask
//! writes, renames or removes a file except through `guarded_io::Output`.
//! A file that manages its own scratch or cache tree says so on a line
//! `// direct-writes: <reason>`; that list stays short and is printed.

use std::path::{Path, PathBuf};

/// The calls that write, rename or remove a file or folder directly.
const DIRECT: [&str; 10] = [
    "fs::write(",
    "File::create(",
    "create_dir_all(",
    "create_dir(",
    "remove_file(",
    "remove_dir_all(",
    "remove_dir(",
    "fs::rename(",
    "fs::copy(",
    "OpenOptions",
];

/// Files allowed to write directly, at most (each with its reason).
const MOST_ALLOWED: usize = 12;

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The direct calls in `text` before its test module: (line, text).
fn direct_calls(text: &str) -> Vec<(usize, String)> {
    text.lines()
        .take_while(|l| !l.starts_with("#[cfg(test)]"))
        .enumerate()
        .filter(|(_, l)| !l.trim_start().starts_with("//"))
        // HDF5's own `File::create` writes the temporary path an Output hands it.
        .filter(|(_, l)| DIRECT.iter().any(|d| l.replace("hdf5::File::create(", "").contains(d)))
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .collect()
}

#[test]
fn no_write_bypasses_the_output_module() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    for dir in ["host-harness/src", "host-harness/examples", "xtask/src"] {
        sources(&root.join(dir), &mut files);
    }
    assert!(files.len() > 50, "the crates' sources were not found under {}", root.display());
    let (mut bypasses, mut allowed) = (Vec::new(), Vec::new());
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let calls = direct_calls(&text);
        let name = file.strip_prefix(&root).unwrap().display().to_string();
        match text.lines().find_map(|l| l.trim().strip_prefix("// direct-writes: ")) {
            Some(reason) => allowed.push(format!("{name}: {reason}")),
            None => bypasses.extend(calls.into_iter().map(|(line, call)| format!("{name}:{line}: {call}"))),
        }
    }
    println!("allowed to write directly:\n  {}", allowed.join("\n  "));
    assert!(
        bypasses.is_empty(),
        "these write around guarded_io::Output; write through it, or mark the file with its reason:\n{}",
        bypasses.join("\n")
    );
    assert!(allowed.len() <= MOST_ALLOWED, "the allow-list grew to {} files:\n{}", allowed.len(), allowed.join("\n"));
}

#[test]
fn the_scan_finds_a_direct_write() {
    let found = direct_calls("fn f() {\n    std::fs::write(p, b)?;\n}\n#[cfg(test)]\nfn t() { std::fs::write(p, b) }");
    assert_eq!(found, vec![(2, "std::fs::write(p, b)?;".to_string())]);
    assert!(direct_calls("let f = hdf5::File::create(tmp)?;").is_empty());
    assert!(direct_calls("// std::fs::write in a comment").is_empty());
}
