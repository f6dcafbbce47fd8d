//! One evaluation episode: the episode's record, the ACT query every
//! strategy shares, and [`Strategy`], the one trait every chunk-execution
//! strategy implements (one file each under [`super::strategy`], the
//! oracle in [`super::oracle`]).

use anyhow::{ensure, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selector_core::chunk::ensemble::ACT_DECAY;
use selector_core::encode::AlignedImage;
use selector_core::limits::{FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT};
use selector_core::link::ACTION_DIM;
use selector_core::Execution;
use tch::{Kind, Tensor};

use super::schema::UNCERTAINTY_SAMPLES;
use super::strategy::chunked::Chunked;
pub use super::strategy::chunked::Rule;
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::hil::Mcu;
use crate::sim::env::{AlohaEnv, StepOutcome};

/// (most inputs, most hidden units) of a selector image the host runs: the
/// firmware's (the paper size), so that every image the host runs also
/// fits the MCU. `eval` checks images with these limits before it runs, so
/// no image passes the check and fails mid-run.
pub const IMAGE_LIMITS: (usize, usize) = (FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN);

/// A chunk-execution strategy: how much of each chunk runs before ACT is
/// queried again. A new policy is one implementation plus its name.
pub trait Strategy {
    /// Runs one episode on the reset `env`, recording into `ep`, until the
    /// episode ends.
    ///
    /// # Errors
    /// A failed query, step or check; the episode is then lost.
    fn run(&mut self, policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()>;
}

/// A strategy ready to run episodes.
pub struct Executor(Box<dyn Strategy>);

impl Executor {
    /// Wraps a strategy.
    pub fn new(strategy: impl Strategy + 'static) -> Self {
        Executor(Box::new(strategy))
    }

    /// `rule` cuts each chunk, `stream` turns its actions into targets.
    pub fn chunked(rule: Rule, stream: ChunkStream) -> Self {
        Self::new(Chunked { rule, stream })
    }

    /// The first `k` actions of every chunk, as predicted.
    pub fn fixed(k: usize) -> Self {
        let stream = ChunkStream::exact(Execution::Plain, ACT_DECAY).expect("ACT's decay is valid");
        Self::chunked(Rule::Fixed(k), stream)
    }

    /// Temporal ensembling with decay `m`: a query every step, each target
    /// the ensemble of every chunk covering the step (`fixed_k1` over the
    /// exact ensembled buffer, the one ensembling implementation).
    ///
    /// # Errors
    /// `m` is not finite and >= 0.
    pub fn temporal_ensemble(m: f32) -> Result<Self> {
        Ok(Self::chunked(Rule::Fixed(1), ChunkStream::exact(Execution::Ensembled, m)?))
    }

    /// The rollout oracle over the selectors' candidates, each branch
    /// finished by `fixed_k<base>_te` (see [`super::oracle`]).
    ///
    /// # Errors
    /// `m` is not finite and >= 0.
    pub fn oracle(base: usize, m: f32) -> Result<Self> {
        let candidates = super::oracle::ORACLE_CANDIDATES.iter().map(|&k| k as usize).collect();
        Ok(Self::new(super::oracle::OracleRun {
            oracle: super::oracle::Oracle { candidates, base },
            stream: ChunkStream::exact(Execution::Ensembled, m)?,
            labels: None,
        }))
    }

    /// The selector `image` in the execution mode it was trained for, with
    /// the firmware's chunk buffer; with `stale`, the stale-plan trigger of
    /// that threshold may end its chunks early, over the firmware's full pool.
    ///
    /// # Errors
    /// The image does not decode.
    pub fn selector(image: AlignedImage, stale: Option<f32>) -> Result<Self> {
        let execution = super::strategy::chunked::image_execution(&image)?;
        let stream = match stale {
            None => ChunkStream::selector(execution),
            Some(_) => ChunkStream::selector_with_trigger(execution),
        };
        Ok(Self::chunked(Rule::Selector { image, stale }, stream))
    }

    /// The firmware under QEMU picks k' and streams the targets.
    pub fn mcu(mcu: Mcu) -> Self {
        Self::new(super::strategy::mcu::OnMcu { mcu: Box::new(mcu), next_seq: 0, measure: false })
    }

    /// The firmware under QEMU streams the targets and reads the joints
    /// measured after every step (its stale-plan trigger, when configured).
    pub fn mcu_measured(mcu: Mcu) -> Self {
        Self::new(super::strategy::mcu::OnMcu { mcu: Box::new(mcu), next_seq: 0, measure: true })
    }
}

pub use super::schema::EpisodeRecord;

/// One episode's record as it runs (cloned by the oracle's branches).
#[derive(Clone)]
pub struct Episode {
    /// What is recorded so far.
    pub record: EpisodeRecord,
    last: Option<StepOutcome>,
}

impl Episode {
    fn new(seed: u64) -> Self {
        let record = EpisodeRecord {
            seed,
            max_reward: 0,
            success: false,
            held_success: false,
            queries: 0,
            steps: 0,
            steps_to_success: None,
            ks: Vec::new(),
            decision_stages: Vec::new(),
            targets_hash: 0xcbf2_9ce4_8422_2325,
            act_samples: None,
        };
        Episode { record, last: None }
    }

    /// Steps the env with `q` (as f32, the precision ACT and the MCU use);
    /// true when the episode is over.
    ///
    /// # Errors
    /// The environment refuses the step.
    pub fn step(&mut self, env: &mut AlohaEnv, q: &[f32; ACTION_DIM]) -> Result<bool> {
        for v in q {
            for b in v.to_bits().to_le_bytes() {
                self.record.targets_hash = (self.record.targets_hash ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
        let action: Vec<f64> = q.iter().map(|&v| v as f64).collect();
        let out = env.step(&action)?;
        self.record.steps += 1;
        if out.success && self.record.steps_to_success.is_none() {
            self.record.steps_to_success = Some(self.record.steps);
        }
        self.last = Some(out);
        Ok(out.done)
    }

    fn finish(mut self, env: &AlohaEnv) -> EpisodeRecord {
        self.record.max_reward = env.tracker().max_reward;
        if let Some(out) = self.last {
            self.record.success = out.success;
            self.record.held_success = out.held_success;
        }
        self.record
    }
}

/// Runs one episode from `seed` with `executor`.
///
/// # Errors
/// The environment renders another size than ACT takes, or the strategy fails.
pub fn run_episode(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    seed: u64,
    executor: &mut Executor,
) -> Result<EpisodeRecord> {
    run_strategy(policy, env, seed, executor.0.as_mut())
}

/// Runs one episode from `seed` with `strategy` (a caller that reads the
/// strategy afterwards, such as the oracle's labels, holds it itself).
///
/// # Errors
/// The environment renders another size than ACT takes, or the strategy fails.
pub fn run_strategy(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    seed: u64,
    strategy: &mut dyn Strategy,
) -> Result<EpisodeRecord> {
    let config = policy.config();
    let render = env.config().render;
    ensure!(
        (render.height as i64, render.width as i64) == (config.image_height, config.image_width),
        "the environment renders {}x{} but the policy takes {}x{}",
        render.height,
        render.width,
        config.image_height,
        config.image_width
    );
    env.reset(seed)?;
    let mut ep = Episode::new(seed);
    strategy.run(policy, env, &mut ep)?;
    Ok(ep.finish(env))
}

/// What one ACT query gives.
pub struct Query {
    /// The chunk (z = 0), f32.
    pub chunk: Vec<[f32; ACTION_DIM]>,
    /// The selector's encoder features.
    pub features: Vec<f32>,
    /// Per step, the spread of the latent samples' chunks (sampled queries).
    pub spread: Option<Vec<f32>>,
}

/// One ACT query on the current state, counted in `ep`: renders `top`,
/// returns the chunk (f32) and the features; with `sampled`, also the
/// spread over [`UNCERTAINTY_SAMPLES`] latents z ~ N(0, I), decoded in the
/// same batch.
///
/// # Errors
/// Rendering or inference fails.
pub fn query(policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode, sampled: bool) -> Result<Query> {
    let qpos = env.observation().qpos;
    ep.record.decision_stages.push(env.reward());
    let frame = env.render_top()?.to_vec();
    let inference = tch::no_grad(|| policy.infer_frames(&[qpos], &[&frame]))?;
    ep.record.queries += 1;
    let chunk = inference.chunk(0).iter().map(|r| std::array::from_fn(|i| r[i] as f32)).collect();
    let mut q = Query { chunk, features: inference.features_of(0), spread: None };
    if sampled {
        // The latents come from the episode seed and the query number, so a
        // resumed or sharded run draws the same ones.
        let mut rng = ChaCha8Rng::seed_from_u64(ep.record.seed ^ (ep.record.queries as u64) << 40);
        let l = policy.config().latent_dim as usize;
        let z: Vec<f32> = (0..UNCERTAINTY_SAMPLES * l).map(|_| standard_normal(&mut rng)).collect();
        let z = Tensor::from_slice(&z).view([UNCERTAINTY_SAMPLES as i64, l as i64]);
        let chunks = policy.infer_latents(&qpos, &frame, &z)?; // [M, K, 14]
        let spread = chunks.std_dim(0, false, false).mean_dim(-1, false, Kind::Float); // [K]
        q.spread = Some(Vec::try_from(spread.to_kind(Kind::Float).contiguous())?);
        *ep.record.act_samples.get_or_insert(0) += 1 + UNCERTAINTY_SAMPLES;
    } else if ep.record.act_samples.is_some() {
        *ep.record.act_samples.get_or_insert(0) += 1;
    }
    Ok(q)
}

/// A standard normal sample (Box-Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.gen();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}
