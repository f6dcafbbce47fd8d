//! The README's results block: per task, vanilla ACT, the one policy
//! chosen on validation (`results/chosen.toml`), its matched frontier
//! point, the frontier's hull at its queries, and temporal ensembling; all
//! from `results/<task>/eval.json` on the test seeds.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Deserialize;

use super::schema::EvalDoc;
use super::stats::{mcnemar_exact, p_value};
use super::{frontier, hull};

/// The markers of the README's block.
pub const MARKERS: (&str, &str) = ("<!-- readme-results -->", "<!-- /readme-results -->");

/// One task's choice, as `results/chosen.toml` records it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Choice {
    /// The policy's name on the test seeds.
    pub policy: String,
    /// The validation row the choice rule picked.
    pub validation_row: String,
    /// The validation files it was chosen from.
    pub chosen_from: Vec<std::path::PathBuf>,
}

/// The choices of `results/chosen.toml` (`path`), by task.
///
/// # Errors
/// A missing or malformed file.
pub fn choices(path: &Path) -> Result<BTreeMap<String, Choice>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let value = crate::presets::toml_to_json(&text, &path.display().to_string())?;
    serde_json::from_value(value)
        .with_context(|| format!("{} is not a table of [task] policy, validation_row, chosen_from", path.display()))
}

/// The block for the results folder `results` (its `chosen.toml` and task folders).
///
/// # Errors
/// A missing or malformed `chosen.toml`, a task without its eval file, or
/// a chosen policy the file does not hold.
pub fn block(results: &Path) -> Result<String> {
    let path = results.join("chosen.toml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let value = crate::presets::toml_to_json(&text, &path.display().to_string())?;
    let chosen: BTreeMap<String, Choice> = serde_json::from_value(value)
        .with_context(|| format!("{} is not a table of [task] policy = NAME", path.display()))?;
    let mut out = String::from(
        "| task | vanilla ACT: successes (queries) | chosen on validation (queries) | its matched rule (queries): \
         won/lost, McNemar p | hull at its queries | vs hull, pp [95%] | temporal ensembling (queries) | \
         paired vs TE |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for (task, choice) in &chosen {
        let file = results.join(task).join("eval.json");
        let doc = EvalDoc::load(&file)?;
        let cell = |name: &str| {
            doc.policies.get(name).map_or("not run".to_string(), |p| {
                format!("{}/{} ({:.1})", p.successes, p.episodes, p.mean_act_queries.unwrap_or(f64::NAN))
            })
        };
        let name = choice.policy.as_str();
        anyhow::ensure!(
            doc.policies.contains_key(name),
            "{}: chosen policy {name} is not in {}",
            path.display(),
            file.display()
        );
        let matched = match frontier::matched(&doc, name) {
            Ok(m) => format!(
                "`{}` {} ({:.0}): {}, p = {}",
                m.rule,
                m.rule_successes,
                m.rule_queries,
                m.paired(),
                p_value(m.p)
            ),
            Err(_) => "none at this budget".to_string(),
        };
        let (hull, versus) = match hull::compare(&doc, name) {
            Ok(h) => (format!("{} ({:.1} %)", h.mixture(), 100.0 * h.hull.success_rate), h.difference_pp()),
            Err(_) => ("none at this budget".to_string(), "-".to_string()),
        };
        writeln!(
            out,
            "| {task} | {} | `{name}` {} | {matched} | {hull} | {versus} | {} | {} |",
            cell("fixed_k100"),
            cell(name),
            cell("temporal_ensemble"),
            paired_with(&doc, name, "temporal_ensemble")
        )?;
    }
    Ok(out)
}

/// `name` against `other` on the seeds both ran: `+won/−lost, p = ...`, or
/// `-` when `other` is not in the file (or they share no seed).
fn paired_with(doc: &EvalDoc, name: &str, other: &str) -> String {
    let (Some(a), Some(b)) = (doc.policies.get(name), doc.policies.get(other)) else { return "-".to_string() };
    let Some((won, lost)) = a.paired_with(b) else { return "-".to_string() };
    format!("+{won}/\u{2212}{lost}, p = {}", p_value(mcnemar_exact(won, lost)))
}
