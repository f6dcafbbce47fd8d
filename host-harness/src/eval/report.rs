//! Per-policy summaries and `results/<task>/eval.json`, merged, never overwritten.
//!
//! ```text
//! { "task", "seed_start",
//!   "policies": { NAME: { episodes, successes, success_rate, wilson95: [lo, hi],
//!                         held_successes, mean_act_queries, mean_steps_to_success,
//!                         k_histogram, k_entropy, top_k_share,
//!                         per_episode: [{ seed, max_reward, success, ... }] } },
//!   "mcnemar_p": { "A_vs_B": p } }
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use super::executor::EpisodeRecord;
use super::stats::{discordant, mcnemar_exact, wilson95};

/// The summary of one policy's episodes.
pub fn summarize(episodes: &[EpisodeRecord]) -> Value {
    let n = episodes.len();
    let successes = episodes.iter().filter(|e| e.success).count();
    let held = episodes.iter().filter(|e| e.held_success).count();
    let (lo, hi) = wilson95(successes, n);
    let mean = |f: &dyn Fn(&EpisodeRecord) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = episodes.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let mut histogram: BTreeMap<u16, usize> = BTreeMap::new();
    for e in episodes {
        for &k in &e.ks {
            *histogram.entry(k).or_default() += 1;
        }
    }
    let decisions: usize = histogram.values().sum();
    let entropy: f64 = histogram
        .values()
        .map(|&c| {
            let p = c as f64 / decisions.max(1) as f64;
            -p * p.ln()
        })
        .sum();
    let top_share = histogram.values().max().map_or(0.0, |&c| c as f64 / decisions.max(1) as f64);
    json!({
        "episodes": n,
        "successes": successes,
        "success_rate": if n > 0 { successes as f64 / n as f64 } else { 0.0 },
        "wilson95": [lo, hi],
        "held_successes": held,
        "mean_act_queries": mean(&|e| Some(e.queries as f64)),
        "mean_steps_to_success": mean(&|e| e.steps_to_success.map(|s| s as f64)),
        "k_histogram": histogram.iter().map(|(k, c)| (k.to_string(), json!(c))).collect::<serde_json::Map<_, _>>(),
        "k_entropy": entropy,
        "top_k_share": top_share,
        "per_episode": episodes,
    })
}

/// The eval document at `path`, or a new empty one when the file is absent.
///
/// # Errors
/// Fails when the file cannot be read, is not JSON, or holds another task or
/// another first seed (so that nothing is merged into the wrong file).
fn read_doc(path: &Path, task: &str, seed_start: u64) -> Result<Value> {
    if !path.exists() {
        return Ok(json!({ "task": task, "seed_start": seed_start, "policies": {} }));
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let doc: Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON; move it aside", path.display()))?;
    if doc.get("task").and_then(Value::as_str) != Some(task) {
        bail!("{} holds task {:?}, not {task}", path.display(), doc.get("task"));
    }
    if doc.get("seed_start").and_then(Value::as_u64) != Some(seed_start) {
        bail!(
            "{} was evaluated from seed {:?}; pass --seed-start to match or use another file",
            path.display(),
            doc.get("seed_start")
        );
    }
    Ok(doc)
}

/// The episodes of policy `name` in `doc` (read from `path`); none when the
/// policy is absent.
fn episodes_in(doc: &Value, name: &str, path: &Path) -> Result<Vec<EpisodeRecord>> {
    match doc["policies"].get(name).and_then(|p| p.get("per_episode")) {
        None => Ok(Vec::new()),
        Some(eps) => serde_json::from_value(eps.clone())
            .with_context(|| format!("{}: the episodes of {name} do not parse", path.display())),
    }
}

/// The episodes recorded for policy `name` in the eval file at `path`; none
/// when the file or the policy is absent.
///
/// # Errors
/// As [`merge_into`]: an unreadable file, or one of another task or first seed.
pub fn recorded_episodes(path: &Path, task: &str, seed_start: u64, name: &str) -> Result<Vec<EpisodeRecord>> {
    episodes_in(&read_doc(path, task, seed_start)?, name, path)
}

/// Adds `episodes` to policy `name`'s recorded episodes in the eval file at
/// `path`, by seed (where both hold a seed, the new episode wins), then
/// writes the file as [`merge_into`] does. The file is read once.
///
/// # Errors
/// As [`merge_into`].
pub fn extend_into(path: &Path, task: &str, seed_start: u64, name: &str, episodes: &[EpisodeRecord]) -> Result<Value> {
    let doc = read_doc(path, task, seed_start)?;
    let mut by_seed: BTreeMap<u64, EpisodeRecord> =
        episodes_in(&doc, name, path)?.into_iter().map(|e| (e.seed, e)).collect();
    by_seed.extend(episodes.iter().map(|e| (e.seed, e.clone())));
    write_merged(path, doc, &[(name.to_string(), by_seed.into_values().collect())])
}

/// Merges `policies` into the eval file at `path` (creating it), keeping
/// other policies, and recomputes the McNemar tests of every adaptive policy
/// against `fixed_k100` on the seeds both ran.
pub fn merge_into(
    path: &Path,
    task: &str,
    seed_start: u64,
    policies: &[(String, Vec<EpisodeRecord>)],
) -> Result<Value> {
    write_merged(path, read_doc(path, task, seed_start)?, policies)
}

/// Puts `policies` into `doc`, recomputes the McNemar tests and writes `doc`
/// to `path` (through a temporary file, so a killed write keeps the old one).
fn write_merged(path: &Path, mut doc: Value, policies: &[(String, Vec<EpisodeRecord>)]) -> Result<Value> {
    for (name, episodes) in policies {
        doc["policies"][name] = summarize(episodes);
    }
    let outcomes = |name: &str| -> Option<BTreeMap<u64, bool>> {
        let eps = doc["policies"].get(name)?.get("per_episode")?.as_array()?;
        Some(eps.iter().filter_map(|e| Some((e.get("seed")?.as_u64()?, e.get("success")?.as_bool()?))).collect())
    };
    let mut tests = serde_json::Map::new();
    if let Some(vanilla) = outcomes("fixed_k100") {
        let names: Vec<String> = doc["policies"].as_object().map(|m| m.keys().cloned().collect()).unwrap_or_default();
        for name in names.iter().filter(|n| n.starts_with("adaptive")) {
            if let Some(adaptive) = outcomes(name) {
                let seeds: Vec<u64> = adaptive.keys().filter(|s| vanilla.contains_key(s)).copied().collect();
                let a: Vec<bool> = seeds.iter().map(|s| adaptive[s]).collect();
                let v: Vec<bool> = seeds.iter().map(|s| vanilla[s]).collect();
                let (b, c) = discordant(&a, &v);
                tests.insert(format!("{name}_vs_vanilla"), json!(mcnemar_exact(b, c)));
            }
        }
    }
    doc["mcnemar_p"] = Value::Object(tests);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, serde_json::to_string_pretty(&doc)? + "\n")?;
    std::fs::rename(&tmp, path)?;
    Ok(doc)
}
