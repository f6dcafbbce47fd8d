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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::frontier::tests::episode;
    use crate::eval::schema::PolicyIdentity;

    /// Rows of (name, queries per episode, the seeds among 0..20 it solves).
    fn doc(rows: &[(&str, usize, &[u64])]) -> EvalDoc {
        let mut doc = EvalDoc::new("sim_insertion_scripted", 0);
        for &(name, queries, solved) in rows {
            let eps = (0..20).map(|s| episode(s, solved.contains(&s), queries)).collect();
            doc.set_policy(name, eps, PolicyIdentity::default(), None);
        }
        doc
    }

    #[test]
    fn the_largest_margin_over_the_matched_rule_wins_and_ties_go_to_fewer_queries() {
        let d = doc(&[
            ("fixed_k100_te", 4, &[0, 1]),
            ("fixed_k50_te", 8, &[0, 1, 2, 3]),
            // +2 over fixed_k50_te at 6 queries, and +2 at 5: the cheaper one wins.
            ("stale_cut_0.2_k70_te", 6, &[0, 1, 2, 3, 4, 5]),
            ("adaptive_te", 5, &[0, 1, 2, 3, 6, 7]),
            // +1 only; fixed rules and cuts are never candidates.
            ("adaptive_f32", 7, &[0, 1, 2, 3, 8]),
            ("speed_cut_0.1_te", 5, &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9]),
        ]);
        let (candidates, chosen) = choose(&d);
        assert_eq!(chosen.as_deref(), Some("adaptive_te"));
        let names: Vec<&str> = candidates.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["adaptive_f32", "adaptive_te", "stale_cut_0.2_k70_te"]);
        let line = candidates[1].line();
        assert!(line.starts_with("adaptive_te: 6/20 at 5.0 q vs fixed_k50_te 4 at 8: +2/"), "{line}");
    }

    #[test]
    fn a_row_above_every_rules_queries_has_no_match_and_is_not_chosen() {
        let d = doc(&[("fixed_k100_te", 4, &[0]), ("adaptive_te", 9, &[0, 1, 2])]);
        let (candidates, chosen) = choose(&d);
        assert_eq!(chosen, None);
        assert!(candidates[0].line().ends_with("no rule at or above its queries"), "{}", candidates[0].line());
    }
}
