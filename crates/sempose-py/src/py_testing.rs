//! `sempose._geom._testing` (only with the `testing` feature: the dev build, never the wheel):
//! the scaffolding that tests and benchmarks need and users do not. The visibility procedure
//! as it was before its speed work (the benchmark's baseline, the same maps bit for bit) and
//! its steps one at a time (compared with OpenCV and a NumPy FastMBD by the tests).
//!
//! Importable as `from sempose._geom import _testing` and as `import sempose._geom._testing`.

use crate::convert::{
    array, check_elements, invalid, slice, threads, to_py, Dim, Size, MAX_ELEMENTS, MAX_KSIZE,
    MAX_PASSES, MAX_SIDE,
};
use crate::py_visibility::{boxes_arg, image_arg, maps_to_py, mbd_params};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyList;
use sempose_geom::visibility::{self as vis, ImageView};

/// `sempose._geom.visibility_maps` by the implementation before the speed work (the same maps,
/// bit for bit): the baseline that `benchmarks/bench_visibility.py` times in the same run.
#[pyfunction]
#[pyo3(signature = (image, boxes, *, small_box_area = Size::of(vis::DEFAULT_SMALL_BOX_AREA),
    margin = vis::DEFAULT_MARGIN, short_edge = Size::of(vis::DEFAULT_SHORT_EDGE),
    blur_ksize = Size::of(vis::DEFAULT_BLUR_KSIZE), blur_sigma = vis::DEFAULT_BLUR_SIGMA,
    seed_step = Size::of(vis::DEFAULT_SEED_STEP), passes = Size::of(vis::DEFAULT_PASSES), alpha = vis::DEFAULT_ALPHA,
    k_base = vis::DEFAULT_K_BASE, k_area = Size::of(vis::DEFAULT_K_AREA), fill_seed = vis::DEFAULT_FILL_SEED,
    num_threads = Size(0)))]
#[allow(clippy::too_many_arguments)]
fn visibility_maps_baseline<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    boxes: &Bound<'py, PyAny>,
    small_box_area: Size,
    margin: f64,
    short_edge: Size,
    blur_ksize: Size,
    blur_sigma: f64,
    seed_step: Size,
    passes: Size,
    alpha: f64,
    k_base: f64,
    k_area: Size,
    fill_seed: u64,
    num_threads: Size,
) -> PyResult<Bound<'py, PyList>> {
    let num_threads = threads(num_threads)?;
    let params = mbd_params(
        small_box_area,
        margin,
        short_edge,
        blur_ksize,
        blur_sigma,
        seed_step,
        passes,
        alpha,
        k_base,
        k_area,
        fill_seed,
    )?;
    let img = image_arg(image, "image")?;
    let shape = img.shape().to_vec();
    let data = slice(&img, "image")?;
    let bs = boxes_arg(boxes, "boxes")?;
    let maps = py
        .detach(|| {
            let view = ImageView::new(data, shape[0], shape[1], "image")?;
            vis::with_threads(num_threads, || {
                vis::baseline::visibility_maps(&view, &bs, &params)
            })?
        })
        .map_err(to_py)?;
    maps_to_py(py, maps)
}

/// Step 3 alone: bilinear resize (OpenCV convention, 8-bit fixed point) of `(h, w, c)` uint8.
#[pyfunction]
fn mbd_resize_u8<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    height: Size,
    width: Size,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let a = array::<u8>(
        image,
        "image",
        &[Dim::Any, Dim::Any, Dim::Any],
        &["H", "W", "C"],
    )?;
    let sh = a.shape().to_vec();
    if height.0 == 0 || width.0 == 0 {
        return Err(invalid(format!(
            "height, width: must be positive, got ({}, {})",
            height.0, width.0
        )));
    }
    let height = height.check("height", 1, MAX_SIDE)?;
    let width = width.check("width", 1, MAX_SIDE)?;
    check_elements("height, width", &[height, width, sh[2]], MAX_ELEMENTS)?;
    let s = slice(&a, "image")?;
    let out = py.detach(|| vis::resize_bilinear_u8(s, sh[0], sh[1], sh[2], height, width));
    out.into_pyarray(py).reshape(vec![height, width, sh[2]])
}

/// Step 6's resize alone: bilinear resize (OpenCV convention) of an `(h, w)` float32 map.
#[pyfunction]
fn mbd_resize_f32<'py>(
    py: Python<'py>,
    map: &Bound<'py, PyAny>,
    height: Size,
    width: Size,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let a = array::<f32>(map, "map", &[Dim::Any, Dim::Any], &["H", "W"])?;
    let sh = a.shape().to_vec();
    if height.0 == 0 || width.0 == 0 {
        return Err(invalid(format!(
            "height, width: must be positive, got ({}, {})",
            height.0, width.0
        )));
    }
    let height = height.check("height", 1, MAX_SIDE)?;
    let width = width.check("width", 1, MAX_SIDE)?;
    check_elements("height, width", &[height, width], MAX_ELEMENTS)?;
    let s = slice(&a, "map")?;
    let out = py.detach(|| vis::resize_bilinear_f32(s, sh[0], sh[1], height, width));
    out.into_pyarray(py).reshape([height, width])
}

/// Step 3's blur alone: Gaussian blur of `(h, w, c)` uint8 (OpenCV 8-bit kernel, REFLECT_101).
#[pyfunction]
#[pyo3(signature = (image, ksize = Size::of(vis::DEFAULT_BLUR_KSIZE), sigma = vis::DEFAULT_BLUR_SIGMA))]
fn mbd_gaussian_blur<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    ksize: Size,
    sigma: f64,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let a = array::<u8>(
        image,
        "image",
        &[Dim::Any, Dim::Any, Dim::Any],
        &["H", "W", "C"],
    )?;
    let ksize = ksize.check("ksize", 0, MAX_KSIZE)?;
    if ksize == 0 || ksize % 2 == 0 || !sigma.is_finite() {
        return Err(invalid(format!(
            "ksize: must be odd and positive with a finite sigma, got ksize={ksize}, sigma={sigma}"
        )));
    }
    let sh = a.shape().to_vec();
    let s = slice(&a, "image")?;
    let out = py.detach(|| vis::gaussian_blur_u8(s, sh[0], sh[1], sh[2], ksize, sigma));
    out.into_pyarray(py).reshape(sh)
}

/// OpenCV's `getGaussianKernel(ksize, sigma)` as used by the blur (float64 `(ksize,)`).
#[pyfunction]
#[pyo3(signature = (ksize = Size::of(vis::DEFAULT_BLUR_KSIZE), sigma = vis::DEFAULT_BLUR_SIGMA))]
fn mbd_gaussian_kernel(
    py: Python<'_>,
    ksize: Size,
    sigma: f64,
) -> PyResult<Bound<'_, PyArray1<f64>>> {
    let ksize = ksize.check("ksize", 0, MAX_KSIZE)?;
    if ksize == 0 || ksize % 2 == 0 || !sigma.is_finite() {
        return Err(invalid(format!(
            "ksize: must be odd and positive with a finite sigma, got ksize={ksize}, sigma={sigma}"
        )));
    }
    Ok(vis::gaussian_kernel(ksize, sigma).into_pyarray(py))
}

/// Step 4 alone: border seeds `(S, 2)` int64 as `(x, y)` of an `height × width` crop.
#[pyfunction]
#[pyo3(signature = (height, width, step = Size::of(vis::DEFAULT_SEED_STEP)))]
fn mbd_border_seeds(
    py: Python<'_>,
    height: Size,
    width: Size,
    step: Size,
) -> PyResult<Bound<'_, PyArray2<i64>>> {
    if height.0 == 0 || width.0 == 0 || step.0 == 0 {
        return Err(invalid(format!(
            "height, width, step: must be positive, got ({}, {}, {})",
            height.0, width.0, step.0
        )));
    }
    let height = height.check("height", 1, MAX_SIDE)?;
    let width = width.check("width", 1, MAX_SIDE)?;
    let step = step.check("step", 1, MAX_SIDE)?;
    let s: Vec<i64> = vis::border_seeds(height, width, step)
        .into_iter()
        .flat_map(|(x, y)| [x as i64, y as i64])
        .collect();
    let n = s.len() / 2;
    s.into_pyarray(py).reshape([n, 2])
}

/// Step 5 alone: FastMBD distance `(h, w)` float64 of `image (h, w, 3)` uint8 from
/// `seeds (S, 2)` int64 `(x, y)`, with `passes` passes and distance factor `factor` (α²/k).
#[pyfunction]
#[pyo3(signature = (image, seeds, factor, passes = Size::of(vis::DEFAULT_PASSES)))]
fn mbd_distance<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    seeds: &Bound<'py, PyAny>,
    factor: f64,
    passes: Size,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let passes = passes.check("passes", 0, MAX_PASSES)?;
    let a = image_arg(image, "image")?;
    let sh = a.shape().to_vec();
    let sd = array::<i64>(seeds, "seeds", &[Dim::AnyOrEmpty, Dim::Is(2)], &["S", "2"])?;
    let ss = slice(&sd, "seeds")?;
    let mut pts = Vec::with_capacity(ss.len() / 2);
    for (i, c) in ss.chunks_exact(2).enumerate() {
        if c[0] < 0 || c[1] < 0 || c[0] as usize >= sh[1] || c[1] as usize >= sh[0] {
            return Err(invalid(format!(
                "seeds[{i}]: ({}, {}) is outside the {}x{} image",
                c[0], c[1], sh[1], sh[0]
            )));
        }
        pts.push((c[0] as usize, c[1] as usize));
    }
    if !factor.is_finite() {
        return Err(invalid(format!("factor: must be finite, got {factor}")));
    }
    let s = slice(&a, "image")?;
    let out = py.detach(|| vis::fast_mbd(s, sh[0], sh[1], &pts, passes, factor));
    out.into_pyarray(py).reshape([sh[0], sh[1]])
}

/// Creates `sempose._geom._testing` under `parent` and registers it in `sys.modules`, so that
/// `import sempose._geom._testing` finds it (an extension module is not a package).
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = parent.py();
    // The importable name (as for `InvalidInputError`): the parent's own `__name__` depends on
    // how the extension was initialised.
    let name = "sempose._geom._testing";
    let m = PyModule::new(py, name)?;
    m.add(
        "__doc__",
        "Test and benchmark scaffolding of the dev build (`--features testing`), not in the wheel: \
         the visibility baseline and the MBD steps one at a time.",
    )?;
    m.add_function(wrap_pyfunction!(visibility_maps_baseline, &m)?)?;
    m.add_function(wrap_pyfunction!(mbd_resize_u8, &m)?)?;
    m.add_function(wrap_pyfunction!(mbd_resize_f32, &m)?)?;
    m.add_function(wrap_pyfunction!(mbd_gaussian_blur, &m)?)?;
    m.add_function(wrap_pyfunction!(mbd_gaussian_kernel, &m)?)?;
    m.add_function(wrap_pyfunction!(mbd_border_seeds, &m)?)?;
    m.add_function(wrap_pyfunction!(mbd_distance, &m)?)?;
    parent.add_submodule(&m)?;
    py.import("sys")?.getattr("modules")?.set_item(name, &m)?;
    Ok(())
}
