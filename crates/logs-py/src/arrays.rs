//! numpy ↔ Rust: every array argument is converted (`numpy.ascontiguousarray(x, dtype)`), its shape checked
//! against the expected one, and copied; a mismatch is an `InputError` naming the argument.

use numpy::{Element, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::error::input_error;

/// Expected shape: `None` matches any size on that axis.
pub type Shape<'a> = &'a [Option<usize>];

fn describe(shape: Shape) -> String {
    let dims: Vec<String> = shape.iter().map(|d| d.map_or("N".to_string(), |n| n.to_string())).collect();
    format!("[{}]", dims.join(", "))
}

/// Convert `obj` to a contiguous `dtype` array of the expected shape; returns the flat data and the shape.
pub fn array<'py, T: Element + Copy>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dtype: &str,
    shape: Shape,
) -> PyResult<(Vec<T>, Vec<usize>)> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let converted = np
        .call_method1("ascontiguousarray", (obj, dtype))
        .map_err(|e| input_error(py, format!("{name} must be a numeric array convertible to {dtype}: {e}")))?;
    let arr = converted.cast::<PyArrayDyn<T>>().map_err(|_| input_error(py, format!("{name}: not a {dtype} array")))?;
    let got = arr.shape().to_vec();
    let matches = got.len() == shape.len() && got.iter().zip(shape).all(|(g, s)| s.is_none_or(|s| s == *g));
    if !matches {
        return Err(input_error(py, format!("{name} must have shape {}, got {:?}", describe(shape), got)));
    }
    let data = arr.readonly().as_slice().map_err(|e| input_error(py, format!("{name}: {e}")))?.to_vec();
    Ok((data, got))
}

/// A float32 array that must also be finite.
pub fn finite_f32(obj: &Bound<'_, PyAny>, name: &str, shape: Shape) -> PyResult<(Vec<f32>, Vec<usize>)> {
    let (data, got) = array::<f32>(obj, name, "float32", shape)?;
    if let Some(k) = data.iter().position(|v| !v.is_finite()) {
        return Err(input_error(obj.py(), format!("{name} has a non-finite value at flat index {k}")));
    }
    Ok((data, got))
}

/// Group a flat vector into fixed-size rows.
pub fn rows<const K: usize>(flat: Vec<f32>) -> Vec<[f32; K]> {
    flat.chunks_exact(K).map(|c| <[f32; K]>::try_from(c).expect("chunks_exact gives K values")).collect()
}

/// A flat vector as a numpy array of `shape`.
pub fn to_numpy<'py, T: Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    numpy::PyArray1::from_vec(py, data).reshape(shape)
}
