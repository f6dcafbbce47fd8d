//! How much of each ACT chunk runs before ACT is queried again, and one
//! evaluation episode under each strategy.

use anyhow::{bail, ensure, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use selector_core::chunk::ensemble::ACT_DECAY;
use selector_core::encode::AlignedImage;
use selector_core::limits::{FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT};
use selector_core::link::ACTION_DIM;
use selector_core::{Execution, Model, Scratch};
use tch::{Kind, Tensor};

use super::cuts;
use super::schema::{CutRule, UNCERTAINTY_SAMPLES};
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::hil::{Mcu, StepReply};
use crate::sim::env::{AlohaEnv, StepOutcome};

/// Selector limits on the host: the firmware's (the paper size), so that
/// every image the host runs also fits the MCU. `eval` checks images with
/// these limits before it runs ([`IMAGE_LIMITS`]), so no image passes the
/// check and fails mid-run.
type HostModel<'a> = Model<'a, FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>;

/// (most inputs, most hidden units) of a selector image the host runs.
pub const IMAGE_LIMITS: (usize, usize) = (FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN);

/// A chunk-execution strategy.
pub enum Executor {
    /// Query ACT, let `rule` pick k', run k' targets from `stream` (plain
    /// or ensembled), repeat.
    Chunked {
        /// Where each chunk is cut.
        rule: Rule,
        /// How the k' actions become targets.
        stream: ChunkStream,
    },
    /// The rollout oracle (evaluation only) over an exact ensembled buffer.
    Oracle {
        /// Candidates and base rule.
        oracle: super::oracle::Oracle,
        /// The path's chunk buffer.
        stream: ChunkStream,
    },
    /// The firmware under QEMU picks k' and streams the targets.
    Mcu {
        /// The running firmware.
        mcu: Box<Mcu>,
        /// Next chunk number.
        next_seq: u32,
    },
}

impl Executor {
    /// The first `k` actions of every chunk, as predicted.
    pub fn fixed(k: usize) -> Self {
        let stream = ChunkStream::exact(Execution::Plain, ACT_DECAY).expect("ACT's decay is valid");
        Executor::Chunked { rule: Rule::Fixed(k), stream }
    }

    /// Temporal ensembling with decay `m`: a query every step, each target
    /// the ensemble of every chunk covering the step (`fixed_k1` over the
    /// exact ensembled buffer, the one ensembling implementation).
    ///
    /// # Errors
    /// `m` is not finite and >= 0.
    pub fn temporal_ensemble(m: f32) -> Result<Self> {
        Ok(Executor::Chunked { rule: Rule::Fixed(1), stream: ChunkStream::exact(Execution::Ensembled, m)? })
    }

    /// The rollout oracle over the selectors' candidates, each branch
    /// finished by `fixed_k<base>_te` (see [`super::oracle`]).
    ///
    /// # Errors
    /// `m` is not finite and >= 0.
    pub fn oracle(base: usize, m: f32) -> Result<Self> {
        let candidates = super::oracle::ORACLE_CANDIDATES.iter().map(|&k| k as usize).collect();
        Ok(Executor::Oracle {
            oracle: super::oracle::Oracle { candidates, base },
            stream: ChunkStream::exact(Execution::Ensembled, m)?,
        })
    }

    /// The selector `image` in the execution mode it was trained for, with
    /// the firmware's chunk buffer.
    ///
    /// # Errors
    /// The image does not decode.
    pub fn selector(image: AlignedImage) -> Result<Self> {
        let execution = HostModel::decode(image.as_bytes())
            .context("the selector image does not decode")?
            .header()
            .profile
            .execution;
        Ok(Executor::Chunked { rule: Rule::Selector(image), stream: ChunkStream::firmware(execution) })
    }
}

/// Where a chunk is cut.
pub enum Rule {
    /// Execute the first `k` actions (k = K is vanilla ACT).
    Fixed(usize),
    /// The selector (selector-core on the host, f32 or q8) picks k'.
    Selector(AlignedImage),
    /// A training-free cut rule with its threshold.
    Cut(CutRule, f32),
}

pub use super::schema::EpisodeRecord;

/// One episode's record as it runs (cloned by the oracle's branches).
#[derive(Clone)]
pub(super) struct Episode {
    pub(super) record: EpisodeRecord,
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

    /// Steps the env with `q` (as f32, the precision ACT and the MCU use).
    pub(super) fn step(&mut self, env: &mut AlohaEnv, q: &[f32; ACTION_DIM]) -> Result<bool> {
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

fn to_f32(chunk: &[[f64; ACTION_DIM]]) -> Vec<[f32; ACTION_DIM]> {
    chunk.iter().map(|r| std::array::from_fn(|i| r[i] as f32)).collect()
}

/// Runs one episode from `seed` with `executor`.
pub fn run_episode(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    seed: u64,
    executor: &mut Executor,
) -> Result<EpisodeRecord> {
    let k_max = policy.config().chunk_size as usize;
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
    match executor {
        Executor::Chunked { rule: Rule::Fixed(k), stream } => {
            let k = *k;
            ensure!(k >= 1 && k <= k_max, "fixed k = {k} must be in 1..={k_max}");
            run_chunks(policy, env, &mut ep, stream, false, |_| Ok(k))?;
        }
        Executor::Chunked { rule: Rule::Cut(rule, threshold), stream } => {
            let (rule, threshold) = (*rule, *threshold);
            let sampled = rule == CutRule::Uncertainty;
            run_chunks(policy, env, &mut ep, stream, sampled, |q| {
                Ok(cuts::cut(rule, threshold, &q.chunk, q.spread.as_deref()))
            })?;
        }
        Executor::Chunked { rule: Rule::Selector(image), stream } => {
            let model = HostModel::decode(image.as_bytes()).context("the selector image does not decode")?;
            let header = model.header();
            ensure!(
                header.encoder_dim() == policy.config().feature_dim() as usize,
                "the selector takes {} encoder features, ACT gives {}",
                header.encoder_dim(),
                policy.config().feature_dim()
            );
            ensure!(
                header.profile.execution == stream.execution(),
                "the selector image was trained for {:?} execution, this run executes {:?}",
                header.profile.execution,
                stream.execution()
            );
            let mut scratch = Box::new(Scratch::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::new());
            let mut input = vec![0f32; header.input_dim];
            run_chunks(policy, env, &mut ep, stream, false, |q| {
                let x = model.input_for(&q.features, &q.chunk, &mut input)?;
                Ok(model.select(x, &mut scratch)?.k as usize)
            })?;
        }
        Executor::Oracle { oracle, stream } => {
            super::oracle::run(policy, env, &mut ep, stream, oracle)?;
        }
        Executor::Mcu { mcu, next_seq } => {
            loop {
                let Query { chunk, features, .. } = query(policy, env, &mut ep, false)?;
                let seq = *next_seq;
                // The episode's first chunk empties an ensembled image's buffer.
                let first_of_episode = ep.record.queries == 1;
                let reply = mcu.chunk(seq, first_of_episode, &features, &chunk)?;
                *next_seq += 1;
                ep.record.ks.push(reply.k);
                let mut target = reply.target;
                let mut done;
                loop {
                    done = ep.step(env, &target.q)?;
                    match mcu.tick(target.step)? {
                        StepReply::Target(t) => {
                            if done {
                                // Episode over mid-chunk: drain the chunk so
                                // the firmware asks for the next one.
                                target = t;
                                while let StepReply::Target(t) = mcu.tick(target.step)? {
                                    target = t;
                                }
                                break;
                            }
                            target = t;
                        }
                        StepReply::NeedChunk(next) if next == *next_seq => break,
                        other => bail!("unexpected MCU reply {other:?}"),
                    }
                }
                if done {
                    break;
                }
            }
        }
    }
    Ok(ep.finish(env))
}

/// Decision after decision: query ACT, let `decide` pick k', run k'
/// targets from `stream`; until the episode ends. With `sampled` each query
/// also decodes [`UNCERTAINTY_SAMPLES`] latents for the chunk's spread.
fn run_chunks(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    ep: &mut Episode,
    stream: &mut ChunkStream,
    sampled: bool,
    mut decide: impl FnMut(&Query) -> Result<usize>,
) -> Result<()> {
    stream.start_episode();
    loop {
        let q = query(policy, env, ep, sampled)?;
        let k = decide(&q)?.clamp(1, q.chunk.len());
        ep.record.ks.push(k as u16);
        let start = ep.record.steps;
        stream.push(start, &q.chunk)?;
        for step in start..start + k {
            if ep.step(env, &stream.target(step)?)? {
                return Ok(());
            }
        }
    }
}

/// What one ACT query gives.
pub(super) struct Query {
    /// The chunk (z = 0), f32.
    pub(super) chunk: Vec<[f32; ACTION_DIM]>,
    /// The selector's encoder features.
    features: Vec<f32>,
    /// Per step, the spread of the latent samples' chunks (sampled queries).
    spread: Option<Vec<f32>>,
}

/// One ACT query on the current state: renders `top`, returns the chunk (f32)
/// and the features; with `sampled`, also the spread over
/// [`UNCERTAINTY_SAMPLES`] latents z ~ N(0, I), decoded in the same batch.
pub(super) fn query(policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode, sampled: bool) -> Result<Query> {
    let qpos = env.observation().qpos;
    ep.record.decision_stages.push(env.reward());
    let frame = env.render_top()?.to_vec();
    let inference = tch::no_grad(|| policy.infer_frames(&[qpos], &[&frame]))?;
    ep.record.queries += 1;
    let mut q = Query { chunk: to_f32(&inference.chunk(0)), features: inference.features_of(0), spread: None };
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
