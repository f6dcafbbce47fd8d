//! `host-harness train-selector`: PPO on top of a frozen ACT.
//!
//! One decision is one transition. At a decision the frozen ACT (no
//! gradients, batched over the environments) gives each environment its chunk
//! and features; the actor samples k'; the first k' actions run in MuJoCo;
//! their stage rewards give the reward through selector-core's reward module
//! (the paper's by default, or the semi-Markov one with gamma^k' discounting).
//! Feature normalisation is measured once, on warm-up episodes with uniformly
//! random k', before the first update, so rollout log-probs always match the
//! network that is trained and exported.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selector_core::reward::{
    best_stage, paper_reward, semi_markov_reward, stage_shaping, ChunkOutcome, RewardConfig, SemiMarkovConfig,
};
use serde::{Deserialize, Serialize};
use tch::{nn, nn::OptimizerConfig, Device, Tensor};

use super::network::{SelectorConfig, SelectorNet};
use super::ppo::{update, PpoConfig, Trajectory, Transition};
use crate::act::policy::ActPolicy;
use crate::sim::env::{AlohaEnv, EarlyTermination, EnvConfig, RenderSettings};
use crate::sim::task::TaskId;

/// Which reward trains the selector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum RewardKind {
    /// The paper's five-term shaped reward, discount gamma per decision.
    Paper,
    /// success_bonus * 1[success] - query_cost, discount gamma^k'.
    SemiMarkov,
}

/// Everything a selector training run is configured by.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelectorTrainConfig {
    /// The network.
    pub selector: SelectorConfig,
    /// PPO hyperparameters.
    pub ppo: PpoConfig,
    /// Reward.
    pub reward: RewardKind,
    /// Weight of the semi-Markov reward's potential-based stage shaping
    /// (selector-core's `stage_shaping`); 0 turns it off. Not used by the
    /// paper's reward, which has its own progress term.
    #[serde(default)]
    pub stage_shaping: f32,
    /// Weight of the paper reward's R_exploration (the paper: 0.5).
    #[serde(default = "paper_exploration_weight")]
    pub exploration_weight: f32,
    /// PPO iterations (the paper's "epochs": 200).
    pub iterations: usize,
    /// Episodes collected per iteration (the paper: 50).
    pub episodes_per_iteration: usize,
    /// Environments run side by side (ACT is batched over them).
    pub num_envs: usize,
    /// Warm-up episodes (random k') that measure the feature normalisation.
    pub warmup_episodes: usize,
    /// End an episode once it succeeds (its reward is then complete).
    pub stop_on_success: bool,
    /// Training seed; rollout episode seeds start at `seed * 1_000_000`.
    pub seed: u64,
}

fn paper_exploration_weight() -> f32 {
    RewardConfig::default().exploration_weight
}

impl SelectorTrainConfig {
    /// A configuration for ACT features of dimension `input_dim`.
    pub fn new(input_dim: usize, iterations: usize, episodes_per_iteration: usize) -> Self {
        SelectorTrainConfig {
            selector: SelectorConfig { input_dim, ..SelectorConfig::paper(input_dim / 3) },
            ppo: PpoConfig::default(),
            reward: RewardKind::Paper,
            stage_shaping: 0.0,
            exploration_weight: paper_exploration_weight(),
            iterations,
            episodes_per_iteration,
            num_envs: 4,
            warmup_episodes: 4,
            stop_on_success: true,
            seed: 1,
        }
    }
}

/// What is saved next to the weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SelectorCheckpoint {
    /// The run's configuration.
    pub config: SelectorTrainConfig,
    /// The task id.
    pub task: String,
    /// The ACT checkpoint the selector sits on.
    pub act: PathBuf,
    /// Iterations completed.
    pub iteration: usize,
    /// Per-iteration log lines.
    pub log: Vec<IterationLog>,
}

/// One iteration's numbers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct IterationLog {
    /// Iteration (1-based).
    pub iteration: usize,
    /// Mean undiscounted episode return.
    pub mean_return: f64,
    /// Successful episodes / episodes.
    pub success_rate: f64,
    /// Mean k'.
    pub mean_k: f64,
    /// Share of decisions per candidate index.
    pub k_share: Vec<f64>,
    /// Policy entropy after the update.
    pub entropy: f64,
    /// Approximate KL of the update.
    pub approx_kl: f64,
}

const WEIGHTS: &str = "selector.safetensors";
const STATE: &str = "selector.json";
const FEATURES: &str = "features.safetensors";
/// Decisions whose features a checkpoint keeps (the newest; about 6 KB each
/// at D = 1536): enough that export's agreement checks resolve 0.1%.
pub const FEATURE_MEMORY: usize = 2048;

/// One environment's episode in progress.
struct Slot {
    env: AlohaEnv,
    /// Seed the episode started from (kept for debugging output).
    #[allow(dead_code)]
    seed: u64,
    steps: Vec<Transition>,
    /// Best stage reward reached so far (success, and the shaping potential).
    best_stage: u8,
    episode_return: f64,
}

impl Slot {
    fn new(env: AlohaEnv, seed: u64) -> Self {
        Slot { env, seed, steps: Vec::new(), best_stage: 0, episode_return: 0.0 }
    }

    /// Whether the episode has reached the final stage.
    fn succeeded(&self, max_stage_reward: u8) -> bool {
        self.best_stage >= max_stage_reward
    }
}

/// What [`collect`] gathers.
struct Rollouts {
    /// One trajectory per finished episode.
    trajectories: Vec<Trajectory>,
    /// (undiscounted return, success) per episode.
    outcomes: Vec<(f64, bool)>,
    /// Every decision's features (for q8 calibration).
    features: Vec<Vec<f32>>,
}

/// Collects `episodes` episodes. `choose(features [N, D]) -> (index, log_prob, value)` per env.
fn collect(
    act: &ActPolicy,
    envs: &mut Vec<AlohaEnv>,
    cfg: &SelectorTrainConfig,
    first_seed: u64,
    episodes: usize,
    mut choose: impl FnMut(&Tensor) -> Result<(Vec<i64>, Vec<f32>, Vec<f32>)>,
) -> Result<Rollouts> {
    let candidates = &cfg.selector.candidates;
    let (k_min, k_max) = (candidates[0], candidates[candidates.len() - 1]);
    let paper = RewardConfig {
        chunk_len: cfg.selector.chunk_len,
        exploration_weight: cfg.exploration_weight,
        ..RewardConfig::default()
    };
    let semi = SemiMarkovConfig::default();
    let gamma = cfg.ppo.gamma as f32;
    let (mut trajectories, mut outcomes, mut all_features) = (Vec::new(), Vec::new(), Vec::new());
    // Environments move into slots while an episode runs on them, and back
    // into `idle` when no episode is left to start.
    let mut idle: Vec<AlohaEnv> = Vec::new();
    let mut slots: Vec<Option<Slot>> = Vec::new();
    let mut next_episode = 0usize;
    for mut env in envs.drain(..) {
        if next_episode < episodes {
            let seed = first_seed + next_episode as u64;
            env.reset(seed)?;
            slots.push(Some(Slot::new(env, seed)));
            next_episode += 1;
        } else {
            idle.push(env);
        }
    }
    while slots.iter().any(Option::is_some) {
        // Batch ACT over every environment that needs a decision (all active ones).
        let active: Vec<usize> = (0..slots.len()).filter(|&i| slots[i].is_some()).collect();
        let mut qpos = Vec::new();
        let mut frames = Vec::new();
        for &i in &active {
            let slot = slots[i].as_mut().context("slot")?;
            qpos.push(slot.env.observation().qpos);
            frames.push(slot.env.render_top()?.to_vec());
        }
        let frame_refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let inference = act.infer_frames(&qpos, &frame_refs)?;
        let feats: Vec<Vec<f32>> = (0..active.len()).map(|b| inference.features_of(b)).collect();
        let x = Tensor::from_slice(&feats.concat()).reshape([active.len() as i64, cfg.selector.input_dim as i64]);
        let (indices, log_probs, values) = choose(&x)?;
        for (b, &i) in active.iter().enumerate() {
            let slot = slots[i].as_mut().context("slot")?;
            let k = candidates[indices[b] as usize];
            let chunk = inference.chunk(b);
            let mut stages = Vec::with_capacity(k as usize);
            let mut done = false;
            for action in chunk.iter().take(k as usize) {
                let out = slot.env.step(action)?;
                stages.push(out.reward);
                done = out.done || (cfg.stop_on_success && out.success);
                if done {
                    break;
                }
            }
            let succeeded_before = slot.succeeded(paper.max_stage_reward);
            let (reward, discount) = match cfg.reward {
                RewardKind::Paper => {
                    let outcome = ChunkOutcome { stage_rewards: &stages, k, k_min, k_max, succeeded_before };
                    (paper_reward(&paper, &outcome)?.total, gamma)
                }
                RewardKind::SemiMarkov => {
                    let discount = gamma.powi(k as i32);
                    let task = semi_markov_reward(&semi, &stages, succeeded_before)?;
                    let shaping = stage_shaping(
                        semi.max_stage_reward,
                        cfg.stage_shaping,
                        slot.best_stage,
                        &stages,
                        discount,
                        done,
                    )?;
                    (task + shaping, discount)
                }
            };
            slot.best_stage = best_stage(slot.best_stage, &stages);
            slot.episode_return += reward as f64;
            all_features.push(feats[b].clone());
            slot.steps.push(Transition {
                features: feats[b].clone(),
                action: indices[b],
                log_prob: log_probs[b],
                value: values[b],
                reward,
                discount,
                done,
            });
            if done {
                let finished = slots[i].take().context("slot")?;
                outcomes.push((finished.episode_return, finished.succeeded(paper.max_stage_reward)));
                trajectories.push(Trajectory { steps: finished.steps, last_value: 0.0 });
                let mut env = finished.env;
                if next_episode < episodes {
                    let seed = first_seed + next_episode as u64;
                    env.reset(seed)?;
                    slots[i] = Some(Slot::new(env, seed));
                    next_episode += 1;
                } else {
                    idle.push(env);
                }
            }
        }
    }
    envs.extend(idle);
    Ok(Rollouts { trajectories, outcomes, features: all_features })
}

/// Trains a selector on `task` over the frozen ACT `act` (loaded from
/// `act_dir`), writing checkpoints to `out` after every iteration. With
/// `resume` the run continues from the checkpoint in `out`, which must
/// exist; without it `out` must not hold a run yet.
pub fn train(
    task: TaskId,
    act: &ActPolicy,
    act_dir: &Path,
    out: &Path,
    cfg: SelectorTrainConfig,
    resume: bool,
    progress: bool,
) -> Result<SelectorCheckpoint> {
    let has_state = out.join(STATE).exists();
    ensure!(
        !resume || has_state,
        "--resume: {} holds no selector run ({} is missing); drop --resume to start one",
        out.display(),
        out.join(STATE).display()
    );
    ensure!(
        resume || !has_state,
        "{} already holds a selector run; pass --resume to continue it, or choose another --out",
        out.display()
    );
    ensure!(
        act.config().feature_dim() as usize == cfg.selector.input_dim,
        "ACT gives {} features; the selector config says D = {}",
        act.config().feature_dim(),
        cfg.selector.input_dim
    );
    ensure!(
        act.config().chunk_size as u16 == cfg.selector.chunk_len,
        "ACT's chunk size {} is not the selector's K {}",
        act.config().chunk_size,
        cfg.selector.chunk_len
    );
    let render = RenderSettings::plain(act.config().image_height as usize, act.config().image_width as usize);
    let env_config = EnvConfig { episode_len: task.episode_len(), early_termination: EarlyTermination::Never, render };
    let mut envs: Vec<AlohaEnv> =
        (0..cfg.num_envs.max(1)).map(|_| AlohaEnv::new(task.task, env_config)).collect::<Result<_>>()?;

    tch::manual_seed(cfg.seed as i64);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let mut net = SelectorNet::new(&vs.root(), cfg.selector.clone())?;
    let mut state = SelectorCheckpoint {
        config: cfg.clone(),
        task: task.to_string(),
        act: act_dir.to_path_buf(),
        iteration: 0,
        log: Vec::new(),
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;

    if resume {
        let text = std::fs::read_to_string(out.join(STATE))?;
        state = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a selector checkpoint", out.join(STATE).display()))?;
        // A resumed run may be extended (more iterations), nothing else.
        let same = SelectorTrainConfig { iterations: cfg.iterations, ..state.config.clone() } == cfg;
        ensure!(same, "the run in {} has another configuration; start a new --out", out.display());
        state.config = cfg.clone();
        vs.load(out.join(WEIGHTS)).with_context(|| format!("loading {}", out.join(WEIGHTS).display()))?;
    } else {
        // Warm-up: uniformly random k', to measure the feature normalisation.
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let c = cfg.selector.candidates.len();
        let feats = collect(&act, &mut envs, &cfg, cfg.seed * 1_000_000 + 900_000, cfg.warmup_episodes.max(1), |x| {
            let n = x.size()[0] as usize;
            Ok(((0..n).map(|_| rng.gen_range(0..c) as i64).collect(), vec![0.0; n], vec![0.0; n]))
        })?
        .features;
        let d = cfg.selector.input_dim;
        let mut mean = vec![0f64; d];
        let mut sq = vec![0f64; d];
        for f in &feats {
            for j in 0..d {
                mean[j] += f[j] as f64;
                sq[j] += (f[j] as f64).powi(2);
            }
        }
        let n = feats.len().max(1) as f64;
        let mean32: Vec<f32> = mean.iter().map(|m| (m / n) as f32).collect();
        let std32: Vec<f32> =
            mean.iter().zip(&sq).map(|(m, s)| ((s / n - (m / n).powi(2)).max(0.0)).sqrt() as f32).collect();
        net.set_normalization(&mean32, &std32)?;
    }

    // Features of the newest decisions, across iterations (q8 calibration and
    // export's agreement checks); a resumed run starts from its saved ones.
    let mut memory: VecDeque<Vec<f32>> = if resume && out.join(FEATURES).exists() {
        read_features(&out.join(FEATURES), cfg.selector.input_dim)?.into()
    } else {
        VecDeque::new()
    };

    let mut opt = nn::Adam::default().build(&vs, cfg.ppo.learning_rate)?;
    let bar = if progress { ProgressBar::new(cfg.iterations as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix("train-selector");
    bar.set_position(state.iteration as u64);
    while state.iteration < cfg.iterations {
        let it = state.iteration;
        if cfg.ppo.anneal_lr {
            opt.set_lr(cfg.ppo.learning_rate * (1.0 - it as f64 / cfg.iterations as f64));
        }
        let first_seed = cfg.seed * 1_000_000 + (it * cfg.episodes_per_iteration) as u64;
        let Rollouts { trajectories, outcomes, features } =
            collect(&act, &mut envs, &cfg, first_seed, cfg.episodes_per_iteration, |x| {
                let (i, lp, v) = net.act(x);
                Ok((Vec::try_from(i)?, Vec::try_from(lp)?, Vec::try_from(v)?))
            })?;
        let stats = update(&net, &mut opt, &trajectories, &cfg.ppo, cfg.seed ^ it as u64);

        let c = cfg.selector.candidates.len();
        let mut counts = vec![0usize; c];
        for t in trajectories.iter().flat_map(|t| &t.steps) {
            counts[t.action as usize] += 1;
        }
        let decisions = counts.iter().sum::<usize>().max(1) as f64;
        let mean_k =
            counts.iter().zip(&cfg.selector.candidates).map(|(&n, &k)| n as f64 * k as f64).sum::<f64>() / decisions;
        let log = IterationLog {
            iteration: it + 1,
            mean_return: outcomes.iter().map(|o| o.0).sum::<f64>() / outcomes.len().max(1) as f64,
            success_rate: outcomes.iter().filter(|o| o.1).count() as f64 / outcomes.len().max(1) as f64,
            mean_k,
            k_share: counts.iter().map(|&n| n as f64 / decisions).collect(),
            entropy: stats.entropy,
            approx_kl: stats.approx_kl,
        };
        let summary = format!(
            "return {:.2} success {:.0}% k' {:.0} {:?} H {:.2} KL {:.4}",
            log.mean_return,
            100.0 * log.success_rate,
            log.mean_k,
            log.k_share.iter().map(|s| (s * 100.0).round() as u32).collect::<Vec<_>>(),
            log.entropy,
            log.approx_kl
        );
        // A hidden bar (no terminal: a background run) logs a line instead.
        if progress && bar.is_hidden() {
            eprintln!("train-selector iteration {}/{} {summary}", it + 1, cfg.iterations);
        }
        bar.set_message(summary);
        bar.inc(1);
        state.iteration += 1;
        state.log.push(log);

        // Checkpoint: weights, state, and the newest FEATURE_MEMORY decisions' features.
        vs.save(out.join(WEIGHTS))?;
        memory.extend(features);
        let excess = memory.len().saturating_sub(FEATURE_MEMORY);
        memory.drain(..excess);
        let flat: Vec<f32> = memory.iter().flatten().copied().collect();
        let feats = Tensor::from_slice(&flat).reshape([memory.len() as i64, cfg.selector.input_dim as i64]);
        let tmp = out.join("features.safetensors.tmp");
        Tensor::write_safetensors(&[("features", feats)], &tmp)?;
        std::fs::rename(&tmp, out.join(FEATURES))?;
        let tmp = out.join("selector.json.tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(&state)?)?;
        std::fs::rename(&tmp, out.join(STATE))?;
    }
    bar.finish();
    Ok(state)
}

/// Loads a trained selector checkpoint: the network and its recorded features.
pub fn load(dir: &Path) -> Result<(nn::VarStore, SelectorNet, SelectorCheckpoint, Vec<Vec<f32>>)> {
    let text =
        std::fs::read_to_string(dir.join(STATE)).with_context(|| format!("reading {}", dir.join(STATE).display()))?;
    let state: SelectorCheckpoint = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a selector checkpoint", dir.join(STATE).display()))?;
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = SelectorNet::new(&vs.root(), state.config.selector.clone())?;
    vs.load(dir.join(WEIGHTS)).with_context(|| format!("loading {}", dir.join(WEIGHTS).display()))?;
    let d = state.config.selector.input_dim;
    // No features file (a run killed before its first iteration) means no
    // features; an unreadable one is an error.
    let path = dir.join(FEATURES);
    let features = if path.exists() { read_features(&path, d)? } else { Vec::new() };
    Ok((vs, net, state, features))
}

/// Reads a checkpoint's recorded features: an `[N, d]` f32 tensor.
fn read_features(path: &Path, d: usize) -> Result<Vec<Vec<f32>>> {
    let tensors = Tensor::read_safetensors(path).with_context(|| format!("reading {}", path.display()))?;
    let (_, t) = tensors
        .into_iter()
        .find(|(n, _)| n == "features")
        .with_context(|| format!("{} has no `features` tensor", path.display()))?;
    ensure!(
        t.dim() == 2 && t.size()[1] == d as i64,
        "{}: features have shape {:?}, expected [N, {d}]",
        path.display(),
        t.size()
    );
    let flat =
        Vec::<f32>::try_from(t.flatten(0, -1)).with_context(|| format!("{}: features are not f32", path.display()))?;
    Ok(flat.chunks_exact(d).map(<[f32]>::to_vec).collect())
}
