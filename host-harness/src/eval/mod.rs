//! The paired-seed evaluation harness: ACT with a policy (see
//! [`crate::policy`]), episode after episode from seeds `S + i`, summarised
//! with Wilson intervals into `results/<task>/eval.json`.
//!
//! * [`stats`]: Wilson 95% intervals and the exact McNemar test.
//! * [`schema`]: the typed eval file ([`schema::EvalDoc`]).
//! * [`inputs`]: the seeds, the policy list and the selector files, checked.
//! * [`choice`]: the choice rule over validation files.
//! * [`frontier`]: the fixed-schedule frontier and each adaptive row's
//!   matched frontier point.
//! * [`headline`]: the README's results block.
//! * [`hull`]: the frontier's upper concave hull at a policy's queries,
//!   the bar a "beats the frontier" claim is made against.
//! * [`rules`]: the fixed-schedule frontier's points.
//! * [`summary`]: a policy's summary of its episodes, and the McNemar
//!   tests against vanilla ACT.
//! * [`run`]: an evaluation checked before it runs.
//! * [`shard`]: shard files of one evaluation, and their merge.
//! * [`table`]: the Markdown table of every task and policy.
//! * [`latency_grid`]: each task's policies at every latency d.
//! * [`plots`]: the comparison figures (PNG) from the eval files.

pub mod choice;
pub mod frontier;
pub mod headline;
pub mod hull;
pub mod inputs;
pub mod latency_grid;
pub mod plots;
pub mod rules;
pub mod run;
pub mod schema;
pub mod shard;
pub mod stats;
pub mod summary;
pub mod table;

/// First evaluation seed by default. Demonstrations are recorded from seed 0
/// upwards (50 per task, a few hundred attempts at most), so evaluation seeds
/// from here on are disjoint from them.
pub const DEFAULT_EVAL_SEED_START: u64 = 100_000;
