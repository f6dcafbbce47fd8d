//! `host-harness table`: one Markdown table of every task and policy from
//! the `results/<task>/eval.json` files (for `results/README.md`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde_json::Value;

use super::plots::ordered_policies;

/// Formats `x` with `digits` decimals, or `-` when absent.
fn num(x: Option<f64>, digits: usize) -> String {
    x.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

/// The table's rows for one eval file.
fn task_rows(path: &Path, out: &mut String) -> Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let doc: Value = serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let task = doc["task"].as_str().with_context(|| format!("{}: no \"task\"", path.display()))?;
    for name in ordered_policies(&doc) {
        let p = &doc["policies"][&name];
        let episodes = p["episodes"].as_u64().with_context(|| format!("{}: {name} has no episodes", path.display()))?;
        let rate = p["success_rate"].as_f64().map(|r| 100.0 * r);
        let wilson = match p["wilson95"].as_array().map(|w| (w[0].as_f64(), w[1].as_f64())) {
            Some((Some(lo), Some(hi))) => format!("[{:.1}, {:.1}]", 100.0 * lo, 100.0 * hi),
            _ => "-".to_string(),
        };
        let held = p["held_successes"].as_u64().map(|h| 100.0 * h as f64 / episodes.max(1) as f64);
        let mcnemar = doc["mcnemar_p"][format!("{name}_vs_vanilla")].as_f64();
        let k_mix = if name.starts_with("adaptive") {
            format!("{} / {}", num(p["k_entropy"].as_f64(), 2), num(p["top_k_share"].as_f64().map(|s| 100.0 * s), 0))
        } else {
            "-".to_string()
        };
        writeln!(
            out,
            "| {task} | {name} | {episodes} | {} | {wilson} | {} | {} | {} | {} | {k_mix} |",
            num(rate, 1),
            num(held, 1),
            num(p["mean_act_queries"].as_f64(), 1),
            num(p["mean_steps_to_success"].as_f64(), 0),
            mcnemar.map_or("-".to_string(), p_value),
        )?;
    }
    Ok(())
}

/// A p-value with three decimals, or in scientific notation below 0.001
/// (where three decimals would print a misleading 0.000).
fn p_value(p: f64) -> String {
    if p < 1e-3 {
        format!("{p:.1e}")
    } else {
        format!("{p:.3}")
    }
}

/// The Markdown table of the given eval files, in their order.
///
/// # Errors
/// Fails when there are no files or one cannot be read.
pub fn markdown(eval_files: &[PathBuf]) -> Result<String> {
    if eval_files.is_empty() {
        bail!("no eval.json files for the table");
    }
    let mut out = String::from(
        "| task | policy | episodes | success % | Wilson 95% | held 10 steps % | ACT queries / episode | steps to success | McNemar p vs vanilla | k' entropy (nats) / top k' share % |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for path in eval_files {
        task_rows(path, &mut out)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #[test]
    fn small_p_values_keep_their_size() {
        assert_eq!(super::p_value(0.0123), "0.012");
        assert_eq!(super::p_value(3.3888e-6), "3.4e-6");
        assert_eq!(super::p_value(0.25), "0.250");
    }
}
