//! The fixed-schedule frontier's points: the file's `fixed_k<N>` or
//! `fixed_k<N>_te` rules of one execution mode, by increasing queries, and
//! why a policy has no point of comparison among them. [`super::frontier`]
//! (the matched point) and [`super::hull`] (the hull) read them.

use selector_core::Execution;

use super::schema::EvalDoc;
use crate::policy::Policy;

/// One fixed-schedule rule of the file.
#[derive(Debug, Clone, PartialEq)]
pub struct RulePoint {
    /// Its policy name, `fixed_k<N>` or `fixed_k<N>_te`.
    pub name: String,
    /// N: steps between queries.
    pub k: usize,
    /// Mean ACT queries per episode.
    pub queries: f64,
    /// Success rate.
    pub success_rate: f64,
    /// Wilson 95% interval of the success rate.
    pub wilson95: [f64; 2],
}

/// The file's fixed rules of one execution mode, by increasing queries.
pub fn rules(doc: &EvalDoc, execution: Execution) -> Vec<RulePoint> {
    let mut points: Vec<RulePoint> = doc
        .policies
        .iter()
        .filter_map(|(name, p)| match Policy::parse(name).ok()?.traits() {
            t if t.execution == execution && t.fixed_k.is_some() => Some(RulePoint {
                name: name.clone(),
                k: t.fixed_k?,
                queries: p.mean_act_queries?,
                success_rate: p.success_rate,
                wilson95: p.wilson95,
            }),
            _ => None,
        })
        .collect();
    points.sort_by(|a, b| a.queries.total_cmp(&b.queries).then(b.k.cmp(&a.k)));
    points
}

/// Why a policy has no matched point.
#[derive(Debug, Clone, PartialEq)]
pub enum NoMatch {
    /// The policy has no queries recorded (no episodes).
    NoQueries,
    /// No `fixed_k<N>_te` rule with paired numerics and the policy's seeds
    /// uses at least the policy's queries.
    NoRuleAtBudget {
        /// The policy's queries per episode.
        queries: f64,
    },
}
