//! The simulation subcommands of the `host-harness` binary.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{ensure, Context, Result};
use clap::Args;
use host_harness::dataset::{episode_file_name, read_episode, write_episode, Episode, EpisodeMetadata};
use host_harness::demos::{DemoGenerator, DemoOptions, Demonstration};
use host_harness::sim;
use host_harness::sim::ee::DEFAULT_WELD_TORQUESCALE;
use host_harness::sim::env::{AlohaEnv, EnvConfig, RenderSettings};
use host_harness::sim::task::{DemoSource, Task, TaskId};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

/// Options of `scripted-eval`.
#[derive(Debug, Args)]
pub struct ScriptedEvalArgs {
    /// Task id: sim_transfer_cube_scripted, sim_insertion_scripted, sim_transfer_cube_human or sim_insertion_human.
    #[arg(long)]
    pub task: TaskId,
    /// Number of episodes (seeds seed-start .. seed-start + episodes).
    #[arg(long, default_value_t = 100)]
    pub episodes: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed_start: u64,
    /// Torquescale of the end-effector scene's welds.
    #[arg(long, default_value_t = DEFAULT_WELD_TORQUESCALE)]
    pub torquescale: f64,
    /// Iterations of tracking-error compensation of the joint-space replay
    /// (0: ACT's raw replay).
    #[arg(long, default_value_t = host_harness::demos::DEFAULT_TRACKING_ITERATIONS)]
    pub tracking_iterations: usize,
    /// Results folder; the file is `<results>/<task id>/scripted.json`.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
}

/// What `scripted-eval` writes.
#[derive(Debug, Serialize)]
struct ScriptedEvalReport {
    task: String,
    demo_source: &'static str,
    episodes: u64,
    seed_start: u64,
    weld_torquescale: f64,
    tracking_iterations: usize,
    success_rate: f64,
    held_success_rate: f64,
    /// Success of the end-effector rollouts before the joint-space replay.
    ee_rollout_success_rate: f64,
    /// Mean over episodes of the replay's largest arm-joint tracking error (rad).
    mean_max_tracking_error_rad: f64,
    max_reward_per_episode: Vec<u8>,
    longest_run_at_4_per_episode: Vec<usize>,
    seconds: f64,
}

/// A progress bar of `n` steps labelled `what`.
pub fn progress(n: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(n);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Writes `value` as pretty JSON to `path`, creating its folder.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

/// The 1-minute load average (Linux `/proc/loadavg`), kept in benchmark
/// reports: other work on the machine slows every number in them.
pub fn load_average_1min() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Runs `scripted-eval`.
pub fn scripted_eval(args: &ScriptedEvalArgs) -> Result<()> {
    let options = DemoOptions {
        weld_torquescale: args.torquescale,
        tracking_iterations: args.tracking_iterations,
        ..DemoOptions::default()
    };
    let mut generator = DemoGenerator::new(args.task, options)?;
    let bar = progress(args.episodes, &args.task.to_string());
    let start = Instant::now();
    let (mut max_rewards, mut runs, mut ee_ok, mut tracking) = (Vec::new(), Vec::new(), 0usize, 0.0);
    for seed in args.seed_start..args.seed_start + args.episodes {
        let demo = generator.generate(seed)?;
        max_rewards.push(demo.tracker.max_reward);
        runs.push(demo.tracker.longest_run_at_max);
        ee_ok += usize::from(demo.ee_max_reward == Some(4));
        tracking += demo.tracking_error.unwrap_or(0.0);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let n = args.episodes.max(1) as f64;
    let report = ScriptedEvalReport {
        task: args.task.to_string(),
        demo_source: args.task.source.label(),
        episodes: args.episodes,
        seed_start: args.seed_start,
        weld_torquescale: args.torquescale,
        tracking_iterations: args.tracking_iterations,
        success_rate: max_rewards.iter().filter(|&&r| r == 4).count() as f64 / n,
        held_success_rate: runs.iter().filter(|&&r| r >= host_harness::sim::reward::HELD_STEPS).count() as f64 / n,
        ee_rollout_success_rate: ee_ok as f64 / n,
        mean_max_tracking_error_rad: tracking / n,
        max_reward_per_episode: max_rewards,
        longest_run_at_4_per_episode: runs,
        seconds: start.elapsed().as_secs_f64(),
    };
    let path = args.results.join(&report.task).join("scripted.json");
    write_json(&path, &report)?;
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

/// Image options shared by `record` and `render`.
#[derive(Debug, Args, Clone, Copy)]
pub struct ImageArgs {
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    pub height: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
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

/// Options of `record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Task id (e.g. sim_transfer_cube_scripted, sim_insertion_human).
    #[arg(long)]
    pub task: TaskId,
    /// Number of successful episodes to write.
    #[arg(long)]
    pub episodes: usize,
    /// Output folder for episode_{i}.hdf5.
    #[arg(long)]
    pub out: PathBuf,
    /// First seed; seeds are tried in order until enough episodes succeed.
    #[arg(long, default_value_t = 0)]
    pub seed_start: u64,
    /// Give up after this many attempts per requested episode (default: 40
    /// for sim_insertion_human, whose demonstrations hold success in about 5 %
    /// of attempts; 3 for the others).
    #[arg(long)]
    pub max_attempts_per_episode: Option<usize>,
    /// Torquescale of the end-effector scene's welds.
    #[arg(long, default_value_t = DEFAULT_WELD_TORQUESCALE)]
    pub torquescale: f64,
    /// Iterations of tracking-error compensation of the joint-space replay
    /// (0: ACT's raw replay); kept in each episode's metadata.
    #[arg(long, default_value_t = host_harness::demos::DEFAULT_TRACKING_ITERATIONS)]
    pub tracking_iterations: usize,
    /// Store images gzip-compressed (h5py reads them; ACT's own files are uncompressed).
    #[arg(long)]
    pub compress: bool,
    #[command(flatten)]
    pub image: ImageArgs,
}

/// Parses a task id (`sim_insertion_scripted`) or a bare task name (`sim_insertion`).
pub fn parse_task(s: &str) -> Result<Task> {
    if let Some(task) = Task::ALL.iter().find(|t| t.name() == s) {
        return Ok(*task);
    }
    Ok(s.parse::<TaskId>()?.task)
}

/// Attempts per requested episode before `record` gives up: about twice the
/// attempts a held success needs (1 / `held_success_rate` of
/// `results/<task>/scripted.json`; 19 per demonstration were measured on
/// sim_insertion_human).
fn default_attempts_per_episode(task: TaskId) -> usize {
    match (task.task, task.source) {
        (Task::Insertion, DemoSource::HumanProxy) => 40,
        _ => 3,
    }
}

/// Runs `record`: keeps episodes whose replay reached reward 4 and held it
/// for 10 steps.
pub fn record(args: &RecordArgs) -> Result<()> {
    ensure!(args.episodes > 0, "--episodes must be positive");
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let physics = DemoOptions {
        weld_torquescale: args.torquescale,
        tracking_iterations: args.tracking_iterations,
        ..DemoOptions::default()
    };
    let rendering = DemoOptions { render: Some(args.image.settings()), ..physics };
    // Physics-only first: rendering is the slow part, so failures are not rendered.
    let mut checker = DemoGenerator::new(args.task, physics)?;
    let mut renderer = DemoGenerator::new(args.task, rendering)?;
    let generator_params = match args.task.source {
        DemoSource::Scripted => "{}".to_string(),
        DemoSource::HumanProxy => serde_json::to_string(&physics.human)?,
    };
    let bar = progress(args.episodes as u64, &format!("{} -> {}", args.task, args.out.display()));
    let per_episode = args.max_attempts_per_episode.unwrap_or(default_attempts_per_episode(args.task));
    let max_attempts = args.episodes * per_episode.max(1);
    let (mut kept, mut tried) = (0usize, 0usize);
    let mut seed = args.seed_start;
    while kept < args.episodes {
        ensure!(
            tried < max_attempts,
            "only {kept} of {} episodes succeeded in {tried} attempts (seeds {}..{seed}); the {kept} written are \
             kept. Record the rest into another folder with --seed-start {seed}, or raise \
             --max-attempts-per-episode (now {per_episode})",
            args.episodes,
            args.seed_start
        );
        tried += 1;
        let probe = checker.generate(seed)?;
        if probe.held_success() {
            let demo = renderer.replay(seed, &probe.objects, &probe.action)?;
            ensure!(
                demo.rewards == probe.rewards,
                "seed {seed}: the rendered replay diverged from the physics-only one"
            );
            let episode = to_episode(&demo, &physics, &generator_params)?;
            write_episode(&args.out.join(episode_file_name(kept)), &episode, args.compress)?;
            kept += 1;
            bar.inc(1);
        }
        seed += 1;
    }
    bar.finish_and_clear();
    println!(
        "wrote {kept} {} episodes ({}) to {} from {tried} attempts (seeds {}..{})",
        args.task,
        args.task.source.label(),
        args.out.display(),
        args.seed_start,
        seed
    );
    Ok(())
}

/// Converts a rendered demonstration to a dataset episode with metadata.
/// `options` are the generator's (their torquescale and tracking iterations
/// go into the metadata).
pub fn to_episode(demo: &Demonstration, options: &DemoOptions, generator_params: &str) -> Result<Episode> {
    let render = demo.render.context("the demonstration has no images")?;
    let f32_rows = |rows: &[[f64; 14]]| rows.iter().map(|r| r.map(|v| v as f32)).collect::<Vec<_>>();
    Ok(Episode {
        qpos: f32_rows(&demo.qpos),
        qvel: f32_rows(&demo.qvel),
        action: f32_rows(&demo.action),
        height: render.height,
        width: render.width,
        images: demo.images.clone(),
        metadata: Some(EpisodeMetadata {
            task_id: demo.task_id.to_string(),
            seed: demo.seed,
            demo_source: demo.task_id.source.label().to_string(),
            render,
            weld_torquescale: options.weld_torquescale,
            generator_params: generator_params.to_string(),
            max_reward: demo.tracker.max_reward,
            held_success: demo.held_success(),
            tracking_iterations: Some(options.tracking_iterations as u64),
        }),
    })
}

/// Renders the reset state of `task` for `seed` to a PNG.
pub fn render_task(task: Task, seed: u64, image: &ImageArgs, out: &Path) -> Result<()> {
    let config = EnvConfig { render: image.settings(), ..EnvConfig::default() };
    let mut env = AlohaEnv::new(task, config)?;
    env.reset(seed)?;
    let rgb = env.render_top()?;
    sim::image::write_png(out, rgb, image.height, image.width)?;
    println!("wrote {} ({task}, seed {seed}, {}x{} top)", out.display(), image.height, image.width);
    Ok(())
}

/// Options of `replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// An episode_{i}.hdf5 file.
    #[arg(long)]
    pub episode: PathBuf,
    /// A `.gif` file (an animation that plays in real time), or a folder for
    /// PNG frames (frame_0000.png, ...).
    #[arg(long)]
    pub out: PathBuf,
    /// Write every k-th frame.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
}

/// Runs `replay`: writes the episode's `top` frames as PNGs or as a GIF.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    ensure!(args.every > 0, "--every must be positive");
    let episode = read_episode(&args.episode, None)?;
    let frames: Vec<usize> = (0..episode.len()).step_by(args.every).collect();
    if args.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif")) {
        let images: Vec<&[u8]> = frames.iter().map(|&t| episode.frame(t)).collect();
        // 50 Hz control: each shown frame stands for `every` steps of 20 ms.
        let delay_ms = (sim::task::CONTROL_DT * 1000.0 * args.every as f64).round() as u32;
        sim::image::write_gif(&args.out, &images, episode.height, episode.width, delay_ms)?;
    } else {
        std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
        let bar = progress(frames.len() as u64, "frames");
        for &t in &frames {
            let path = args.out.join(format!("frame_{t:04}.png"));
            sim::image::write_png(&path, episode.frame(t), episode.height, episode.width)?;
            bar.inc(1);
        }
        bar.finish_and_clear();
    }
    let about = episode
        .metadata
        .as_ref()
        .map_or("no project metadata".to_string(), |m| format!("{} seed {} ({})", m.task_id, m.seed, m.demo_source));
    println!("wrote {} frames of {} ({about}) to {}", frames.len(), args.episode.display(), args.out.display());
    Ok(())
}

/// Options of `bench env`.
#[derive(Debug, Args)]
pub struct BenchEnvArgs {
    /// Control steps of the physics-only measurement per task.
    #[arg(long, default_value_t = 4000)]
    pub physics_steps: usize,
    /// Control steps of each rendering measurement per task.
    #[arg(long, default_value_t = 200)]
    pub render_steps: usize,
    /// Output JSON file.
    #[arg(long, default_value = "results/bench/env.json")]
    pub out: PathBuf,
    /// Also write the replayed object poses and actions per task here (JSON),
    /// so that a peer simulator can replay the same episode.
    #[arg(long)]
    pub actions_out: Option<PathBuf>,
}

/// One task's measurements.
#[derive(Debug, Serialize)]
struct TaskBench {
    task: &'static str,
    physics_only_control_steps_per_s: f64,
    render_top_every_step_120x160_control_steps_per_s: f64,
    render_top_every_step_480x640_control_steps_per_s: f64,
    render_top_every_step_480x640_shadows_msaa4_control_steps_per_s: f64,
    /// Issue 7's measured gym-aloha physics-only rate (not measured in this
    /// run; `cargo xtask bench-peers` measures it beside this one).
    reference_gym_aloha_physics_only_control_steps_per_s: f64,
    physics_only_ratio_to_reference: f64,
}

/// The episode a measurement replays: object qpos at reset (7 per object)
/// and the demonstration's 14-D actions.
#[derive(Debug, Serialize)]
struct BenchEpisode {
    objects: Vec<f64>,
    actions: Vec<[f64; 14]>,
}

/// The replayed episode of `task`: seed 0's scripted demonstration (real
/// actions, so contacts are part of the cost).
fn bench_episode(task: Task) -> Result<BenchEpisode> {
    let mut gen = DemoGenerator::new(TaskId { task, source: DemoSource::Scripted }, DemoOptions::default())?;
    let demo = gen.generate(0)?;
    Ok(BenchEpisode { objects: demo.objects, actions: demo.action })
}

/// What `bench env` writes.
#[derive(Debug, Serialize)]
struct EnvBench {
    note: &'static str,
    substeps_per_control_step: usize,
    cpus: usize,
    /// Load average when the run started (`null` off Linux).
    load_average_1min_at_start: Option<f64>,
    tasks: Vec<TaskBench>,
}

/// Control steps per second of `steps` steps of a scripted transfer-like
/// motion, rendering `top` after every step when `render` is set.
fn measure(task: Task, demo: &BenchEpisode, render: Option<RenderSettings>, steps: usize) -> Result<f64> {
    let config = EnvConfig { render: render.unwrap_or_default(), ..EnvConfig::default() };
    let mut env = AlohaEnv::new(task, config)?;
    env.reset_with_objects(&demo.objects)?;
    if render.is_some() {
        env.render_top()?; // the first frame uploads meshes and textures
    }
    let start = Instant::now();
    for t in 0..steps {
        if env.done() {
            env.reset_with_objects(&demo.objects)?;
        }
        env.step(&demo.actions[t % demo.actions.len()])?;
        if render.is_some() {
            env.render_top()?;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// Runs `bench env`.
pub fn bench_env(args: &BenchEnvArgs) -> Result<()> {
    let load_at_start = load_average_1min();
    let mut tasks = Vec::new();
    let mut episodes = serde_json::Map::new();
    for task in Task::ALL {
        let reference = match task {
            Task::TransferCube => 1660.0,
            Task::Insertion => 1285.0,
        };
        let demo = bench_episode(task)?;
        let physics = measure(task, &demo, None, args.physics_steps)?;
        let small = measure(task, &demo, Some(RenderSettings::plain(120, 160)), args.render_steps)?;
        let large = measure(task, &demo, Some(RenderSettings::plain(480, 640)), args.render_steps)?;
        let shipped = RenderSettings { shadows: true, msaa_samples: 4, ..RenderSettings::plain(480, 640) };
        let shipped = measure(task, &demo, Some(shipped), (args.render_steps / 4).max(10))?;
        episodes.insert(task.name().to_string(), serde_json::to_value(&demo)?);
        println!(
            "{task}: physics {physics:.0} steps/s ({:.2}x gym-aloha's 1660/1285 reference), render every step: 120x160 {small:.1}, 480x640 {large:.1}, 480x640 shadows+MSAA4 {shipped:.1} steps/s",
            physics / reference
        );
        tasks.push(TaskBench {
            task: task.name(),
            physics_only_control_steps_per_s: physics,
            render_top_every_step_120x160_control_steps_per_s: small,
            render_top_every_step_480x640_control_steps_per_s: large,
            render_top_every_step_480x640_shadows_msaa4_control_steps_per_s: shipped,
            reference_gym_aloha_physics_only_control_steps_per_s: reference,
            physics_only_ratio_to_reference: physics / reference,
        });
    }
    if let Some(path) = &args.actions_out {
        write_json(path, &episodes)?;
    }
    let report = EnvBench {
        note: "Rust side; the reference rates are issue 7's gym-aloha measurements, not this run's (`cargo xtask bench-peers` measures gym-aloha beside this run: results/bench/peers.json). Renders use the plain settings (no shadows, no MSAA) unless named.",
        substeps_per_control_step: host_harness::sim::task::PHYSICS_SUBSTEPS,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        load_average_1min_at_start: load_at_start,
        tasks,
    };
    write_json(&args.out, &report)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Options of `train-act`.
#[derive(Debug, Args)]
pub struct TrainActArgs {
    /// Task id the data was recorded for (checked against the episodes' metadata).
    #[arg(long)]
    pub task: TaskId,
    /// Preset name (smoke, cpu, paper) or path to a preset TOML file.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// Folder of episode_{i}.hdf5 files.
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder (`last/` and `best/` checkpoints).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in `--out` from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start from this checkpoint's weights (same architecture) instead of
    /// a fresh initialisation; recorded in the checkpoint's config.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// Override: training length in steps.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Override: batch size.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Override: learning rate (backbone included).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Override: seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Store checkpoint weights as f16.
    #[arg(long)]
    pub f16: bool,
    /// Train on CUDA when available.
    #[arg(long)]
    pub cuda: bool,
}

/// Runs `train-act`.
pub fn train_act(args: &TrainActArgs) -> Result<()> {
    use host_harness::act::{train, Preset};
    let mut preset = Preset::load(&args.preset)?;
    if let Some(steps) = args.steps {
        preset.train.max_steps = Some(steps);
    }
    if let Some(b) = args.batch_size {
        preset.train.batch_size = b;
    }
    if let Some(lr) = args.lr {
        preset.train.lr = lr;
        preset.train.lr_backbone = lr;
    }
    if let Some(seed) = args.seed {
        preset.train.seed = seed;
    }
    preset.train.f16_weights |= args.f16;
    preset.train.validate()?;
    let m = &preset.model;
    let data = train::DataSet::load(&args.data, m.image_height as usize, m.image_width as usize)?;
    ensure!(
        data.task.is_empty() || data.task == args.task.to_string(),
        "{} holds {} episodes, not {}",
        args.data.display(),
        data.task,
        args.task
    );
    let device = if args.cuda { tch::Device::cuda_if_available() } else { tch::Device::Cpu };
    let options = train::TrainOptions {
        preset: preset.clone(),
        out_dir: Some(args.out.clone()),
        resume: args.resume,
        device,
        progress: true,
        init_from: args.init.clone(),
    };
    let report = train::train(&data, &options)?;
    println!(
        "{}: {} steps ({:.3} s/step), {} train / {} val episodes, best val loss {} at step {} -> {}",
        args.task,
        report.state.step,
        report.seconds_per_step,
        report.train_episodes.len(),
        report.val_episodes.len(),
        report.state.best_val_loss.map_or("-".into(), |v| format!("{v:.4}")),
        report.state.best_step.map_or("-".into(), |s| s.to_string()),
        args.out.join(train::BEST_DIR).display()
    );
    Ok(())
}

/// Options of `ship-act`.
#[derive(Debug, Args)]
pub struct ShipActArgs {
    /// Trained checkpoint folder (e.g. `<run>/best`).
    #[arg(long)]
    pub act: PathBuf,
    /// Where the shipped copy goes (e.g. `weights/act/<task>`).
    #[arg(long)]
    pub out: PathBuf,
    /// Largest allowed weights file, in MB (10^6 bytes).
    #[arg(long, default_value_t = 12.0)]
    pub max_mb: f64,
}

/// Runs `ship-act`: saves the checkpoint with f16 weights (config, data
/// seeds and validation loss kept), then checks the file size and that the
/// reloaded f16 policy's chunk stays within 1e-2 rad of the f32 one on a
/// random observation.
pub fn ship_act(args: &ShipActArgs) -> Result<()> {
    use host_harness::act::policy::{ActPolicy, WeightStorage};
    let (policy, mut info) = ActPolicy::load(&args.act, tch::Device::Cpu)?;
    info.weights = WeightStorage::F16;
    policy.save(&args.out, &info)?;
    let weights = args.out.join(host_harness::act::policy::WEIGHTS_FILE);
    let mb = std::fs::metadata(&weights)?.len() as f64 / 1e6;
    ensure!(mb <= args.max_mb, "{} is {mb:.1} MB, over the {} MB limit", weights.display(), args.max_mb);
    let (shipped, _) = ActPolicy::load(&args.out, tch::Device::Cpu)?;
    let c = policy.config();
    let (h, w) = (c.image_height as usize, c.image_width as usize);
    let frame: Vec<u8> = (0..h * w * 3).map(|i| (i * 31 % 251) as u8).collect();
    let qpos = [[0.1f64; 14]];
    let a = policy.infer_frames(&qpos, &[&frame])?.chunk(0);
    let b = shipped.infer_frames(&qpos, &[&frame])?.chunk(0);
    let worst = a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    ensure!(worst < 1e-2, "the f16 copy moves an action by {worst:.4} rad");
    println!(
        "ship-act: {} ({mb:.2} MB f16, step {}, val loss {:?}); largest action change from f16 {worst:.2e} rad",
        args.out.display(),
        info.step,
        info.val_loss
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `record`'s default budget covers the measured demonstration rates:
    /// at least the expected attempts per held success, for every task.
    #[test]
    fn default_attempt_budget_covers_measured_held_rates() {
        for task in Task::ALL {
            for source in [DemoSource::Scripted, DemoSource::HumanProxy] {
                let id = TaskId { task, source };
                let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../results/{id}/scripted.json"));
                let text = std::fs::read_to_string(&path).unwrap();
                let json: serde_json::Value = serde_json::from_str(&text).unwrap();
                let held = json["held_success_rate"].as_f64().unwrap();
                let needed = 1.0 / held;
                let budget = default_attempts_per_episode(id) as f64;
                assert!(budget >= needed, "{id}: budget {budget} < {needed:.1} attempts per held success");
            }
        }
    }
}
