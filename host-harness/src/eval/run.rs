//! An evaluation, checked before it runs: [`EvalRequest`] says what to run,
//! [`EvalPlan::prepare`] loads and validates every input (ACT, task, each
//! policy's image or flash binary, the seeds, the output file and what it
//! already holds), and [`EvalPlan::run`] runs the episodes, saving as it goes.
//! A sharded run writes its own file ([`Shard`]); `merge` combines them.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use guarded_io::Output;

use anyhow::{ensure, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use super::inputs::{checked_file, TrainedFor};
pub use super::inputs::{PolicySpec, SeedRange, DEMO_SEEDS_END, MAX_EPISODES};
use super::schema::{numerics_differences, EvalDoc, ExperimentStamp, PolicyIdentity, PolicySummary, ShardInfo};
pub use super::shard::Shard;
use crate::act::policy::ActPolicy;
use crate::numerics::Fingerprint;
use crate::policy::name::Decay;
use crate::policy::{run_episode, Policy, PolicyFile, Setup, ACT_M};
use crate::sim::env::{AlohaEnv, EarlyTermination, EnvConfig};
use crate::sim::task::TaskId;
use crate::weights;

/// Episodes saved to the output file at least this often, so that a killed
/// run loses at most this many.
pub const SAVE_EVERY: usize = 10;

/// Timed queries behind `--latency-steps auto` (the median is taken).
pub const LATENCY_REPS: usize = 20;

/// What to evaluate (the command line, parsed).
#[derive(Debug, Clone)]
pub struct EvalRequest {
    /// Task id.
    pub task: TaskId,
    /// ACT checkpoint folder.
    pub act: PathBuf,
    /// Run an ACT trained for another task.
    pub allow_task_mismatch: bool,
    /// Run selector images trained for another task or ACT.
    pub allow_selector_mismatch: bool,
    /// The policies, in order.
    pub policies: Vec<PolicySpec>,
    /// The seeds.
    pub seeds: SeedRange,
    /// Temporal-ensembling weight decay m.
    pub ensemble_m: f64,
    /// The eval file (a shard writes beside it).
    pub out: PathBuf,
    /// Keep recorded episodes and run only the missing seeds.
    pub resume: bool,
    /// Allow replacing a policy's recorded episodes.
    pub replace: bool,
    /// This process's share of the seeds.
    pub shard: Option<Shard>,
    /// Let this run's policies share the file with policies recorded under
    /// other numerics (the file is then marked `mixed_numerics`).
    pub allow_mixed_numerics: bool,
    /// Let this run's policies share the file with policies of another ACT
    /// (the file is then marked `mixed_acts`).
    pub allow_mixed_acts: bool,
    /// Control steps from a query to its chunk's arrival.
    pub latency_steps: usize,
    /// Measure the latency instead, for the ACT and runtime in use over this link.
    pub latency_auto: Option<crate::act::latency::LinkKind>,
    /// Show progress bars.
    pub progress: bool,
    /// The experiment this evaluation is part of, recorded with each policy
    /// it runs (`host-harness experiment run`).
    pub experiment: Option<ExperimentStamp>,
    /// The kernels ACT's inference runs on (`--act-kernels`).
    pub kernels: crate::act::kernels::ActKernels,
}

/// A policy whose inputs have been checked.
struct PreparedPolicy {
    name: String,
    policy: Policy,
    /// Its checked image or flash binary (selectors).
    file: Option<PolicyFile>,
    hashes: PolicyIdentity,
    /// Seeds already recorded for it (with `--resume`).
    recorded: usize,
}

/// An evaluation whose inputs are all checked.
pub struct EvalPlan {
    request: EvalRequest,
    /// The file written (`out`, or the shard's file beside it), locked
    /// until the run ends, with the MCU policies' console logs reserved.
    out: Output,
    /// The numerics this process runs under, recorded with every policy.
    numerics: Fingerprint,
    act: ActPolicy,
    policies: Vec<PreparedPolicy>,
    /// How `--latency-steps auto` obtained the latency, recorded with each policy.
    latency_source: Option<String>,
    doc: EvalDoc,
}

impl EvalPlan {
    /// Loads and checks everything the evaluation needs; nothing runs yet.
    ///
    /// # Errors
    /// The first input that is wrong, naming the file and the policy.
    pub fn prepare(mut request: EvalRequest) -> Result<Self> {
        ensure!(request.ensemble_m.is_finite() && request.ensemble_m >= 0.0, "--ensemble-m must be finite and >= 0");
        ensure!(
            (request.ensemble_m as f32).is_finite(),
            "--ensemble-m {} is too large: ensembling weighs in f32, as the firmware does, so m must stay below \
             {:e}",
            request.ensemble_m,
            f32::MAX
        );
        ensure!(!request.policies.is_empty(), "--policies names no policy");
        ensure!(!(request.shard.is_some() && request.replace), "--replace applies to whole runs, not to a shard");
        let mut act = weights::load_act(&request.act, request.task, request.allow_task_mismatch)?;
        act.policy.set_kernels(request.kernels);
        let latency_source = match request.latency_auto {
            Some(link) => {
                let (d, how) = crate::act::latency::measured(&act.policy, link.link(), LATENCY_REPS)?;
                println!("latency: d = {d} control steps ({how})");
                request.latency_steps = d;
                Some(how)
            }
            None => None,
        };
        let file = match request.shard {
            Some(shard) => shard.file(&request.out),
            None => request.out.clone(),
        };
        // The file is continued (eval adds policies); a console log is replaced only when told.
        let mut out = Output::file(&file).continues().replace(request.replace).resume(request.resume);
        for spec in request.policies.iter().filter(|s| runs_on_mcu(&s.policy)) {
            out = out.side(&console_log_name(spec.name()));
        }
        let out = out.open()?;
        let file = out.path().to_path_buf();
        let mut doc = open_output(&request, &file)?;
        let numerics = act.policy.fingerprint();
        let trained_for =
            TrainedFor { task: request.task, act_sha256: &act.sha256, allow_mismatch: request.allow_selector_mismatch };
        let mut policies = Vec::new();
        for spec in &request.policies {
            let name = spec.name().to_string();
            let traits = spec.policy.traits();
            spec.policy.check(act.policy.config().chunk_size as usize).with_context(|| format!("policy {name}"))?;
            let ensemble_m = match traits.decay {
                Decay::None => None,
                Decay::Flag | Decay::FlagUnrecorded => Some(request.ensemble_m),
                // A selector image runs the firmware's m (ACT's), whatever the flag says.
                Decay::Act => Some(ACT_M),
            };
            let mut hashes = PolicyIdentity {
                act: Some(act.sha256.clone()),
                selector: None,
                ensemble_m,
                selector_mismatch: None,
                latency_steps: request.latency_steps,
            };
            let mut earlier_selector = None;
            let policy_file = match (traits.selector, &spec.file) {
                (Some(selector), Some(path)) => {
                    let (checked, sha, mismatch) =
                        checked_file(&name, selector, traits.execution, path, &act.policy, &trained_for)?;
                    earlier_selector = crate::weights::earlier_sha256(path, &sha)?;
                    hashes.selector = Some(sha);
                    hashes.selector_mismatch = mismatch;
                    Some(checked)
                }
                (Some(_), None) => anyhow::bail!("policy {name} needs a file"),
                (None, _) => None,
            };
            let recorded = match doc.policies.get(&name) {
                None => 0,
                Some(old) if request.resume => {
                    check_resumable(&file, &name, old, &hashes, earlier_selector.as_deref(), &numerics)?
                }
                Some(old) => {
                    ensure!(
                        request.replace,
                        "{} already holds {} episodes of policy {name}; pass --resume to keep them and run the \
                         missing seeds, --replace to discard them, or another --out",
                        file.display(),
                        old.episodes
                    );
                    0
                }
            };
            policies.push(PreparedPolicy { name, policy: spec.policy.clone(), file: policy_file, hashes, recorded });
        }
        let ours: BTreeSet<&str> = policies.iter().map(|p| p.name.as_str()).collect();
        check_file_pairs(&request, &file, &mut doc, &ours, &act.sha256, &numerics)?;
        Ok(Self { request, out, numerics, act: act.policy, policies, doc, latency_source })
    }

    /// The file the run writes.
    pub fn file(&self) -> &Path {
        self.out.path()
    }

    /// Runs every policy's missing episodes, saving the file every
    /// [`SAVE_EVERY`] episodes and after each policy; returns the document.
    ///
    /// # Errors
    /// A failed episode or write; what was saved before it stays.
    pub fn run(mut self) -> Result<EvalDoc> {
        let config = self.act.config();
        let task = self.request.task;
        let env_config = EnvConfig {
            episode_len: task.episode_len(),
            early_termination: EarlyTermination::Never,
            render: config.render_settings(),
        };
        let mut env = AlohaEnv::new(task.task, env_config)?;
        println!("numerics: {}", self.numerics.summary());
        let policies = std::mem::take(&mut self.policies);
        for policy in &policies {
            self.run_policy(&mut env, policy)?;
        }
        Ok(self.doc)
    }

    /// The seeds of `policy` this process still has to run.
    fn todo(&self, policy: &PreparedPolicy) -> Vec<u64> {
        let done: BTreeSet<u64> = match self.doc.policies.get(&policy.name) {
            Some(old) if self.request.resume => old.per_episode.iter().map(|e| e.seed).collect(),
            _ => BTreeSet::new(),
        };
        let (seeds, shard) = (self.request.seeds, self.request.shard);
        (0..seeds.episodes)
            .filter(|&i| shard.is_none_or(|s| s.owns(i)))
            .map(|i| seeds.seed(i))
            .filter(|s| !done.contains(s))
            .collect()
    }

    /// Runs `policy`'s missing episodes, saving as it goes. A policy with
    /// nothing left to run is left as it is (no firmware boots, no write),
    /// except that an experiment stamps it (once per version of its file).
    fn run_policy(&mut self, env: &mut AlohaEnv, policy: &PreparedPolicy) -> Result<()> {
        let todo = self.todo(policy);
        if self.request.resume {
            println!("{}: {} episodes recorded, {} to run", policy.name, policy.recorded, todo.len());
        }
        if todo.is_empty() && self.doc.policies.contains_key(&policy.name) {
            // Stamped once, and again only when the experiment file changed.
            if let Some(stamp) = &self.request.experiment {
                if self.doc.stamp(&policy.name, stamp) {
                    self.doc.save(&self.out)?;
                }
            }
            return Ok(());
        }
        let console_log = match runs_on_mcu(&policy.policy) {
            true => Some(self.out.side(&console_log_name(&policy.name))?),
            false => None,
        };
        let setup = Setup {
            chunk_len: self.act.config().chunk_size as usize,
            ensemble_m: self.request.ensemble_m as f32,
            file: policy.file.as_ref(),
            console_log: console_log.as_deref(),
            latency_steps: self.request.latency_steps,
        };
        let mut strategy = policy.policy.build(&setup).with_context(|| format!("policy {}", policy.name))?;
        let mut episodes = match self.doc.policies.get(&policy.name) {
            Some(old) if self.request.resume => old.per_episode.clone(),
            _ => Vec::new(),
        };
        let bar = self.progress_bar(&policy.name, todo.len());
        let mut successes = 0usize;
        for (i, &seed) in todo.iter().enumerate() {
            let record = run_episode(&self.act, env, seed, strategy.as_mut())
                .with_context(|| format!("policy {}, seed {seed}", policy.name))?;
            successes += usize::from(record.success);
            episodes.push(record);
            bar.set_message(format!("success {successes}/{}", i + 1));
            bar.inc(1);
            if bar.is_hidden() && self.request.progress && (i + 1) % 25 == 0 {
                eprintln!("eval {}: {}/{} episodes, success {successes}", policy.name, i + 1, todo.len());
            }
            if (i + 1) % SAVE_EVERY == 0 {
                self.record(policy, episodes.clone())?;
            }
        }
        bar.finish_and_clear();
        self.record(policy, episodes)?;
        let p = &self.doc.policies[&policy.name];
        println!(
            "{:>18}: {}/{} success ({:.1}%, Wilson 95% [{:.1}, {:.1}]), {} ACT queries/episode",
            policy.name,
            p.successes,
            p.episodes,
            100.0 * p.success_rate,
            100.0 * p.wilson95[0],
            100.0 * p.wilson95[1],
            p.mean_act_queries.map_or("-".to_string(), |q| format!("{q:.1}"))
        );
        Ok(())
    }

    /// Sets `policy`'s episodes, with its identity, this process's numerics
    /// and the experiment (if any), and saves the file.
    fn record(&mut self, policy: &PreparedPolicy, episodes: Vec<crate::policy::EpisodeRecord>) -> Result<()> {
        // A new summary carries no stamp: episodes a plain eval adds leave
        // the policy unstamped.
        self.doc.set_policy(&policy.name, episodes, policy.hashes.clone(), Some(self.numerics.clone()));
        if let Some(row) = self.doc.policies.get_mut(&policy.name) {
            row.latency_source = self.latency_source.clone();
        }
        if let Some(stamp) = &self.request.experiment {
            self.doc.stamp(&policy.name, stamp);
        }
        self.doc.save(&self.out)
    }

    fn progress_bar(&self, name: &str, len: usize) -> ProgressBar {
        if !self.request.progress {
            return ProgressBar::hidden();
        }
        let bar = ProgressBar::new(len as u64);
        bar.set_style(
            ProgressStyle::with_template("{prefix:>18} [{bar:30}] {pos}/{len} {msg} ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_prefix(name.to_string());
        bar
    }
}

/// Checks that the policies `file` keeps beside this run's (`ours`) pair
/// with it: the same latency, the same ACT (unless mixing is allowed, which
/// marks the file), the same numerics (likewise).
fn check_file_pairs(
    request: &EvalRequest,
    file: &Path,
    doc: &mut EvalDoc,
    ours: &BTreeSet<&str>,
    act_sha256: &str,
    numerics: &Fingerprint,
) -> Result<()> {
    let other_latency: Vec<String> = doc
        .policies
        .iter()
        .filter(|(name, p)| !ours.contains(name.as_str()) && p.latency_steps != request.latency_steps)
        .map(|(name, p)| format!("{name} (d = {})", p.latency_steps))
        .collect();
    ensure!(
        other_latency.is_empty(),
        "{} holds policies run at another latency than this run's d = {}: {}. One eval file holds one \
         latency, so that its pairs compare policies in one world: evaluate into another --out",
        file.display(),
        request.latency_steps,
        other_latency.join(", ")
    );
    // The ACT first: rows of another model are the larger mix.
    let conflicts = doc.act_conflicts(Some(act_sha256), ours);
    if !conflicts.is_empty() {
        ensure!(
            request.allow_mixed_acts,
            "{} holds policies of another ACT than this run's ({}): {}. Rows of two ACTs would be paired as \
             if they were one model's. Evaluate into another --out, or pass --allow-mixed-acts to put them \
             together on purpose (the file and the table then say so)",
            file.display(),
            act_sha256,
            conflicts.join(", ")
        );
        doc.mixed_acts = true;
    }
    let conflicts = doc.numerics_conflicts(Some(numerics), ours);
    if !conflicts.is_empty() {
        ensure!(
            request.allow_mixed_numerics,
            "{} holds policies recorded under other numerics than this run's ({}): {}. Their episodes and \
             this run's would not be paired runs. Evaluate into another --out, rerun them here, or pass \
             --allow-mixed-numerics to pair them on purpose (the table then says so)",
            file.display(),
            numerics.summary(),
            conflicts.join(", ")
        );
        doc.mixed_numerics = true;
    }
    Ok(())
}

/// True when `policy` boots the firmware, which writes a console log.
fn runs_on_mcu(policy: &Policy) -> bool {
    policy.traits().on_mcu
}

/// The console log of an MCU policy, beside the eval file.
fn console_log_name(policy: &str) -> String {
    format!("{policy}.console.log")
}

/// The output file's document: what `file` holds, or a new one; refuses a
/// file of another task or first seed, and a whole evaluation's file for a
/// shard or the other way round.
fn open_output(request: &EvalRequest, file: &Path) -> Result<EvalDoc> {
    let mut doc = EvalDoc::load_or_new(file, &request.task.to_string(), request.seeds.start)?;
    match request.shard {
        Some(shard) => {
            let info = ShardInfo { index: shard.index, count: shard.count, episodes: request.seeds.episodes };
            ensure!(
                doc.shard.is_none_or(|s| s == info) && (doc.shard.is_some() || doc.policies.is_empty()),
                "{} holds {}, not {info}; use another --out",
                file.display(),
                doc.shard.map_or("a whole evaluation".to_string(), |s| s.to_string())
            );
            doc.shard = Some(info);
        }
        None => ensure!(
            doc.shard.is_none(),
            "{} is a shard file; merge the shards with `host-harness merge` and evaluate into another --out",
            file.display()
        ),
    }
    Ok(doc)
}

/// The episodes `old` holds of policy `name`, when `--resume` may keep
/// them: recorded with the same weights, decay and numerics as this run.
/// A selector recorded as `earlier_selector` is this run's image before a
/// rewrite that kept its weights (the manifest's `rewrites`).
fn check_resumable(
    file: &Path,
    name: &str,
    old: &PolicySummary,
    hashes: &PolicyIdentity,
    earlier_selector: Option<&str>,
    numerics: &Fingerprint,
) -> Result<usize> {
    let mut old_hashes = PolicyIdentity::of(name, old);
    if old_hashes.selector.is_some() && old_hashes.selector.as_deref() == earlier_selector {
        old_hashes.selector.clone_from(&hashes.selector);
    }
    ensure!(
        old_hashes.ensemble_m == hashes.ensemble_m,
        "{}: policy {name} was recorded with ensembling decay m = {} and this run uses m = {}; its episodes would \
         mix two policies under one name. Pass --ensemble-m {}, use another --out, or --replace without --resume",
        file.display(),
        old_hashes.ensemble_m.map_or("unrecorded (a file from before m was recorded)".into(), |m| m.to_string()),
        hashes.ensemble_m.map_or("-".into(), |m| m.to_string()),
        old_hashes.ensemble_m.map_or("<m>".into(), |m| m.to_string()),
    );
    ensure!(
        old_hashes.latency_steps == hashes.latency_steps,
        "{}: policy {name} was recorded at latency d = {} and this run's is d = {}; its episodes would mix two \
         worlds under one name. Pass --latency-steps {}, or use another --out",
        file.display(),
        old_hashes.latency_steps,
        hashes.latency_steps,
        old_hashes.latency_steps
    );
    ensure!(
        old_hashes.act.is_some(),
        "{}: policy {name} was recorded without weight hashes, so --resume cannot check that it ran the same \
         weights; rerun it with --replace, or use another --out",
        file.display()
    );
    ensure!(
        old_hashes == *hashes,
        "{}: policy {name} was recorded with other weights (ACT {}, selector {}) than this run's (ACT {}, \
         selector {}); use another --out, or --replace without --resume",
        file.display(),
        old_hashes.act.as_deref().unwrap_or("-"),
        old_hashes.selector.as_deref().unwrap_or("-"),
        hashes.act.as_deref().unwrap_or("-"),
        hashes.selector.as_deref().unwrap_or("-")
    );
    let why = numerics_differences(old.numerics.as_ref(), Some(numerics));
    ensure!(
        why.is_empty(),
        "{}: policy {name} was recorded under other numerics than this run's ({}); its episodes would not be \
         paired runs. Use another --out, or --replace without --resume",
        file.display(),
        why.join("; ")
    );
    Ok(old.episodes)
}
