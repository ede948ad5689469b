//! Bindings of `sempose_geom::visibility` (minimum-barrier visibility maps) and
//! `sempose_geom::labels` (positive-sample assignment and targets).

use crate::convert::{
    array, check_elements, f64_array, invalid, slice, threads, to_py, Dim, Size, MAX_ELEMENTS,
    MAX_KSIZE, MAX_PASSES, MAX_SHORT_EDGE, MAX_SIDE,
};
use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use sempose_geom::labels::{self, AssignParams, GroundTruth, Strategy};
use sempose_geom::visibility::{self as vis, BoxMap, ImageView, MbdParams};

#[allow(clippy::too_many_arguments)]
pub(crate) fn mbd_params(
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
) -> PyResult<MbdParams> {
    let small_box_area = small_box_area.check("small_box_area", 0, MAX_ELEMENTS)?;
    let short_edge = short_edge.check("short_edge", 2, MAX_SHORT_EDGE)?;
    let blur_ksize = blur_ksize.check("blur_ksize", 1, MAX_KSIZE)?;
    let seed_step = seed_step.check("seed_step", 1, MAX_SIDE)?;
    let passes = passes.check("passes", 0, MAX_PASSES)?;
    let k_area = k_area.check("k_area", 1, MAX_ELEMENTS)?;
    let p = MbdParams {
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
    };
    p.validate().map_err(to_py)?;
    Ok(p)
}

pub(crate) fn image_arg<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, u8>> {
    array::<u8>(
        obj,
        name,
        &[Dim::Any, Dim::Any, Dim::Is(3)],
        &["H", "W", "3"],
    )
}

pub(crate) fn boxes_arg<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Vec<[f64; 4]>> {
    // Finiteness is checked by the core so that the error names the box.
    let a = array::<f64>(obj, name, &[Dim::AnyOrEmpty, Dim::Is(4)], &["G", "4"])?;
    Ok(slice(&a, name)?
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect())
}

pub(crate) fn maps_to_py<'py>(py: Python<'py>, maps: Vec<BoxMap>) -> PyResult<Bound<'py, PyList>> {
    let items: PyResult<Vec<Bound<'py, PyTuple>>> = maps
        .into_iter()
        .map(|m| {
            let arr = m.data.into_pyarray(py).reshape([m.height, m.width])?;
            PyTuple::new(
                py,
                [
                    m.x0.into_pyobject(py)?.into_any(),
                    m.y0.into_pyobject(py)?.into_any(),
                    arr.into_any(),
                ],
            )
        })
        .collect();
    PyList::new(py, items?)
}

/// Visibility maps of `boxes (G, 4)` (x1, y1, x2, y2 px) of `image (H, W, 3)` uint8:
/// a list of `(x0, y0, map (h, w) float32)` box crops (the map is zero outside).
#[pyfunction]
#[pyo3(signature = (image, boxes, *, small_box_area = Size::of(vis::DEFAULT_SMALL_BOX_AREA),
    margin = vis::DEFAULT_MARGIN, short_edge = Size::of(vis::DEFAULT_SHORT_EDGE),
    blur_ksize = Size::of(vis::DEFAULT_BLUR_KSIZE), blur_sigma = vis::DEFAULT_BLUR_SIGMA,
    seed_step = Size::of(vis::DEFAULT_SEED_STEP), passes = Size::of(vis::DEFAULT_PASSES), alpha = vis::DEFAULT_ALPHA,
    k_base = vis::DEFAULT_K_BASE, k_area = Size::of(vis::DEFAULT_K_AREA), fill_seed = vis::DEFAULT_FILL_SEED,
    num_threads = Size(0)))]
#[allow(clippy::too_many_arguments)]
fn visibility_maps<'py>(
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
            vis::with_threads(num_threads, || vis::visibility_maps(&view, &bs, &params))?
        })
        .map_err(to_py)?;
    maps_to_py(py, maps)
}

/// Visibility maps of many images: `images` a list of `(H_i, W_i, 3)` uint8, `boxes` a list of
/// `(G_i, 4)` float64; all boxes of all images in parallel. Returns one list per image.
#[pyfunction]
#[pyo3(signature = (images, boxes, *, small_box_area = Size::of(vis::DEFAULT_SMALL_BOX_AREA),
    margin = vis::DEFAULT_MARGIN, short_edge = Size::of(vis::DEFAULT_SHORT_EDGE),
    blur_ksize = Size::of(vis::DEFAULT_BLUR_KSIZE), blur_sigma = vis::DEFAULT_BLUR_SIGMA,
    seed_step = Size::of(vis::DEFAULT_SEED_STEP), passes = Size::of(vis::DEFAULT_PASSES), alpha = vis::DEFAULT_ALPHA,
    k_base = vis::DEFAULT_K_BASE, k_area = Size::of(vis::DEFAULT_K_AREA), fill_seed = vis::DEFAULT_FILL_SEED,
    num_threads = Size(0)))]
#[allow(clippy::too_many_arguments)]
fn visibility_maps_batch<'py>(
    py: Python<'py>,
    images: &Bound<'py, PyAny>,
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
    let imgs: Vec<Bound<'py, PyAny>> = images
        .try_iter()
        .map_err(|_| invalid("images: expected a list of (H, W, 3) uint8 arrays"))?
        .collect::<PyResult<_>>()?;
    let bxs: Vec<Bound<'py, PyAny>> = boxes
        .try_iter()
        .map_err(|_| invalid("boxes: expected a list of (G, 4) float64 arrays"))?
        .collect::<PyResult<_>>()?;
    if imgs.len() != bxs.len() {
        return Err(invalid(format!(
            "boxes: expected one box array per image ({}), got {}",
            imgs.len(),
            bxs.len()
        )));
    }
    let arrs: Vec<PyReadonlyArrayDyn<'py, u8>> = imgs
        .iter()
        .enumerate()
        .map(|(i, o)| image_arg(o, &format!("images[{i}]")))
        .collect::<PyResult<_>>()?;
    let box_lists: Vec<Vec<[f64; 4]>> = bxs
        .iter()
        .enumerate()
        .map(|(i, o)| boxes_arg(o, &format!("boxes[{i}]")))
        .collect::<PyResult<_>>()?;
    let views_data: Vec<(&[u8], usize, usize)> = arrs
        .iter()
        .enumerate()
        .map(|(i, a)| {
            Ok((
                slice(a, &format!("images[{i}]"))?,
                a.shape()[0],
                a.shape()[1],
            ))
        })
        .collect::<PyResult<_>>()?;
    let maps = py
        .detach(|| {
            let views: Vec<ImageView<'_>> = views_data
                .iter()
                .enumerate()
                .map(|(i, &(d, h, w))| ImageView::new(d, h, w, &format!("images[{i}]")))
                .collect::<sempose_geom::Result<_>>()?;
            vis::with_threads(num_threads, || {
                vis::visibility_maps_batch(&views, &box_lists, &params)
            })?
        })
        .map_err(to_py)?;
    let lists: PyResult<Vec<Bound<'py, PyList>>> =
        maps.into_iter().map(|m| maps_to_py(py, m)).collect();
    PyList::new(py, lists?)
}

fn parse_maps<'py>(obj: &Bound<'py, PyAny>, g: usize) -> PyResult<Vec<BoxMap>> {
    let items: Vec<Bound<'py, PyAny>> = obj
        .try_iter()
        .map_err(|_| invalid("visibility: expected a list of (x0, y0, map (h, w) float32)"))?
        .collect::<PyResult<_>>()?;
    if items.len() != g {
        return Err(invalid(format!(
            "visibility: expected {g} maps (one per GT), got {}",
            items.len()
        )));
    }
    items
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let name = format!("visibility[{i}]");
            let (x0, y0, m): (usize, usize, Bound<'py, PyAny>) = it.extract().map_err(|_| {
                invalid(format!(
                    "{name}: expected a tuple (x0, y0, map (h, w) float32) with x0, y0 >= 0"
                ))
            })?;
            let a = array::<f32>(&m, &name, &[Dim::Any, Dim::Any], &["h", "w"])?;
            let sh = a.shape().to_vec();
            Ok(BoxMap {
                x0,
                y0,
                width: sh[1],
                height: sh[0],
                data: slice(&a, &name)?.to_vec(),
            })
        })
        .collect()
}

struct ImageInput {
    height: usize,
    width: usize,
    gts: Vec<GroundTruth>,
    k: Vec<f64>,
    maps: Option<Vec<BoxMap>>,
}

#[allow(clippy::too_many_arguments)]
fn image_input<'py>(
    height: Size,
    width: Size,
    boxes: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    R: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    visibility: Option<&Bound<'py, PyAny>>,
) -> PyResult<ImageInput> {
    // 0 passes on: the core names an empty image (`image_size`)
    let height = height.check("height", 0, MAX_SIDE)?;
    let width = width.check("width", 0, MAX_SIDE)?;
    // the targets hold a few values per anchor point: about H·W/64 points
    check_elements("height x width", &[height, width], MAX_ELEMENTS)?;
    let bs = boxes_arg(boxes, "boxes")?;
    let g = bs.len();
    let la = array::<i64>(labels, "labels", &[Dim::Is(g)], &["G"])?;
    let ra = f64_array(R, "R", &[Dim::Is(g), Dim::Is(3), Dim::Is(3)], &["G"])?;
    let ta = f64_array(t, "t", &[Dim::Is(g), Dim::Is(3)], &["G"])?;
    let ka = f64_array(K, "K", &[Dim::Is(3), Dim::Is(3)], &[])?;
    let (ls, rs, ts, ks) = (
        slice(&la, "labels")?,
        slice(&ra, "R")?,
        slice(&ta, "t")?,
        slice(&ka, "K")?,
    );
    let gts: Vec<GroundTruth> = (0..g)
        .map(|i| {
            let mut rot = [0.0; 9];
            rot.copy_from_slice(&rs[9 * i..9 * i + 9]);
            GroundTruth {
                bbox: bs[i],
                label: ls[i],
                rotation: rot,
                translation: [ts[3 * i], ts[3 * i + 1], ts[3 * i + 2]],
            }
        })
        .collect();
    let maps = match visibility {
        Some(v) if !v.is_none() => Some(parse_maps(v, g)?),
        _ => None,
    };
    Ok(ImageInput {
        height,
        width,
        gts,
        k: ks.to_vec(),
        maps,
    })
}

fn targets_to_py<'py>(py: Python<'py>, out: labels::Targets) -> PyResult<Bound<'py, PyDict>> {
    let n = out.num_points;
    let d = PyDict::new(py);
    d.set_item("gt_index", out.gt_index.into_pyarray(py))?;
    d.set_item("labels", out.labels.into_pyarray(py))?;
    d.set_item(
        "box_targets",
        out.box_targets.into_pyarray(py).reshape([n, 4])?,
    )?;
    d.set_item("rot6d", out.rot6d.into_pyarray(py).reshape([n, 6])?)?;
    d.set_item("trans", out.trans.into_pyarray(py).reshape([n, 3])?)?;
    d.set_item("anchors", out.anchors.into_pyarray(py).reshape([n, 2])?)?;
    d.set_item("strides", out.strides.into_pyarray(py))?;
    Ok(d)
}

/// Positive samples and encoded targets of one image (see `sempose.labels.assign_targets`).
#[pyfunction]
#[pyo3(signature = (height, width, boxes, labels, R, t, K, strategy = "visible_mbd",
    visibility = None, strides = labels::DEFAULT_STRIDES.to_vec(),
    regress_ranges = labels::DEFAULT_REGRESS_RANGES.to_vec(),
    threshold = labels::DEFAULT_THRESHOLD, center_radius = labels::DEFAULT_CENTER_RADIUS,
    focal_ref = sempose_geom::translation::DEFAULT_FOCAL_REF))]
#[allow(clippy::too_many_arguments)]
fn assign_targets<'py>(
    py: Python<'py>,
    height: Size,
    width: Size,
    boxes: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    R: &Bound<'py, PyAny>,
    t: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    strategy: &str,
    visibility: Option<&Bound<'py, PyAny>>,
    strides: Vec<usize>,
    regress_ranges: Vec<(f64, f64)>,
    threshold: f64,
    center_radius: f64,
    focal_ref: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let strat = Strategy::parse(strategy).map_err(to_py)?;
    let im = image_input(height, width, boxes, labels, R, t, K, visibility)?;
    let params = AssignParams {
        strides,
        regress_ranges,
        threshold,
        center_radius,
        focal_ref,
    };
    let out = py
        .detach(|| {
            labels::assign_targets(
                im.height,
                im.width,
                &im.gts,
                &im.k,
                strat,
                im.maps.as_deref(),
                &params,
            )
        })
        .map_err(to_py)?;
    targets_to_py(py, out)
}

/// [`assign_targets`] over many images in parallel: every argument but the constants is a
/// list with one entry per image (`visibility`: a list of per-image map lists, or None).
#[pyfunction]
#[pyo3(signature = (heights, widths, boxes, labels, R, t, K, strategy = "visible_mbd",
    visibility = None, strides = labels::DEFAULT_STRIDES.to_vec(),
    regress_ranges = labels::DEFAULT_REGRESS_RANGES.to_vec(),
    threshold = labels::DEFAULT_THRESHOLD, center_radius = labels::DEFAULT_CENTER_RADIUS,
    focal_ref = sempose_geom::translation::DEFAULT_FOCAL_REF, num_threads = Size(0)))]
#[allow(clippy::too_many_arguments)]
fn assign_targets_batch<'py>(
    py: Python<'py>,
    heights: Vec<Size>,
    widths: Vec<Size>,
    boxes: Vec<Bound<'py, PyAny>>,
    labels: Vec<Bound<'py, PyAny>>,
    R: Vec<Bound<'py, PyAny>>,
    t: Vec<Bound<'py, PyAny>>,
    K: Vec<Bound<'py, PyAny>>,
    strategy: &str,
    visibility: Option<Vec<Bound<'py, PyAny>>>,
    strides: Vec<usize>,
    regress_ranges: Vec<(f64, f64)>,
    threshold: f64,
    center_radius: f64,
    focal_ref: f64,
    num_threads: Size,
) -> PyResult<Bound<'py, PyList>> {
    let num_threads = threads(num_threads)?;
    let strat = Strategy::parse(strategy).map_err(to_py)?;
    let n = heights.len();
    for (name, len) in [
        ("widths", widths.len()),
        ("boxes", boxes.len()),
        ("labels", labels.len()),
        ("R", R.len()),
        ("t", t.len()),
        ("K", K.len()),
    ] {
        if len != n {
            return Err(invalid(format!(
                "{name}: expected one entry per image ({n}), got {len}"
            )));
        }
    }
    if let Some(v) = &visibility {
        if v.len() != n {
            return Err(invalid(format!(
                "visibility: expected one map list per image ({n}), got {}",
                v.len()
            )));
        }
    }
    let inputs: Vec<ImageInput> = (0..n)
        .map(|i| {
            image_input(
                heights[i],
                widths[i],
                &boxes[i],
                &labels[i],
                &R[i],
                &t[i],
                &K[i],
                visibility.as_ref().map(|v| &v[i]),
            )
            .map_err(|e| invalid(format!("images[{i}]: {e}")))
        })
        .collect::<PyResult<_>>()?;
    let params = AssignParams {
        strides,
        regress_ranges,
        threshold,
        center_radius,
        focal_ref,
    };
    let outs = py
        .detach(|| {
            let views: Vec<labels::ImageGts<'_>> = inputs
                .iter()
                .map(|im| labels::ImageGts {
                    height: im.height,
                    width: im.width,
                    gts: im.gts.clone(),
                    k: im.k.clone(),
                    visibility: im.maps.as_deref(),
                })
                .collect();
            vis::with_threads(num_threads, || {
                labels::assign_targets_batch(&views, strat, &params)
            })?
        })
        .map_err(to_py)?;
    let dicts: PyResult<Vec<Bound<'py, PyDict>>> =
        outs.into_iter().map(|o| targets_to_py(py, o)).collect();
    PyList::new(py, dicts?)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(visibility_maps, m)?)?;
    m.add_function(wrap_pyfunction!(visibility_maps_batch, m)?)?;
    m.add_function(wrap_pyfunction!(assign_targets, m)?)?;
    m.add_function(wrap_pyfunction!(assign_targets_batch, m)?)?;
    let py = m.py();
    let d = PyDict::new(py);
    d.set_item("small_box_area", vis::DEFAULT_SMALL_BOX_AREA)?;
    d.set_item("margin", vis::DEFAULT_MARGIN)?;
    d.set_item("short_edge", vis::DEFAULT_SHORT_EDGE)?;
    d.set_item("blur_ksize", vis::DEFAULT_BLUR_KSIZE)?;
    d.set_item("blur_sigma", vis::DEFAULT_BLUR_SIGMA)?;
    d.set_item("seed_step", vis::DEFAULT_SEED_STEP)?;
    d.set_item("passes", vis::DEFAULT_PASSES)?;
    d.set_item("alpha", vis::DEFAULT_ALPHA)?;
    d.set_item("k_base", vis::DEFAULT_K_BASE)?;
    d.set_item("k_area", vis::DEFAULT_K_AREA)?;
    d.set_item("fill_seed", vis::DEFAULT_FILL_SEED)?;
    m.add("VISIBILITY_DEFAULTS", d)?;
    m.add("LABEL_STRIDES", labels::DEFAULT_STRIDES.to_vec())?;
    m.add(
        "LABEL_REGRESS_RANGES",
        labels::DEFAULT_REGRESS_RANGES.to_vec(),
    )?;
    m.add("LABEL_THRESHOLD", labels::DEFAULT_THRESHOLD)?;
    m.add("LABEL_CENTER_RADIUS", labels::DEFAULT_CENTER_RADIUS)?;
    Ok(())
}
