//! numpy arrays in and out, their shapes checked: a wrong shape is a `ValueError` that says
//! the expected one.

use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// A 1-D array of `n` numbers, copied out.
pub fn vector(a: &PyReadonlyArray1<'_, f64>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    check1(a, name, n)?;
    Ok(a.as_array().iter().copied().collect())
}

/// The same, for the hot paths (the update's inputs): the array's own memory, which must be
/// contiguous (the Python wrapper makes it so).
pub fn slice<'a>(a: &'a PyReadonlyArray1<'_, f64>, name: &str, n: usize) -> PyResult<&'a [f64]> {
    check1(a, name, n)?;
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a contiguous array")))
}

fn check1(a: &PyReadonlyArray1<'_, f64>, name: &str, n: usize) -> PyResult<()> {
    if a.len() != n {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape ({n},), got ({},)",
            a.len()
        )));
    }
    Ok(())
}

/// [`matrix`] without the copy: the array's own memory, row by row (C order).
pub fn rows_view<'a>(
    a: &'a PyReadonlyArray2<'_, f64>,
    name: &str,
    rows: usize,
    cols: usize,
) -> PyResult<&'a [f64]> {
    check2(a, name, rows, cols)?;
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{name} must be a C-contiguous array")))
}

fn check2(a: &PyReadonlyArray2<'_, f64>, name: &str, rows: usize, cols: usize) -> PyResult<()> {
    let shape = a.shape();
    if shape != [rows, cols] {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape ({rows}, {cols}), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    Ok(())
}

/// A 2-D array of `rows` × `cols`, its entries row by row.
pub fn matrix(
    a: &PyReadonlyArray2<'_, f64>,
    name: &str,
    rows: usize,
    cols: usize,
) -> PyResult<Vec<f64>> {
    check2(a, name, rows, cols)?;
    Ok(a.as_array().iter().copied().collect())
}

/// `data` (row by row) as a `rows` × `cols` array.
pub fn array2(
    py: Python<'_>,
    data: Vec<f64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'_, PyArray2<f64>>> {
    PyArray1::from_vec(py, data).reshape([rows, cols])
}
