//! `ksel.Ensemble`: the firmware's temporal-ensembling buffer. Each target
//! is the average, with weights exp(-m i) (i = 0 for the oldest), over the
//! buffered chunks that cover the step, computed as the MCU computes it.

use numpy::PyArray1;
use pyo3::prelude::*;
use selector_core::chunk::ensemble::{self, Weights};
use selector_core::limits::{
    FIRMWARE_ENSEMBLE_ROWS, FIRMWARE_ENSEMBLE_SLOTS, FIRMWARE_MAX_CHUNK, SELECTOR_ENSEMBLE_SLOTS,
};

use crate::arrays::{chunk as chunk_values, rows, to_numpy};
use crate::errors::to_py;

type Pool = ensemble::Ensemble<FIRMWARE_ENSEMBLE_SLOTS, FIRMWARE_MAX_CHUNK, FIRMWARE_ENSEMBLE_ROWS>;

/// Up to `capacity` chunks (the firmware's pool: a selector image keeps 4,
/// the fallback rule and the trigger 10), ensembled with decay `m`.
#[pyclass(module = "ksel")]
pub struct Ensemble {
    pool: Box<Pool>,
    weights: Weights<FIRMWARE_ENSEMBLE_SLOTS>,
}

#[pymethods]
impl Ensemble {
    /// A buffer of `capacity` chunks with decay `m` (ACT's is 0.01).
    #[new]
    #[pyo3(signature = (capacity=SELECTOR_ENSEMBLE_SLOTS, m=ensemble::ACT_DECAY))]
    fn new(py: Python<'_>, capacity: usize, m: f32) -> PyResult<Self> {
        let weights = Weights::new(m).map_err(|e| to_py(py, e, "Ensemble"))?;
        let mut pool = Box::new(Pool::new());
        pool.set_capacity(capacity).map_err(|e| to_py(py, e, "Ensemble"))?;
        Ok(Ensemble { pool, weights })
    }

    /// The most chunks a buffer can keep.
    #[classattr]
    const MAX_CAPACITY: usize = FIRMWARE_ENSEMBLE_SLOTS;

    /// Forgets every chunk (a new episode).
    fn clear(&mut self) {
        self.pool.clear();
    }

    /// Adds `chunk` (float32, shape (K, 14)), whose first action is the
    /// target of step `start`; the oldest chunks go when the buffer is full.
    fn push(&mut self, py: Python<'_>, start: u32, chunk: &Bound<'_, PyAny>) -> PyResult<()> {
        let values = chunk_values(chunk, "chunk")?;
        let rows = rows(&values);
        let slot = self.pool.begin(start, rows.len()).map_err(|e| to_py(py, e, "Ensemble.push"))?;
        slot.copy_from_slice(rows);
        Ok(())
    }

    /// The ensembled target of `step` (float32, 14 values).
    fn target<'py>(&self, py: Python<'py>, step: u32) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let row = self.pool.target(step, &self.weights).map_err(|e| to_py(py, e, "Ensemble.target"))?;
        Ok(to_numpy(py, &row))
    }

    /// How many buffered chunks cover `step`.
    fn covering(&self, step: u32) -> usize {
        self.pool.covering(step)
    }

    fn __len__(&self) -> usize {
        self.pool.len()
    }
}
