//! `import-lerobot`, `export-lerobot`, `import-dataset`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::lerobot;

/// Options of `import-lerobot`.
#[derive(Debug, Args)]
pub struct ImportLerobotArgs {
    /// A LeRobot ACT policy folder as lerobot 0.6.1's `save_pretrained`
    /// writes it (config.json, model.safetensors, policy_preprocessor.json,
    /// policy_postprocessor.json and their statistics).
    #[arg(long)]
    pub policy: PathBuf,
    /// The ACT checkpoint folder to write (must not hold files); it loads
    /// wherever a command takes `--act`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `import-lerobot`.
pub fn import_lerobot(args: &ImportLerobotArgs) -> Result<()> {
    let imported = lerobot::policy::import(&args.policy, &args.out)?;
    let m = &imported.model;
    println!(
        "imported {} ({} values: parameters and batch-norm statistics): ResNet18 with frozen batch norm, d_model {}, {} encoder / {} decoder / {} CVAE layers, chunk {}, images {}x{}",
        args.policy.display(),
        imported.values,
        m.d_model,
        m.n_encoder_layers,
        m.n_decoder_layers,
        m.n_vae_encoder_layers,
        m.chunk_size,
        m.image_height,
        m.image_width
    );
    println!("normalisation: {:?}", imported.norm_map);
    let o = &imported.origin;
    println!("keys: state {}, camera {}, action {}", o.state_key, o.image_key, o.action_key);
    if o.n_action_steps != m.chunk_size {
        println!(
            "LeRobot executes {} actions per chunk: evaluate `fixed_k{}` to run it as LeRobot does",
            o.n_action_steps, o.n_action_steps
        );
    }
    if let Some(c) = o.temporal_ensemble_coeff {
        println!(
            "LeRobot runs it with temporal ensembling (coefficient {c}): evaluate `temporal_ensemble` with `--ensemble-m {c}`"
        );
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Options of `export-lerobot`.
#[derive(Debug, Args)]
pub struct ExportLerobotArgs {
    /// An ACT checkpoint folder with the ResNet18 backbone (imported, or trained by `train-act`).
    #[arg(long)]
    pub act: PathBuf,
    /// The LeRobot policy folder to write (must not hold files); load it
    /// with `ACTPolicy.from_pretrained` and `make_pre_post_processors(...,
    /// pretrained_path=...)`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `export-lerobot`.
pub fn export_lerobot(args: &ExportLerobotArgs) -> Result<()> {
    lerobot::policy::export(&args.act, &args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Options of `import-dataset`.
#[derive(Debug, Args)]
pub struct ImportDatasetArgs {
    /// A LeRobot v3 dataset folder (meta/info.json, meta/episodes/, data/, videos/).
    #[arg(long)]
    pub lerobot: PathBuf,
    /// The folder of episode_{i}.hdf5 files to write (must not hold files); `train-act --data` reads it.
    #[arg(long)]
    pub out: PathBuf,
    /// The camera feature (stored as video).
    #[arg(long, default_value = "observation.images.top")]
    pub image_key: String,
    /// The joint-state feature (14 values).
    #[arg(long, default_value = "observation.state")]
    pub state_key: String,
    /// The action feature (14 values).
    #[arg(long, default_value = "action")]
    pub action_key: String,
}

/// Runs `import-dataset`.
pub fn import_dataset(args: &ImportDatasetArgs) -> Result<()> {
    let keys = lerobot::dataset::Keys {
        state: args.state_key.clone(),
        action: args.action_key.clone(),
        image: args.image_key.clone(),
        ..Default::default()
    };
    let bar = crate::progress::bar(0, "episodes");
    let report = lerobot::dataset::import(&args.lerobot, &args.out, &keys, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    println!(
        "imported {} episodes, {} frames ({}x{} {} video at {} fps, qvel {}) into {}",
        report.episodes,
        report.frames,
        report.image.0,
        report.image.1,
        report.codec,
        report.fps,
        if report.velocity { "from the dataset" } else { "zero: the dataset has none" },
        args.out.display()
    );
    Ok(())
}
