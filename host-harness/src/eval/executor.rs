//! How much of each ACT chunk runs before ACT is queried again, and one
//! evaluation episode under each strategy.

use anyhow::{bail, ensure, Context, Result};
use selector_core::encode::AlignedImage;
use selector_core::limits::{FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT};
use selector_core::link::ACTION_DIM;
use selector_core::{Model, Scratch};

use crate::act::policy::ActPolicy;
use crate::hil::{Mcu, StepReply};
use crate::sim::env::{AlohaEnv, StepOutcome};

/// Selector limits on the host: the firmware's (the paper size), so that
/// every image the host runs also fits the MCU.
type HostModel<'a> = Model<'a, FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>;

/// A chunk-execution strategy.
pub enum Executor {
    /// Execute the first `k` actions of every chunk (k = K is vanilla ACT).
    Fixed {
        /// Actions per chunk.
        k: usize,
    },
    /// Query every step and average all chunks' predictions for the step,
    /// weighted `w_i = exp(-m i)` with i = 0 the oldest prediction (ACT's).
    TemporalEnsemble {
        /// Weight decay m (ACT: 0.01).
        m: f64,
    },
    /// The selector (selector-core on the host, f32 or q8) picks k' per chunk.
    Adaptive {
        /// The `.ksel` image.
        image: AlignedImage,
    },
    /// The firmware under QEMU picks k' and streams the targets.
    Mcu {
        /// The running firmware.
        mcu: Box<Mcu>,
        /// Next chunk number.
        next_seq: u32,
    },
}

pub use super::schema::EpisodeRecord;

struct Episode {
    record: EpisodeRecord,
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
        };
        Episode { record, last: None }
    }

    /// Steps the env with `q` (as f32, the precision ACT and the MCU use).
    fn step(&mut self, env: &mut AlohaEnv, q: &[f32; ACTION_DIM]) -> Result<bool> {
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
        Executor::Fixed { k } => {
            let k = *k;
            ensure!(k >= 1 && k <= k_max, "fixed k = {k} must be in 1..={k_max}");
            run_chunks(policy, env, &mut ep, |_| Ok(k))?;
        }
        Executor::TemporalEnsemble { m } => {
            let mut chunks: Vec<(usize, Vec<[f32; ACTION_DIM]>)> = Vec::new();
            loop {
                let (chunk, _) = query(policy, env, &mut ep)?;
                let t = ep.record.steps;
                chunks.push((t, chunk));
                chunks.retain(|(start, c)| t < start + c.len());
                // Oldest first: weight exp(-m i), i = 0 the oldest.
                let mut q = [0f64; ACTION_DIM];
                let mut total = 0f64;
                for (i, (start, c)) in chunks.iter().enumerate() {
                    let w = (-*m * i as f64).exp();
                    for (acc, v) in q.iter_mut().zip(&c[t - start]) {
                        *acc += w * *v as f64;
                    }
                    total += w;
                }
                let q: [f32; ACTION_DIM] = std::array::from_fn(|i| (q[i] / total) as f32);
                ep.record.ks.push(1);
                if ep.step(env, &q)? {
                    break;
                }
            }
        }
        Executor::Adaptive { image } => {
            let model = HostModel::decode(image.as_bytes()).context("the selector image does not decode")?;
            ensure!(
                model.header().input_dim == policy.config().feature_dim() as usize,
                "the selector takes D = {} features, ACT gives {}",
                model.header().input_dim,
                policy.config().feature_dim()
            );
            let mut scratch = Box::new(Scratch::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::new());
            run_chunks(policy, env, &mut ep, |features| Ok(model.select(features, &mut scratch)?.k as usize))?;
        }
        Executor::Mcu { mcu, next_seq } => {
            loop {
                let (chunk, features) = query(policy, env, &mut ep)?;
                let seq = *next_seq;
                let reply = mcu.chunk(seq, &features, &chunk)?;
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

/// Decision after decision: query ACT, let `decide(features)` pick k', run the
/// first k' actions of the chunk; until the episode ends.
fn run_chunks(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    ep: &mut Episode,
    mut decide: impl FnMut(&[f32]) -> Result<usize>,
) -> Result<()> {
    loop {
        let (chunk, features) = query(policy, env, ep)?;
        let k = decide(&features)?.min(chunk.len());
        ep.record.ks.push(k as u16);
        for q in chunk.iter().take(k) {
            if ep.step(env, q)? {
                return Ok(());
            }
        }
    }
}

/// One ACT query on the current state: renders `top`, returns the chunk (f32)
/// and the features.
fn query(policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<(Vec<[f32; ACTION_DIM]>, Vec<f32>)> {
    let qpos = env.observation().qpos;
    ep.record.decision_stages.push(env.reward());
    let frame = env.render_top()?.to_vec();
    let inference = tch::no_grad(|| policy.infer_frames(&[qpos], &[&frame]))?;
    ep.record.queries += 1;
    Ok((to_f32(&inference.chunk(0)), inference.features_of(0)))
}
