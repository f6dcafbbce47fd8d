//! `train-selector`, `export`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::execution::ExecutionMode;
use crate::selector::export::{export_to_file, ImageFormat};
use crate::selector::options::{check_candidates, check_weight, query_cost, reward_weights};
use crate::selector::preset::SelectorPreset;
use crate::selector::train::{train, RewardKind, SelectorTrainConfig};
use crate::weights;

/// Arguments of `train-selector`.
#[derive(Debug, Args)]
pub struct TrainSelectorArgs {
    #[command(flatten)]
    pub act: super::ActArgs,
    /// Output folder (checkpoint after every iteration).
    #[arg(long)]
    pub out: PathBuf,
    /// Preset: smoke, cpu or paper (host-harness/presets/selector), or a
    /// TOML file; the flags below override it.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// Override: PPO iterations (the paper: 200).
    #[arg(long, value_parser = super::at_least_one)]
    pub iterations: Option<usize>,
    /// Override: episodes per iteration (the paper: 50).
    #[arg(long, value_parser = super::at_least_one)]
    pub episodes_per_iteration: Option<usize>,
    /// Override: environments run side by side.
    #[arg(long, value_parser = super::at_least_one)]
    pub num_envs: Option<usize>,
    /// Override: hidden width H (the paper: 512).
    #[arg(long, value_parser = super::at_least_one)]
    pub hidden: Option<usize>,
    /// Reward: the paper's, or the semi-Markov task reward.
    #[arg(long, value_enum, default_value_t = RewardKind::Paper)]
    pub reward: RewardKind,
    /// Candidate chunk lengths k', ascending and comma-separated (default:
    /// the paper's 1,30,50,70,90,100).
    #[arg(long, value_delimiter = ',')]
    pub candidates: Option<Vec<u16>>,
    /// Override: PPO's entropy-bonus weight (default 0.01, CleanRL's);
    /// larger keeps the policy exploring longer.
    #[arg(long, value_parser = super::non_negative_f64)]
    pub ent_coef: Option<f64>,
    /// Weight of the potential-based stage shaping added to the semi-Markov
    /// reward (default 0: off): `w * (gamma^k' * Phi' - Phi)`, Phi the best
    /// stage reached over 4. Denser signal, same optimal selector.
    #[arg(long)]
    pub stage_shaping: Option<f32>,
    /// Override: weight of the paper reward's exploration term (the paper: 0.5).
    #[arg(long)]
    pub exploration_weight: Option<f32>,
    /// The semi-Markov reward's cost per ACT query (default 0.005, against a
    /// success bonus of 1); smaller buys more queries for a success.
    #[arg(long)]
    pub query_cost: Option<f32>,
    /// How the chosen k' actions run: plain (the newest chunk's actions) or
    /// ensembled (each target averages every buffered chunk that covers the
    /// step, ACT's temporal-ensembling weights; the MCU keeps 4 chunks).
    #[arg(long, value_enum, default_value_t = ExecutionMode::Plain)]
    pub execution: ExecutionMode,
    /// Add the chunk features (per candidate: predicted joint speed at the
    /// cut, gripper change near it, distance from the chunk's start) to
    /// ACT's encoder features.
    #[arg(long)]
    pub chunk_features: bool,
    /// Training seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Continue the run in --out (an error when --out holds none).
    #[arg(long)]
    pub resume: bool,
}

/// Runs `train-selector`: ACT is loaded (and verified) once.
pub fn train_selector(args: &TrainSelectorArgs) -> Result<()> {
    let (stage_shaping, exploration_weight) = reward_weights(args.reward, args.stage_shaping, args.exploration_weight)?;
    let mut preset = SelectorPreset::load(&args.preset)?;
    preset.iterations = args.iterations.unwrap_or(preset.iterations);
    preset.episodes_per_iteration = args.episodes_per_iteration.unwrap_or(preset.episodes_per_iteration);
    preset.num_envs = args.num_envs.unwrap_or(preset.num_envs);
    preset.hidden_dim = args.hidden.unwrap_or(preset.hidden_dim);
    preset.validate()?;
    let (task, act_dir) = (args.act.task, args.act.dir()?);
    let act = weights::load_act(&act_dir, task, args.act.allow_task_mismatch)?;
    let config = act.policy.config();
    let mut cfg =
        SelectorTrainConfig::new(config.feature_dim() as usize, preset.iterations, preset.episodes_per_iteration);
    cfg.selector.hidden_dim = preset.hidden_dim;
    cfg.selector.chunk_len = config.chunk_size as u16;
    cfg.num_envs = preset.num_envs;
    cfg.warmup_episodes = preset.warmup_episodes;
    cfg.reward = args.reward;
    cfg.seed = args.seed;
    if let Some(ent_coef) = args.ent_coef {
        check_weight("--ent-coef", ent_coef)?;
        cfg.ppo.ent_coef = ent_coef;
    }
    (cfg.stage_shaping, cfg.exploration_weight) = (stage_shaping, exploration_weight);
    cfg.query_cost = query_cost(args.reward, args.query_cost)?;
    if let Some(candidates) = &args.candidates {
        check_candidates(candidates, cfg.selector.chunk_len)?;
        cfg.selector.candidates = candidates.clone();
    }
    cfg.selector.execution = args.execution;
    cfg.selector.chunk_features = args.chunk_features;
    cfg.selector.input_dim =
        config.feature_dim() as usize + cfg.selector.profile().features.chunk_inputs(cfg.selector.candidates.len());
    let state = train(task, &act.policy, &act_dir, &args.out, cfg, args.resume, true)?;
    if let Some(last) = state.log.last() {
        println!(
            "train-selector: {} iterations; last: return {:.2}, success {:.0}%, mean k' {:.1}",
            state.iteration,
            last.mean_return,
            100.0 * last.success_rate,
            last.mean_k
        );
    }
    Ok(())
}

/// Arguments of `export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Selector checkpoint folder (from train-selector).
    #[arg(long)]
    pub selector: PathBuf,
    /// Image format.
    #[arg(long, value_enum)]
    pub format: ImageFormat,
    /// Output `.ksel` file.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing --out (the flag every command uses for this).
    #[arg(long)]
    pub replace: bool,
}

/// Runs `export`: writes the image and reports the greedy agreement between
/// the tch actor, the f32 image and (for q8) the q8 image on the recorded
/// rollout features.
pub fn export(args: &ExportArgs) -> Result<()> {
    let r = export_to_file(&args.selector, args.format, &args.out, args.replace)?;
    println!(
        "export: tch vs selector-core f32 pick the same k' on {:.2}% of {} recorded decisions",
        100.0 * r.f32_agrees_with_tch,
        r.decisions
    );
    if args.format == ImageFormat::Q8 {
        println!("export: q8 vs f32 agree on {:.2}%", 100.0 * r.image_agrees_with_f32);
    }
    println!("export: wrote {} ({} bytes)", args.out.display(), r.bytes);
    Ok(())
}
