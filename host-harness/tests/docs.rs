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

/// Each task's choice in results/chosen.toml is what the choice rule
/// (`host-harness choose`, in Rust) picks on its validation files today,
/// and every one of those files is on validation seeds.
#[test]
fn the_chosen_policies_are_the_choice_rules_on_their_validation_files() {
    std::env::set_current_dir(root()).unwrap();
    let choices = host_harness::eval::headline::choices(std::path::Path::new("results/chosen.toml")).unwrap();
    assert_eq!(choices.len(), 4, "one choice per task");
    for (task, choice) in &choices {
        let doc = host_harness::eval::choice::pooled(&choice.chosen_from).unwrap();
        assert_eq!(&doc.task, task);
        assert!(
            doc.policies.values().flat_map(|p| &p.per_episode).all(|e| (200_000..300_000).contains(&e.seed)),
            "{task}: a choice file holds a seed off the validation range"
        );
        let (_, chosen) = host_harness::eval::choice::choose(&doc);
        assert_eq!(chosen.as_deref(), Some(choice.validation_row.as_str()), "{task}");
        // The shipped name is the validation row without its length bias.
        let (stem, rest) = choice.validation_row.split_once("_b").unwrap_or((&choice.validation_row, ""));
        let shipped =
            if rest.chars().next().is_some_and(|c| c.is_ascii_digit()) { stem } else { &choice.validation_row };
        assert_eq!(choice.policy, shipped, "{task}");
    }
}
