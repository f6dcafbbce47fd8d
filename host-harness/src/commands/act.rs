//! `train-act`, `ship-act`.

use std::path::PathBuf;

use anyhow::{ensure, Result};
use clap::Args;

use crate::act::{train, Preset};
use crate::sim::task::TaskId;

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
    #[arg(long, value_parser = super::at_least_one)]
    pub steps: Option<usize>,
    /// Override: batch size.
    #[arg(long, value_parser = super::at_least_one)]
    pub batch_size: Option<usize>,
    /// Override: learning rate (backbone included).
    #[arg(long, value_parser = super::positive_f64)]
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

/// Runs `train-act` (its validation loss on `kernels`).
pub fn train_act(args: &TrainActArgs, kernels: crate::act::kernels::ActKernels) -> Result<()> {
    // Before the data loads: a new run never writes into a folder a user keeps files in.
    guarded_io::Output::folder(&args.out).resume(args.resume).check()?;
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
        kernels,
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
    /// Where the shipped copy goes (e.g. `weights/act/<task>`); must not
    /// hold a checkpoint yet.
    #[arg(long)]
    pub out: PathBuf,
    /// Largest allowed weights file, in MB (10^6 bytes).
    #[arg(long, default_value_t = 12.0, value_parser = super::positive_f64)]
    pub max_mb: f64,
}

/// Runs `ship-act`.
pub fn ship_act(args: &ShipActArgs) -> Result<()> {
    let r = crate::act::ship::ship_act(&args.act, &args.out, args.max_mb)?;
    println!(
        "ship-act: {} ({:.2} MB f16, step {}, val loss {}); largest action change from f16 {:.2e} rad",
        args.out.display(),
        r.megabytes,
        r.step,
        r.val_loss.map_or("-".to_string(), |v| format!("{v:.4}")),
        r.worst_action_change
    );
    Ok(())
}
