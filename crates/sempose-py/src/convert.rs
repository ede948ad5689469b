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

// -- sizes and counts -------------------------------------------------------------------------
//
// Every size or count a binding takes has a documented upper limit (`_geom.pyi`), checked
// before anything is allocated, so that a huge value raises `InvalidInputError` naming the
// argument instead of aborting the interpreter on a failed allocation.

/// Largest image side or map side (px) a binding takes.
pub const MAX_SIDE: usize = 32768;
/// Most elements (pixels × channels, points) one array a binding creates may have.
pub const MAX_ELEMENTS: usize = 1 << 28;
/// Most threads a binding starts (`num_threads`; 0 = the global pool).
pub const MAX_THREADS: usize = 1024;
/// Largest Gaussian kernel side (`blur_ksize`, `ksize`).
pub const MAX_KSIZE: usize = 1023;
/// Largest side the visibility maps are resized to (`short_edge`).
pub const MAX_SHORT_EDGE: usize = 4096;
/// Most FastMBD passes (`passes`).
pub const MAX_PASSES: usize = 1000;

/// A size or count argument as Python gave it. A plain `usize` argument raises `OverflowError`
/// without the argument's name for a negative or huge int; this one keeps the value (saturated
/// to the `i64` range) so that [`Size::check`] names it.
#[derive(Clone, Copy, Debug)]
pub struct Size(pub i64);

impl Size {
    /// `value` as a default of a `#[pyo3(signature)]`.
    pub const fn of(value: usize) -> Size {
        Size(value as i64)
    }

    /// The value when it lies in `min..=max`, else `InvalidInputError` naming `name`.
    pub fn check(self, name: &str, min: usize, max: usize) -> PyResult<usize> {
        let v = self.0;
        if v < 0 || (v as u64) < min as u64 || (v as u64) > max as u64 {
            let shown = match v {
                i64::MAX => "a number beyond 2**63".to_string(),
                i64::MIN => "a number below -2**63".to_string(),
                _ => v.to_string(),
            };
            return Err(invalid(format!(
                "{name}: must be an integer in {min}..{max}, got {shown}"
            )));
        }
        Ok(v as usize)
    }
}

impl<'a, 'py> FromPyObject<'a, 'py> for Size {
    type Error = PyErr;

    fn extract(obj: pyo3::Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        match obj.extract::<i64>() {
            Ok(v) => Ok(Size(v)),
            Err(e) if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(obj.py()) => {
                let negative = obj.lt(0i64)?;
                Ok(Size(if negative { i64::MIN } else { i64::MAX }))
            }
            // a TypeError: pyo3 adds the argument's name
            Err(e) => Err(e),
        }
    }
}

/// `num_threads` checked against [`MAX_THREADS`].
pub fn threads(n: Size) -> PyResult<usize> {
    n.check("num_threads", 0, MAX_THREADS)
}

/// The product of `dims` when it is at most `limit`, else `InvalidInputError` naming `name`
/// (no overflow: the product is computed with checked arithmetic).
pub fn check_elements(name: &str, dims: &[usize], limit: usize) -> PyResult<usize> {
    let total = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
    match total {
        Some(n) if n <= limit => Ok(n),
        _ => Err(invalid(format!(
            "{name}: {dims:?} would make more than {limit} elements"
        ))),
    }
}

/// Makes sure `n` elements of `T` can be allocated: `InvalidInputError` naming `name` when the
/// memory is not there (an infallible allocation would abort the interpreter).
pub fn ensure_alloc<T>(name: &str, n: usize) -> PyResult<()> {
    let mut probe: Vec<T> = Vec::new();
    probe.try_reserve_exact(n).map_err(|_| {
        invalid(format!(
            "{name}: cannot allocate {n} elements ({} bytes each): not enough memory",
            std::mem::size_of::<T>()
        ))
    })
}
