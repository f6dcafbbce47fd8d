//! Decision after decision: query ACT, let a [`Rule`] pick k', run k'
//! targets from the chunk stream; until the episode ends. The stale-plan
//! rule may also end a chunk early, from the joints measured at each step.

use anyhow::{ensure, Context, Result};
use selector_core::chunk::stale::StaleTrigger;
use selector_core::encode::AlignedImage;
use selector_core::limits::{FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT};
use selector_core::{Execution, Model, Scratch};

use crate::act::policy::ActPolicy;
use crate::eval::cuts;
use crate::eval::executor::{query, Episode, Query, Strategy};
use crate::eval::schema::{CutRule, MIN_CUT};
use crate::execution::ChunkStream;
use crate::sim::env::AlohaEnv;

/// The selector at the firmware's limits (see
/// [`crate::eval::executor::IMAGE_LIMITS`]).
type HostModel<'a> = Model<'a, FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>;

/// Where a chunk is cut.
pub enum Rule {
    /// Execute the first `k` actions (k = K is vanilla ACT).
    Fixed(usize),
    /// The selector (selector-core on the host, f32 or q8) picks k'; with
    /// `stale`, selector-core's stale-plan trigger with that threshold may
    /// end the chunk earlier (never before [`MIN_CUT`] steps).
    Selector {
        /// The selector image.
        image: AlignedImage,
        /// The trigger's threshold, if any.
        stale: Option<f32>,
    },
    /// A training-free cut rule with its threshold.
    Cut(CutRule, f32),
    /// At most `k` actions, cut earlier when selector-core's stale-plan
    /// trigger fires on the measured joints (never before [`MIN_CUT`] steps).
    Stale {
        /// The most actions a chunk runs.
        k: usize,
        /// The trigger's threshold.
        threshold: f32,
    },
}

/// The execution mode a selector image was trained for.
///
/// # Errors
/// The image does not decode.
pub fn image_execution(image: &AlignedImage) -> Result<Execution> {
    Ok(HostModel::decode(image.as_bytes()).context("the selector image does not decode")?.header().profile.execution)
}

/// A [`Rule`] over a chunk stream.
pub struct Chunked {
    /// Where each chunk is cut.
    pub rule: Rule,
    /// How the k' actions become targets.
    pub stream: ChunkStream,
}

impl Strategy for Chunked {
    fn run(&mut self, policy: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let stream = &mut self.stream;
        match &self.rule {
            Rule::Fixed(k) => {
                let (k, k_max) = (*k, policy.config().chunk_size as usize);
                ensure!(k >= 1 && k <= k_max, "fixed k = {k} must be in 1..={k_max}");
                run_chunks(policy, env, ep, stream, false, None, |_| Ok(k))
            }
            Rule::Stale { k, threshold } => {
                let (k, k_max) = (*k, policy.config().chunk_size as usize);
                ensure!(k >= 1 && k <= k_max, "stale-plan k = {k} must be in 1..={k_max}");
                let mut trigger = StaleTrigger::new(*threshold, MIN_CUT as u16)?;
                run_chunks(policy, env, ep, stream, false, Some(&mut trigger), |_| Ok(k))
            }
            Rule::Cut(rule, threshold) => {
                let (rule, threshold) = (*rule, *threshold);
                let sampled = rule == CutRule::Uncertainty;
                run_chunks(policy, env, ep, stream, sampled, None, |q| {
                    Ok(cuts::cut(rule, threshold, &q.chunk, q.spread.as_deref()))
                })
            }
            Rule::Selector { image, stale } => {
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
                let mut trigger = stale.map(|x| StaleTrigger::new(x, MIN_CUT as u16)).transpose()?;
                run_chunks(policy, env, ep, stream, false, trigger.as_mut(), |q| {
                    let x = model.input_for(&q.features, &q.chunk, &mut input)?;
                    Ok(model.select(x, &mut scratch)?.k as usize)
                })
            }
        }
    }
}

/// Decision after decision: query ACT, let `decide` pick k', run k'
/// targets from `stream`; until the episode ends. With `sampled` each query
/// also decodes the uncertainty cut's latent samples. With a `trigger` a
/// chunk also ends after the step where it fires; `ks` then records the
/// steps that ran instead of the k' chosen.
fn run_chunks(
    policy: &ActPolicy,
    env: &mut AlohaEnv,
    ep: &mut Episode,
    stream: &mut ChunkStream,
    sampled: bool,
    mut trigger: Option<&mut StaleTrigger>,
    mut decide: impl FnMut(&Query) -> Result<usize>,
) -> Result<()> {
    stream.start_episode();
    loop {
        let q = query(policy, env, ep, sampled)?;
        let k = decide(&q)?.clamp(1, q.chunk.len());
        ep.record.ks.push(k as u16);
        let start = ep.record.steps;
        stream.push(start, &q.chunk)?;
        if let Some(t) = trigger.as_deref_mut() {
            t.start_chunk();
        }
        for step in start..start + k {
            let target = stream.target(step)?;
            if ep.step(env, &target)? {
                return Ok(());
            }
            if let Some(t) = trigger.as_deref_mut() {
                // What a servo bus gives the MCU: the joints after the step, as f32.
                let measured = env.observation().qpos.map(|v| v as f32);
                if t.step(&target, &measured)? {
                    if let Some(last) = ep.record.ks.last_mut() {
                        *last = (step + 1 - start) as u16;
                    }
                    break;
                }
            }
        }
    }
}
