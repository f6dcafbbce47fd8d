//! The latency grid (`table --latency DIR`): per task, each policy at every
//! latency d its eval files hold (`DIR/<task>_d<d>.json`, one d per file),
//! with the change from d = 0 paired seed by seed on the seeds both ran.
//! A task without a d = 0 file in DIR takes its d = 0 rows from the
//! results table (`<results>/<task>/eval.json`), the policies DIR runs only.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};

use super::schema::EvalDoc;
use super::stats::{mcnemar_exact, p_value};
use super::summary::PolicySummary;

/// Where the grid goes in a Markdown file.
pub const MARKERS: (&str, &str) = ("<!-- latency -->", "<!-- /latency -->");

/// One eval file of the grid: its task and d.
struct GridFile {
    task: String,
    latency: usize,
    doc: EvalDoc,
    /// The d = 0 rows of the results table, not a file of the folder.
    from_results: bool,
}

/// `<task>_d<d>.json` under `dir`: (task, d, path), sorted.
pub(crate) fn grid_files(dir: &Path) -> Result<Vec<(String, usize, PathBuf)>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let path = entry?.path();
        let Some(stem) = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".json")) else {
            continue;
        };
        // `<task>_d<d>_mcu.json` files compare the host with the MCU (below).
        let Some((task, d)) = stem.rsplit_once("_d") else { continue };
        if let Ok(d) = d.parse::<usize>() {
            files.push((task.to_string(), d, path));
        }
    }
    files.sort();
    ensure!(!files.is_empty(), "no <task>_d<d>.json eval files in {}", dir.display());
    Ok(files)
}

/// A cell: successes/episodes, queries, starved steps; and for d > 0 the
/// paired change from d = 0.
fn cell(row: &PolicySummary, base: Option<&PolicySummary>) -> String {
    let queries = row.mean_act_queries.map_or("-".into(), |q| format!("{q:.1}"));
    let mut out = format!("{}/{}, {queries} q", row.successes, row.episodes);
    if let Some(starved) = row.mean_starved_steps {
        let _ = write!(out, ", {starved:.1} st");
    }
    if let Some((won, lost)) = base.and_then(|base| row.paired_with(base)) {
        let _ = write!(out, "; +{won}/−{lost}, p {}", p_value(mcnemar_exact(won, lost)));
    }
    out
}

/// The d = 0 rows of `task` from `<results>/<task>/eval.json`, of the
/// policies `files` run, when it exists and `files` have no d = 0.
fn d0_from_results(results: &Path, task: &str, files: &[GridFile]) -> Result<Option<GridFile>> {
    let path = results.join(task).join("eval.json");
    if files.iter().any(|f| f.latency == 0) || !path.is_file() {
        return Ok(None);
    }
    let mut doc = EvalDoc::load(&path)?;
    doc.policies.retain(|name, row| row.latency_steps == 0 && files.iter().any(|f| f.doc.policies.contains_key(name)));
    Ok(Some(GridFile { task: task.to_string(), latency: 0, doc, from_results: true }))
}

/// The grid as Markdown, one table per task; d = 0 from `results` where
/// `dir` has none.
///
/// # Errors
/// No grid file, one that does not load, or a row recorded at another d
/// than its file's name says.
pub fn markdown(dir: &Path, results: &Path) -> Result<String> {
    let mut by_task: BTreeMap<String, Vec<GridFile>> = BTreeMap::new();
    for (task, latency, path) in grid_files(dir)? {
        let doc = EvalDoc::load(&path)?;
        ensure!(doc.task == task, "{} holds task {}, its name says {task}", path.display(), doc.task);
        for (name, row) in &doc.policies {
            if row.latency_steps != latency {
                bail!(
                    "{}: {name} ran at d = {}, the file's name says d = {latency}",
                    path.display(),
                    row.latency_steps
                );
            }
        }
        by_task.entry(task.clone()).or_default().push(GridFile { task, latency, doc, from_results: false });
    }
    for (task, files) in by_task.iter_mut() {
        if let Some(d0) = d0_from_results(results, task, files)? {
            files.insert(0, d0);
        }
    }
    let mut out = String::new();
    for (task, files) in &by_task {
        let ds: Vec<usize> = files.iter().map(|f| f.latency).collect();
        let base = files.iter().find(|f| f.latency == 0);
        // Policies in the order of their first file.
        let mut names: Vec<&str> = Vec::new();
        for f in files {
            for name in f.doc.policies.keys() {
                if !names.contains(&name.as_str()) {
                    names.push(name);
                }
            }
        }
        let _ = writeln!(out, "### {task}\n");
        let head: Vec<String> = ds.iter().map(|d| format!("d = {d}")).collect();
        let _ = writeln!(out, "| policy | {} |", head.join(" | "));
        let _ = writeln!(out, "|---|{}", "---|".repeat(ds.len()));
        for name in names {
            let cells: Vec<String> = files
                .iter()
                .map(|f| match f.doc.policies.get(name) {
                    Some(row) => {
                        let paired = base.filter(|_| f.latency > 0).and_then(|b| b.doc.policies.get(name));
                        cell(row, paired)
                    }
                    None => "not run".into(),
                })
                .collect();
            let _ = writeln!(out, "| {name} | {} |", cells.join(" | "));
        }
        let seeds: Vec<String> = files
            .iter()
            .map(|f| {
                let episodes = f.doc.policies.values().map(|p| p.episodes).max().unwrap_or(0);
                let source = if f.from_results { " (the results table's rows)" } else { "" };
                format!("d = {}: {episodes} from {}{source}", f.latency, f.doc.seed_start)
            })
            .collect();
        let _ = writeln!(out, "\nEpisodes (seeds): {}. Files: `{}_d<d>.json`.\n", seeds.join("; "), files[0].task);
    }
    out += &mcu_comparisons(dir)?;
    Ok(out)
}

/// `<task>_d<d>_mcu.json`: a policy on the host and its firmware form on the
/// same seeds; each gives a line saying in how many episodes the two ran
/// the same targets (bit for bit), k' sequence and outcome.
fn mcu_comparisons(dir: &Path) -> Result<String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.ends_with("_mcu.json")))
        .collect();
    files.sort();
    if files.is_empty() {
        return Ok(String::new());
    }
    let mut out = String::from("### On the MCU\n\n");
    out += "| task | d | host | firmware | the same targets, k' and outcome |\n|---|---|---|---|---|\n";
    for path in files {
        let doc = EvalDoc::load(&path)?;
        let (mcu, host): (Vec<_>, Vec<_>) = doc.policies.iter().partition(|(name, _)| name.contains("mcu"));
        let ([(mcu_name, mcu)], [(host_name, host)]) = (mcu.as_slice(), host.as_slice()) else {
            bail!("{}: expected one host policy and its firmware form", path.display());
        };
        let by_seed: BTreeMap<u64, _> = host.per_episode.iter().map(|e| (e.seed, e)).collect();
        let same = mcu
            .per_episode
            .iter()
            .filter(|e| {
                by_seed.get(&e.seed).is_some_and(|h| {
                    (h.targets_hash, &h.ks, h.success, h.starved_steps)
                        == (e.targets_hash, &e.ks, e.success, e.starved_steps)
                })
            })
            .count();
        let _ = writeln!(
            out,
            "| {} | {} | {host_name} {}/{} | {mcu_name} {}/{} | {same} of {} |",
            doc.task, mcu.latency_steps, host.successes, host.episodes, mcu.successes, mcu.episodes, mcu.episodes
        );
    }
    out.push('\n');
    Ok(out)
}
