//! The README stays a user's guide that tells the truth: its results block
//! is the one the committed eval files give, its Layout names every
//! top-level folder (and only those), and it stays under 150 lines.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn readme() -> String {
    std::fs::read_to_string(root().join("README.md")).unwrap()
}

/// The text between `start` and `end` in `text`.
fn between<'a>(text: &'a str, start: &str, end: &str) -> &'a str {
    text.split_once(start)
        .and_then(|(_, rest)| rest.split_once(end))
        .map(|(inside, _)| inside.trim_start_matches('\n'))
        .unwrap_or_else(|| panic!("README.md has no {start} ... {end} markers"))
}

#[test]
fn the_readme_results_block_is_the_one_the_eval_files_give() {
    let (start, end) = host_harness::eval::headline::MARKERS;
    let block = host_harness::eval::headline::block(&root().join("results")).unwrap();
    assert_eq!(
        between(&readme(), start, end),
        block,
        "README.md's results block is stale: run `host-harness table --readme README.md` and commit it"
    );
}

#[test]
fn the_readme_layout_names_every_top_level_folder() {
    let text = readme();
    let layout = between(&text, "<!-- layout -->", "<!-- /layout -->");
    let named: Vec<&str> =
        layout.lines().filter_map(|l| l.split_once('/').map(|(dir, _)| dir)).filter(|d| !d.contains('`')).collect();
    let mut folders: Vec<String> = std::fs::read_dir(root())
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().to_string())
        // Hidden folders, the build output and local data are not the project's layout.
        .filter(|n| !n.starts_with('.') && n != "target" && n != "data" && n != "shared")
        .collect();
    folders.sort();
    let mut listed: Vec<String> = named.iter().map(|s| s.to_string()).collect();
    listed.sort();
    assert_eq!(listed, folders, "README.md's Layout and the tree differ");
}

#[test]
fn the_readme_is_a_guide_not_a_log() {
    let lines = readme().lines().count();
    assert!(lines < 150, "README.md has {lines} lines; keep it a user's guide (< 150) and move detail to docs/");
}
