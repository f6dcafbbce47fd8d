//! `ksel.Image`: a `.ksel` selector image, decoded and validated once, and
//! its decisions. The numbers (f32 or q8) are the image's; the decision is
//! selector-core's `Model::select`, the firmware's code.

use std::path::PathBuf;

use numpy::PyArray1;
use pyo3::exceptions::PyOSError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use selector_core::executor::{MAX_HIDDEN, MAX_INPUT};
use selector_core::{Execution, FeatureSet, Kind, Scratch};

use crate::arrays::{chunk, rows as chunk_rows, to_numpy, vector};
use crate::errors::to_py;
use crate::owned::OwnedModel;

/// A selector image (`.ksel`): header, profile, provenance and the selector.
#[pyclass(module = "ksel", frozen)]
pub struct Image {
    pub(crate) owned: OwnedModel,
    /// Where it was read from, for messages.
    source: String,
}

impl Image {
    fn decode(py: Python<'_>, bytes: &[u8], source: String) -> PyResult<Self> {
        let owned =
            OwnedModel::decode(bytes).map_err(|e| to_py(py, e, &format!("{source} is not a valid .ksel image")))?;
        Ok(Image { owned, source })
    }

    fn header(&self) -> &selector_core::Header {
        self.owned.model().header()
    }
}

#[pymethods]
impl Image {
    /// Reads and validates the image file at `path`.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let bytes = std::fs::read(&path)
            .map_err(|e| PyOSError::new_err(format!("cannot read the image {}: {e}", path.display())))?;
        Self::decode(py, &bytes, path.display().to_string())
    }

    /// Validates an image given as bytes.
    #[staticmethod]
    fn from_bytes(py: Python<'_>, data: &[u8]) -> PyResult<Self> {
        Self::decode(py, data, "the bytes".into())
    }

    /// The image bytes.
    fn to_bytes<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, self.owned.bytes())
    }

    /// `"f32"` or `"q8"`.
    #[getter]
    fn kind(&self) -> &'static str {
        match self.header().kind {
            Kind::F32 => "f32",
            Kind::Q8 => "q8",
        }
    }

    /// D: the selector's inputs.
    #[getter]
    fn input_dim(&self) -> usize {
        self.header().input_dim
    }

    /// The inputs that come from ACT's encoder (D less the chunk features).
    #[getter]
    fn encoder_dim(&self) -> usize {
        self.header().encoder_dim()
    }

    /// H: the hidden width.
    #[getter]
    fn hidden_dim(&self) -> usize {
        self.header().hidden_dim
    }

    /// K: ACT's chunk length the selector was trained for.
    #[getter]
    fn chunk_len(&self) -> u16 {
        self.header().chunk_len
    }

    /// The candidate k' values.
    #[getter]
    fn candidates(&self) -> Vec<u16> {
        self.header().candidates.to_vec()
    }

    /// How chunks run (`"plain"` or `"ensembled"`) and what the selector
    /// reads (`"encoder"` or `"encoder_and_chunk"`).
    #[getter]
    fn profile<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = self.header().profile;
        let d = PyDict::new(py);
        d.set_item(
            "execution",
            match p.execution {
                Execution::Plain => "plain",
                Execution::Ensembled => "ensembled",
            },
        )?;
        d.set_item(
            "features",
            match p.features {
                FeatureSet::Encoder => "encoder",
                FeatureSet::EncoderAndChunk => "encoder_and_chunk",
            },
        )?;
        Ok(d)
    }

    /// The task and ACT (SHA-256 of its weights, hex) it was trained for,
    /// or None for an image before format version 4.
    #[getter]
    fn provenance<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(p) = &self.header().provenance else { return Ok(None) };
        let d = PyDict::new(py);
        d.set_item("task", p.task.as_str())?;
        d.set_item("act_sha256", p.act_sha256.iter().map(|b| format!("{b:02x}")).collect::<String>())?;
        Ok(Some(d))
    }

    /// The selector's input for one decision: ACT's `encoder` output
    /// (float32, `encoder_dim` values) and, for an image that reads chunk
    /// features, the `chunk` (float32, shape (K, 14)) they are computed from.
    #[pyo3(signature = (encoder, chunk=None))]
    fn features<'py>(
        &self,
        py: Python<'py>,
        encoder: &Bound<'py, PyAny>,
        chunk: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let x = self.input(py, encoder, chunk)?;
        Ok(to_numpy(py, &x))
    }

    /// Decides k' from the selector's `features` (float32, `input_dim`
    /// values; see `features`); non-finite input raises `NonFiniteInput`.
    fn decide(&self, py: Python<'_>, features: &Bound<'_, PyAny>) -> PyResult<Decision> {
        let x = vector(features, "features")?;
        self.select(py, x.as_slice())
    }

    /// `decide(features(encoder, chunk))`.
    #[pyo3(signature = (encoder, chunk=None))]
    fn decide_from(
        &self,
        py: Python<'_>,
        encoder: &Bound<'_, PyAny>,
        chunk: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Decision> {
        let x = self.input(py, encoder, chunk)?;
        self.select(py, &x)
    }

    fn __repr__(&self) -> String {
        let h = self.header();
        format!(
            "Image({}, {} D={} H={} K={} candidates={:?})",
            self.source,
            self.kind(),
            h.input_dim,
            h.hidden_dim,
            h.chunk_len,
            h.candidates.as_slice()
        )
    }
}

impl Image {
    fn input(&self, py: Python<'_>, encoder: &Bound<'_, PyAny>, rows: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<f32>> {
        let model = self.owned.model();
        let encoder = vector(encoder, "encoder")?;
        let rows = rows.map(|r| chunk(r, "chunk")).transpose()?;
        let rows = rows.as_ref().map_or(&[][..], chunk_rows);
        let mut out = vec![0.0f32; model.header().input_dim];
        model.input_for(encoder.as_slice(), rows, &mut out).map_err(|e| to_py(py, e, "the selector's input"))?;
        Ok(out)
    }

    fn select(&self, py: Python<'_>, x: &[f32]) -> PyResult<Decision> {
        let mut scratch = Box::new(Scratch::<MAX_INPUT, MAX_HIDDEN>::new());
        let d = self.owned.model().select(x, &mut scratch).map_err(|e| to_py(py, e, "the decision"))?;
        Ok(Decision { k: d.k, index: d.index, logits: d.logits.to_vec() })
    }
}

/// One decision: k', its candidate index and the logits (float32).
#[pyclass(module = "ksel", frozen)]
pub struct Decision {
    /// k': how many of the chunk's actions to run.
    #[pyo3(get)]
    pub k: u16,
    /// Its index among the image's candidates.
    #[pyo3(get)]
    pub index: usize,
    pub(crate) logits: Vec<f32>,
}

#[pymethods]
impl Decision {
    /// The logits, one per candidate (float32).
    #[getter]
    fn logits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        to_numpy(py, &self.logits)
    }

    fn __repr__(&self) -> String {
        format!("Decision(k={}, index={}, logits={:?})", self.k, self.index, self.logits)
    }
}
