//! `host-harness`: the host side of the adaptive action-chunk selector.
//! Start with `host-harness smoke` (about 5 s): it checks MuJoCo and libtorch.
//! Each command's arguments and logic are in `host_harness::commands`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use host_harness::act::kernels::ActKernels;
use host_harness::commands::{act, bench, eval, experiment, lerobot, selector, sim};
use host_harness::numerics::{self, Mode};

/// `host-harness numerics`: the fingerprint of ACT on `kernels`, as results record it.
fn print_numerics(kernels: ActKernels) -> anyhow::Result<()> {
    let fingerprint = host_harness::act::fingerprint::of(kernels);
    println!("{}", serde_json::to_string_pretty(&fingerprint)?);
    eprintln!("{}", fingerprint.summary());
    Ok(())
}

/// Host harness of the adaptive action-chunk selector (ALOHA MuJoCo + ACT).
/// New here? Run `host-harness smoke` first (about 5 s), then
/// `host-harness eval --task sim_transfer_cube_human --episodes 10`.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// ACT's numerics: `portable` (fixed kernels, meant to give the same bits
    /// on every x86-64 CPU with AVX2; one thread unless --threads) or `native`
    /// (libtorch's choice for this CPU: faster, other bits elsewhere).
    /// Every result records which ran (`host-harness numerics` prints it).
    #[arg(long, global = true, value_enum, default_value_t = Mode::Portable, env = "KSEL_NUMERICS")]
    numerics: Mode,
    /// libtorch intra-op threads (default: 1 in portable mode, libtorch's own
    /// in native mode). Part of the numerics fingerprint.
    #[arg(long, global = true, value_parser = clap::value_parser!(i32).range(1..=1024))]
    threads: Option<i32>,
    /// What runs ACT's inference: `onednn` (oneDNN's linear layers and
    /// convolutions, the numerics of the committed results), `aten` (ATen's
    /// own dispatch: 1.3x to 1.7x slower under portable numerics, other
    /// bits; the numerics of results/history/aten/) or `openvino` (the whole
    /// graph on OpenVINO, checked against libtorch at load: about 1.5x
    /// faster than `onednn`; bits tied to the CPU). eval, experiment,
    /// train-act (its validation loss), train-selector, oracle-labels, bench
    /// act and numerics run it; the other commands' checks run the default.
    /// Part of the numerics
    /// fingerprint.
    #[arg(long, global = true, value_enum, default_value_t = ActKernels::default(), env = "KSEL_ACT_KERNELS")]
    act_kernels: ActKernels,
    #[command(subcommand)]
    command: Command,
}

/// The commands, in the order of the pipeline.
#[derive(Debug, Subcommand)]
enum Command {
    /// Start here: check MuJoCo (load, step, offscreen render) and libtorch (train, safetensors); about 5 s.
    Smoke(sim::SmokeArgs),
    /// Render one camera of a scene (`--scene`) or of a task's reset state (`--task`, `--seed`) to a PNG file.
    Render(sim::RenderArgs),
    /// Run scripted (or human-proxy) demonstrations and write their success rates.
    ScriptedEval(sim::ScriptedEvalArgs),
    /// Record successful demonstrations as ACT-layout HDF5 episodes (120x160, compressed by default).
    Record(sim::RecordArgs),
    /// Write the `top` frames of an HDF5 episode as PNG files or a GIF.
    Replay(sim::ReplayArgs),
    /// Train ACT on recorded episodes (`--preset smoke|cpu|paper`).
    TrainAct(act::TrainActArgs),
    /// Copy an ACT checkpoint for shipping: f16 weights, size and output checks.
    ShipAct(act::ShipActArgs),
    /// Train the adaptive chunk selector with PPO on a frozen ACT.
    TrainSelector(selector::TrainSelectorArgs),
    /// Export a trained selector as a `.ksel` flash image (f32 or q8).
    Export(selector::ExportArgs),
    /// Rewrite a selector image from before format version 4 as version 4, recording the task and ACT it was trained for (weights unchanged).
    UpgradeImage(selector::UpgradeImageArgs),
    /// Record the rollout oracle's branch outcomes as training data (evaluation seeds excluded by the caller).
    OracleLabels(selector::OracleLabelsArgs),
    /// Train a selector on oracle labels (per-candidate branch success) instead of PPO.
    DistillSelector(selector::DistillSelectorArgs),
    /// Evaluate policies on paired seeds (default: vanilla ACT and the shipped selector, into target/eval/<task>/eval.json).
    Eval(eval::EvalArgs),
    /// Run an experiment file (experiments/*.toml), or say what it has recorded.
    #[command(subcommand)]
    Experiment(experiment::ExperimentCommand),
    /// Combine the shard files of `eval --shard I/N` into one eval file.
    Merge(eval::MergeArgs),
    /// Print the Markdown table of every task and policy (<results>/<task>/eval.json).
    Table(eval::TableArgs),
    /// Each adaptive policy of an eval file against its matched frontier point (cheapest fixed_k<N>_te with at least its queries).
    Frontier(eval::FrontierArgs),
    /// On validation files: every trigger and selector row against its matched point, and the one chosen (largest won - lost).
    Choose(eval::ChooseArgs),
    /// Draw the comparison figures (PNG) from <results>/<task>/eval.json files.
    Plot(eval::PlotArgs),
    /// Import a LeRobot ACT policy folder (lerobot 0.6.1 `save_pretrained`) as an ACT checkpoint.
    ImportLerobot(lerobot::ImportLerobotArgs),
    /// Export an ACT checkpoint (ResNet18 backbone) as a LeRobot ACT policy folder.
    ExportLerobot(lerobot::ExportLerobotArgs),
    /// Convert a LeRobot v3 dataset (parquet, mp4, meta/) into ACT-layout HDF5 episodes for `train-act`.
    ImportDataset(lerobot::ImportDatasetArgs),
    /// Print this process's numerics fingerprint (mode, libtorch, MKL, threads, dispatch, probe, CPU) as JSON.
    Numerics,
    /// Benchmarks, written as JSON.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// The latency d in control steps of each ACT preset, runtime and link: measured forward time plus the chunk's link time.
    Latency(bench::LatencyArgs),
}

fn main() -> ExitCode {
    host_harness::malloc::retain_freed_memory();
    let cli = Cli::parse();
    // Before any tensor work: libtorch reads its dispatch settings once.
    if let Err(e) = numerics::apply(numerics::Settings { mode: cli.numerics, threads: cli.threads }) {
        eprintln!("error: {e:#}");
        return ExitCode::FAILURE;
    }
    let kernels = cli.act_kernels;
    if kernels == ActKernels::Openvino {
        // Now, before any seed is set: the probe builds a model, which draws
        // from torch's generator. A missing OpenVINO is reported here.
        if let Err(e) = host_harness::act::fingerprint::openvino_identity() {
            eprintln!("error: --act-kernels openvino: {e}");
            return ExitCode::FAILURE;
        }
    }
    let result = match cli.command {
        Command::Smoke(args) => sim::smoke(&args),
        Command::Render(args) => sim::render(&args),
        Command::ScriptedEval(args) => sim::scripted_eval(&args),
        Command::Record(args) => sim::record_episodes(&args),
        Command::Replay(args) => sim::replay(&args),
        Command::TrainAct(args) => act::train_act(&args, kernels),
        Command::ShipAct(args) => act::ship_act(&args),
        Command::TrainSelector(args) => selector::train_selector(&args, kernels),
        Command::Export(args) => selector::export(&args),
        Command::UpgradeImage(args) => selector::upgrade_image(&args),
        Command::OracleLabels(args) => selector::oracle_labels(&args, kernels),
        Command::DistillSelector(args) => selector::distill_selector(&args),
        Command::Eval(args) => eval::eval(&args, kernels),
        Command::Experiment(which) => experiment::run(&which, kernels),
        Command::Merge(args) => eval::merge(&args),
        Command::Table(args) => eval::table(&args),
        Command::Frontier(args) => eval::frontier(&args),
        Command::Choose(args) => eval::choose(&args),
        Command::Plot(args) => eval::plot(&args),
        Command::ImportLerobot(args) => lerobot::import_lerobot(&args),
        Command::ExportLerobot(args) => lerobot::export_lerobot(&args),
        Command::ImportDataset(args) => lerobot::import_dataset(&args),
        Command::Numerics => print_numerics(kernels),
        Command::Bench(which) => bench::run(&which, kernels),
        Command::Latency(args) => bench::latency(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
