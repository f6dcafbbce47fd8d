//! Running an experiment through `eval` (and `merge` for sharded runs),
//! and saying what is done.

use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};

use super::file::{Experiment, Run};
use crate::act::kernels::ActKernels;
use crate::eval::inputs::{PolicySpec, SeedRange};
use crate::eval::run::{EvalPlan, EvalRequest, Shard};
use crate::eval::schema::{EvalDoc, ExperimentStamp};
use crate::policy::SelectorSite;
use crate::sim::task::TaskId;

/// Refuses to run under other numerics than the experiment pins: the
/// process's mode and threads, and the `kernels` it was asked for.
///
/// # Errors
/// Says which global options give the pinned numerics.
fn check_numerics(exp: &Experiment, kernels: ActKernels) -> Result<()> {
    let pinned = &exp.numerics;
    let mode = crate::numerics::current_mode().to_string();
    let threads = tch::get_num_threads();
    let kernels = kernels.name();
    ensure!(
        (mode.as_str(), threads, kernels) == (pinned.mode.as_str(), pinned.threads, pinned.act_kernels.as_str()),
        "{} pins `{}`, and this process runs --numerics {mode} --threads {threads} --act-kernels {kernels}; run \
         `host-harness {} experiment run {}`",
        exp.path.display(),
        pinned.flags(),
        pinned.flags(),
        exp.path.display()
    );
    Ok(())
}

/// The commit this process runs at: `git rev-parse HEAD`, `+dirty` with
/// uncommitted changes to tracked files, `unknown` outside a checkout.
fn commit() -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match git(&["rev-parse", "HEAD"]) {
        Some(head) if git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| s.is_empty()) => head,
        Some(head) => format!("{head}+dirty"),
        None => "unknown".to_string(),
    }
}

/// The stamp of this process's run of `exp`.
fn stamp(exp: &Experiment) -> ExperimentStamp {
    ExperimentStamp { command: std::env::args().collect::<Vec<_>>().join(" "), commit: commit(), ..stamp_identity(exp) }
}

/// The part of `exp`'s stamp that names the file (what
/// [`ExperimentStamp::same_file`] compares); no command or commit.
fn stamp_identity(exp: &Experiment) -> ExperimentStamp {
    ExperimentStamp {
        file: exp.path.display().to_string(),
        sha256: exp.sha256.clone(),
        role: exp.role.name().to_string(),
        command: String::new(),
        commit: String::new(),
    }
}

/// The site a run's selectors run on.
fn site(run: &Run) -> SelectorSite {
    if run.executor.as_deref() == Some("mcu") {
        SelectorSite::Mcu
    } else {
        SelectorSite::Host
    }
}

/// The run's `--policies`, parsed for its site (none for a run of only
/// unshipped rows).
fn specs(run: &Run) -> Result<Vec<PolicySpec>> {
    if run.policies.is_empty() {
        return Ok(Vec::new());
    }
    PolicySpec::parse_list(&run.policies.join(","), site(run))
}

/// The evaluation of `run` into `out` (a shard of it with `shard`), resuming
/// what the file holds: what `eval` would be asked on the command line.
fn eval_request(exp: &Experiment, run: &Run, out: &Path, shard: Option<Shard>) -> Result<EvalRequest> {
    let task: TaskId = run.task.parse()?;
    let file = shard.map_or(out.to_path_buf(), |s| s.file(out));
    Ok(EvalRequest {
        task,
        act: crate::weights::act_dir_or_default(run.act.as_deref(), task)?,
        allow_task_mismatch: false,
        allow_selector_mismatch: false,
        policies: specs(run)?,
        seeds: SeedRange::new(exp.seed_start, run.episodes, false)?,
        ensemble_m: run.ensemble_m.unwrap_or(crate::policy::ACT_M),
        out: out.to_path_buf(),
        resume: file.exists(),
        replace: false,
        shard,
        allow_mixed_numerics: false,
        allow_mixed_acts: false,
        latency_steps: run.latency_steps.unwrap_or(0),
        latency_auto: None,
        progress: true,
        experiment: None,
        kernels: exp.numerics.kernels()?,
    })
}

/// Runs one evaluation of the experiment, stamped.
fn evaluate(
    exp: &Experiment,
    run: &Run,
    out: &Path,
    shard: Option<Shard>,
    stamp: &ExperimentStamp,
    progress: bool,
) -> Result<()> {
    let mut request = eval_request(exp, run, out, shard)?;
    request.progress = progress;
    request.experiment = Some(stamp.clone());
    EvalPlan::prepare(request)?.run()?;
    Ok(())
}

/// Runs `exp`: every run (only `task`'s, if given), each resuming what its
/// file holds. Sharded runs evaluate every shard, then merge them into
/// their `out`; with `shard` = I only shard I of each sharded run runs (for
/// N processes side by side) and nothing merges. `kernels` is what the
/// command line asked for, which must be the pinned ones.
///
/// # Errors
/// Other numerics than the experiment pins, or the first failing eval or merge.
pub fn run(
    exp: &Experiment,
    task: Option<TaskId>,
    shard: Option<usize>,
    progress: bool,
    kernels: ActKernels,
) -> Result<()> {
    check_numerics(exp, kernels)?;
    // One stamp for the whole run: the tree is clean or dirty as it was
    // when the command started, not after its first write.
    let stamp = stamp(exp);
    for run in exp.run.iter().filter(|r| task.is_none_or(|t| r.task == t.to_string())) {
        if run.policies.is_empty() {
            continue; // only rows whose inputs were never shipped
        }
        println!("experiment {}: {} -> {}", exp.path.display(), run.task, run.out.display());
        let (Some(count), Some(shard_out)) = (run.shards, &run.shard_out) else {
            if shard.is_none() {
                evaluate(exp, run, &run.out, None, &stamp, progress)?;
            }
            continue;
        };
        let indices: Vec<usize> = match shard {
            Some(i) => {
                ensure!(i < count, "--shard {i}: {} ({}) has {count} shards", run.task, run.out.display());
                vec![i]
            }
            None => (0..count).collect(),
        };
        for index in indices {
            evaluate(exp, run, shard_out, Some(Shard { index, count }), &stamp, progress)?;
        }
        if shard.is_none() {
            if !status_of(exp, run)?.complete() {
                let files: Vec<PathBuf> = (0..count).map(|index| Shard { index, count }.file(shard_out)).collect();
                crate::eval::shard::merge_shards(&files, &run.out, Default::default())?;
                println!("merged {} shards into {}", count, run.out.display());
            }
            stamp_unstamped(run, &stamp)?;
        }
    }
    Ok(())
}

/// Stamps the policies of a merged run that carry no stamp of this
/// experiment file as it is (rows merged before experiments existed, or
/// before the file changed); writes nothing when every one has one.
fn stamp_unstamped(run: &Run, stamp: &ExperimentStamp) -> Result<()> {
    let out = guarded_io::Output::file(&run.out).continues().open()?;
    let mut doc = EvalDoc::load(out.path())?;
    let mut changed = false;
    for spec in specs(run)? {
        changed |= doc.stamp(spec.name(), stamp);
    }
    if changed {
        doc.save(&out)?;
    }
    Ok(())
}

/// The policies an experiment's eval files hold that none of its runs
/// names: (file, policy). A live file should have none.
///
/// # Errors
/// A malformed eval file or policy list.
pub fn uncovered(exp: &Experiment) -> Result<Vec<(PathBuf, String)>> {
    let mut named: std::collections::BTreeMap<PathBuf, std::collections::BTreeSet<String>> = Default::default();
    for run in &exp.run {
        let names = named.entry(run.out.clone()).or_default();
        names.extend(specs(run)?.iter().map(|s| s.name().to_string()));
    }
    let mut extra = Vec::new();
    for (out, names) in &named {
        if out.exists() {
            let doc = EvalDoc::load(out)?;
            let unshipped: std::collections::BTreeSet<&String> =
                exp.run.iter().filter(|r| &r.out == out).flat_map(|r| &r.unshipped).collect();
            extra.extend(
                doc.policies
                    .keys()
                    .filter(|n| !names.contains(*n) && !unshipped.contains(n))
                    .map(|n| (out.clone(), n.clone())),
            );
        }
    }
    Ok(extra)
}

/// What one run has recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RunStatus {
    /// The task.
    pub task: String,
    /// The run's eval file.
    pub out: PathBuf,
    /// Per policy (its name in the file): episodes recorded in the run's
    /// seeds, episodes wanted, and whether this experiment file (as it is
    /// now) stamped them.
    pub policies: Vec<(String, usize, usize, bool)>,
}

impl RunStatus {
    /// Every policy has every episode.
    pub fn complete(&self) -> bool {
        self.policies.iter().all(|(_, have, want, _)| have == want)
    }
}

/// What `run` of `exp` has recorded in its `out`.
fn status_of(exp: &Experiment, run: &Run) -> Result<RunStatus> {
    let specs = specs(run)?;
    let doc = if run.out.exists() { Some(EvalDoc::load(&run.out)?) } else { None };
    let seeds = exp.seed_start..exp.seed_start + run.episodes as u64;
    let this = stamp_identity(exp);
    let policies = specs
        .iter()
        .map(|spec| {
            let recorded = doc.as_ref().and_then(|d| d.policies.get(spec.name()));
            let have = recorded.map_or(0, |p| p.per_episode.iter().filter(|e| seeds.contains(&e.seed)).count());
            let stamped = recorded.and_then(|p| p.experiment.as_ref()).is_some_and(|s| s.same_file(&this));
            (spec.name().to_string(), have, run.episodes, stamped)
        })
        .collect();
    Ok(RunStatus { task: run.task.clone(), out: run.out.clone(), policies })
}

/// What every run of `exp` has recorded.
///
/// # Errors
/// A malformed eval file, or a policy list that does not parse.
pub fn status(exp: &Experiment) -> Result<Vec<RunStatus>> {
    exp.run
        .iter()
        .map(|run| status_of(exp, run).with_context(|| format!("{} ({})", run.task, run.out.display())))
        .collect()
}
