//! `host-harness table`: one Markdown table of every task and policy from
//! the `results/<task>/eval.json` files (for `results/README.md`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use std::collections::BTreeMap;

use anyhow::{bail, ensure, Result};

use super::frontier::{self, NoMatch};
use super::hull;
use super::schema::{EvalDoc, PolicySummary};
use super::stats::p_value;
use crate::numerics::Fingerprint;
use crate::policy::Policy;

/// Formats `x` with `digits` decimals, or `-` when absent.
fn num(x: Option<f64>, digits: usize) -> String {
    x.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

/// The numerics label of a policy's row (`not recorded` for files from
/// before fingerprints).
fn numerics_label(p: &PolicySummary) -> String {
    p.numerics.as_ref().map_or_else(|| "not recorded".to_string(), Fingerprint::label)
}

/// The first 12 hex digits of a policy's ACT hash.
fn short_act(p: &PolicySummary) -> String {
    p.act_sha256.as_deref().map_or("unrecorded".into(), |a| a[..a.len().min(12)].to_string())
}

/// The table's rows for one eval file; each row's numerics label goes into
/// `labels`, with a `*` where the file pairs numerics on purpose.
fn task_rows(path: &Path, out: &mut String, labels: &mut BTreeMap<String, Vec<String>>) -> Result<()> {
    let doc = EvalDoc::load(path)?;
    for name in doc.ordered_policies() {
        let p = &doc.policies[name];
        let label = numerics_label(p);
        labels.entry(label.clone()).or_default().push(format!("{} {name}", doc.task));
        let numerics = if doc.mixed_numerics { format!("{label} *") } else { label };
        let numerics = if doc.mixed_acts { format!("{numerics} (ACT {})", short_act(p)) } else { numerics };
        let wilson = format!("[{:.1}, {:.1}]", 100.0 * p.wilson95[0], 100.0 * p.wilson95[1]);
        let held = 100.0 * p.held_successes as f64 / p.episodes.max(1) as f64;
        let mcnemar = doc.mcnemar_p.get(&format!("{name}_vs_vanilla")).copied();
        let k_mix = if Policy::parse(name)?.is_selector() {
            format!("{} / {}", num(Some(p.k_entropy), 2), num(Some(100.0 * p.top_k_share), 0))
        } else {
            "-".to_string()
        };
        writeln!(
            out,
            "| {} | {name} | {} | {} | {} | {wilson} | {} | {} | {} | {} | {k_mix} | {numerics} |",
            doc.task,
            p.latency_steps,
            p.episodes,
            num(Some(100.0 * p.success_rate), 1),
            num(Some(held), 1),
            num(p.mean_act_queries, 1),
            num(p.mean_steps_to_success, 0),
            mcnemar.map_or("-".to_string(), p_value),
        )?;
    }
    Ok(())
}

/// The Markdown table of the given eval files, in their order. Every row
/// names the numerics it ran under; a table holds one fingerprint unless
/// `allow_mixed_numerics`, and then lists them under the table.
///
/// # Errors
/// Fails when there are no files, one cannot be read, or the rows ran under
/// more than one numerics fingerprint without `allow_mixed_numerics`.
pub fn markdown(eval_files: &[PathBuf], allow_mixed_numerics: bool) -> Result<String> {
    if eval_files.is_empty() {
        bail!("no eval.json files for the table");
    }
    let mut out = String::from(
        "| task | policy | d | episodes | success % | Wilson 95% | held 10 steps % | ACT queries / episode | steps to success | McNemar p vs vanilla | k' entropy (nats) / top k' share % | numerics |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut labels = BTreeMap::new();
    for path in eval_files {
        task_rows(path, &mut out, &mut labels)?;
    }
    let matched = matched_rows(eval_files)?;
    if labels.len() > 1 {
        let list: Vec<String> =
            labels.iter().map(|(label, rows)| format!("{label}: {} rows (first: {})", rows.len(), rows[0])).collect();
        ensure!(
            allow_mixed_numerics,
            "the rows ran under {} numerics fingerprints, so they are not paired runs: {}. Rerun the odd ones \
             out under one fingerprint, or pass --allow-mixed-numerics to print them together",
            labels.len(),
            list.join("; ")
        );
        writeln!(out, "\nThese rows ran under {} numerics fingerprints: {}.", labels.len(), list.join("; "))?;
    }
    if out.contains(" * |") {
        writeln!(
            out,
            "\n`*`: the file pairs policies run under different numerics on purpose (`--allow-mixed-numerics`)."
        )?;
    }
    if out.contains(" (ACT ") {
        writeln!(
            out,
            "\n`(ACT …)`: the file puts policies of different ACTs together on purpose (`--allow-mixed-acts`); \
             its pairs compare different models."
        )?;
    }
    out.push_str(&matched);
    Ok(out)
}

/// The matched-frontier table: each adaptive row against the `fixed_k<N>_te`
/// rule with the fewest queries at or above its own, paired by seed. Empty
/// when no file has an adaptive row.
fn matched_rows(eval_files: &[PathBuf]) -> Result<String> {
    let mut rows = String::new();
    for path in eval_files {
        let doc = EvalDoc::load(path)?;
        for (name, m) in frontier::matched_all(&doc) {
            let hull = match hull::compare(&doc, &name) {
                Ok(h) => format!("{} | {:.1} | {}", h.mixture(), 100.0 * h.hull.success_rate, h.difference_pp()),
                Err(_) => "none at this budget | - | -".to_string(),
            };
            let line = match m {
                Ok(m) => format!(
                    "| {} | {name} | {} ({:.1}) | {} | {} ({:.1}) | {} | {} | {} | {hull} |",
                    doc.task,
                    m.policy_successes,
                    m.policy_queries,
                    m.rule,
                    m.rule_successes,
                    m.rule_queries,
                    m.episodes,
                    m.paired(),
                    p_value(m.p)
                ),
                Err(NoMatch::NoQueries) => continue,
                Err(NoMatch::NoRuleAtBudget { queries }) => format!(
                    "| {} | {name} | - ({queries:.1}) | none at this budget | - | - | - | - | {hull} |",
                    doc.task
                ),
            };
            writeln!(rows, "{line}")?;
        }
    }
    if rows.is_empty() {
        return Ok(rows);
    }
    Ok(format!(
        "\nEach adaptive row against its matched frontier point: the `fixed_k<N>_te` rule with the fewest ACT \
         queries per episode at or above the row's, on the same seeds under the same numerics; and against the \
         frontier's upper concave hull at the row's own queries: the best per-episode random mixture of two \
         `fixed_k<N>_te` rules with the row's mean queries. The last column is the row's success rate minus the \
         hull's, in percentage points, with a seed-bootstrap 95% interval ({} resamples, the hull rebuilt in \
         each). A row beats the frontier only where that interval is above 0.\n\n\
         | task | policy | successes (queries) | matched rule | its successes (queries) | paired episodes | \
         won/lost | McNemar p | hull at its queries | hull success % | vs hull, pp [95%] |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n{rows}",
        hull::RESAMPLES
    ))
}

/// The markers `write_between_markers` writes between.
pub const MARKERS: (&str, &str) = ("<!-- table -->", "<!-- /table -->");

/// Writes `table` into the Markdown file `path` between [`MARKERS`],
/// keeping the text around them; a new file gets the markers.
///
/// # Errors
/// An existing file without both markers (it is never replaced whole), or
/// an unreadable or unwritable file.
pub fn write_between_markers(path: &Path, table: &str) -> Result<()> {
    write_between(path, MARKERS, table)
}

/// Writes `text` into the Markdown file `path` between `markers`, keeping
/// the text around them; a new file gets the markers.
///
/// # Errors
/// As [`write_between_markers`].
pub fn write_between(path: &Path, (start, end): (&str, &str), table: &str) -> Result<()> {
    // Only the block between the markers changes: the file is continued.
    let out = guarded_io::Output::file(path).continues().open()?;
    let path = out.path();
    let text = match std::fs::read_to_string(path) {
        Ok(old) => match (old.find(start), old.find(end)) {
            (Some(a), Some(b)) if a < b => format!("{}{start}\n{table}{}", &old[..a], &old[b..]),
            _ => bail!(
                "{} has no `{start}` ... `{end}` markers; add them where the table goes (the file is not replaced)",
                path.display()
            ),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => format!("{start}\n{table}{end}\n"),
        Err(e) => return Err(anyhow::Error::new(e).context(format!("cannot read {}", path.display()))),
    };
    out.write(text.as_bytes())
}
