//! `ksel.Executor`: the firmware's chunk executor (selector-core's
//! `executor::Executor`, the code the Cortex-M4F runs), driven with the
//! link's messages. It takes chunks and measured joints and gives one joint
//! target per control step and "request now" signals; with an image it
//! decides each chunk's k', without one it runs the fallback rule
//! (`max_k` actions of each chunk, plain or ensembled), with a threshold
//! the stale-plan trigger, and with `latency_steps` it asks ahead.

use numpy::PyArray1;
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use selector_core::executor::{self as core, Board, Link};
use selector_core::link::{BootInfo, ChunkPart, ExecutorConfig, HostMessage, McuMessage, Mode, ACTION_DIM};

use crate::arrays::{chunk as chunk_values, row, to_numpy, vector};
use crate::errors::reported;
use crate::image::{Decision, Image};
use crate::owned::OwnedBytes;

/// The messages the executor sent since the last call.
#[derive(Default)]
struct Outbox(Vec<McuMessage>);

impl Link for Outbox {
    fn send(&mut self, message: &McuMessage) {
        self.0.push(message.clone());
    }
}

/// No timer and no stack probe on the host: the counters read 0 for them.
struct NoBoard;

impl Board for NoBoard {
    fn mark(&self) -> u32 {
        0
    }
    fn since(&self, _: u32) -> u32 {
        0
    }
    fn stack_high_water(&self) -> u32 {
        0
    }
}

/// What one call streamed: the next step's target, and whether the
/// executor asks for the next chunk now.
#[pyclass(module = "ksel", frozen)]
pub struct Step {
    target: Option<[f32; ACTION_DIM]>,
    /// The global step the target is for (None with no target).
    #[pyo3(get)]
    step: Option<u32>,
    /// The target's index in its chunk.
    #[pyo3(get)]
    index: Option<u16>,
    /// The executor asks for the next chunk (`Executor.chunk`).
    #[pyo3(get)]
    need_chunk: bool,
    /// No buffered action covers the step: the last target is held.
    #[pyo3(get)]
    starved: bool,
}

#[pymethods]
impl Step {
    /// The joint target to send (float32, 14 values), or None when the
    /// executor waits for a chunk (the world that stops, `latency_steps=0`).
    #[getter]
    fn target<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f32>>> {
        self.target.as_ref().map(|q| to_numpy(py, q))
    }

    fn __repr__(&self) -> String {
        let py_opt = |v: Option<String>| v.unwrap_or_else(|| "None".into());
        format!(
            "Step(step={}, index={}, need_chunk={}, starved={})",
            py_opt(self.step.map(|s| s.to_string())),
            py_opt(self.index.map(|i| i.to_string())),
            if self.need_chunk { "True" } else { "False" },
            if self.starved { "True" } else { "False" }
        )
    }
}

/// The firmware's chunk executor.
#[pyclass(module = "ksel")]
pub struct Executor {
    // Declared before `image`, so it drops first: it borrows the image.
    core: Box<core::Executor>,
    #[expect(dead_code, reason = "held, never read: `core` borrows it")]
    image: Option<OwnedBytes>,
    outbox: Outbox,
    /// What it booted with.
    booted: BootInfo,
    /// The chunk the executor asked for.
    wanted: Option<u32>,
    /// The step of the last target it streamed.
    last_step: Option<u32>,
}

#[pymethods]
impl Executor {
    /// Boots the executor with the selector `image` (None: the fallback
    /// rule, vanilla ACT), then applies the configuration: `max_k` caps k'
    /// (0: no cap), `stale_threshold` turns on the stale-plan trigger (never
    /// before `stale_min_steps`), `ensembled_fallback` ensembles without an
    /// image, `latency_steps` asks that many steps ahead.
    #[new]
    #[pyo3(signature = (image=None, *, max_k=0, stale_threshold=None, stale_min_steps=10, ensembled_fallback=false, latency_steps=0))]
    fn new(
        py: Python<'_>,
        image: Option<&Image>,
        max_k: u16,
        stale_threshold: Option<f32>,
        stale_min_steps: u16,
        ensembled_fallback: bool,
        latency_steps: u16,
    ) -> PyResult<Self> {
        let image = image.map(|i| OwnedBytes::new(i.owned.bytes()));
        let mut core = Box::new(core::Executor::new());
        // SAFETY: `core` borrows the image bytes; it is declared before
        // `image` in `Executor`, so it drops first, and the bytes never move.
        let slot: &'static [u8] = match &image {
            Some(bytes) => unsafe { bytes.as_static() },
            None => &[],
        };
        let boot = core.boot(slot);
        if let (Some(_), Mode::Fallback) = (&image, boot.mode) {
            return Err(reported(py, boot.image_error, "the firmware cannot run this image"));
        }
        let mut executor =
            Executor { core, image, outbox: Outbox::default(), booted: boot, wanted: Some(0), last_step: None };
        let config = ExecutorConfig { max_k, stale_threshold, stale_min_steps, ensembled_fallback, latency_steps };
        if config != ExecutorConfig::default() {
            match executor.send(HostMessage::Configure(config)).as_slice() {
                [McuMessage::Configured { error: 0, .. }] => {}
                [McuMessage::Configured { error, .. }] => {
                    return Err(reported(py, *error, "the executor refused its configuration"));
                }
                other => return Err(unexpected(other)),
            }
        }
        Ok(executor)
    }

    /// What the executor booted with: its mode, the image's kind and
    /// dimensions, and K.
    #[getter]
    fn boot<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let b = &self.booted;
        let d = PyDict::new(py);
        d.set_item("mode", if b.mode == Mode::Adaptive { "adaptive" } else { "fallback" })?;
        d.set_item("chunk_len", b.chunk_len)?;
        d.set_item("dims", b.dims.to_vec())?;
        d.set_item("encoder_dim", b.encoder_dim())?;
        Ok(d)
    }

    /// The chunk the executor asks for (its seq), or None.
    #[getter]
    fn wants_chunk(&self) -> Option<u32> {
        self.wanted
    }

    /// Gives the executor the chunk it asked for: `actions` (float32, shape
    /// (K, 14)) and, with an image, ACT's encoder `features` (float32);
    /// `first_of_episode` forgets the chunks an ensembled run buffered.
    /// Returns the decision and, when it streams one at once (always at
    /// latency 0, and for an episode's first chunk under latency), the next
    /// step. A chunk the executor refuses raises its error and changes nothing.
    #[pyo3(signature = (actions, features=None, first_of_episode=false))]
    fn chunk(
        &mut self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        features: Option<&Bound<'_, PyAny>>,
        first_of_episode: bool,
    ) -> PyResult<(Decision, Option<Step>)> {
        let seq = self.wanted.ok_or_else(|| {
            PyRuntimeError::new_err("the executor has not asked for a chunk: tick until a Step says need_chunk")
        })?;
        // The link carries little-endian bytes: the one copy a chunk takes.
        let actions: Vec<u8> =
            chunk_values(actions, "actions")?.as_slice().iter().flat_map(|v| v.to_le_bytes()).collect();
        let features: Vec<u8> = match features {
            Some(f) => vector(f, "features")?.as_slice().iter().flat_map(|v| v.to_le_bytes()).collect(),
            None => Vec::new(),
        };
        let replies = self.send(HostMessage::Chunk { seq, first_of_episode, features: &features, actions: &actions });
        let mut replies = replies.into_iter();
        let decision = match replies.next() {
            Some(McuMessage::Decision { index, k, logits, .. }) => {
                Decision { k, index: usize::from(index), logits: logits.to_vec() }
            }
            Some(McuMessage::Rejected { error, part, index, .. }) => {
                let part = match part {
                    ChunkPart::Features => "features",
                    ChunkPart::Actions => "actions",
                };
                return Err(reported(py, error, &format!("the executor rejected the chunk ({part}, index {index})")));
            }
            other => return Err(unexpected(other.as_slice())),
        };
        self.wanted = None;
        let rest: Vec<McuMessage> = replies.collect();
        let step = if rest.is_empty() { None } else { Some(self.streamed(rest)?) };
        Ok((decision, step))
    }

    /// Reports that the last target ran, with the `joints` then measured
    /// (float32, 14 values; the trigger reads them), and returns the next step.
    #[pyo3(signature = (joints=None))]
    fn tick(&mut self, joints: Option<&Bound<'_, PyAny>>) -> PyResult<Step> {
        let step = self.last()?;
        let joints = match joints {
            Some(j) => row(j, "joints")?.iter().flat_map(|v| v.to_le_bytes()).collect(),
            None => Vec::new(),
        };
        let replies = self.send(HostMessage::Tick { step, joints: &joints });
        self.streamed(replies)
    }

    /// At latency 0: the chunk asked for will not come in time for the next
    /// step; the executor runs on the buffered actions, then holds.
    fn late(&mut self) -> PyResult<Step> {
        let step = self.last()?;
        let replies = self.send(HostMessage::Late { step });
        self.streamed(replies)
    }

    /// The executor's counters (frames, rejections, starved steps, decisions, ...).
    #[getter]
    fn counters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.core.counters;
        let d = PyDict::new(py);
        d.set_item("rejected", c.rejected)?;
        d.set_item("starved", c.starved)?;
        d.set_item("decisions", c.decisions)?;
        d.set_item("bad_joints", c.bad_joints)?;
        Ok(d)
    }
}

impl Executor {
    /// Hands `message` to the executor; returns its replies.
    fn send(&mut self, message: HostMessage<'_>) -> Vec<McuMessage> {
        self.core.handle(message, &mut self.outbox, &NoBoard);
        std::mem::take(&mut self.outbox.0)
    }

    fn last(&self) -> PyResult<u32> {
        self.last_step
            .ok_or_else(|| PyRuntimeError::new_err("no target has run yet: give the executor its first chunk"))
    }

    /// Reads a streamed reply: NeedChunk, then a Target or Starved (or
    /// NeedChunk alone at latency 0).
    fn streamed(&mut self, replies: Vec<McuMessage>) -> PyResult<Step> {
        let mut step = Step { target: None, step: None, index: None, need_chunk: false, starved: false };
        for m in &replies {
            match *m {
                McuMessage::NeedChunk { seq } => {
                    self.wanted = Some(seq);
                    step.need_chunk = true;
                }
                McuMessage::Target { index, step: s, q, .. } | McuMessage::Starved { index, step: s, q, .. } => {
                    step.starved = matches!(m, McuMessage::Starved { .. });
                    (step.target, step.step, step.index) = (Some(q), Some(s), Some(index));
                    self.last_step = Some(s);
                }
                _ => return Err(unexpected(&replies)),
            }
        }
        if replies.is_empty() {
            return Err(unexpected(&replies));
        }
        Ok(step)
    }
}

fn unexpected(replies: &[McuMessage]) -> PyErr {
    PyRuntimeError::new_err(format!("the executor answered {replies:?}; this is a bug in ksel, please report it"))
}
