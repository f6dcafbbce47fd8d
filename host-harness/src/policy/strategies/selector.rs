//! The trained selector: at each chunk it reads ACT's encoder features
//! (and, when its image says so, the chunk features) and picks k' from its
//! candidates. Names: `adaptive_f32`, `adaptive_q8` (plain execution) and
//! `adaptive_te`, `adaptive_te_q8` (ensembled) run selector-core on the
//! host; `adaptive_mcu`, `adaptive_mcu_q8`, `adaptive_mcu_te`,
//! `adaptive_mcu_te_q8` run the firmware under QEMU. Each may carry a
//! label, `_<label>`; a label ending in `_stale_<x>` adds the stale-plan
//! trigger, which may end the selector's chunks early.
//!
//! Under latency d (host only, for now): k' is picked when a chunk arrives
//! and counts the actions run from then; the request goes out at k' − d.
//! A k' below d is a late choice (counted): the next chunk comes d steps
//! after the decision.

use std::any::Any;
use std::sync::Arc;

use anyhow::{bail, ensure, Context, Result};
use selector_core::chunk::stale::StaleTrigger;
use selector_core::encode::AlignedImage;
use selector_core::limits::{FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT};
use selector_core::{Execution, Model, Scratch};

use super::firmware::{trigger_config, OnMcu};
use super::MIN_CUT;
use crate::act::policy::ActPolicy;
use crate::execution::ChunkStream;
use crate::policy::chunk_loop::{run_loop, ChunkRunner};
use crate::policy::episode::{Episode, Strategy};
use crate::policy::name::{
    threshold, Decay, Numbers, PolicyFile, PolicyRule, SelectorSite, SelectorUse, Setup, Traits,
};
use crate::policy::registry::Family;
use crate::sim::env::AlohaEnv;

/// The family on the host.
pub const FAMILY: Family = Family {
    pattern: "adaptive_{f32,q8,te,te_q8}[_<label>]",
    takes_file: true,
    summary: "the trained selector (a .ksel image) on the host; te: trained for ensembled execution; \
              a label ending _stale_<x> adds the trigger",
    parse: |name| parse(name, SelectorSite::Host),
};

/// The family on the firmware.
pub const MCU_FAMILY: Family = Family {
    pattern: "adaptive_mcu{,_q8,_te,_te_q8}[_<label>]",
    takes_file: true,
    summary: "the selector on the firmware under QEMU: a .ksel flashed at its slot, or a flash .bin \
              (--executor mcu renames adaptive_ to this)",
    parse: |name| parse(name, SelectorSite::Mcu),
};

/// The selectors at the firmware's limits: every image the host runs also
/// fits the MCU.
pub type HostModel<'a> = Model<'a, FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>;

/// (most inputs, most hidden units) of a selector image the host runs: the
/// firmware's (the paper size). `eval` checks images with these limits
/// before it runs, so no image passes the check and fails mid-run.
pub const IMAGE_LIMITS: (usize, usize) = (FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN);

/// A selector policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Selector {
    /// f32 or q8.
    pub numbers: Numbers,
    /// Host or firmware.
    pub site: SelectorSite,
    /// Plain or ensembled (the image must say the same).
    pub execution: Execution,
    /// The stale-plan trigger's threshold, when it may also end the
    /// selector's chunks early (label `_stale_<x>`).
    pub stale: Option<f32>,
}

/// The name stems, longest first so that `adaptive_mcu_q8` is not read as
/// `adaptive_mcu` with label `q8`, nor `adaptive_mcu_te` as `adaptive_mcu`
/// with label `te`.
const STEMS: [(&str, Numbers, SelectorSite, Execution); 8] = [
    ("adaptive_mcu_te_q8", Numbers::Q8, SelectorSite::Mcu, Execution::Ensembled),
    ("adaptive_mcu_te", Numbers::F32, SelectorSite::Mcu, Execution::Ensembled),
    ("adaptive_mcu_q8", Numbers::Q8, SelectorSite::Mcu, Execution::Plain),
    ("adaptive_mcu", Numbers::F32, SelectorSite::Mcu, Execution::Plain),
    ("adaptive_te_q8", Numbers::Q8, SelectorSite::Host, Execution::Ensembled),
    ("adaptive_te", Numbers::F32, SelectorSite::Host, Execution::Ensembled),
    ("adaptive_f32", Numbers::F32, SelectorSite::Host, Execution::Plain),
    ("adaptive_q8", Numbers::Q8, SelectorSite::Host, Execution::Plain),
];

/// The stem of a selector of this kind.
fn stem(numbers: Numbers, site: SelectorSite, execution: Execution) -> &'static str {
    STEMS.iter().find(|(_, n, s, e)| (*n, *s, *e) == (numbers, site, execution)).map_or("adaptive_f32", |(s, ..)| s)
}

/// Splits a selector name into its kind and its label suffix (`""` or `_<label>`).
fn split(name: &str) -> Option<(Numbers, SelectorSite, Execution, &str)> {
    STEMS.iter().find_map(|&(stem, numbers, site, execution)| {
        let rest = name.strip_prefix(stem)?;
        (rest.is_empty() || (rest.len() > 1 && rest.starts_with('_'))).then_some((numbers, site, execution, rest))
    })
}

fn parse(name: &str, family_site: SelectorSite) -> Option<Result<Arc<dyn PolicyRule>>> {
    let (numbers, site, execution, label) = split(name)?;
    if site != family_site {
        return None;
    }
    // `_stale_<x>` ends the label, alone or after another (`_distill_stale_0.2`).
    let stale = label.rfind("_stale_").map(|at| &label[at + "_stale_".len()..]);
    Some(
        stale
            .map(|x| threshold(name, x))
            .transpose()
            .map(|stale| Arc::new(Selector { numbers, site, execution, stale }) as _),
    )
}

/// A selector `name` with its number format and execution changed (its
/// site and label kept): the name an image of that kind must run under.
pub fn renamed(name: &str, numbers: Numbers, execution: Execution) -> String {
    match split(name) {
        Some((_, site, _, label)) => format!("{}{label}", stem(numbers, site, execution)),
        None => name.to_string(),
    }
}

/// The execution mode a selector image was trained for.
///
/// # Errors
/// The image does not decode.
pub fn image_execution(image: &AlignedImage) -> Result<Execution> {
    Ok(HostModel::decode(image.as_bytes()).context("the selector image does not decode")?.header().profile.execution)
}

impl PolicyRule for Selector {
    fn traits(&self) -> Traits {
        let decay = if self.execution == Execution::Ensembled { Decay::Act } else { Decay::None };
        let selector = Some(SelectorUse { numbers: self.numbers, site: self.site });
        let on_mcu = self.site == SelectorSite::Mcu;
        Traits { execution: self.execution, fixed_k: None, chooses_k: true, selector, decay, on_mcu }
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        let file = setup.file.context("a selector policy needs its image or flash binary")?;
        match (self.site, file) {
            (SelectorSite::Host, PolicyFile::Image { image, .. }) => {
                Ok(Box::new(OnHost::new(image.clone(), self.stale)?.with_latency(setup.latency_steps)))
            }
            (SelectorSite::Host, PolicyFile::Flash(path)) => {
                bail!("{} is a flash binary; run it as adaptive_mcu={}", path.display(), path.display())
            }
            (SelectorSite::Mcu, file) => self.boot(file, setup),
        }
    }

    fn mcu_name(&self, name: &str) -> Option<String> {
        let (numbers, site, execution, label) = split(name)?;
        (site == SelectorSite::Host).then(|| format!("{}{label}", stem(numbers, SelectorSite::Mcu, execution)))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

impl Selector {
    /// Boots the firmware with the policy's image and checks that it runs
    /// the image as the name says.
    fn boot(&self, file: &PolicyFile, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        let (mut mcu, flash) = match file {
            PolicyFile::Image { image, path } => {
                let stem = path.file_stem().map_or("selector".into(), |s| s.to_string_lossy());
                let label = format!("eval-{stem}");
                (OnMcu::boot(Some(image.as_bytes()), &label, setup.console_log)?, path.clone())
            }
            PolicyFile::Flash(path) => (OnMcu::boot_flash(path, setup.console_log)?, path.clone()),
        };
        let boot = &mcu.mcu().boot;
        ensure!(
            boot.mode == selector_core::link::Mode::Adaptive,
            "the firmware rejected the selector image in {} (error {}); it would run in fallback",
            flash.display(),
            selector_core::Error::code_name(boot.image_error)
        );
        let runs = mcu.mcu().profile().execution;
        ensure!(
            runs == self.execution,
            "the firmware runs its image with {runs:?} execution, the policy name asks for {:?}",
            self.execution
        );
        // Under latency the firmware asks ahead on its own clock, as the host's loop.
        Ok(match self.stale {
            None => Box::new(mcu.with_latency(setup.latency_steps)?),
            Some(x) => {
                // The selector's k' uncapped; the trigger may end its chunks early.
                mcu.configure(trigger_config(0, x, false))?;
                Box::new(mcu.with_latency(setup.latency_steps)?.measured())
            }
        })
    }
}

/// The selector in selector-core on the host, over the firmware's chunk buffer.
pub struct OnHost {
    image: AlignedImage,
    runner: ChunkRunner,
}

impl OnHost {
    /// The selector `image` in the execution mode it was trained for, with
    /// the firmware's chunk buffer; with `stale`, the stale-plan trigger of
    /// that threshold may end its chunks early, over the firmware's full pool.
    ///
    /// # Errors
    /// The image does not decode, or the threshold is bad.
    pub fn new(image: AlignedImage, stale: Option<f32>) -> Result<Self> {
        let execution = image_execution(&image)?;
        Self::in_mode(image, execution, stale)
    }

    /// The same in `execution`, whatever the image was trained for (each
    /// episode then refuses an image of another mode).
    ///
    /// # Errors
    /// The threshold is bad.
    pub fn in_mode(image: AlignedImage, execution: Execution, stale: Option<f32>) -> Result<Self> {
        let stream = match stale {
            None => ChunkStream::selector(execution),
            Some(_) => ChunkStream::selector_with_trigger(execution),
        };
        let trigger = stale.map(|x| StaleTrigger::new(x, MIN_CUT as u16)).transpose()?;
        Ok(OnHost { image, runner: ChunkRunner::new(stream).with_trigger(trigger) })
    }

    /// The same with chunks arriving `steps` control steps after their query.
    pub fn with_latency(mut self, steps: usize) -> Self {
        self.runner = self.runner.with_latency(steps);
        self
    }
}

impl Strategy for OnHost {
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let model = HostModel::decode(self.image.as_bytes()).context("the selector image does not decode")?;
        let header = model.header();
        let feature_dim = act.config().feature_dim() as usize;
        ensure!(
            header.encoder_dim() == feature_dim,
            "the selector takes {} encoder features, ACT gives {feature_dim}",
            header.encoder_dim()
        );
        let execution = self.runner.stream.execution();
        ensure!(
            header.profile.execution == execution,
            "the selector image was trained for {:?} execution, this run executes {execution:?}",
            header.profile.execution
        );
        let mut scratch = Box::new(Scratch::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::new());
        let mut input = vec![0f32; header.input_dim];
        run_loop(act, env, ep, &mut self.runner, false, |q, _| {
            let x = model.input_for(&q.features, &q.chunk, &mut input)?;
            Ok(model.select(x, &mut scratch)?.k as usize)
        })
    }
}
