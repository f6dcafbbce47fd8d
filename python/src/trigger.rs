//! `ksel.StaleTrigger`: selector-core's stale-plan trigger, which ends a
//! chunk early when the measured joints leave the plan.

use pyo3::prelude::*;
use selector_core::chunk::stale;

use crate::arrays::row;
use crate::errors::to_py;

/// Fires when the tracking error (measured joints minus the target sent)
/// has changed on some joint by more than `threshold` since the chunk's
/// first step, never before `min_steps` steps of a chunk.
#[pyclass(module = "ksel")]
pub struct StaleTrigger {
    inner: stale::StaleTrigger,
}

#[pymethods]
impl StaleTrigger {
    /// A trigger with `threshold` (joint units, finite and >= 0) and
    /// `min_steps` (the firmware's default minimum is 10).
    #[new]
    #[pyo3(signature = (threshold, min_steps=10))]
    fn new(py: Python<'_>, threshold: f32, min_steps: u16) -> PyResult<Self> {
        let inner = stale::StaleTrigger::new(threshold, min_steps).map_err(|e| to_py(py, e, "StaleTrigger"))?;
        Ok(StaleTrigger { inner })
    }

    /// A new chunk starts: its first step sets the baseline.
    fn start_chunk(&mut self) {
        self.inner.start_chunk();
    }

    /// One step ran: the servos were `sent` a target and then read
    /// `measured` (float32, 14 values each). True when the plan is stale
    /// and ACT should be queried before the next step.
    fn step(&mut self, py: Python<'_>, sent: &Bound<'_, PyAny>, measured: &Bound<'_, PyAny>) -> PyResult<bool> {
        let (sent, measured) = (row(sent, "sent")?, row(measured, "measured")?);
        self.inner.step(&sent, &measured).map_err(|e| to_py(py, e, "StaleTrigger.step"))
    }
}
