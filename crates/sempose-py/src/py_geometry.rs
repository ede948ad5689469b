//! Bindings of `rotation` and `translation`.

use crate::convert::{
    array, check_elements, ensure_alloc, f64_array, f64_array_any_of, slice, to_py, Dim, Size,
    MAX_ELEMENTS, MAX_SIDE,
};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods};
use pyo3::prelude::*;
use sempose_geom::{rotation, translation};

fn reshape2<'py>(py: Python<'py>, v: Vec<f64>, cols: usize) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let n = v.len() / cols;
    v.into_pyarray(py).reshape([n, cols])
}

fn reshape3<'py>(py: Python<'py>, v: Vec<f64>) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let n = v.len() / 9;
    v.into_pyarray(py).reshape([n, 3, 3])
}

/// `(N, 6)` 6D vectors (first two columns of R) → `(N, 3, 3)` rotations (Gram–Schmidt).
#[pyfunction]
fn rot6d_to_matrix<'py>(
    py: Python<'py>,
    r6d: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let a = f64_array(r6d, "r6d", &[Dim::Any, Dim::Is(6)], &["N"])?;
    let s = slice(&a, "r6d")?;
    let out = py
        .detach(|| rotation::rot6d_to_matrix_batch(s, "r6d"))
        .map_err(to_py)?;
    reshape3(py, out)
}

/// `(N, 3, 3)` → `(N, 6)` (first two columns).
#[pyfunction]
#[pyo3(name = "matrix_to_rot6d")]
fn matrix_to_rot6d_py<'py>(
    py: Python<'py>,
    R: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = f64_array(R, "R", &[Dim::Any, Dim::Is(3), Dim::Is(3)], &["N"])?;
    let s = slice(&a, "R")?;
    let out = py
        .detach(|| rotation::matrix_to_rot6d_batch(s, "R"))
        .map_err(to_py)?;
    reshape2(py, out, 6)
}

/// `(N, 4)` quaternions (w, x, y, z) → `(N, 3, 3)`.
#[pyfunction]
fn quaternion_to_matrix<'py>(
    py: Python<'py>,
    q: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let a = f64_array(q, "q", &[Dim::Any, Dim::Is(4)], &["N"])?;
    let s = slice(&a, "q")?;
    let out = py
        .detach(|| rotation::quaternion_to_matrix_batch(s, "q"))
        .map_err(to_py)?;
    reshape3(py, out)
}

/// `(N, 3, 3)` rotations → `(N, 4)` unit quaternions (w, x, y, z), w ≥ 0.
#[pyfunction]
#[pyo3(signature = (R, tol = 1e-6))]
fn matrix_to_quaternion<'py>(
    py: Python<'py>,
    R: &Bound<'py, PyAny>,
    tol: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let a = f64_array(R, "R", &[Dim::Any, Dim::Is(3), Dim::Is(3)], &["N"])?;
    let s = slice(&a, "R")?;
    let out = py
        .detach(|| rotation::matrix_to_quaternion_batch(s, "R", tol))
        .map_err(to_py)?;
    reshape2(py, out, 4)
}

/// Geodesic angles (radians) `(N,)` between `R_a (N,3,3)` and `R_b (N,3,3)`.
#[pyfunction]
fn geodesic_angle<'py>(
    py: Python<'py>,
    R_a: &Bound<'py, PyAny>,
    R_b: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let a = f64_array(R_a, "R_a", &[Dim::Any, Dim::Is(3), Dim::Is(3)], &["N"])?;
    let b = f64_array(R_b, "R_b", &[Dim::Any, Dim::Is(3), Dim::Is(3)], &["N"])?;
    let (sa, sb) = (slice(&a, "R_a")?, slice(&b, "R_b")?);
    let out = py
        .detach(|| rotation::geodesic_angle_batch(sa, sb))
        .map_err(to_py)?;
    Ok(out.into_pyarray(py))
}

const K_CHOICES: &[&[Dim]] = &[
    &[Dim::Is(3), Dim::Is(3)],
    &[Dim::Any, Dim::Is(3), Dim::Is(3)],
];

/// Encodes translations: `t (N,3)` mm, `anchors (N,2)` px, `strides (N,)`, `K (3,3)|(N,3,3)` → `(N,3)` codes.
#[pyfunction]
#[pyo3(signature = (t, anchors, strides, K, focal_ref = translation::DEFAULT_FOCAL_REF))]
fn encode_translation<'py>(
    py: Python<'py>,
    t: &Bound<'py, PyAny>,
    anchors: &Bound<'py, PyAny>,
    strides: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    focal_ref: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let ta = f64_array(t, "t", &[Dim::Any, Dim::Is(3)], &["N"])?;
    let aa = f64_array(anchors, "anchors", &[Dim::Any, Dim::Is(2)], &["N"])?;
    let sa = f64_array(strides, "strides", &[Dim::Any], &["N"])?;
    let ka = f64_array_any_of(K, "K", K_CHOICES, "(3, 3) or (N, 3, 3)")?;
    let (ts, as_, ss, ks) = (
        slice(&ta, "t")?,
        slice(&aa, "anchors")?,
        slice(&sa, "strides")?,
        slice(&ka, "K")?,
    );
    let out = py
        .detach(|| translation::encode_translation_batch(ts, as_, ss, ks, focal_ref))
        .map_err(to_py)?;
    reshape2(py, out, 3)
}

/// Decodes translation codes `(N,3)` at `anchors (N,2)`, `strides (N,)` with `K` → t `(N,3)` mm.
#[pyfunction]
#[pyo3(signature = (codes, anchors, strides, K, focal_ref = translation::DEFAULT_FOCAL_REF))]
fn decode_translation<'py>(
    py: Python<'py>,
    codes: &Bound<'py, PyAny>,
    anchors: &Bound<'py, PyAny>,
    strides: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    focal_ref: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let ca = f64_array(codes, "codes", &[Dim::Any, Dim::Is(3)], &["N"])?;
    let aa = f64_array(anchors, "anchors", &[Dim::Any, Dim::Is(2)], &["N"])?;
    let sa = f64_array(strides, "strides", &[Dim::Any], &["N"])?;
    let ka = f64_array_any_of(K, "K", K_CHOICES, "(3, 3) or (N, 3, 3)")?;
    let (cs, as_, ss, ks) = (
        slice(&ca, "codes")?,
        slice(&aa, "anchors")?,
        slice(&sa, "strides")?,
        slice(&ka, "K")?,
    );
    let out = py
        .detach(|| translation::decode_translation_batch(cs, as_, ss, ks, focal_ref))
        .map_err(to_py)?;
    reshape2(py, out, 3)
}

/// Anchor points `(ceil(H/s)·ceil(W/s), 2)` (x, y) px of one level: cell centres.
#[pyfunction]
fn anchor_points<'py>(
    py: Python<'py>,
    height: Size,
    width: Size,
    stride: Size,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    if height.0 <= 0 || width.0 <= 0 || stride.0 <= 0 {
        return Err(crate::convert::invalid(format!(
            "anchor_points: height, width and stride must be positive, got ({}, {}, {})",
            height.0, width.0, stride.0
        )));
    }
    let height = height.check("height", 1, MAX_SIDE)?;
    let width = width.check("width", 1, MAX_SIDE)?;
    let stride = stride.check("stride", 1, MAX_SIDE)?;
    let n = check_elements(
        "anchor_points",
        &[height.div_ceil(stride), width.div_ceil(stride), 2],
        MAX_ELEMENTS,
    )?;
    ensure_alloc::<f64>("anchor_points", 2 * n)?; // the points and their flat copy
    let pts = translation::anchor_points(height, width, stride);
    reshape2(py, pts.concat(), 2)
}

/// The first of `R (N, 3, 3)` float64 (`N ≥ 0`; NaN/Inf count as "not a rotation") that is not
/// a rotation within `tol` (`max|RᵀR − I|`, `|det R − 1|` at most `tol`, `det R > 0`), as
/// `(index, reason)`; `None` when all are. The one rotation rule of the core.
#[pyfunction]
fn first_non_rotation(
    py: Python<'_>,
    R: &Bound<'_, PyAny>,
    tol: f64,
) -> PyResult<Option<(usize, String)>> {
    let a = array::<f64>(R, "R", &[Dim::AnyOrEmpty, Dim::Is(3), Dim::Is(3)], &["N"])?;
    let r = slice(&a, "R")?;
    py.detach(|| rotation::first_non_rotation(r, tol))
        .map_err(to_py)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(rot6d_to_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(matrix_to_rot6d_py, m)?)?;
    m.add_function(wrap_pyfunction!(quaternion_to_matrix, m)?)?;
    m.add_function(wrap_pyfunction!(matrix_to_quaternion, m)?)?;
    m.add_function(wrap_pyfunction!(geodesic_angle, m)?)?;
    m.add_function(wrap_pyfunction!(encode_translation, m)?)?;
    m.add_function(wrap_pyfunction!(decode_translation, m)?)?;
    m.add_function(wrap_pyfunction!(anchor_points, m)?)?;
    m.add_function(wrap_pyfunction!(first_non_rotation, m)?)?;
    m.add("DEFAULT_FOCAL_REF", translation::DEFAULT_FOCAL_REF)?;
    m.add("ROTATION_TOL", rotation::ROTATION_TOL)?;
    m.add("EVAL_ROTATION_TOL", rotation::EVAL_ROTATION_TOL)?;
    m.add("MAX_ROTATION_TOL", rotation::MAX_ROTATION_TOL)?;
    Ok(())
}
