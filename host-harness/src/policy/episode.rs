//! One episode: its record, the ACT query every policy shares, and
//! [`Strategy`], the trait every policy's runner implements.

use anyhow::{ensure, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selector_core::link::ACTION_DIM;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::act::policy::{ActInference, ActPolicy};
use crate::sim::env::{AlohaEnv, StepOutcome};

/// Latent samples M of the uncertainty cut: each query decodes ACT's z = 0
/// chunk (the one executed) and, in one batch sharing the image backbone,
/// M chunks from z ~ N(0, I); `act_samples` counts 1 + M per query.
pub const UNCERTAINTY_SAMPLES: usize = 8;

/// How one policy runs an episode: how much of each chunk runs before ACT
/// is queried again. Each policy's file under [`super::strategies`] has one.
pub trait Strategy {
    /// Runs one episode on the reset `env`, recording into `ep`, until the
    /// episode ends.
    ///
    /// # Errors
    /// A failed query, step or check; the episode is then lost.
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()>;
}

/// A boxed strategy, as the registry builds them, is a strategy.
impl<S: Strategy + ?Sized> Strategy for Box<S> {
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        (**self).run(act, env, ep)
    }
}

/// Reads an `Option` field that must be present (as `null` or a value):
/// serde would otherwise take a missing field for `None`.
fn present<'de, D, T>(de: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(de)
}

/// One episode's record, as eval files hold it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// Seed of the initial state.
    pub seed: u64,
    /// Maximum stage reward.
    pub max_reward: u8,
    /// Reward 4 reached.
    pub success: bool,
    /// Reward 4 held for 10 steps.
    pub held_success: bool,
    /// ACT queries.
    pub queries: usize,
    /// Control steps run.
    pub steps: usize,
    /// Steps until the first success.
    #[serde(deserialize_with = "present")]
    pub steps_to_success: Option<usize>,
    /// k' of each decision.
    pub ks: Vec<u16>,
    /// Stage reward at each decision (for k' by stage).
    pub decision_stages: Vec<u8>,
    /// FNV-1a hash of every executed target's f32 bits, in order.
    pub targets_hash: u64,
    /// ACT forward samples (chunks decoded), where a query decodes more
    /// than one (the uncertainty cut); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub act_samples: Option<usize>,
    /// Steps the robot held its last target because no chunk covered them
    /// (under latency); absent when none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub starved_steps: usize,
    /// Decisions whose k' was below the latency, so that the next chunk
    /// arrived after k' actions had run; absent when none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub late_choices: usize,
}

/// Serde's test for counts left out of a file when zero (so that files
/// written before the count existed read, and are written, unchanged).
pub fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// FNV-1a's offset basis: the hash of no targets.
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
/// FNV-1a's prime.
const FNV_PRIME: u64 = 0x0100_0000_01b3;

/// One episode's record as it runs (cloned by the oracle's branches).
#[derive(Clone)]
pub struct Episode {
    /// What is recorded so far.
    pub record: EpisodeRecord,
    last: Option<StepOutcome>,
}

impl Episode {
    /// A new episode from `seed`, nothing run yet.
    pub fn new(seed: u64) -> Self {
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
            targets_hash: FNV_OFFSET,
            act_samples: None,
            starved_steps: 0,
            late_choices: 0,
        };
        Episode { record, last: None }
    }

    /// Steps the env with `q` (f32, the precision ACT and the MCU use).
    ///
    /// # Errors
    /// The environment refuses the step.
    pub fn step(&mut self, env: &mut AlohaEnv, q: &[f32; ACTION_DIM]) -> Result<StepOutcome> {
        for v in q {
            for b in v.to_bits().to_le_bytes() {
                self.record.targets_hash = (self.record.targets_hash ^ b as u64).wrapping_mul(FNV_PRIME);
            }
        }
        let out = env.step(&q.map(f64::from))?;
        self.record.steps += 1;
        if out.success && self.record.steps_to_success.is_none() {
            self.record.steps_to_success = Some(self.record.steps);
        }
        self.last = Some(out);
        Ok(out)
    }

    /// What a query reads now, counted as a query: the joints and the top
    /// camera's frame; the stage reward is recorded as the decision's.
    ///
    /// # Errors
    /// Rendering fails.
    pub fn observe(&mut self, env: &mut AlohaEnv) -> Result<Observation> {
        let qpos = env.observation().qpos;
        self.record.decision_stages.push(env.reward());
        let frame = env.render_top()?.to_vec();
        self.record.queries += 1;
        Ok(Observation { qpos, frame })
    }

    /// The finished record.
    pub fn finish(mut self, env: &AlohaEnv) -> EpisodeRecord {
        self.record.max_reward = env.tracker().max_reward;
        if let Some(out) = self.last {
            self.record.success = out.success;
            self.record.held_success = out.held_success;
        }
        self.record
    }
}

/// What one ACT query reads.
pub struct Observation {
    /// The joints.
    pub qpos: [f64; ACTION_DIM],
    /// The top camera's frame, HWC u8.
    pub frame: Vec<u8>,
}

/// Runs one episode from `seed` with `strategy`.
///
/// # Errors
/// The environment renders another size than ACT takes, or the strategy fails.
pub fn run_episode(
    act: &ActPolicy,
    env: &mut AlohaEnv,
    seed: u64,
    strategy: &mut dyn Strategy,
) -> Result<EpisodeRecord> {
    let config = act.config();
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
    strategy.run(act, env, &mut ep)?;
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

impl Query {
    /// Environment `b`'s chunk and features in a batched inference.
    pub fn of_batch(inference: &ActInference, b: usize) -> Self {
        let chunk = inference.chunk(b).iter().map(|r| std::array::from_fn(|i| r[i] as f32)).collect();
        Query { chunk, features: inference.features_of(b), spread: None }
    }
}

/// One ACT query on the current state, counted in `ep`: renders `top`,
/// returns the chunk (f32) and the features; with `sampled`, also the
/// spread over [`UNCERTAINTY_SAMPLES`] latents z ~ N(0, I), decoded in the
/// same batch.
///
/// # Errors
/// Rendering or inference fails.
pub fn query(act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode, sampled: bool) -> Result<Query> {
    let Observation { qpos, frame } = ep.observe(env)?;
    let inference = tch::no_grad(|| act.infer_frames(&[qpos], &[&frame]))?;
    let mut q = Query::of_batch(&inference, 0);
    if sampled {
        // The latents come from the episode seed and the query number, so a
        // resumed or sharded run draws the same ones.
        let mut rng = ChaCha8Rng::seed_from_u64(ep.record.seed ^ (ep.record.queries as u64) << 40);
        let l = act.config().latent_dim as usize;
        let z: Vec<f32> = (0..UNCERTAINTY_SAMPLES * l).map(|_| standard_normal(&mut rng)).collect();
        let z = Tensor::from_slice(&z).view([UNCERTAINTY_SAMPLES as i64, l as i64]);
        let chunks = act.infer_latents(&qpos, &frame, &z)?; // [M, K, 14]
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
