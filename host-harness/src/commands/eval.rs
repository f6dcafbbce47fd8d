//! `eval`, `merge`, `table`, `plot`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;

use crate::act::kernels::ActKernels;
use crate::act::latency::LinkKind;
use crate::eval::run::{EvalPlan, EvalRequest, PolicySpec, SeedRange};
use crate::eval::shard::{merge_shards, MergeAllows, Shard};
use crate::policy::{Registry, SelectorSite};
use crate::weights;

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub act: super::ActArgs,
    /// Comma-separated policies (the list: --help). Default: fixed_k100,
    /// plus adaptive_f32 with the shipped selector when there is one.
    #[arg(long, long_help = policies_help())]
    pub policies: Option<String>,
    /// Episodes per policy; episode i starts from seed `seed_start + i`.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// First seed (test seeds 100000+, validation seeds 200000+).
    #[arg(long, default_value_t = crate::eval::DEFAULT_EVAL_SEED_START)]
    pub seed_start: u64,
    /// Allow seeds below 100000, which demonstrations are recorded from.
    #[arg(long)]
    pub allow_demo_seeds: bool,
    /// Temporal-ensembling weight decay m of `temporal_ensemble`, the
    /// `fixed_k<N>_te` and cut `_te` rules and the oracle (recorded with each
    /// policy; resume and merge refuse another m). Selector images run the
    /// firmware's m = 0.01 whatever this says.
    #[arg(long, default_value_t = 0.01, value_parser = super::non_negative_f64)]
    pub ensemble_m: f64,
    /// Control steps from a query to its chunk's arrival: the robot runs on
    /// what it has while ACT thinks and the chunk travels (0, the default,
    /// is the world that stops). `auto` measures it for this ACT, runtime
    /// and `--link` (docs/latency.md). Recorded with each policy, with how
    /// it was obtained; one latency per eval file.
    #[arg(long, default_value = "0", value_parser = parse_latency)]
    pub latency_steps: LatencyArg,
    /// The link `--latency-steps auto` times the chunk frame on.
    #[arg(long, value_enum, default_value_t = LinkKind::Uart921600)]
    pub link: LinkKind,
    /// Output file (default target/eval/<task>/eval.json, outside the
    /// committed results/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Where the adaptive policies' selector runs: selector-core on the host,
    /// or the firmware under QEMU (each `.ksel` is flashed at its slot; the
    /// results are named `adaptive_mcu`, and `adaptive_mcu_q8` for q8).
    #[arg(long, value_enum, default_value_t = SelectorSite::Host)]
    pub executor: SelectorSite,
    /// Keep the episodes a policy already has in the output file and run
    /// only its missing seeds of `seed_start..seed_start + episodes` (to
    /// continue a killed run, or to extend 50 episodes to 200). The recorded
    /// weight hashes must equal this run's.
    #[arg(long, conflicts_with = "replace")]
    pub resume: bool,
    /// Discard the episodes a policy already has in the output file (without
    /// it, a policy already there is refused).
    #[arg(long)]
    pub replace: bool,
    /// `I/N`: run only the episodes i with i % N == I, into the shard file
    /// `<out stem>.shard-I-of-N.json` beside `--out`; `host-harness merge`
    /// combines the N files.
    #[arg(long, value_parser = Shard::parse)]
    pub shard: Option<Shard>,
    /// Add this run's policies to a file whose other policies ran under
    /// other numerics (another machine, mode or thread count), pairing them
    /// on purpose: the file is marked `mixed_numerics` and the table says so.
    #[arg(long)]
    pub allow_mixed_numerics: bool,
    /// Add this run's policies to a file whose other policies ran another
    /// ACT, on purpose: the file is marked `mixed_acts` and the table says so.
    #[arg(long)]
    pub allow_mixed_acts: bool,
    /// Run selector images that record another task or ACT than this run's
    /// (a deliberate transfer experiment); without it eval refuses them.
    #[arg(long)]
    pub allow_selector_mismatch: bool,
}

/// `--latency-steps`: a count of control steps, or `auto`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatencyArg {
    /// This many steps.
    Steps(usize),
    /// Measured for the ACT, runtime and link in use.
    Auto,
}

/// Parses `--latency-steps` (clap value parser).
///
/// # Errors
/// Neither `auto` nor a count in 0..=100.
pub fn parse_latency(text: &str) -> Result<LatencyArg, String> {
    if text == "auto" {
        return Ok(LatencyArg::Auto);
    }
    match text.parse::<usize>() {
        Ok(d) if d <= 100 && text == d.to_string() => Ok(LatencyArg::Steps(d)),
        _ => Err(format!("{text:?} is neither `auto` nor a count of control steps in 0..=100")),
    }
}

/// `--policies`' long help: the registry's families, one a line.
pub fn policies_help() -> String {
    format!(
        "Comma-separated policies, each NAME or NAME=FILE:\n{}\nDefault: fixed_k100, plus adaptive_f32 with the \
         shipped selector when there is one.",
        Registry::shipped().help()
    )
}

impl EvalArgs {
    /// The checked request, on `kernels`: defaults filled in, policies and
    /// seeds parsed.
    ///
    /// # Errors
    /// A malformed policy list, a bad seed range, or no ACT to run.
    pub fn request(&self, kernels: ActKernels) -> Result<EvalRequest> {
        let (task, act) = (self.act.task, self.act.dir()?);
        let policies = match &self.policies {
            Some(text) => text.clone(),
            None => match weights::default_selector(task) {
                Some(image) => format!("fixed_k100,adaptive_f32={}", image.display()),
                None => "fixed_k100".to_string(),
            },
        };
        Ok(EvalRequest {
            task,
            act,
            allow_task_mismatch: self.act.allow_task_mismatch,
            allow_selector_mismatch: self.allow_selector_mismatch,
            policies: PolicySpec::parse_list(&policies, self.executor)?,
            seeds: SeedRange::new(self.seed_start, self.episodes, self.allow_demo_seeds)?,
            ensemble_m: self.ensemble_m,
            out: self
                .out
                .clone()
                .unwrap_or_else(|| Path::new("target").join("eval").join(task.to_string()).join("eval.json")),
            resume: self.resume,
            replace: self.replace,
            shard: self.shard,
            allow_mixed_numerics: self.allow_mixed_numerics,
            allow_mixed_acts: self.allow_mixed_acts,
            latency_steps: match self.latency_steps {
                LatencyArg::Steps(d) => d,
                LatencyArg::Auto => 0,
            },
            latency_auto: (self.latency_steps == LatencyArg::Auto).then_some(self.link),
            progress: true,
            experiment: None,
            kernels,
        })
    }
}

/// Runs `eval` with ACT on `kernels`: every input is checked before the
/// first episode.
pub fn eval(args: &EvalArgs, kernels: ActKernels) -> Result<()> {
    let plan = EvalPlan::prepare(args.request(kernels)?)?;
    let file = plan.file().to_path_buf();
    plan.run()?;
    println!("wrote {}", file.display());
    Ok(())
}

/// Arguments of `merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shard files (`eval --shard I/N` wrote them), all N of them.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// The eval file to merge into (created, or its other policies kept).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace policies the eval file already holds.
    #[arg(long)]
    pub replace: bool,
    /// Merge shards (or into a file) recorded under other numerics, on
    /// purpose: the file is marked `mixed_numerics` and the table says so.
    #[arg(long)]
    pub allow_mixed_numerics: bool,
    /// Merge shards into a file whose other policies ran another ACT, on
    /// purpose: the file is marked `mixed_acts` and the table says so.
    #[arg(long)]
    pub allow_mixed_acts: bool,
}

/// Runs `merge`.
pub fn merge(args: &MergeArgs) -> Result<()> {
    let allow = MergeAllows {
        replace: args.replace,
        mixed_numerics: args.allow_mixed_numerics,
        mixed_acts: args.allow_mixed_acts,
    };
    let doc = merge_shards(&args.shards, &args.out, allow)?;
    println!("merged {} shards into {} ({} policies)", args.shards.len(), args.out.display(), doc.policies.len());
    Ok(())
}

/// Every `<results>/<task>/eval.json`, sorted.
///
/// # Errors
/// An unreadable folder, or one without eval files.
pub fn eval_files(results: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(results)
        .with_context(|| format!("cannot read {}", results.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("eval.json"))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("no {}/<task>/eval.json files: run `host-harness eval` first", results.display());
    }
    Ok(files)
}

/// Options of `table`.
#[derive(Debug, Args)]
pub struct TableArgs {
    /// Results folder: every `<results>/<task>/eval.json` goes into the table.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// Also write the table into this Markdown file, between its
    /// `<!-- table -->` and `<!-- /table -->` markers (a new file is created
    /// with them; an existing file without them is refused).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print rows that ran under different numerics fingerprints in one
    /// table (listed under it); without it such a table is refused.
    #[arg(long)]
    pub allow_mixed_numerics: bool,
    /// Also write the headline block (per task: vanilla ACT, the policy
    /// chosen on validation in `<results>/chosen.toml`, its matched point,
    /// the hull at its queries, temporal ensembling) into this Markdown file,
    /// between its `<!-- readme-results -->` markers.
    #[arg(long)]
    pub readme: Option<PathBuf>,
    /// Print the latency grid of this folder's `<task>_d<d>.json` eval
    /// files instead (per task, each policy at every d, paired with d = 0,
    /// from `--results` where the folder has no d = 0 file); with --out,
    /// written between its `<!-- latency -->` markers.
    #[arg(long, conflicts_with = "readme")]
    pub latency: Option<PathBuf>,
}

/// Runs `table`: prints the comparison table and optionally writes it.
pub fn table(args: &TableArgs) -> Result<()> {
    if let Some(dir) = &args.latency {
        let grid = crate::eval::latency_grid::markdown(dir, &args.results)?;
        print!("{grid}");
        if let Some(path) = &args.out {
            crate::eval::table::write_between(path, crate::eval::latency_grid::MARKERS, &grid)?;
            println!("wrote {}", path.display());
        }
        return Ok(());
    }
    let table = crate::eval::table::markdown(&eval_files(&args.results)?, args.allow_mixed_numerics)?;
    print!("{table}");
    if let Some(path) = &args.out {
        crate::eval::table::write_between_markers(path, &table)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.readme {
        let block = crate::eval::headline::block(&args.results)?;
        crate::eval::table::write_between(path, crate::eval::headline::MARKERS, &block)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Options of `choose`.
#[derive(Debug, Args)]
pub struct ChooseArgs {
    /// Validation eval files of one task (a row found in several is read
    /// from the first).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

/// Runs `choose`: every trigger and selector row against its matched
/// point, then the chosen one.
pub fn choose(args: &ChooseArgs) -> Result<()> {
    let doc = crate::eval::choice::pooled(&args.files)?;
    let (candidates, chosen) = crate::eval::choice::choose(&doc);
    for c in &candidates {
        println!("{}", c.line());
    }
    match chosen {
        Some(name) => println!("chosen: {name}"),
        None => bail!("no trigger or selector row of these files has a matched point"),
    }
    Ok(())
}

/// Options of `frontier`.
#[derive(Debug, Args)]
pub struct FrontierArgs {
    /// The eval file.
    #[arg(long)]
    pub eval: PathBuf,
}

/// Runs `frontier`: each adaptive policy of the file against its matched
/// frontier point (the cheapest `fixed_k<N>_te` rule with at least its
/// queries), paired by seed.
pub fn frontier(args: &FrontierArgs) -> Result<()> {
    let doc = crate::eval::schema::EvalDoc::load(&args.eval)?;
    let lines = crate::eval::frontier::report_lines(&doc);
    if lines.is_empty() {
        println!("{}: no adaptive policy", args.eval.display());
    }
    for line in lines {
        println!("{line}");
    }
    Ok(())
}

/// Arguments of `plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Results folder: every `<results>/<task>/eval.json` is plotted.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// Output folder (default `target/plots`: the committed results/plots is
    /// written only when named, `--out results/plots`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the figures a non-empty output folder holds (other files
    /// there are kept).
    #[arg(long)]
    pub replace: bool,
    /// Plot the latency grid of this folder's `<task>_d<d>.json` eval files
    /// instead: a Pareto figure per task and d, and success against d.
    #[arg(long)]
    pub latency: Option<PathBuf>,
}

/// Runs `plot`.
pub fn plot(args: &PlotArgs) -> Result<()> {
    let files = match &args.latency {
        Some(_) => Vec::new(),
        None => eval_files(&args.results)?,
    };
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("target/plots"));
    // The default folder under target/ is the command's own scratch.
    let replace = args.replace || args.out.is_none();
    let out = guarded_io::Output::folder(&out).replace(replace).open()?;
    let written = match &args.latency {
        Some(dir) => crate::eval::plots::write_latency(dir, &out)?,
        None => crate::eval::plots::write_all(&files, &out)?,
    };
    for path in written {
        println!("wrote {}", path.display());
    }
    Ok(())
}
