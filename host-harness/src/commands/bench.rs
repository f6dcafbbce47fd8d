//! `bench env`, `bench act`: speed benchmarks writing JSON reports.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::act::bench::{bench_act, ActBenchOptions};

/// The benchmarks.
#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// Physics-only and rendering control steps per second of both tasks.
    Env(BenchEnvArgs),
    /// ACT inference latency (batch 1 and 8) and training-step time per preset.
    Act(BenchActArgs),
}

/// Runs one benchmark (ACT's on `kernels`).
pub fn run(which: &BenchCommand, kernels: crate::act::kernels::ActKernels) -> Result<()> {
    match which {
        BenchCommand::Env(args) => bench_env(args),
        BenchCommand::Act(args) => act(args, kernels),
    }
}

/// Options of `bench env`.
#[derive(Debug, Args)]
pub struct BenchEnvArgs {
    /// Control steps of the physics-only measurement per task.
    #[arg(long, default_value_t = 4000, value_parser = super::at_least_one)]
    pub physics_steps: usize,
    /// Control steps of each rendering measurement per task.
    #[arg(long, default_value_t = 200, value_parser = super::at_least_one)]
    pub render_steps: usize,
    /// Output JSON file (default under target/; the committed
    /// results/bench/env.json is written only when named).
    #[arg(long, default_value = "target/bench/env.json")]
    pub out: PathBuf,
    /// gym-aloha's measured rates (`cargo xtask bench-peers` writes them).
    #[arg(long, default_value = "results/bench/env_peers.json")]
    pub peers: PathBuf,
    /// Also write the replayed object poses and actions per task here (JSON),
    /// so that a peer simulator can replay the same episode.
    #[arg(long)]
    pub actions_out: Option<PathBuf>,
    /// Replace existing output files outside target/.
    #[arg(long)]
    pub replace: bool,
}

/// Runs `bench env`.
pub fn bench_env(args: &BenchEnvArgs) -> Result<()> {
    let replace = super::replaces(args.replace, &args.out);
    let out = guarded_io::Output::file(&args.out).replace(replace).open()?;
    let actions_out = match &args.actions_out {
        Some(path) => {
            let replace = super::replaces(args.replace, path);
            Some(guarded_io::Output::file(path).flag("--actions-out").replace(replace).open()?)
        }
        None => None,
    };
    let (report, episodes) = crate::env_bench::bench_env(args.physics_steps, args.render_steps, &args.peers)?;
    if let Some(actions_out) = &actions_out {
        actions_out.write_json(&episodes)?;
    }
    out.write_json(&report)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Options of `bench act`.
#[derive(Debug, Args)]
pub struct BenchActArgs {
    /// Presets to measure (names or TOML paths).
    #[arg(long, value_delimiter = ',', default_value = "smoke,cpu,paper")]
    pub presets: Vec<String>,
    /// Timed repetitions per measurement (after one warm-up; the median
    /// is reported). At 5 (and with the mean), the
    /// cpu preset's batch-1 latency varied by a third between runs.
    #[arg(long, default_value_t = 20, value_parser = super::at_least_one)]
    pub reps: usize,
    /// Output JSON file (libtorch's threads and numerics: the global
    /// `--threads` and `--numerics`, recorded in it).
    /// Default under target/: the committed results/bench/act.json is
    /// written only when named.
    #[arg(long, default_value = "target/bench/act.json")]
    pub out: PathBuf,
    /// Time single repetitions on command from stdin (see `act::bench`)
    /// instead of writing `--out`.
    #[arg(long)]
    pub serve: bool,
    /// Replace an existing `--out` outside target/.
    #[arg(long)]
    pub replace: bool,
}

/// Runs `bench act` on `kernels`.
pub fn act(args: &BenchActArgs, kernels: crate::act::kernels::ActKernels) -> Result<()> {
    bench_act(&ActBenchOptions {
        presets: args.presets.clone(),
        reps: args.reps,
        threads: tch::get_num_threads(),
        out: args.out.clone(),
        replace: super::replaces(args.replace, &args.out),
        serve: args.serve,
        kernels,
    })
}

/// Options of `latency`.
#[derive(Debug, Args)]
pub struct LatencyArgs {
    /// ACT presets to time (names or TOML paths).
    #[arg(long, value_delimiter = ',', default_value = "smoke,cpu,paper")]
    pub presets: Vec<String>,
    /// Inference runtimes (`--act-kernels` values); one OpenVINO cannot load is reported unavailable.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "aten,onednn,openvino")]
    pub runtimes: Vec<crate::act::kernels::ActKernels>,
    /// Timed queries per preset and runtime (after one warm-up; the median is reported).
    #[arg(long, default_value_t = 20, value_parser = super::at_least_one)]
    pub reps: usize,
    /// Also write the rows as JSON here (default under target/).
    #[arg(long, default_value = "target/latency.json")]
    pub out: PathBuf,
    /// Replace an existing `--out` outside target/.
    #[arg(long)]
    pub replace: bool,
}

/// Runs `latency`: prints the measured d of each preset, runtime and link.
pub fn latency(args: &LatencyArgs) -> Result<()> {
    let out = guarded_io::Output::file(&args.out).replace(super::replaces(args.replace, &args.out)).open()?;
    let rows = crate::act::latency::measure(&args.presets, &args.runtimes, args.reps)?;
    print!("{}", crate::act::latency::markdown(&rows));
    let encodings = crate::act::latency::encodings16(&args.presets)?;
    print!("\n16-bit chunk targets:\n\n{}", crate::act::latency::markdown16(&encodings));
    // The machine's fingerprint on the default kernels; each row names its runtime.
    let numerics = crate::act::fingerprint::of(crate::act::kernels::ActKernels::DEFAULT);
    println!("\nmachine: {}", numerics.summary());
    out.write_json(&serde_json::json!({
        "numerics": numerics,
        "reps": args.reps,
        "rows": rows,
        "encodings16": encodings,
    }))?;
    println!("wrote {}", args.out.display());
    Ok(())
}
