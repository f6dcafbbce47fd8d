//! NumPy arrays in: float32 only, of the shape asked for, read in place
//! when contiguous; anything else is a `TypeError` or `ValueError` that says
//! what was given. Never a crash.

use numpy::prelude::*;
use numpy::{PyArray1, PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArray};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use selector_core::chunk::Row;
use selector_core::link::ACTION_DIM;

/// A float32 array's values: borrowed from NumPy's buffer when it is
/// contiguous, else copied (a strided view).
pub struct Floats<'py> {
    read: PyReadonlyArrayDyn<'py, f32>,
    copy: Option<Vec<f32>>,
    shape: Vec<usize>,
}

impl Floats<'_> {
    /// The values, in C order.
    pub fn as_slice(&self) -> &[f32] {
        match &self.copy {
            Some(values) => values,
            // Contiguous: checked when `copy` was left empty.
            None => self.read.as_slice().unwrap_or(&[]),
        }
    }
}

/// The float32 array `obj` of `ndim` dimensions.
fn floats<'py>(obj: &Bound<'py, PyAny>, what: &str, ndim: usize) -> PyResult<Floats<'py>> {
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        let given = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
        PyTypeError::new_err(format!("{what} must be a numpy.ndarray of float32, not {given}"))
    })?;
    let dtype = untyped.dtype();
    let array = untyped.cast::<PyArrayDyn<f32>>().map_err(|_| {
        PyTypeError::new_err(format!("{what} must be float32, not {dtype} (convert with .astype(numpy.float32))"))
    })?;
    if array.ndim() != ndim {
        return Err(PyValueError::new_err(format!(
            "{what} must have {ndim} dimension(s), it has shape {:?}",
            array.shape()
        )));
    }
    let shape = array.shape().to_vec();
    let read = array.readonly();
    let copy = match read.as_slice() {
        Ok(_) => None,
        Err(_) => Some(read.as_array().iter().copied().collect()),
    };
    Ok(Floats { read, copy, shape })
}

/// A float32 vector.
pub fn vector<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Floats<'py>> {
    floats(obj, what, 1)
}

/// One joint row (14 float32 values).
pub fn row(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Row> {
    let v = vector(obj, what)?;
    v.as_slice().try_into().map_err(|_| {
        PyValueError::new_err(format!("{what} must have {ACTION_DIM} values, it has {}", v.as_slice().len()))
    })
}

/// A chunk: a float32 array of shape (K, 14), K >= 1.
pub fn chunk<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Floats<'py>> {
    let values = floats(obj, what, 2)?;
    if values.shape[1] != ACTION_DIM || values.shape[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape (K, {ACTION_DIM}) with K >= 1, it has {:?}",
            values.shape
        )));
    }
    Ok(values)
}

/// A chunk's values as rows of 14 (no copy).
pub fn rows<'a>(chunk: &'a Floats<'_>) -> &'a [Row] {
    bytemuck::cast_slice(chunk.as_slice())
}

/// A float32 NumPy vector of `values`.
pub fn to_numpy<'py>(py: Python<'py>, values: &[f32]) -> Bound<'py, PyArray1<f32>> {
    PyArray1::from_slice(py, values)
}
