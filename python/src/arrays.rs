//! NumPy arrays in: float32 only, of the shape asked for, read in place
//! when contiguous; anything else is a `TypeError` or `ValueError` that says
//! what was given. Never a crash.

use numpy::prelude::*;
use numpy::{PyArray1, PyArrayDyn, PyUntypedArray};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use selector_core::chunk::Row;
use selector_core::link::ACTION_DIM;

/// The float32 array `obj` of `ndim` dimensions, as a flat vector (a view
/// when contiguous, else a copy), and its shape.
fn floats(obj: &Bound<'_, PyAny>, what: &str, ndim: usize) -> PyResult<(Vec<f32>, Vec<usize>)> {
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
    let values = match read.as_slice() {
        Ok(slice) => slice.to_vec(),
        Err(_) => read.as_array().iter().copied().collect(),
    };
    Ok((values, shape))
}

/// A float32 vector.
pub fn vector(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<f32>> {
    Ok(floats(obj, what, 1)?.0)
}

/// A float32 vector of exactly `len` values.
pub fn vector_of(obj: &Bound<'_, PyAny>, what: &str, len: usize) -> PyResult<Vec<f32>> {
    let v = vector(obj, what)?;
    if v.len() != len {
        return Err(PyValueError::new_err(format!("{what} must have {len} values, it has {}", v.len())));
    }
    Ok(v)
}

/// One joint row (14 float32 values).
pub fn row(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Row> {
    let v = vector_of(obj, what, ACTION_DIM)?;
    let mut row = [0.0f32; ACTION_DIM];
    row.copy_from_slice(&v);
    Ok(row)
}

/// A chunk: a float32 array of shape (K, 14), K >= 1.
pub fn chunk(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<Row>> {
    let (values, shape) = floats(obj, what, 2)?;
    if shape[1] != ACTION_DIM || shape[0] == 0 {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape (K, {ACTION_DIM}) with K >= 1, it has {shape:?}"
        )));
    }
    Ok(values.chunks_exact(ACTION_DIM).map(|r| r.try_into().expect("14 values")).collect())
}

/// A float32 NumPy vector of `values`.
pub fn to_numpy<'py>(py: Python<'py>, values: &[f32]) -> Bound<'py, PyArray1<f32>> {
    PyArray1::from_slice(py, values)
}
