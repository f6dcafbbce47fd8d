//! The frontier's upper concave hull at a policy's own mean queries: the
//! best per-episode random mixture of two `fixed_k<N>_te` rules whose mean
//! queries equal the policy's. Any user can run it (flip a biased coin
//! each episode), so it is the fair bar for "beats the frontier": the
//! frontier is jagged (`fixed_k70_te` dips on both insertion tasks), and
//! the matched point alone can sit in a dip.
//!
//! The comparison is paired by seed: on seed s the policy scores `y_s`
//! (1 or 0) and the mixture `w a_s + (1 - w) b_s`, where a and b are the
//! bracketing hull rules and w the weight that gives the policy's queries.
//! The mean difference comes with a seed-bootstrap 95% interval, in which
//! each resample rebuilds the hull (the hull is chosen from the data too).

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selector_core::Execution;

use super::rules::{rules, NoMatch};
use super::schema::{numerics_differences, EvalDoc, PolicySummary};

/// Bootstrap resamples of the interval.
pub const RESAMPLES: usize = 2000;

/// The bootstrap's fixed seed: the interval is a function of the file.
const BOOTSTRAP_SEED: u64 = 0x6b73_656c_6875_6c6c;

/// Where the hull meets a policy's queries.
#[derive(Debug, Clone, PartialEq)]
pub struct HullPoint {
    /// The hull rule at or below the policy's queries.
    pub lower: String,
    /// The hull rule at or above them (the same rule when one sits exactly there).
    pub upper: String,
    /// The share of episodes that run `lower`.
    pub lower_weight: f64,
    /// The mixture's success rate.
    pub success_rate: f64,
}

/// A policy against the hull at its queries, on its seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct HullComparison {
    /// The mixture.
    pub hull: HullPoint,
    /// Seeds compared.
    pub episodes: usize,
    /// The policy's success rate on them.
    pub policy_rate: f64,
    /// The policy's rate minus the hull's.
    pub difference: f64,
    /// Seed-bootstrap 95% interval of the difference.
    pub ci95: [f64; 2],
}

/// One candidate rule's outcomes and queries on the policy's seeds.
struct Column<'a> {
    name: &'a str,
    success: Vec<bool>,
    queries: Vec<f64>,
}

/// The rules' points (mean queries, success rate) over the seed indices
/// `rows`, and the hull's vertices among them (indices into `columns`).
fn hull_vertices(columns: &[Column<'_>], rows: &[usize]) -> Vec<(f64, f64, usize)> {
    let n = rows.len().max(1) as f64;
    let mut points: Vec<(f64, f64, usize)> = columns
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let q = rows.iter().map(|&r| c.queries[r]).sum::<f64>() / n;
            let s = rows.iter().filter(|&&r| c.success[r]).count() as f64 / n;
            (q, s, i)
        })
        .collect();
    // By queries; at equal queries the better rule first, so the other is dropped.
    points.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.total_cmp(&a.1)));
    points.dedup_by(|later, kept| later.0 == kept.0);
    // The upper hull, left to right: drop a vertex on or below the chord
    // from its left neighbour to the new point.
    let mut hull: Vec<(f64, f64, usize)> = Vec::new();
    for p in points {
        while hull.len() >= 2 {
            let (a, b) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            let cross = (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
            if cross >= 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(p);
    }
    hull
}

/// The hull's bracketing vertices at queries `q` and the weight of the
/// lower one; `None` when `q` is outside the rules' range.
fn bracket(hull: &[(f64, f64, usize)], q: f64) -> Option<(usize, usize, f64, f64)> {
    let (first, last) = (hull.first()?, hull.last()?);
    if q < first.0 || q > last.0 {
        return None;
    }
    if let Some(v) = hull.iter().find(|v| v.0 == q) {
        return Some((v.2, v.2, 1.0, v.1));
    }
    let j = hull.iter().position(|v| v.0 > q)?;
    let (a, b) = (hull[j - 1], hull[j]);
    let w = (b.0 - q) / (b.0 - a.0);
    Some((a.2, b.2, w, w * a.1 + (1.0 - w) * b.1))
}

/// Policy `name` of `doc` against the hull of the `fixed_k<N>_te` rules
/// that ran every seed it ran, under numerics that pair with its own.
///
/// # Errors
/// [`NoMatch`] when the policy has no episodes or its queries lie outside
/// the rules' range.
pub fn compare(doc: &EvalDoc, name: &str) -> Result<HullComparison, NoMatch> {
    let policy = &doc.policies[name];
    let queries = policy.mean_act_queries.ok_or(NoMatch::NoQueries)?;
    let seeds: Vec<u64> = policy.per_episode.iter().map(|e| e.seed).collect();
    let pairs = |rule: &PolicySummary| {
        doc.mixed_numerics || numerics_differences(rule.numerics.as_ref(), policy.numerics.as_ref()).is_empty()
    };
    let columns: Vec<Column<'_>> = rules(doc, Execution::Ensembled)
        .into_iter()
        .filter_map(|r| {
            let (name, summary) = doc.policies.get_key_value(&r.name)?;
            let by_seed: BTreeMap<u64, (bool, f64)> =
                summary.per_episode.iter().map(|e| (e.seed, (e.success, e.queries as f64))).collect();
            let rows: Option<Vec<(bool, f64)>> = seeds.iter().map(|s| by_seed.get(s).copied()).collect();
            let rows = rows.filter(|_| pairs(summary))?;
            Some(Column {
                name,
                success: rows.iter().map(|r| r.0).collect(),
                queries: rows.iter().map(|r| r.1).collect(),
            })
        })
        .collect();
    let own_success: Vec<bool> = policy.per_episode.iter().map(|e| e.success).collect();
    let own_queries: Vec<f64> = policy.per_episode.iter().map(|e| e.queries as f64).collect();
    let difference_on = |rows: &[usize]| -> Option<(f64, f64, (usize, usize, f64, f64))> {
        let n = rows.len() as f64;
        let q = rows.iter().map(|&r| own_queries[r]).sum::<f64>() / n;
        let rate = rows.iter().filter(|&&r| own_success[r]).count() as f64 / n;
        let at = bracket(&hull_vertices(&columns, rows), q)?;
        Some((rate - at.3, rate, at))
    };
    let all: Vec<usize> = (0..seeds.len()).collect();
    let (difference, policy_rate, (lower, upper, lower_weight, success_rate)) =
        difference_on(&all).ok_or(NoMatch::NoRuleAtBudget { queries })?;
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let mut resampled: Vec<f64> = (0..RESAMPLES)
        .filter_map(|_| {
            let rows: Vec<usize> = (0..all.len()).map(|_| rng.gen_range(0..all.len())).collect();
            difference_on(&rows).map(|d| d.0)
        })
        .collect();
    resampled.sort_by(f64::total_cmp);
    let quantile = |p: f64| resampled.get(((resampled.len() as f64 - 1.0) * p).round() as usize).copied();
    let ci95 = [quantile(0.025).unwrap_or(f64::NAN), quantile(0.975).unwrap_or(f64::NAN)];
    let hull = HullPoint {
        lower: columns[lower].name.to_string(),
        upper: columns[upper].name.to_string(),
        lower_weight,
        success_rate,
    };
    Ok(HullComparison { hull, episodes: all.len(), policy_rate, difference, ci95 })
}

impl HullComparison {
    /// The hull's mixture in words: `fixed_k50_te 35% + fixed_k70_te 65%`,
    /// or one rule.
    pub fn mixture(&self) -> String {
        if self.hull.lower == self.hull.upper || self.hull.lower_weight >= 1.0 {
            return self.hull.lower.clone();
        }
        let w = 100.0 * self.hull.lower_weight;
        format!("{} {w:.0}% + {} {:.0}%", self.hull.lower, self.hull.upper, 100.0 - w)
    }

    /// The difference and its interval in percentage points: `+7.5 [+1.0, +14.0]`.
    pub fn difference_pp(&self) -> String {
        let pp = |x: f64| format!("{:+.1}", 100.0 * x);
        format!("{} [{}, {}]", pp(self.difference), pp(self.ci95[0]), pp(self.ci95[1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::frontier::tests::episode;
    use crate::eval::schema::PolicyIdentity;

    /// Rows of (name, queries per episode, successes out of 100).
    fn doc(rows: &[(&str, usize, usize)]) -> EvalDoc {
        let mut doc = EvalDoc::new("sim_insertion_scripted", 0);
        for &(name, queries, successes) in rows {
            let eps = (0..100).map(|s| episode(s, (s as usize) < successes, queries)).collect();
            doc.set_policy(name, eps, PolicyIdentity::default(), None);
        }
        doc
    }

    #[test]
    fn a_dip_is_bridged_and_the_policy_is_judged_against_the_chord() {
        // fixed_k70_te (6 queries) dips below the chord from k100 (4) to k50 (8).
        let d =
            doc(&[("fixed_k100_te", 4, 40), ("fixed_k70_te", 6, 30), ("fixed_k50_te", 8, 60), ("adaptive_te", 6, 55)]);
        let c = compare(&d, "adaptive_te").unwrap();
        assert_eq!((c.hull.lower.as_str(), c.hull.upper.as_str()), ("fixed_k100_te", "fixed_k50_te"));
        assert!((c.hull.lower_weight - 0.5).abs() < 1e-12);
        assert!((c.hull.success_rate - 0.5).abs() < 1e-12, "half of 40 % and half of 60 %");
        assert!((c.difference - 0.05).abs() < 1e-12);
        assert!(c.ci95[0] <= c.difference && c.difference <= c.ci95[1], "{:?}", c.ci95);
        assert_eq!(c.mixture(), "fixed_k100_te 50% + fixed_k50_te 50%");
        assert_eq!(c.difference_pp().split(' ').next(), Some("+5.0"));
    }

    #[test]
    fn a_rule_on_the_hull_at_the_policys_queries_is_the_bar_alone() {
        let d = doc(&[("fixed_k100_te", 4, 40), ("fixed_k50_te", 8, 60), ("adaptive_te", 8, 60)]);
        let c = compare(&d, "adaptive_te").unwrap();
        assert_eq!(c.mixture(), "fixed_k50_te");
        assert_eq!(c.difference, 0.0);
    }

    #[test]
    fn queries_outside_the_rules_have_no_hull_point() {
        let d = doc(&[("fixed_k100_te", 4, 40), ("fixed_k50_te", 8, 60), ("adaptive_te", 20, 90)]);
        assert_eq!(compare(&d, "adaptive_te"), Err(NoMatch::NoRuleAtBudget { queries: 20.0 }));
        let d = doc(&[("fixed_k50_te", 8, 60), ("fixed_k30_te", 14, 60), ("adaptive_te", 4, 90)]);
        assert!(compare(&d, "adaptive_te").is_err());
    }
}
