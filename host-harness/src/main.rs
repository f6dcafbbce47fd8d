//! `host-harness` command line.
//!
//! - `smoke`: checks that MuJoCo loads, steps and renders both ALOHA task
//!   scenes offscreen and that libtorch trains and round-trips safetensors.
//! - `render`: writes one camera frame of a scene, or of a task's seeded
//!   reset state, to a PNG for a person to look at.
//! - `scripted-eval`: success rates of scripted / human-proxy demonstrations.
//! - `record`: successful demonstrations as ACT-layout HDF5 episodes.
//! - `replay`: an episode's `top` frames as PNG files.
//! - `train-act`: trains ACT on recorded episodes.
//! - `bench env`: simulation and rendering speed.
//! - `bench act`: ACT inference and training-step time per preset.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{ensure, Result};
use clap::{Args, Parser, Subcommand};
use host_harness::sim::{self, image, CameraRenderer, RenderOptions, Scene};
use host_harness::torch_check;

mod bench_act;
mod cli;

/// Host harness of the adaptive action-chunk selector (ALOHA MuJoCo + ACT).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
enum Command {
    /// Check MuJoCo (load, step, offscreen render) and libtorch (train, safetensors).
    Smoke(SmokeArgs),
    /// Render one camera of a scene (`--scene`) or of a task's reset state (`--task`, `--seed`) to a PNG file.
    Render(RenderArgs),
    /// Run scripted (or human-proxy) demonstrations and write their success rates.
    ScriptedEval(cli::ScriptedEvalArgs),
    /// Record successful demonstrations as ACT-layout HDF5 episodes.
    Record(cli::RecordArgs),
    /// Write the `top` frames of an HDF5 episode as PNG files.
    Replay(cli::ReplayArgs),
    /// Train ACT on recorded episodes (`--preset smoke|cpu|paper`).
    TrainAct(cli::TrainActArgs),
    /// Copy an ACT checkpoint for shipping: f16 weights, size and output checks.
    ShipAct(cli::ShipActArgs),
    /// Train the adaptive chunk selector with PPO on a frozen ACT.
    TrainSelector(host_harness::selector::cli::TrainSelectorArgs),
    /// Export a trained selector as a `.ksel` flash image (f32 or q8).
    Export(host_harness::selector::cli::ExportArgs),
    /// Evaluate policies on paired seeds into results/<task>/eval.json.
    Eval(host_harness::eval::cli::EvalArgs),
    /// Draw the comparison figures (PNG) from results/<task>/eval.json files.
    Plot(host_harness::eval::cli::PlotArgs),
    /// Print the Markdown table of every task and policy (results/<task>/eval.json).
    Table(host_harness::eval::cli::TableArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
}

/// The benchmarks.
#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Physics-only and rendering control steps per second of both tasks.
    Env(cli::BenchEnvArgs),
    /// ACT inference latency (batch 1 and 8) and training-step time per preset.
    Act(bench_act::BenchActArgs),
}

/// Options of `smoke`.
#[derive(Debug, Args)]
struct SmokeArgs {
    /// Physics steps before rendering.
    #[arg(long, default_value_t = 100)]
    steps: usize,
    /// Frames rendered per setting to time the renderer (0: skip timing).
    #[arg(long, default_value_t = 20)]
    timing_frames: usize,
    /// Adam steps of the MLP check.
    #[arg(long, default_value_t = 200)]
    adam_steps: usize,
}

/// Options of `render`.
#[derive(Debug, Args)]
struct RenderArgs {
    /// Scene file name in the assets folder, or a path to an MJCF file.
    #[arg(long, required_unless_present = "task", conflicts_with = "task")]
    scene: Option<String>,
    /// Task (sim_transfer_cube, sim_insertion, or a task id): renders its reset state for `--seed`.
    #[arg(long)]
    task: Option<String>,
    /// Seed of the object poses, with `--task`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output PNG file.
    #[arg(long)]
    out: PathBuf,
    /// Camera name.
    #[arg(long, default_value = sim::TOP_CAMERA)]
    camera: String,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    height: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Physics steps before rendering (with `--scene`).
    #[arg(long, default_value_t = 100)]
    steps: usize,
    /// Draw shadows.
    #[arg(long)]
    shadows: bool,
    /// MSAA samples per pixel (0: off).
    #[arg(long, default_value_t = 0)]
    msaa: u32,
}

/// Image size used by `smoke` (ACT's camera resolution divided by four).
const SMOKE_HEIGHT: usize = 120;
/// See [`SMOKE_HEIGHT`].
const SMOKE_WIDTH: usize = 160;

fn main() -> ExitCode {
    host_harness::malloc::retain_freed_memory();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Smoke(args) => smoke(&args),
        Command::Render(args) => render(&args),
        Command::ScriptedEval(args) => cli::scripted_eval(&args),
        Command::Record(args) => cli::record(&args),
        Command::Replay(args) => cli::replay(&args),
        Command::TrainAct(args) => cli::train_act(&args),
        Command::ShipAct(args) => cli::ship_act(&args),
        Command::Eval(args) => host_harness::eval::cli::eval(&args),
        Command::Plot(args) => host_harness::eval::cli::plot(&args),
        Command::Table(args) => host_harness::eval::cli::table(&args),
        Command::TrainSelector(args) => host_harness::selector::cli::train_selector(&args),
        Command::Export(args) => host_harness::selector::cli::export(&args),
        Command::Bench(BenchCommand::Env(args)) => cli::bench_env(&args),
        Command::Bench(BenchCommand::Act(args)) => bench_act::bench_act(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Runs the MuJoCo and libtorch checks, printing what it measures.
fn smoke(args: &SmokeArgs) -> Result<()> {
    for file in sim::TASK_SCENES {
        let mut scene = Scene::load(file)?;
        scene.step(args.steps);
        let mut renderer =
            CameraRenderer::new(&mut scene, sim::TOP_CAMERA, SMOKE_HEIGHT, SMOKE_WIDTH, RenderOptions::default())?;
        let rgb = renderer.render(&mut scene)?;
        let red = image::count_strongly_red(rgb);
        println!(
            "{file}: t = {:.3} s, {SMOKE_HEIGHT}x{SMOKE_WIDTH} `{}` frame, {red} strongly red pixels",
            scene.time(),
            sim::TOP_CAMERA
        );
        ensure!(!image::is_uniform(rgb), "{file}: the rendered frame is a single colour");
        ensure!(red > 0, "{file}: no red object in view");

        if args.timing_frames > 0 {
            let settings = [
                ("defaults", RenderOptions::default()),
                ("shadows", RenderOptions { shadows: true, ..RenderOptions::default() }),
                ("MSAA x4", RenderOptions { msaa_samples: 4, ..RenderOptions::default() }),
            ];
            for (label, options) in settings {
                let mut renderer =
                    CameraRenderer::new(&mut scene, sim::TOP_CAMERA, SMOKE_HEIGHT, SMOKE_WIDTH, options)?;
                renderer.render(&mut scene)?; // warm-up: first frame uploads meshes
                let start = Instant::now();
                for _ in 0..args.timing_frames {
                    renderer.render(&mut scene)?;
                }
                let ms = start.elapsed().as_secs_f64() * 1e3 / args.timing_frames as f64;
                println!("  render {ms:.2} ms/frame ({label})");
            }
        }
    }

    tch::manual_seed(0);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let net = torch_check::sine_mlp(&vs.root());
    let (x, y) = torch_check::sine_batch(256);
    let report = torch_check::fit(&vs, &net, &x, &y, args.adam_steps, 1e-2)?;
    println!(
        "tch MLP sin(x): loss {:.5} -> {:.5} after {} Adam steps",
        report.initial_loss, report.final_loss, args.adam_steps
    );
    ensure!(report.final_loss < 0.5 * report.initial_loss, "the MLP loss did not halve");

    let dir = std::env::temp_dir().join(format!("host-harness-smoke-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let same = torch_check::safetensors_roundtrip(&vs, &net, &dir.join("mlp.safetensors"), &x);
    let _ = std::fs::remove_dir_all(&dir);
    ensure!(same?, "the reloaded MLP gives different outputs");
    println!("tch safetensors save/load: outputs bitwise identical");
    println!("smoke OK");
    Ok(())
}

/// Renders one frame to a PNG.
fn render(args: &RenderArgs) -> Result<()> {
    if let Some(task) = &args.task {
        let image = cli::ImageArgs { height: args.height, width: args.width, shadows: args.shadows, msaa: args.msaa };
        return cli::render_task(cli::parse_task(task)?, args.seed, &image, &args.out);
    }
    let scene_name = args.scene.as_deref().expect("clap requires --scene without --task");
    let mut scene = Scene::load(scene_name)?;
    scene.step(args.steps);
    let options = RenderOptions { shadows: args.shadows, msaa_samples: args.msaa };
    let mut renderer = CameraRenderer::new(&mut scene, &args.camera, args.height, args.width, options)?;
    let rgb = renderer.render(&mut scene)?;
    image::write_png(&args.out, rgb, args.height, args.width)?;
    println!(
        "wrote {} ({}x{}, camera {}, {} strongly red pixels)",
        args.out.display(),
        args.height,
        args.width,
        args.camera,
        image::count_strongly_red(rgb)
    );
    Ok(())
}
