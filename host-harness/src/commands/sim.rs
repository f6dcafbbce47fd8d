//! `smoke`, `render`, `scripted-eval`, `record`, `replay`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::demos::record::{record, RecordOptions};
use crate::demos::DemoOptions;
use crate::sim::ee::DEFAULT_WELD_TORQUESCALE;
use crate::sim::env::RenderSettings;
use crate::sim::task::{Task, TaskId};
use crate::sim::{self, snapshot};

/// Options of `smoke`.
#[derive(Debug, Args)]
pub struct SmokeArgs {
    /// Physics steps before rendering.
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Frames rendered per setting to time the renderer (0: skip timing).
    #[arg(long, default_value_t = 20)]
    pub timing_frames: usize,
    /// Adam steps of the MLP check.
    #[arg(long, default_value_t = 200, value_parser = super::at_least_one)]
    pub adam_steps: usize,
}

/// Runs `smoke`.
pub fn smoke(args: &SmokeArgs) -> Result<()> {
    crate::smoke::smoke(args.steps, args.timing_frames, args.adam_steps)
}

/// Image options of `render`.
#[derive(Debug, Args, Clone, Copy)]
pub struct ImageArgs {
    /// Image height in pixels.
    #[arg(long, default_value_t = 480, value_parser = super::at_least_one)]
    pub height: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640, value_parser = super::at_least_one)]
    pub width: usize,
    /// Draw shadows.
    #[arg(long)]
    pub shadows: bool,
    /// MSAA samples per pixel (0: off).
    #[arg(long, default_value_t = 0)]
    pub msaa: u32,
}

impl ImageArgs {
    /// The render settings these options describe.
    pub fn settings(&self) -> RenderSettings {
        RenderSettings { height: self.height, width: self.width, shadows: self.shadows, msaa_samples: self.msaa }
    }
}

/// Options of `render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Scene file name in the assets folder, or a path to an MJCF file.
    #[arg(long, required_unless_present = "task", conflicts_with = "task")]
    pub scene: Option<String>,
    /// Task (sim_transfer_cube, sim_insertion, or a task id): renders its reset state for `--seed`.
    #[arg(long)]
    pub task: Option<String>,
    /// Seed of the object poses, with `--task`.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output PNG file (must end in .png).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera name (with `--task`: only `top`).
    #[arg(long, default_value = sim::TOP_CAMERA)]
    pub camera: String,
    /// Physics steps before rendering (with `--scene`).
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    #[command(flatten)]
    pub image: ImageArgs,
    /// Replace an existing `--out`.
    #[arg(long)]
    pub replace: bool,
}

/// Parses a task id (`sim_insertion_scripted`) or a bare task name (`sim_insertion`).
///
/// # Errors
/// Names the known tasks.
pub fn parse_task(s: &str) -> Result<Task> {
    if let Some(task) = Task::ALL.iter().find(|t| t.name() == s) {
        return Ok(*task);
    }
    Ok(s.parse::<TaskId>()?.task)
}

/// Runs `render`.
pub fn render(args: &RenderArgs) -> Result<()> {
    snapshot::check_png_path(&args.out)?;
    guarded_io::Output::file(&args.out).replace(args.replace).check()?;
    let settings = args.image.settings();
    if let Some(task) = &args.task {
        let task = parse_task(task)?;
        snapshot::render_task(task, args.seed, &args.camera, settings, &args.out)?;
        println!(
            "wrote {} ({task}, seed {}, {}x{} top)",
            args.out.display(),
            args.seed,
            settings.height,
            settings.width
        );
        return Ok(());
    }
    let scene = args.scene.as_deref().expect("clap requires --scene without --task");
    let red = snapshot::render_scene(scene, args.steps, &args.camera, settings, &args.out)?;
    println!(
        "wrote {} ({}x{}, camera {}, {red} strongly red pixels)",
        args.out.display(),
        settings.height,
        settings.width,
        args.camera
    );
    Ok(())
}

/// Options of `scripted-eval`.
#[derive(Debug, Args)]
pub struct ScriptedEvalArgs {
    /// Task id: sim_transfer_cube_scripted, sim_insertion_scripted, sim_transfer_cube_human or sim_insertion_human.
    #[arg(long)]
    pub task: TaskId,
    /// Number of episodes (seeds seed-start .. seed-start + episodes).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    pub episodes: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed_start: u64,
    /// Torquescale of the end-effector scene's welds.
    #[arg(long, default_value_t = DEFAULT_WELD_TORQUESCALE, value_parser = super::positive_f64)]
    pub torquescale: f64,
    /// Iterations of tracking-error compensation of the joint-space replay
    /// (0: ACT's raw replay).
    #[arg(long, default_value_t = crate::demos::DEFAULT_TRACKING_ITERATIONS)]
    pub tracking_iterations: usize,
    /// Results folder; the file is `<results>/<task id>/scripted.json`
    /// (default under target/: the committed results/ is written only when
    /// named, `--results results`).
    #[arg(long, default_value = "target/scripted")]
    pub results: PathBuf,
    /// Replace an existing `scripted.json`.
    #[arg(long)]
    pub replace: bool,
}

/// Runs `scripted-eval`.
pub fn scripted_eval(args: &ScriptedEvalArgs) -> Result<()> {
    let options = DemoOptions {
        weld_torquescale: args.torquescale,
        tracking_iterations: args.tracking_iterations,
        ..DemoOptions::default()
    };
    let path = args.results.join(args.task.to_string()).join("scripted.json");
    let out = guarded_io::Output::file(&path).flag("--results").replace(args.replace).open()?;
    let report = crate::demos::evaluate::scripted_eval(args.task, args.episodes, args.seed_start, options, true)?;
    out.write_json(&report)?;
    println!(
        "{} ({}): success {:.1}%, held 10 steps {:.1}% (end-effector rollouts {:.1}%) over {} episodes (torquescale {}, {} tracking iterations, mean max error {:.4} rad), {:.1} s -> {}",
        report.task,
        report.demo_source,
        100.0 * report.success_rate,
        100.0 * report.held_success_rate,
        100.0 * report.ee_rollout_success_rate,
        report.episodes,
        report.weld_torquescale,
        report.tracking_iterations,
        report.mean_max_tracking_error_rad,
        report.seconds,
        path.display()
    );
    Ok(())
}

/// Options of `record`. The defaults are the shipped models' recipe:
/// 120x160 gzip-compressed images.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Task id (e.g. sim_transfer_cube_scripted, sim_insertion_human).
    #[arg(long)]
    pub task: TaskId,
    /// Number of successful episodes the folder holds when done.
    #[arg(long, value_parser = super::at_least_one)]
    pub episodes: usize,
    /// Output folder for episode_{i}.hdf5.
    #[arg(long)]
    pub out: PathBuf,
    /// First seed; seeds are tried in order until enough episodes succeed.
    #[arg(long, default_value_t = 0)]
    pub seed_start: u64,
    /// Continue a folder that already holds episodes, after its last
    /// episode's seed (without it such a folder is refused).
    #[arg(long)]
    pub resume: bool,
    /// Give up after this many attempts per missing episode (default: 40
    /// for sim_insertion_human, whose demonstrations hold success in about 5 %
    /// of attempts; 3 for the others).
    #[arg(long, value_parser = super::at_least_one)]
    pub max_attempts_per_episode: Option<usize>,
    /// Torquescale of the end-effector scene's welds.
    #[arg(long, default_value_t = DEFAULT_WELD_TORQUESCALE, value_parser = super::positive_f64)]
    pub torquescale: f64,
    /// Iterations of tracking-error compensation of the joint-space replay
    /// (0: ACT's raw replay); kept in each episode's metadata.
    #[arg(long, default_value_t = crate::demos::DEFAULT_TRACKING_ITERATIONS)]
    pub tracking_iterations: usize,
    /// Store images uncompressed (ACT's own files are; about 369 MB per
    /// episode at 480x640).
    #[arg(long)]
    pub uncompressed: bool,
    /// Image height in pixels.
    #[arg(long, default_value_t = 120, value_parser = super::at_least_one)]
    pub height: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 160, value_parser = super::at_least_one)]
    pub width: usize,
    /// Draw shadows.
    #[arg(long)]
    pub shadows: bool,
    /// MSAA samples per pixel (0: off).
    #[arg(long, default_value_t = 0)]
    pub msaa: u32,
}

/// Runs `record`.
pub fn record_episodes(args: &RecordArgs) -> Result<()> {
    let physics = DemoOptions {
        weld_torquescale: args.torquescale,
        tracking_iterations: args.tracking_iterations,
        ..DemoOptions::default()
    };
    let render =
        RenderSettings { height: args.height, width: args.width, shadows: args.shadows, msaa_samples: args.msaa };
    let options = RecordOptions {
        task: args.task,
        episodes: args.episodes,
        out: args.out.clone(),
        seed_start: args.seed_start,
        max_attempts_per_episode: args.max_attempts_per_episode,
        physics,
        render,
        compress: !args.uncompressed,
        resume: args.resume,
        progress: true,
    };
    let report = record(&options)?;
    println!(
        "wrote {} {} episodes ({}) to {} from {} attempts (seeds {}..{}); it holds {}",
        report.written,
        args.task,
        args.task.source.label(),
        args.out.display(),
        report.tried,
        report.first_seed,
        report.next_seed,
        report.found + report.written
    );
    Ok(())
}

/// Options of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// An episode_{i}.hdf5 file.
    #[arg(long)]
    pub episode: PathBuf,
    /// A `.gif` file (an animation that plays in real time), or a folder
    /// (a path without extension) for PNG frames (frame_0000.png, ...).
    #[arg(long)]
    pub out: PathBuf,
    /// Write every k-th frame.
    #[arg(long, default_value_t = 1, value_parser = super::at_least_one)]
    pub every: usize,
    /// Replace an existing `.gif`, or the frames a non-empty folder holds.
    #[arg(long)]
    pub replace: bool,
}

/// Runs `replay`.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    let target = crate::dataset::ReplayTarget::of(&args.out)?;
    let out = match target {
        crate::dataset::ReplayTarget::Gif(_) => guarded_io::Output::file(&args.out),
        crate::dataset::ReplayTarget::PngFolder(_) => guarded_io::Output::folder(&args.out),
    };
    out.replace(args.replace).check()?;
    let (episode, frames) = crate::dataset::replay(&args.episode, &target, args.every, true)?;
    let about = episode
        .metadata
        .as_ref()
        .map_or("no project metadata".to_string(), |m| format!("{} seed {} ({})", m.task_id, m.seed, m.demo_source));
    println!("wrote {frames} frames of {} ({about}) to {}", args.episode.display(), args.out.display());
    Ok(())
}
