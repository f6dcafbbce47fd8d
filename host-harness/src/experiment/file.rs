//! The experiment file.
//!
//! ```toml
//! description = "what the result is"
//! role = "test"                 # test (100000+), validation (200000+) or replication (400000+)
//! seed_start = 100000
//!
//! [numerics]                    # what every run is pinned to
//! mode = "portable"
//! threads = 1
//! act_kernels = "onednn"
//!
//! [[run]]
//! task = "sim_transfer_cube_human"
//! out = "results/sim_transfer_cube_human/eval.json"
//! episodes = 200
//! policies = ["fixed_k100", "adaptive_f32=weights/selector/sim_transfer_cube_human.f32.ksel"]
//! # optional: executor = "mcu", act = "DIR", ensemble_m = 0.01,
//! #           shards = 2, shard_out = "results/te/sim_transfer_cube_human.json",
//! #           unshipped = ["adaptive_te_budget10"]   (rows whose image was never shipped)
//! ```
//!
//! Paths are relative to the folder `host-harness` runs in (the repository
//! root). A run with `shards = N` evaluates N shard files beside
//! `shard_out`, then merges them into `out`.

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde::Deserialize;

use crate::sim::task::TaskId;

/// What the seeds of an experiment are for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SeedRole {
    /// Seeds 100000 to 199999: run once per shipped artefact.
    Test,
    /// Seeds 200000 to 299999: every choice is made on these.
    Validation,
    /// Seeds 400000 and up: a re-check on seeds nothing else used.
    Replication,
}

impl SeedRole {
    /// The role's name, as the file and the stamps spell it.
    pub fn name(self) -> &'static str {
        match self {
            SeedRole::Test => "test",
            SeedRole::Validation => "validation",
            SeedRole::Replication => "replication",
        }
    }

    /// The seeds the role may use.
    pub fn seeds(self) -> std::ops::Range<u64> {
        match self {
            SeedRole::Test => 100_000..200_000,
            SeedRole::Validation => 200_000..300_000,
            SeedRole::Replication => 400_000..u64::MAX,
        }
    }
}

/// The numerics every run of an experiment is pinned to.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinnedNumerics {
    /// `portable` or `native`.
    pub mode: String,
    /// libtorch's intra-op threads.
    pub threads: i32,
    /// `aten`, `onednn` or `openvino`.
    pub act_kernels: String,
}

impl PinnedNumerics {
    /// The global options that select these numerics.
    pub fn flags(&self) -> String {
        format!("--numerics {} --threads {} --act-kernels {}", self.mode, self.threads, self.act_kernels)
    }

    /// The pinned ACT kernels.
    ///
    /// # Errors
    /// A name that is not aten, onednn or openvino.
    pub fn kernels(&self) -> Result<crate::act::kernels::ActKernels> {
        <crate::act::kernels::ActKernels as clap::ValueEnum>::from_str(&self.act_kernels, false)
            .map_err(|_| anyhow::anyhow!("numerics.act_kernels {:?} is not aten, onednn or openvino", self.act_kernels))
    }
}

/// One evaluation of an experiment.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Run {
    /// The task.
    pub task: String,
    /// The eval file the run writes (or merges its shards into).
    pub out: PathBuf,
    /// Episodes per policy (seeds `seed_start ..`).
    pub episodes: usize,
    /// `--policies` entries, `NAME` or `NAME=FILE`.
    pub policies: Vec<String>,
    /// `host` (default) or `mcu`.
    #[serde(default)]
    pub executor: Option<String>,
    /// The ACT checkpoint folder (default: the shipped one).
    #[serde(default)]
    pub act: Option<PathBuf>,
    /// `--ensemble-m` (default ACT's, 0.01).
    #[serde(default)]
    pub ensemble_m: Option<f64>,
    /// Control steps from a query to its chunk's arrival (`--latency-steps`;
    /// default 0, the world that stops).
    #[serde(default)]
    pub latency_steps: Option<usize>,
    /// Shards the run is split into (default 1: none).
    #[serde(default)]
    pub shards: Option<usize>,
    /// The shard files' `--out` (they are written beside it); needed with `shards`.
    #[serde(default)]
    pub shard_out: Option<PathBuf>,
    /// Rows the eval file holds from this run whose inputs were never
    /// shipped (a losing candidate's selector image): kept, accounted for
    /// by `status`, and not re-run.
    #[serde(default)]
    pub unshipped: Vec<String>,
}

impl Run {
    /// The number of shards (1 when not sharded).
    pub fn shard_count(&self) -> usize {
        self.shards.unwrap_or(1)
    }
}

/// A whole experiment file, checked.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// What the result is, in one line.
    pub description: String,
    /// What the seeds are for.
    pub role: SeedRole,
    /// The first seed of every run.
    pub seed_start: u64,
    /// The numerics every run is pinned to.
    pub numerics: PinnedNumerics,
    /// The evaluations.
    pub run: Vec<Run>,
    /// Where the file was read from (set by [`Experiment::load`]).
    #[serde(skip)]
    pub path: PathBuf,
    /// SHA-256 of its bytes (set by [`Experiment::load`]).
    #[serde(skip)]
    pub sha256: String,
}

impl Experiment {
    /// Reads and checks the experiment file `path`.
    ///
    /// # Errors
    /// A missing or malformed file, or one whose runs break a rule (see
    /// [`Experiment::check`]), naming the file and the run.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read the experiment file {}", path.display()))?;
        let text = String::from_utf8(bytes.clone()).with_context(|| format!("{} is not UTF-8", path.display()))?;
        let value = crate::presets::toml_to_json(&text, &path.display().to_string())?;
        let mut experiment: Experiment = serde_path_to_error::deserialize(value)
            .map_err(|e| anyhow::anyhow!("{}: {} (at {})", path.display(), e.inner(), e.path()))?;
        experiment.path = path.to_path_buf();
        experiment.sha256 = crate::weights::sha256_of(&bytes);
        experiment.check().with_context(|| format!("{} is not a valid experiment", path.display()))?;
        Ok(experiment)
    }

    /// Checks the seeds against the role, and each run's fields.
    ///
    /// # Errors
    /// Names the rule and the run that breaks it.
    pub fn check(&self) -> Result<()> {
        ensure!(!self.run.is_empty(), "it has no [[run]]");
        ensure!(
            <crate::numerics::Mode as clap::ValueEnum>::from_str(&self.numerics.mode, false).is_ok(),
            "numerics.mode {:?} is not portable or native",
            self.numerics.mode
        );
        ensure!(self.numerics.threads >= 1, "numerics.threads must be at least 1");
        self.numerics.kernels()?;
        let allowed = self.role.seeds();
        for (i, run) in self.run.iter().enumerate() {
            let at = || format!("run {} ({}, {})", i + 1, run.task, run.out.display());
            run.task.parse::<TaskId>().with_context(at)?;
            ensure!(run.episodes >= 1, "{}: episodes must be at least 1", at());
            let last = self.seed_start.checked_add(run.episodes as u64 - 1).context("the seeds overflow")?;
            ensure!(
                allowed.contains(&self.seed_start) && allowed.contains(&last),
                "{}: seeds {}..={last} are not {} seeds ({}..{})",
                at(),
                self.seed_start,
                self.role.name(),
                allowed.start,
                allowed.end
            );
            ensure!(
                !run.policies.is_empty() || !run.unshipped.is_empty(),
                "{}: policies is empty (a run of only unshipped rows lists them in unshipped)",
                at()
            );
            match run.executor.as_deref() {
                None | Some("host") | Some("mcu") => {}
                Some(other) => bail!("{}: executor {other:?} is not host or mcu", at()),
            }
            match (run.shards, &run.shard_out) {
                (None, None) => {}
                (Some(n), Some(_)) if n >= 2 => {}
                (Some(n), Some(_)) => bail!("{}: shards = {n}; a sharded run has at least 2", at()),
                _ => bail!("{}: shards and shard_out go together", at()),
            }
        }
        Ok(())
    }
}
