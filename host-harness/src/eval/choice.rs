//! The choice rule: on the validation seeds, among the triggers and the
//! selectors (`stale_cut_*`, `adaptive*`) of one or more eval files, the
//! policy with the largest paired margin (won − lost) over its matched
//! frontier point; ties go to fewer queries. The matched point is
//! [`super::frontier::matched`]'s, so the numerics check and the tie
//! between rules of equal queries (the larger N) are the table's.

use std::path::PathBuf;

use anyhow::{ensure, Result};

use super::frontier::{self, Matched};
use super::schema::EvalDoc;
use super::stats::p_value;

/// One candidate's line: its matched point, or why it has none.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// The policy.
    pub name: String,
    /// Its successes, episodes and mean queries.
    pub successes: usize,
    /// Episodes.
    pub episodes: usize,
    /// Mean queries.
    pub queries: f64,
    /// Its matched point, when one exists.
    pub matched: Option<Matched>,
}

impl Candidate {
    /// The line `choose` prints.
    pub fn line(&self) -> String {
        let head = format!("{}: {}/{} at {:.1} q", self.name, self.successes, self.episodes, self.queries);
        match &self.matched {
            Some(m) => format!(
                "{head} vs {} {} at {:.0}: {}, p = {}",
                m.rule,
                m.rule_successes,
                m.rule_queries,
                m.paired(),
                p_value(m.p)
            ),
            None => format!("{head}, no rule at or above its queries"),
        }
    }
}

/// The rows of `files` as one document: a name found in several files is
/// read from the first.
///
/// # Errors
/// A file that does not load, or files of different tasks.
pub fn pooled(files: &[PathBuf]) -> Result<EvalDoc> {
    ensure!(!files.is_empty(), "choose needs at least one eval file");
    let first = EvalDoc::load(&files[0])?;
    let mut doc = EvalDoc::new(&first.task, first.seed_start);
    for path in files {
        let d = EvalDoc::load(path)?;
        ensure!(d.task == first.task, "{} holds task {}, not {}", path.display(), d.task, first.task);
        doc.seed_start = doc.seed_start.min(d.seed_start);
        doc.mixed_numerics |= d.mixed_numerics;
        for (name, p) in d.policies {
            doc.policies.entry(name).or_insert(p);
        }
    }
    Ok(doc)
}

/// Every candidate of `doc` with its matched point, by name, and the chosen one.
pub fn choose(doc: &EvalDoc) -> (Vec<Candidate>, Option<String>) {
    let mut candidates = Vec::new();
    let mut best: Option<((i64, f64), String)> = None;
    for (name, p) in &doc.policies {
        if !(name.starts_with("stale_cut_") || name.starts_with("adaptive")) {
            continue;
        }
        let matched = frontier::matched(doc, name).ok();
        let queries = p.mean_act_queries.unwrap_or(f64::NAN);
        if let Some(m) = &matched {
            let key = (m.won as i64 - m.lost as i64, -queries);
            let better = best.as_ref().is_none_or(|(k, _)| key.0 > k.0 || (key.0 == k.0 && key.1 > k.1));
            if better {
                best = Some((key, name.clone()));
            }
        }
        candidates.push(Candidate {
            name: name.clone(),
            successes: p.successes,
            episodes: p.episodes,
            queries,
            matched,
        });
    }
    (candidates, best.map(|(_, name)| name))
}
