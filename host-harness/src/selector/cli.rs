//! `train-selector` and `export`.

use std::path::PathBuf;

use anyhow::{bail, ensure, Result};
use clap::{Args, ValueEnum};

use super::export::{export_f32, export_q8};
use super::preset::SelectorPreset;
use super::train::{load, train, RewardKind, SelectorTrainConfig};
use crate::act::policy::ActPolicy;
use crate::sim::task::TaskId;

/// Arguments of `train-selector`.
#[derive(Debug, Args)]
pub struct TrainSelectorArgs {
    /// Task id.
    #[arg(long)]
    pub task: TaskId,
    /// The frozen ACT checkpoint folder.
    #[arg(long)]
    pub act: PathBuf,
    /// Output folder (checkpoint after every iteration).
    #[arg(long)]
    pub out: PathBuf,
    /// Preset: smoke, cpu or paper (host-harness/presets/selector), or a
    /// TOML file; the flags below override it.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// Override: PPO iterations (the paper: 200).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Override: episodes per iteration (the paper: 50).
    #[arg(long)]
    pub episodes_per_iteration: Option<usize>,
    /// Override: environments run side by side.
    #[arg(long)]
    pub num_envs: Option<usize>,
    /// Override: hidden width H (the paper: 512).
    #[arg(long)]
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
    #[arg(long)]
    pub ent_coef: Option<f64>,
    /// Weight of the potential-based stage shaping added to the semi-Markov
    /// reward (default 0: off): `w * (gamma^k' * Phi' - Phi)`, Phi the best
    /// stage reached over 4. Denser signal, same optimal selector.
    #[arg(long)]
    pub stage_shaping: Option<f32>,
    /// Override: weight of the paper reward's exploration term (the paper: 0.5).
    #[arg(long)]
    pub exploration_weight: Option<f32>,
    /// Training seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Continue the run in --out.
    #[arg(long)]
    pub resume: bool,
}

/// Checks a candidate set: 1 to [`selector_core::MAX_CANDIDATES`] values,
/// strictly ascending, each in `1..=chunk_len`.
///
/// # Errors
/// Says which rule the set breaks.
pub fn check_candidates(candidates: &[u16], chunk_len: u16) -> Result<()> {
    let max = selector_core::MAX_CANDIDATES;
    ensure!((1..=max).contains(&candidates.len()), "--candidates needs 1 to {max} values, got {}", candidates.len());
    ensure!(candidates.windows(2).all(|w| w[0] < w[1]), "--candidates must be strictly ascending: {candidates:?}");
    ensure!(
        candidates.iter().all(|&k| (1..=chunk_len).contains(&k)),
        "--candidates must lie in 1..={chunk_len} (ACT's chunk length): {candidates:?}"
    );
    Ok(())
}

/// Checks that a weight flag's value is finite and not negative.
fn check_weight(flag: &str, value: f64) -> Result<()> {
    ensure!(value.is_finite() && value >= 0.0, "{flag} must be a finite number >= 0, got {value}");
    Ok(())
}

/// The reward weights a run uses: `(stage shaping, exploration weight)`,
/// from the flags or their defaults (0, and the paper's 0.5).
///
/// # Errors
/// A weight that is negative or not finite, or one given for the reward
/// that does not use it.
pub fn reward_weights(reward: RewardKind, stage_shaping: Option<f32>, exploration: Option<f32>) -> Result<(f32, f32)> {
    for (flag, weight) in [("--stage-shaping", stage_shaping), ("--exploration-weight", exploration)] {
        if let Some(w) = weight {
            check_weight(flag, w.into())?;
        }
    }
    ensure!(
        stage_shaping.is_none() || reward == RewardKind::SemiMarkov,
        "--stage-shaping shapes the semi-Markov reward: add --reward semi-markov"
    );
    ensure!(
        exploration.is_none() || reward == RewardKind::Paper,
        "--exploration-weight weighs a term of the paper's reward: use --reward paper"
    );
    let paper = selector_core::reward::RewardConfig::default();
    Ok((stage_shaping.unwrap_or(0.0), exploration.unwrap_or(paper.exploration_weight)))
}

/// Runs `train-selector`.
pub fn train_selector(args: &TrainSelectorArgs) -> Result<()> {
    let (stage_shaping, exploration_weight) = reward_weights(args.reward, args.stage_shaping, args.exploration_weight)?;
    let mut preset = SelectorPreset::load(&args.preset)?;
    preset.iterations = args.iterations.unwrap_or(preset.iterations);
    preset.episodes_per_iteration = args.episodes_per_iteration.unwrap_or(preset.episodes_per_iteration);
    preset.num_envs = args.num_envs.unwrap_or(preset.num_envs);
    preset.hidden_dim = args.hidden.unwrap_or(preset.hidden_dim);
    preset.validate()?;
    let (act, _) = ActPolicy::load(&args.act, tch::Device::Cpu)?;
    let mut cfg =
        SelectorTrainConfig::new(act.config().feature_dim() as usize, preset.iterations, preset.episodes_per_iteration);
    cfg.selector.hidden_dim = preset.hidden_dim;
    cfg.selector.chunk_len = act.config().chunk_size as u16;
    cfg.num_envs = preset.num_envs;
    cfg.warmup_episodes = preset.warmup_episodes;
    cfg.reward = args.reward;
    cfg.seed = args.seed;
    if let Some(ent_coef) = args.ent_coef {
        check_weight("--ent-coef", ent_coef)?;
        cfg.ppo.ent_coef = ent_coef;
    }
    (cfg.stage_shaping, cfg.exploration_weight) = (stage_shaping, exploration_weight);
    if let Some(candidates) = &args.candidates {
        check_candidates(candidates, cfg.selector.chunk_len)?;
        cfg.selector.candidates = candidates.clone();
    }
    drop(act);
    let state = train(args.task, &args.act, &args.out, cfg, args.resume, true)?;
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

/// Image number format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImageFormat {
    /// IEEE f32 weights.
    F32,
    /// int8 weights, int16 activations.
    Q8,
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
}

/// Runs `export`: writes the image and reports the greedy agreement between
/// the tch actor, the f32 image and (for q8) the q8 image on the recorded
/// rollout features.
pub fn export(args: &ExportArgs) -> Result<()> {
    let (_vs, net, _state, features) = load(&args.selector)?;
    if features.is_empty() {
        bail!("{} has no recorded rollout features (features.safetensors)", args.selector.display());
    }
    let f32_image = export_f32(&net)?;
    let image = match args.format {
        ImageFormat::F32 => f32_image.clone(),
        ImageFormat::Q8 => export_q8(&net, &features)?,
    };
    let f32_model = selector_core::PaperModel::decode(f32_image.as_bytes())?;
    let model = selector_core::PaperModel::decode(image.as_bytes())?;
    let mut scratch = Box::new(selector_core::PaperScratch::new());
    let d = net.config.input_dim as i64;
    let x = tch::Tensor::from_slice(&features.concat()).reshape([features.len() as i64, d]);
    let tch_choice = Vec::<i64>::try_from(net.logits(&x, false).argmax(-1, false))?;
    let (mut same_tch, mut same_f32) = (0usize, 0usize);
    for (f, &t) in features.iter().zip(&tch_choice) {
        let f32_index = f32_model.select(f, &mut scratch)?.index;
        let index = model.select(f, &mut scratch)?.index;
        same_tch += (f32_index as i64 == t) as usize;
        same_f32 += (index == f32_index) as usize;
    }
    let n = features.len() as f64;
    println!(
        "export: tch vs selector-core f32 pick the same k' on {:.2}% of {} recorded decisions",
        100.0 * same_tch as f64 / n,
        features.len()
    );
    if args.format == ImageFormat::Q8 {
        println!("export: q8 vs f32 agree on {:.2}%", 100.0 * same_f32 as f64 / n);
    }
    if let Some(dir) = args.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    image.write(&args.out)?;
    println!("export: wrote {} ({} bytes)", args.out.display(), image.as_bytes().len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{check_candidates, reward_weights};
    use crate::selector::train::RewardKind;

    #[test]
    fn reward_weights_belong_to_their_reward() {
        assert_eq!(reward_weights(RewardKind::Paper, None, None).unwrap(), (0.0, 0.5));
        assert_eq!(reward_weights(RewardKind::SemiMarkov, Some(1.0), None).unwrap(), (1.0, 0.5));
        assert_eq!(reward_weights(RewardKind::Paper, None, Some(2.0)).unwrap(), (0.0, 2.0));
        for (reward, shaping, exploration, why) in [
            (RewardKind::Paper, Some(1.0), None, "add --reward semi-markov"),
            (RewardKind::SemiMarkov, None, Some(2.0), "use --reward paper"),
            (RewardKind::SemiMarkov, Some(-1.0), None, ">= 0"),
            (RewardKind::SemiMarkov, Some(f32::NAN), None, ">= 0"),
            (RewardKind::Paper, None, Some(f32::INFINITY), ">= 0"),
        ] {
            let err = reward_weights(reward, shaping, exploration).unwrap_err().to_string();
            assert!(err.contains(why), "{reward:?} {shaping:?} {exploration:?}: {err}");
        }
    }

    #[test]
    fn candidate_sets_must_be_ascending_and_within_the_chunk() {
        assert!(check_candidates(&[30, 50, 70, 90, 100], 100).is_ok());
        assert!(check_candidates(&[1], 100).is_ok());
        for (bad, why) in [
            (&[][..], "values"),
            (&[50, 30][..], "ascending"),
            (&[30, 30][..], "ascending"),
            (&[0, 30][..], "1..=100"),
            (&[30, 101][..], "1..=100"),
        ] {
            let err = check_candidates(bad, 100).unwrap_err().to_string();
            assert!(err.contains(why), "{bad:?}: {err}");
        }
        assert!(check_candidates(&(1..=17).collect::<Vec<u16>>(), 100).is_err(), "more than MAX_CANDIDATES");
    }
}
