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
//!
//! The parts: [`super::rollout`] (episodes and decisions), [`super::reward`]
//! (a decision's reward), [`super::ppo`] (the update), [`super::checkpoint`]
//! (the atomic, exactly resumable checkpoint). Torch's generator is seeded
//! at every iteration, so a resumed run repeats the uninterrupted one bit for
//! bit (at the same `OMP_NUM_THREADS`).

use std::collections::VecDeque;
use std::path::Path;

use guarded_io::Output;

use anyhow::{ensure, Result};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{nn, Device};

pub use super::checkpoint::{load, IterationLog, SelectorCheckpoint, FEATURE_MEMORY};
pub use super::config::{RewardKind, SelectorTrainConfig};
use super::network::{feature_moments, SelectorNet};
use super::ppo::{optimizer, update, Trajectory, UpdateStats};
use super::rollout::{collect, Rollouts};
use crate::act::policy::ActPolicy;
use crate::sim::env::{AlohaEnv, EarlyTermination, EnvConfig};
use crate::sim::task::TaskId;

/// Measures the feature normalisation on warm-up episodes with uniformly
/// random k' and sets it in `net`.
fn measure_normalization(
    act: &ActPolicy,
    envs: &mut Vec<AlohaEnv>,
    cfg: &SelectorTrainConfig,
    net: &mut SelectorNet,
) -> Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let c = cfg.selector.candidates.len();
    // Only the features are kept: the rewards (and so the cost) do not matter.
    let scorer = super::reward::for_run(cfg, cfg.query_cost);
    let first_seed = cfg.seed * 1_000_000 + 900_000;
    let feats = collect(act, envs, cfg, scorer.as_ref(), first_seed, cfg.warmup_episodes.max(1), |x| {
        let n = x.size()[0] as usize;
        Ok(((0..n).map(|_| rng.gen_range(0..c) as i64).collect(), vec![0.0; n], vec![0.0; n]))
    })?
    .features;
    let (mean, std) = feature_moments(feats.iter().map(Vec::as_slice), cfg.selector.input_dim);
    net.set_normalization(&mean, &std)
}

/// The log line of iteration `it` (0-based).
fn iteration_log(
    it: usize,
    cfg: &SelectorTrainConfig,
    trajectories: &[Trajectory],
    outcomes: &[(f64, bool)],
    stats: &UpdateStats,
) -> IterationLog {
    let c = cfg.selector.candidates.len();
    let mut counts = vec![0usize; c];
    for t in trajectories.iter().flat_map(|t| &t.steps) {
        counts[t.action as usize] += 1;
    }
    let decisions = counts.iter().sum::<usize>().max(1) as f64;
    let mean_k =
        counts.iter().zip(&cfg.selector.candidates).map(|(&n, &k)| n as f64 * k as f64).sum::<f64>() / decisions;
    IterationLog {
        iteration: it + 1,
        mean_return: outcomes.iter().map(|o| o.0).sum::<f64>() / outcomes.len().max(1) as f64,
        success_rate: outcomes.iter().filter(|o| o.1).count() as f64 / outcomes.len().max(1) as f64,
        mean_k,
        k_share: counts.iter().map(|&n| n as f64 / decisions).collect(),
        entropy: stats.entropy,
        approx_kl: stats.approx_kl,
        query_cost: None,
        queries_per_episode: None,
    }
}

/// Checks `out` and the ACT before any tensor is built: a fresh run into
/// a folder without one, or a resume of a run of the same task, ACT,
/// configuration (but its length) and numerics. Returns the ACT weights'
/// SHA-256.
fn check_run(
    task: TaskId,
    act: &ActPolicy,
    act_dir: &Path,
    out: &Path,
    cfg: &SelectorTrainConfig,
    resume: bool,
) -> Result<String> {
    let has_state = super::checkpoint::exists(out)?;
    ensure!(
        !resume || has_state,
        "--resume: {} holds no selector run ({} is missing); drop --resume to start one",
        out.display(),
        out.join(super::checkpoint::STATE).display()
    );
    ensure!(
        resume || !has_state,
        "{} already holds a selector run; pass --resume to continue it, or choose another --out",
        out.display()
    );
    let act_sha256 = crate::weights::sha256_file(&act_dir.join(crate::act::policy::WEIGHTS_FILE))?;
    if resume {
        // Before any tensor is built: a run of another shape would otherwise
        // fail inside libtorch.
        let saved = super::checkpoint::read_state(out)?;
        ensure!(
            saved.task == task.to_string(),
            "the run in {} trains a selector for task {}, not {task}; resume it with --task {}, or start a new --out",
            out.display(),
            saved.task,
            saved.task
        );
        if let Some(trained_on) = &saved.act_sha256 {
            ensure!(
                *trained_on == act_sha256,
                "the run in {} trains on another ACT (weights SHA-256 {trained_on}) than {} ({act_sha256}); resume \
                 it with the ACT it started on, or start a new --out",
                out.display(),
                act_dir.display()
            );
        }
        let same = SelectorTrainConfig { iterations: cfg.iterations, ..saved.config.clone() } == *cfg;
        ensure!(
            same,
            "the run in {} has another configuration (only --iterations may change on --resume; its hidden width is \
             {}, asked for {}); start a new --out",
            out.display(),
            saved.config.selector.hidden_dim,
            cfg.selector.hidden_dim
        );
        crate::act::fingerprint::check_resume(saved.numerics.as_ref(), out, act.kernels())?;
    }
    ensure!(
        act.config().feature_dim() as usize == cfg.selector.encoder_dim(),
        "ACT gives {} features; the selector config takes {} encoder features (D = {})",
        act.config().feature_dim(),
        cfg.selector.encoder_dim(),
        cfg.selector.input_dim
    );
    ensure!(
        act.config().chunk_size as u16 == cfg.selector.chunk_len,
        "ACT's chunk size {} is not the selector's K {}",
        act.config().chunk_size,
        cfg.selector.chunk_len
    );
    Ok(act_sha256)
}

/// Trains a selector on `task` over the frozen ACT `act` (loaded from
/// `act_dir`), writing the checkpoint folder `out` after every iteration.
/// With `resume` the run continues from the checkpoint in `out`, which must
/// exist; without it `out` must not hold a run yet.
///
/// # Errors
/// A resume without a run or with another configuration, a fresh run into
/// a folder that holds one, a mismatched ACT, or a failed rollout or write.
pub fn train(
    task: TaskId,
    act: &ActPolicy,
    act_dir: &Path,
    out: &Path,
    cfg: SelectorTrainConfig,
    resume: bool,
    progress: bool,
) -> Result<SelectorCheckpoint> {
    // Held until training ends: a second run into `out` is refused, naming this one.
    let act_sha256 = check_run(task, act, act_dir, out, &cfg, resume)?;
    let output = Output::folder(out).resume(resume).open()?;
    let render = act.config().render_settings();
    let env_config = EnvConfig { episode_len: task.episode_len(), early_termination: EarlyTermination::Never, render };
    let mut envs: Vec<AlohaEnv> =
        (0..cfg.num_envs.max(1)).map(|_| AlohaEnv::new(task.task, env_config)).collect::<Result<_>>()?;

    tch::manual_seed(cfg.seed as i64);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let mut net = SelectorNet::new(&vs.root(), cfg.selector.clone())?;
    let mut opt = optimizer(&vs, &cfg.ppo);
    let (mut state, mut memory) = if resume {
        // Checked above: same task, ACT, configuration (but the length) and numerics.
        let (mut state, memory) = super::checkpoint::resume(out, &mut vs, &mut opt)?;
        state.config = cfg.clone();
        (state, memory)
    } else {
        measure_normalization(act, &mut envs, &cfg, &mut net)?;
        let state = SelectorCheckpoint::fresh(cfg.clone(), &task.to_string(), act_dir, &act_sha256, act.fingerprint());
        (state, VecDeque::new())
    };

    let bar = if progress { ProgressBar::new(cfg.iterations as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix("train-selector");
    bar.set_position(state.iteration as u64);
    while state.iteration < cfg.iterations {
        let it = state.iteration;
        // Every iteration draws from its own seed: a resumed run samples
        // exactly what the uninterrupted one did.
        tch::manual_seed((cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ it as u64) as i64);
        if cfg.ppo.anneal_lr {
            opt.lr = cfg.ppo.learning_rate * (1.0 - it as f64 / cfg.iterations as f64);
            opt.lr_backbone = opt.lr;
        }
        let first_seed = cfg.seed * 1_000_000 + (it * cfg.episodes_per_iteration) as u64;
        // Fixed, or under a budget dual ascent's current multiplier.
        let query_cost = state.query_cost.unwrap_or(cfg.query_cost);
        let scorer = super::reward::for_run(&cfg, query_cost);
        let Rollouts { trajectories, outcomes, features } =
            collect(act, &mut envs, &cfg, scorer.as_ref(), first_seed, cfg.episodes_per_iteration, |x| {
                let (i, lp, v) = net.act(x);
                Ok((Vec::try_from(i)?, Vec::try_from(lp)?, Vec::try_from(v)?))
            })?;
        let stats = update(&net, &mut opt, &trajectories, &cfg.ppo, cfg.seed ^ it as u64);
        let mut log = iteration_log(it, &cfg, &trajectories, &outcomes, &stats);
        let mut budget_note = String::new();
        if let Some(budget) = cfg.query_budget {
            let measured = super::budget::queries_per_episode(task.episode_len(), log.mean_k);
            (log.query_cost, log.queries_per_episode) = (Some(query_cost), Some(measured));
            budget_note = format!(" queries {measured:.1}/{} cost {query_cost:.5}", budget.queries);
            state.query_cost = Some(budget.next_cost(query_cost, measured));
        }
        let summary = format!(
            "return {:.2} success {:.0}% k' {:.0} {:?} H {:.2} KL {:.4}{budget_note}",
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

        // Checkpoint: the newest FEATURE_MEMORY decisions' features with the rest.
        memory.extend(features);
        let excess = memory.len().saturating_sub(FEATURE_MEMORY);
        memory.drain(..excess);
        super::checkpoint::save(&output, &vs, &opt, &memory, cfg.selector.input_dim, &state)?;
    }
    bar.finish();
    Ok(state)
}
