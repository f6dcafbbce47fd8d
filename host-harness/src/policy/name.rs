//! A policy, parsed once from its name: [`Policy`] is the name and the
//! [`PolicyRule`] the [`super::registry`] read from it. Everything else in
//! the crate asks the policy, never the name's spelling.

use std::any::Any;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{ensure, Result};
use selector_core::encode::AlignedImage;
use selector_core::Execution;

use super::episode::Strategy;
use super::registry::Registry;

/// What a policy is, for the rest of the crate: the frontier, the table,
/// the eval file's identity checks and the command line read these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Traits {
    /// Plain or ensembled targets.
    pub execution: Execution,
    /// A fixed schedule's k: the policy is a point of the fixed-schedule
    /// frontier.
    pub fixed_k: Option<usize>,
    /// It picks k' per decision, so it has a matched frontier point.
    pub chooses_k: bool,
    /// The trained selector it runs (it then needs a file).
    pub selector: Option<SelectorUse>,
    /// Where its ensembling decay comes from.
    pub decay: Decay,
    /// It boots the firmware under QEMU, which writes a console log.
    pub on_mcu: bool,
}

/// The selector a policy runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SelectorUse {
    /// f32 or q8 weights.
    pub numbers: Numbers,
    /// Host or firmware.
    pub site: SelectorSite,
}

/// Where a policy's ensembling decay m comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decay {
    /// Plain execution: none.
    None,
    /// `--ensemble-m`. Files from before m was recorded ran ACT's (no
    /// other value reached such a policy then).
    Flag,
    /// `--ensemble-m`, and files from before m was recorded do not say
    /// which (temporal ensembling had the flag from the start).
    FlagUnrecorded,
    /// The firmware's m (ACT's), whatever the flag says: selector images.
    Act,
}

/// How a policy's selector computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Numbers {
    /// f32 weights and activations.
    F32,
    /// int8 weights, int16 activations.
    Q8,
}

impl fmt::Display for Numbers {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Numbers::F32 => "f32",
            Numbers::Q8 => "q8",
        })
    }
}

/// Where a policy's decisions run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SelectorSite {
    /// selector-core on the host.
    Host,
    /// The Cortex-M4F firmware under QEMU, in the loop.
    Mcu,
}

/// The file a selector policy runs, checked by eval before it runs.
#[derive(Debug, Clone)]
pub enum PolicyFile {
    /// A `.ksel` image (run on the host, or flashed at its slot).
    Image {
        /// The image bytes, aligned for zero-copy decoding.
        image: AlignedImage,
        /// Where it was read from.
        path: PathBuf,
    },
    /// A flash binary: the firmware with an image at its slot.
    Flash(PathBuf),
}

/// What a policy's runner is built from.
pub struct Setup<'a> {
    /// ACT's chunk length K.
    pub chunk_len: usize,
    /// The ensembling decay m the flag gives (see [`Decay`]).
    pub ensemble_m: f32,
    /// The policy's checked file, for the policies that need one.
    pub file: Option<&'a PolicyFile>,
    /// Where a firmware run writes its console.
    pub console_log: Option<&'a Path>,
    /// Control steps from a query to its chunk's arrival (see
    /// [`super::chunk_loop`]); 0 is the world that stops.
    pub latency_steps: usize,
}

impl Setup<'_> {
    /// A setup for the rules, which need no file: chunks of `chunk_len`
    /// actions and decay `ensemble_m`.
    pub fn rules(chunk_len: usize, ensemble_m: f32) -> Setup<'static> {
        Setup { chunk_len, ensemble_m, file: None, console_log: None, latency_steps: 0 }
    }

    /// The same under a latency of `steps` control steps.
    pub fn with_latency(mut self, steps: usize) -> Self {
        self.latency_steps = steps;
        self
    }

    /// A runner over `stream` with this setup's latency.
    pub fn runner(&self, stream: crate::execution::ChunkStream) -> super::chunk_loop::ChunkRunner {
        super::chunk_loop::ChunkRunner::new(stream).with_latency(self.latency_steps)
    }

    /// Refuses a latency for a policy (`name`) whose runner does not yet
    /// request ahead of it.
    ///
    /// # Errors
    /// A latency above 0.
    pub fn refuse_latency(&self, name: &str, why: &str) -> Result<()> {
        ensure!(self.latency_steps == 0, "{name} runs only at --latency-steps 0 for now: {why}");
        Ok(())
    }
}

/// What one policy family reads from a name: the policy's parameters, its
/// traits, and its runner. Implemented once per file under
/// [`super::strategies`].
pub trait PolicyRule: fmt::Debug + Send + Sync + 'static {
    /// What the policy is.
    fn traits(&self) -> Traits;

    /// Checks the policy against ACT's chunk length `chunk_len`, before
    /// any episode runs.
    ///
    /// # Errors
    /// Says what does not fit.
    fn check(&self, chunk_len: usize) -> Result<()> {
        let _ = chunk_len;
        Ok(())
    }

    /// The runner of the policy's episodes.
    ///
    /// # Errors
    /// A bad setting or file, or a firmware that will not boot.
    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>>;

    /// The name the policy takes when its decisions run on the firmware
    /// (`--executor mcu`), if it has a firmware form.
    fn mcu_name(&self, name: &str) -> Option<String> {
        let _ = name;
        None
    }

    /// The parameters, for a caller that knows the family.
    fn as_any(&self) -> &dyn Any;
}

/// A policy: its name and what the name means.
#[derive(Clone)]
pub struct Policy {
    name: String,
    rule: Arc<dyn PolicyRule>,
}

impl Policy {
    /// The shipped registry's policy of this name.
    ///
    /// # Errors
    /// Says which names exist when `name` is none of them, and what is
    /// wrong with a name of a known family.
    pub fn parse(name: &str) -> Result<Self> {
        Registry::shipped().parse(name)
    }

    /// A policy of `name` read as `rule`.
    pub fn new(name: &str, rule: Arc<dyn PolicyRule>) -> Self {
        Policy { name: name.to_string(), rule }
    }

    /// The name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// What the policy is.
    pub fn traits(&self) -> Traits {
        self.rule.traits()
    }

    /// The parameters as `T`, when the policy is of `T`'s family.
    pub fn params<T: 'static>(&self) -> Option<&T> {
        self.rule.as_any().downcast_ref::<T>()
    }

    /// True for the trained selectors.
    pub fn is_selector(&self) -> bool {
        self.traits().selector.is_some()
    }

    /// See [`PolicyRule::check`].
    ///
    /// # Errors
    /// As [`PolicyRule::check`].
    pub fn check(&self, chunk_len: usize) -> Result<()> {
        self.rule.check(chunk_len)
    }

    /// See [`PolicyRule::build`].
    ///
    /// # Errors
    /// As [`PolicyRule::build`].
    pub fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        self.rule.build(setup)
    }

    /// The same policy with its decisions on the firmware, or itself when
    /// it has no firmware form.
    ///
    /// # Errors
    /// Never for a name the registry read (the firmware name parses).
    pub fn on_mcu(&self) -> Result<Self> {
        match self.rule.mcu_name(&self.name) {
            Some(name) => Policy::parse(&name),
            None => Ok(self.clone()),
        }
    }
}

impl fmt::Debug for Policy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({:?})", self.name, self.rule)
    }
}

/// Policies are known by their names: one name reads one way.
impl PartialEq for Policy {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
    }
}

/// Splits the `_te` suffix, which runs a rule's targets ensembled.
pub fn split_execution(name: &str) -> (&str, Execution) {
    match name.strip_suffix("_te") {
        Some(base) => (base, Execution::Ensembled),
        None => (name, Execution::Plain),
    }
}

/// A rule's threshold: a finite number >= 0.
///
/// # Errors
/// Names the policy and what the threshold must be.
pub fn threshold(name: &str, text: &str) -> Result<f32> {
    let x: f32 =
        text.parse().map_err(|_| anyhow::anyhow!("bad policy {name}: the threshold {text:?} is not a number"))?;
    ensure!(x.is_finite() && x >= 0.0, "bad policy {name}: the threshold must be a finite number >= 0");
    // One spelling per number, so that one policy never becomes two rows.
    ensure!(
        format!("{x}") == text,
        "bad policy {name}: write the threshold {text:?} as {x} (one spelling per policy, so its rows pair)"
    );
    Ok(x)
}

/// A count in a name (N of `fixed_k<N>`): a number >= 1.
///
/// # Errors
/// Names the policy and the form it expects.
pub fn count(name: &str, text: &str, form: &str) -> Result<usize> {
    let n: usize = text.parse().map_err(|_| anyhow::anyhow!("bad policy {name}: expected {form}, N a number"))?;
    ensure!(n >= 1, "bad policy {name}: N must be at least 1");
    ensure!(
        text == n.to_string(),
        "bad policy {name}: write N {text:?} as {n} (one spelling per policy, so its rows pair)"
    );
    Ok(n)
}

/// Refuses a count `n` of actions that ACT's chunks do not have.
///
/// # Errors
/// `n` is 0 or longer than `chunk_len`.
pub fn within_chunk(what: &str, n: usize, chunk_len: usize) -> Result<()> {
    ensure!(n >= 1, "{what} = 0 must be at least 1");
    ensure!(n <= chunk_len, "{what} = {n} is longer than ACT's chunk ({chunk_len} actions)");
    Ok(())
}
