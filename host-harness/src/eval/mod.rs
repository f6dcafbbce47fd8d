//! The paired-seed evaluation harness: ACT with a chunk-execution strategy
//! ([`Executor`]), episode after episode from seeds `S + i`, summarised with
//! Wilson intervals into `results/<task>/eval.json`.
//!
//! * [`stats`]: Wilson 95% intervals and the exact McNemar test.
//! * [`executor`]: one episode, and [`executor::Strategy`], the trait of
//!   every chunk-execution strategy.
//! * [`strategy`]: the strategies, one per file: chunked (fixed k, cut rules,
//!   the selector on the host, temporal ensembling) and on the MCU.
//! * [`schema`]: the typed eval file ([`schema::EvalDoc`]) and policy names.
//! * [`frontier`]: the fixed-schedule frontier and each adaptive row's
//!   matched frontier point.
//! * [`oracle`]: the rollout oracle (evaluation only, simulator snapshots).
//! * [`report`]: per-policy summaries and the McNemar tests.
//! * [`run`]: an evaluation checked before it runs.
//! * [`shard`]: shard files of one evaluation, and their merge.
//! * [`table`]: the Markdown table of every task and policy.
//! * [`plots`]: the comparison figures (PNG) from the eval files.

pub mod cuts;
pub mod executor;
pub mod frontier;
pub mod oracle;
pub mod plots;
pub mod report;
pub mod run;
pub mod schema;
pub mod shard;
pub mod stats;
pub mod strategy;
pub mod table;

/// First evaluation seed by default. Demonstrations are recorded from seed 0
/// upwards (50 per task, a few hundred attempts at most), so evaluation seeds
/// from here on are disjoint from them.
pub const DEFAULT_EVAL_SEED_START: u64 = 100_000;
