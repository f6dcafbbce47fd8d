//! selector-core's errors as Python exceptions: `ksel.KselError` (a
//! `ValueError`), and under it one class per error kind, named after it
//! (`ksel.CrcMismatch`, `ksel.NonFiniteInput`, ...), each with the stable
//! `code` the firmware reports over the link.

use std::ffi::CString;

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;
use selector_core::Error;

pyo3::create_exception!(ksel, KselError, PyValueError, "An error of the ksel core: a bad image, input or call.");

/// The class of each error code, index code - 1.
static KINDS: PyOnceLock<Vec<Py<PyType>>> = PyOnceLock::new();

/// Adds `KselError` and one subclass per error kind to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let base = py.get_type::<KselError>();
    base.setattr("code", 0)?; // the subclasses' codes start at 1
    m.add("KselError", base)?;
    let kinds = KINDS.get_or_try_init(py, || {
        (1..=Error::CODES)
            .map(|code| {
                let name = format!("ksel.{}", Error::code_variant(code));
                let doc = format!("selector-core error {code}: {}.", Error::code_name(code));
                let base = py.get_type::<KselError>();
                let (name, doc) = (CString::new(name)?, CString::new(doc)?);
                let kind = PyErr::new_type(py, &name, Some(&doc), Some(&base), None)?;
                kind.bind(py).setattr("code", code)?;
                Ok(kind)
            })
            .collect::<PyResult<Vec<_>>>()
    })?;
    for kind in kinds {
        let kind = kind.bind(py);
        m.add(kind.name()?, kind)?;
    }
    Ok(())
}

/// The Python exception of a core error, its message `context: error`.
pub fn to_py(py: Python<'_>, error: Error, context: &str) -> PyErr {
    of_code(py, error.code(), format!("{context}: {error}"))
}

/// The Python exception of an error `code` the executor reported, with
/// `message` (the code's name is added).
pub fn reported(py: Python<'_>, code: u16, context: &str) -> PyErr {
    of_code(py, code, format!("{context}: {}", Error::code_name(code)))
}

fn of_code(py: Python<'_>, code: u16, message: String) -> PyErr {
    match KINDS.get(py).and_then(|kinds| kinds.get(usize::from(code).wrapping_sub(1))) {
        Some(kind) => PyErr::from_type(kind.bind(py).clone(), message),
        None => KselError::new_err(message),
    }
}
