//! Boundary checks shared by all bindings: an argument must be a C-contiguous
//! numpy array of the stated dtype and shape, with finite values where floats are
//! expected. Failures raise `InvalidInputError` naming the argument and the shape
//! (and dtype) received.

use numpy::{
    Element, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use sempose_geom::GeomError;

// The module path must be the importable one (`sempose._geom`): pickle looks the class up
// by `__module__` + `__qualname__`, and an exception raised in a DataLoader or synth worker
// travels to the parent process pickled. With a bare `_geom` the worker cannot report the
// error and the parent waits forever.
create_exception!(
    sempose._geom,
    InvalidInputError,
    PyValueError,
    "Invalid input to a SEMPose geometry function (wrong shape, dtype, layout, non-finite or degenerate values). Subclass of ValueError."
);

/// Maps a core error to the Python exception.
pub fn to_py(err: GeomError) -> PyErr {
    InvalidInputError::new_err(err.to_string())
}

pub fn invalid(msg: impl Into<String>) -> PyErr {
    InvalidInputError::new_err(msg.into())
}

/// One dimension of an expected shape.
#[derive(Clone, Copy, Debug)]
pub enum Dim {
    /// Exactly this size.
    Is(usize),
    /// Any size ≥ 1 (an empty axis is an error).
    Any,
    /// Any size, 0 allowed.
    AnyOrEmpty,
}

fn describe(expected: &[Dim], names: &[&str]) -> String {
    let parts: Vec<String> = expected
        .iter()
        .enumerate()
        .map(|(i, d)| match d {
            Dim::Is(n) => n.to_string(),
            _ => names.get(i).copied().unwrap_or("N").to_string(),
        })
        .collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// Borrows `obj` as a read-only C-contiguous array of `T` with the expected shape.
/// `dims_names` labels the free axes in messages, e.g. `&["B", "3", "3"]`.
pub fn array<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    expected: &[Dim],
    dims_names: &[&str],
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let want = describe(expected, dims_names);
    let dtype_name = T::get_dtype(obj.py())
        .typeobj()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    let untyped = obj.cast::<PyUntypedArray>().map_err(|_| {
        invalid(format!(
            "{name}: expected a numpy array of shape {want} and dtype {dtype_name}, got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_else(|_| "?".into())
        ))
    })?;
    let shape = untyped.shape().to_vec();
    let typed = obj.cast::<PyArrayDyn<T>>().map_err(|_| {
        let got = untyped
            .dtype()
            .typeobj()
            .name()
            .map(|s| s.to_string())
            .unwrap_or_else(|_| "?".into());
        invalid(format!(
            "{name}: expected dtype {dtype_name}, got dtype {got} (shape {shape:?}); convert with np.ascontiguousarray(x, dtype=...)"
        ))
    })?;
    if shape.len() != expected.len()
        || !shape.iter().zip(expected).all(|(s, d)| match d {
            Dim::Is(n) => s == n,
            Dim::Any => *s >= 1,
            Dim::AnyOrEmpty => true,
        })
    {
        let empty = shape.contains(&0);
        return Err(invalid(format!(
            "{name}: expected shape {want}{}, got {shape:?}",
            if empty { " (non-empty)" } else { "" }
        )));
    }
    if !typed.is_c_contiguous() {
        return Err(invalid(format!(
            "{name}: array of shape {shape:?} is not C-contiguous; pass np.ascontiguousarray({name})"
        )));
    }
    typed
        .try_readonly()
        .map_err(|e| invalid(format!("{name}: {e}")))
}

/// As [`array`] for float64 and additionally rejects NaN/Inf.
pub fn f64_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    expected: &[Dim],
    dims_names: &[&str],
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    let a = array::<f64>(obj, name, expected, dims_names)?;
    let data = a.as_slice().map_err(|e| invalid(format!("{name}: {e}")))?;
    sempose_geom::error::check_finite(name, data).map_err(to_py)?;
    Ok(a)
}

/// As [`f64_array`] but accepts one of several shapes (e.g. K as `(3,3)` or `(N,3,3)`).
pub fn f64_array_any_of<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    choices: &[&[Dim]],
    description: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    for c in choices {
        if let Ok(a) = array::<f64>(obj, name, c, &[]) {
            let data = a.as_slice().map_err(|e| invalid(format!("{name}: {e}")))?;
            sempose_geom::error::check_finite(name, data).map_err(to_py)?;
            return Ok(a);
        }
    }
    // Re-run the first choice for a precise message (dtype vs shape vs layout).
    array::<f64>(obj, name, choices[0], &[])
        .map(|_| ())
        .map_err(|e| {
            let msg = e.to_string();
            if msg.contains("expected shape") {
                let got = obj
                    .cast::<PyUntypedArray>()
                    .map(|u| format!("{:?}", u.shape()))
                    .unwrap_or_default();
                invalid(format!("{name}: expected shape {description}, got {got}"))
            } else {
                e
            }
        })?;
    Err(invalid(format!("{name}: expected shape {description}")))
}

/// Flat slice of a checked array (always C-contiguous after [`array`]).
pub fn slice<'a, T: Element>(a: &'a PyReadonlyArrayDyn<'_, T>, name: &str) -> PyResult<&'a [T]> {
    a.as_slice().map_err(|e| invalid(format!("{name}: {e}")))
}
