//! `train-selector`, `oracle-labels`, `distill-selector`, `export`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::act::kernels::ActKernels;
use crate::execution::ExecutionMode;
use crate::selector::export::{export_to_file, ImageFormat};
use crate::selector::options::{check_candidates, check_weight, query_budget, query_cost, reward_weights};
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
    /// Train to a target mean number of ACT queries per episode instead of a
    /// fixed price: the query cost starts at --query-cost and moves by dual
    /// ascent after every iteration (semi-Markov reward only).
    #[arg(long)]
    pub query_budget: Option<f32>,
    /// Dual ascent's step under --query-budget (default 0.001): the cost
    /// moves by step * (queries - budget) / budget per iteration.
    #[arg(long)]
    pub budget_step: Option<f32>,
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
    /// Control steps from a query to its chunk's arrival in the rollouts:
    /// train for the world the selector is deployed in (0: the world that stops).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u16).range(0..=100))]
    pub latency_steps: u16,
    /// Continue the run in --out (an error when --out holds none).
    #[arg(long)]
    pub resume: bool,
}

/// Runs `train-selector` with ACT on `kernels`: ACT is loaded (and verified) once.
pub fn train_selector(args: &TrainSelectorArgs, kernels: ActKernels) -> Result<()> {
    // Every option is checked before ACT loads.
    let (stage_shaping, exploration_weight) = reward_weights(args.reward, args.stage_shaping, args.exploration_weight)?;
    let (cost, budget) =
        (query_cost(args.reward, args.query_cost)?, query_budget(args.reward, args.query_budget, args.budget_step)?);
    let mut preset = SelectorPreset::load(&args.preset)?;
    preset.iterations = args.iterations.unwrap_or(preset.iterations);
    preset.episodes_per_iteration = args.episodes_per_iteration.unwrap_or(preset.episodes_per_iteration);
    preset.num_envs = args.num_envs.unwrap_or(preset.num_envs);
    preset.hidden_dim = args.hidden.unwrap_or(preset.hidden_dim);
    preset.validate()?;
    let (task, act_dir) = (args.act.task, args.act.dir()?);
    let mut act = weights::load_act(&act_dir, task, args.act.allow_task_mismatch)?;
    act.policy.set_kernels(kernels);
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
    (cfg.query_cost, cfg.query_budget) = (cost, budget);
    if let Some(candidates) = &args.candidates {
        check_candidates(candidates, cfg.selector.chunk_len)?;
        cfg.selector.candidates = candidates.clone();
    }
    cfg.selector.execution = args.execution;
    cfg.latency_steps = usize::from(args.latency_steps);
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
        if let (Some(budget), Some(cost)) = (state.config.query_budget, state.query_cost) {
            println!(
                "train-selector: budget {} queries per episode; last iteration {:.1}; the next cost would be {cost:.5}",
                budget.queries,
                last.queries_per_episode.unwrap_or(f64::NAN)
            );
        }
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
    /// Export a run that is still training (its latest checkpoint).
    #[arg(long)]
    pub while_training: bool,
}

/// Runs `export`: writes the image and reports the greedy agreement between
/// the tch actor, the f32 image and (for q8) the q8 image on the recorded
/// rollout features.
pub fn export(args: &ExportArgs) -> Result<()> {
    let r = export_to_file(&args.selector, args.format, &args.out, args.replace, args.while_training)?;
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

/// Arguments of `upgrade-image`.
#[derive(Debug, Args)]
pub struct UpgradeImageArgs {
    /// The selector image (`.ksel`) from before format version 4.
    #[arg(long)]
    pub image: PathBuf,
    /// The task and the ACT it was trained on.
    #[command(flatten)]
    pub act: super::ActArgs,
    /// Output `.ksel` file (may be --image itself, with --replace).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing --out (only a selector image).
    #[arg(long)]
    pub replace: bool,
}

/// Runs `upgrade-image`.
pub fn upgrade_image(args: &UpgradeImageArgs) -> Result<()> {
    let act_dir = args.act.dir()?;
    let u = crate::selector::upgrade::upgrade_image(
        &args.image,
        args.act.task,
        &act_dir,
        args.act.allow_task_mismatch,
        &args.out,
        args.replace,
    )?;
    println!(
        "upgrade-image: {} (version {}, SHA-256 {}) -> {} (version 4, {} bytes, SHA-256 {}), task {} and ACT {}; \
         the weights are byte for byte the same",
        args.image.display(),
        u.from_version,
        u.from_sha256,
        args.out.display(),
        u.bytes,
        u.to_sha256,
        args.act.task,
        act_dir.display()
    );
    Ok(())
}

/// Arguments of `oracle-labels`.
#[derive(Debug, Args)]
pub struct OracleLabelsArgs {
    #[command(flatten)]
    pub act: super::ActArgs,
    /// Output labels file (JSON, rewritten after every episode).
    #[arg(long)]
    pub out: PathBuf,
    /// N of the base rule `fixed_k<N>_te` that finishes every branch.
    #[arg(long, default_value_t = 50, value_parser = super::at_least_one)]
    pub base: usize,
    /// Episodes (seeds --seed-start ..).
    #[arg(long, default_value_t = 100, value_parser = super::at_least_one)]
    pub episodes: usize,
    /// First seed. Keep labels off the test (100000+) and validation
    /// (200000+) seeds: the default 300000 is the project's label range.
    #[arg(long, default_value_t = 300_000)]
    pub seed_start: u64,
    /// Ensembling decay m (ACT's 0.01).
    #[arg(long, default_value_t = 0.01, value_parser = super::non_negative_f64)]
    pub ensemble_m: f64,
    /// Continue the file in --out (its missing seeds only).
    #[arg(long)]
    pub resume: bool,
}

/// Runs `oracle-labels` with ACT on `kernels`.
pub fn oracle_labels(args: &OracleLabelsArgs, kernels: ActKernels) -> Result<()> {
    use crate::selector::labels::{record, LabelRequest};
    let (task, act_dir) = (args.act.task, args.act.dir()?);
    let mut act = weights::load_act(&act_dir, task, args.act.allow_task_mismatch)?;
    act.policy.set_kernels(kernels);
    println!("numerics: {}", act.policy.fingerprint().summary());
    let request = LabelRequest {
        task,
        base: args.base,
        ensemble_m: args.ensemble_m as f32,
        seed_start: args.seed_start,
        episodes: args.episodes,
        resume: args.resume,
        progress: true,
    };
    let doc = record(&act.policy, &act.sha256, request, &args.out)?;
    let successes = doc.episodes.iter().filter(|e| e.record.success).count();
    println!(
        "oracle-labels: {} episodes ({successes} successes), {} decisions with {} branches each, in {}",
        doc.episodes.len(),
        doc.decisions(),
        doc.candidates.len(),
        args.out.display()
    );
    Ok(())
}

/// Arguments of `distill-selector`.
#[derive(Debug, Args)]
pub struct DistillSelectorArgs {
    #[command(flatten)]
    pub act: super::ActArgs,
    /// Labels files from `oracle-labels`, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub labels: Vec<PathBuf>,
    /// Output run folder (new or empty); `export --selector` reads it.
    #[arg(long)]
    pub out: PathBuf,
    /// Hidden width H.
    #[arg(long, default_value_t = 64, value_parser = super::at_least_one)]
    pub hidden: usize,
    /// Passes over the training decisions.
    #[arg(long, default_value_t = 200, value_parser = super::at_least_one)]
    pub epochs: usize,
    /// Preference for longer k' added to the logits: `b * k'/K`. Larger
    /// spends fewer queries; 0 picks the likeliest success alone.
    #[arg(long, default_value_t = 0.5)]
    pub length_bias: f32,
    /// Add the chunk features to ACT's encoder features.
    #[arg(long)]
    pub chunk_features: bool,
    /// Seed of the initialisation, dropout and minibatch order.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Runs `distill-selector`.
pub fn distill_selector(args: &DistillSelectorArgs) -> Result<()> {
    use crate::selector::distill::{distill, DistillConfig};
    use crate::selector::labels::LabelsDoc;
    let (task, act_dir) = (args.act.task, args.act.dir()?);
    let docs = args.labels.iter().map(|p| LabelsDoc::load(p)).collect::<Result<Vec<_>>>()?;
    let act = weights::load_act(&act_dir, task, args.act.allow_task_mismatch)?;
    let config = act.policy.config();
    let settings = DistillConfig {
        hidden_dim: args.hidden,
        epochs: args.epochs,
        length_bias: args.length_bias,
        chunk_features: args.chunk_features,
        seed: args.seed,
        ..DistillConfig::default()
    };
    let dims = (config.feature_dim() as usize, config.chunk_size as u16);
    let log = distill(&task.to_string(), &act_dir, &act.sha256, dims, &docs, &args.labels, settings, &args.out)?;
    let last = log.epochs.iter().find(|e| e.epoch == log.kept_epoch);
    println!(
        "distill-selector: {} training and {} held-out decisions; kept epoch {} (held-out loss {:?}, miss rate {:?}; \
         always k' = {}: {:?}); export it with `host-harness export --selector {} --format f32 --out IMAGE`",
        log.decisions.0,
        log.decisions.1,
        log.kept_epoch,
        last.and_then(|e| e.holdout_loss),
        last.and_then(|e| e.holdout_miss_rate),
        log.constant_choice.0,
        log.constant_choice.1,
        args.out.display()
    );
    Ok(())
}
