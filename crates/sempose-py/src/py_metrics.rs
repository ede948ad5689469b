//! Bindings of `sempose_geom::metrics`: pose errors (free functions on one model and the
//! reusable `ModelSet`), symmetry transforms, recall and AUC.
//!
//! Shapes: points `(P, 3)` mm, `R_* (B, 3, 3)`, `t_* (B, 3)` mm, `K (3, 3)` or `(B, 3, 3)`,
//! symmetries `(S, 4, 4)`, `model_index (B,)` int64; errors `(B,)`.

use crate::convert::{array, f64_array, f64_array_any_of, invalid, slice, to_py, Dim};
use numpy::{
    IntoPyArray, PyArray1, PyArray3, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use sempose_geom::metrics::{self, Model, ModelSet as CoreModelSet, PosePairs};
use std::sync::{Arc, Mutex};

const R: &[Dim] = &[Dim::Any, Dim::Is(3), Dim::Is(3)];
const T: &[Dim] = &[Dim::Any, Dim::Is(3)];
const PTS: &[Dim] = &[Dim::Any, Dim::Is(3)];
const SYM: &[Dim] = &[Dim::Any, Dim::Is(4), Dim::Is(4)];
const K_CHOICES: &[&[Dim]] = &[
    &[Dim::Is(3), Dim::Is(3)],
    &[Dim::Any, Dim::Is(3), Dim::Is(3)],
];

/// Owned flat `R_est, t_est, R_gt, t_gt`.
type PoseBuffers = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// One model's checked inputs: name, points, optional (name, symmetries).
type ModelInput = (String, Vec<f64>, Option<(String, Vec<f64>)>);

/// Checked, owned copies of the four pose arrays (owned so that the GIL can be released).
fn pose_pairs(
    R_est: &Bound<'_, PyAny>,
    t_est: &Bound<'_, PyAny>,
    R_gt: &Bound<'_, PyAny>,
    t_gt: &Bound<'_, PyAny>,
) -> PyResult<PoseBuffers> {
    let re = f64_array(R_est, "R_est", R, &["B"])?;
    let te = f64_array(t_est, "t_est", T, &["B"])?;
    let rg = f64_array(R_gt, "R_gt", R, &["B"])?;
    let tg = f64_array(t_gt, "t_gt", T, &["B"])?;
    Ok((
        slice(&re, "R_est")?.to_vec(),
        slice(&te, "t_est")?.to_vec(),
        slice(&rg, "R_gt")?.to_vec(),
        slice(&tg, "t_gt")?.to_vec(),
    ))
}

fn points_vec(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let a = f64_array(obj, name, PTS, &["P"])?;
    Ok(slice(&a, name)?.to_vec())
}

fn symmetries_vec(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let a = f64_array(obj, name, SYM, &["S"])?;
    Ok(slice(&a, name)?.to_vec())
}

fn k_vec(obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let a = f64_array_any_of(obj, "K", K_CHOICES, "(3, 3) or (B, 3, 3)")?;
    Ok(slice(&a, "K")?.to_vec())
}

/// A float64 array that may hold +inf (errors of missed targets); NaN is rejected by the core.
fn errors_vec(obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let a = array::<f64>(obj, "errors", &[Dim::AnyOrEmpty], &["N"])?;
    Ok(slice(&a, "errors")?.to_vec())
}

enum Which {
    Add,
    AddS,
    Mssd,
    Mspd(Vec<f64>),
    Reproj(Vec<f64>),
}

fn score(
    set: &CoreModelSet,
    idx: &[i64],
    p: &PosePairs,
    which: &Which,
) -> sempose_geom::Result<Vec<f64>> {
    match which {
        Which::Add => set.add(idx, p),
        Which::AddS => set.add_s(idx, p),
        Which::Mssd => set.mssd(idx, p),
        Which::Mspd(k) => set.mspd(idx, p, k),
        Which::Reproj(k) => set.reprojection(idx, p, k),
    }
}

/// Prepared models of the last module-level calls, with the inputs they were made from: a
/// caller scoring one pose pair at a time with the same points (and symmetries) prepares the
/// model (its k-d tree for ADD-S, its point orders) once, not on every call. Looked up by exact
/// bitwise equality of the inputs; the oldest entry goes first.
struct CacheEntry {
    points: Vec<f64>,
    symmetries: Option<Vec<f64>>,
    model: Arc<Model>,
}

const MODEL_CACHE_SIZE: usize = 4;
static MODEL_CACHE: Mutex<Vec<CacheEntry>> = Mutex::new(Vec::new());

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

fn cached_model(points: &[f64], symmetries: Option<&[f64]>) -> Option<Arc<Model>> {
    let cache = MODEL_CACHE.lock().ok()?;
    cache
        .iter()
        .find(|e| {
            same_bits(&e.points, points)
                && match (&e.symmetries, symmetries) {
                    (None, None) => true,
                    (Some(a), Some(b)) => same_bits(a, b),
                    _ => false,
                }
        })
        .map(|e| e.model.clone())
}

fn remember_model(points: Vec<f64>, symmetries: Option<Vec<f64>>, model: Arc<Model>) {
    if let Ok(mut cache) = MODEL_CACHE.lock() {
        if cache.len() >= MODEL_CACHE_SIZE {
            cache.remove(0);
        }
        cache.push(CacheEntry {
            points,
            symmetries,
            model,
        });
    }
}

/// One model, `B` pose pairs: the model (prepared lazily, kept across calls: see
/// [`MODEL_CACHE`]) scored for every pair.
#[allow(clippy::too_many_arguments)]
fn single_model<'py>(
    py: Python<'py>,
    pts: &Bound<'py, PyAny>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
    symmetries: Option<&Bound<'py, PyAny>>,
    which: Which,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let pa = f64_array(pts, "pts", PTS, &["P"])?;
    let sa = symmetries
        .map(|s| f64_array(s, "symmetries", SYM, &["S"]))
        .transpose()?;
    let p = slice(&pa, "pts")?;
    let s = sa.as_ref().map(|a| slice(a, "symmetries")).transpose()?;
    let (re, te, rg, tg) = pose_pairs(R_est, t_est, R_gt, t_gt)?;
    let out = match cached_model(p, s) {
        Some(model) => py.detach(|| {
            let pairs = PosePairs::new(&re, &te, &rg, &tg)?;
            let set = CoreModelSet::from_shared(vec![model])?;
            score(&set, &vec![0; pairs.len()], &pairs, &which)
        }),
        None => {
            let (p, s) = (p.to_vec(), s.map(|v| v.to_vec()));
            py.detach(|| {
                let pairs = PosePairs::new(&re, &te, &rg, &tg)?;
                let model = Arc::new(Model::new(
                    "pts",
                    &p,
                    s.as_deref().map(|v| ("symmetries", v)),
                )?);
                let set = CoreModelSet::from_shared(vec![model.clone()])?;
                let out = score(&set, &vec![0; pairs.len()], &pairs, &which)?;
                remember_model(p, s, model);
                Ok(out)
            })
        }
    }
    .map_err(to_py)?;
    Ok(out.into_pyarray(py))
}

/// ADD (mm), `(B,)`: mean distance of corresponding model points under both poses.
#[pyfunction]
fn add<'py>(
    py: Python<'py>,
    pts: &Bound<'py, PyAny>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    single_model(py, pts, R_est, t_est, R_gt, t_gt, None, Which::Add)
}

/// ADD-S (mm), `(B,)`: mean distance of GT-posed points to the nearest estimate-posed point.
#[pyfunction]
fn add_s<'py>(
    py: Python<'py>,
    pts: &Bound<'py, PyAny>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    single_model(py, pts, R_est, t_est, R_gt, t_gt, None, Which::AddS)
}

/// MSSD (mm), `(B,)`: min over symmetries of the max point distance.
#[pyfunction]
#[pyo3(signature = (pts, R_est, t_est, R_gt, t_gt, symmetries = None))]
fn mssd<'py>(
    py: Python<'py>,
    pts: &Bound<'py, PyAny>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
    symmetries: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    single_model(py, pts, R_est, t_est, R_gt, t_gt, symmetries, Which::Mssd)
}

/// MSPD (px), `(B,)`: min over symmetries of the max projected point distance.
#[pyfunction]
#[pyo3(signature = (pts, R_est, t_est, R_gt, t_gt, K, symmetries = None))]
#[allow(clippy::too_many_arguments)]
fn mspd<'py>(
    py: Python<'py>,
    pts: &Bound<'py, PyAny>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    symmetries: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let k = k_vec(K)?;
    single_model(
        py,
        pts,
        R_est,
        t_est,
        R_gt,
        t_gt,
        symmetries,
        Which::Mspd(k),
    )
}

/// Mean 2D reprojection error (px), `(B,)`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn reprojection_error<'py>(
    py: Python<'py>,
    pts: &Bound<'py, PyAny>,
    R_est: &Bound<'py, PyAny>,
    t_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let k = k_vec(K)?;
    single_model(py, pts, R_est, t_est, R_gt, t_gt, None, Which::Reproj(k))
}

/// Rotation error (degrees), `(B,)`. `rot_tol`: accept rotations orthonormal only to this
/// tolerance and use them as given (bop_toolkit `re`, with `R_gt⁻¹`); `None` = strict.
#[pyfunction]
#[pyo3(signature = (R_est, R_gt, rot_tol = None))]
fn rotation_error<'py>(
    py: Python<'py>,
    R_est: &Bound<'py, PyAny>,
    R_gt: &Bound<'py, PyAny>,
    rot_tol: Option<f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let re = f64_array(R_est, "R_est", R, &["B"])?;
    let rg = f64_array(R_gt, "R_gt", R, &["B"])?;
    let (a, b) = (slice(&re, "R_est")?, slice(&rg, "R_gt")?);
    let out = py
        .detach(|| match rot_tol {
            None => metrics::rotation_error_batch(a, b),
            Some(tol) => metrics::rotation_error_batch_within(a, b, tol),
        })
        .map_err(to_py)?;
    Ok(out.into_pyarray(py))
}

/// Translation error (mm), `(B,)`.
#[pyfunction]
fn translation_error<'py>(
    py: Python<'py>,
    t_est: &Bound<'py, PyAny>,
    t_gt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let te = f64_array(t_est, "t_est", T, &["B"])?;
    let tg = f64_array(t_gt, "t_gt", T, &["B"])?;
    let (a, b) = (slice(&te, "t_est")?, slice(&tg, "t_gt")?);
    let out = metrics::translation_error_batch(a, b).map_err(to_py)?;
    Ok(out.into_pyarray(py))
}

/// Symmetry transforms `(S, 4, 4)` from discrete `(D, 4, 4)` (D may be 0), continuous axes
/// `(C, 3)` and offsets `(C, 3)` mm (C may be 0), and the discretisation step (rad).
#[pyfunction]
#[pyo3(signature = (discrete, continuous_axes, continuous_offsets, max_sym_disc_step = 0.01))]
fn symmetry_transforms<'py>(
    py: Python<'py>,
    discrete: &Bound<'py, PyAny>,
    continuous_axes: &Bound<'py, PyAny>,
    continuous_offsets: &Bound<'py, PyAny>,
    max_sym_disc_step: f64,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let e = Dim::AnyOrEmpty;
    let d = f64_array(
        discrete,
        "symmetries_discrete",
        &[e, Dim::Is(4), Dim::Is(4)],
        &["D"],
    )?;
    let a = f64_array(continuous_axes, "continuous_axes", &[e, Dim::Is(3)], &["C"])?;
    let o = f64_array(
        continuous_offsets,
        "continuous_offsets",
        &[e, Dim::Is(3)],
        &["C"],
    )?;
    let (ds, as_, os) = (
        slice(&d, "symmetries_discrete")?,
        slice(&a, "continuous_axes")?,
        slice(&o, "continuous_offsets")?,
    );
    let out = py
        .detach(|| metrics::symmetry_transforms(ds, as_, os, max_sym_disc_step))
        .map_err(to_py)?;
    let n = out.len() / 16;
    out.into_pyarray(py).reshape([n, 4, 4])
}

/// Fraction of errors strictly below each threshold, `(T,)` in [0, 1].
#[pyfunction]
fn recall<'py>(
    py: Python<'py>,
    errors: &Bound<'py, PyAny>,
    thresholds: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let e = errors_vec(errors)?;
    let t = f64_array(thresholds, "thresholds", &[Dim::AnyOrEmpty], &["T"])?;
    let ts = slice(&t, "thresholds")?;
    let out = metrics::recall(&e, ts).map_err(to_py)?;
    Ok(out.into_pyarray(py))
}

/// PoseCNN/VOCap AUC of the accuracy–threshold curve over [0, max_error], in [0, 100].
#[pyfunction]
#[pyo3(signature = (errors, max_error = 100.0))]
fn auc_vocap(errors: &Bound<'_, PyAny>, max_error: f64) -> PyResult<f64> {
    let e = errors_vec(errors)?;
    metrics::auc_vocap(&e, max_error).map_err(to_py)
}

/// GDR-Net AUC: mean recall over thresholds, in [0, 100].
#[pyfunction]
fn auc_mean_recall(errors: &Bound<'_, PyAny>, thresholds: &Bound<'_, PyAny>) -> PyResult<f64> {
    let e = errors_vec(errors)?;
    let t = f64_array(thresholds, "thresholds", &[Dim::AnyOrEmpty], &["T"])?;
    let ts = slice(&t, "thresholds")?;
    metrics::auc_mean_recall(&e, ts).map_err(to_py)
}

/// Object models built once (k-d trees in the model frame, symmetry sets) and scored in
/// batches; `model_index (B,)` int64 picks the model of each pose pair.
#[pyclass(frozen, name = "ModelSet", module = "sempose._geom")]
pub struct ModelSet {
    inner: CoreModelSet,
}

fn sequence<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Vec<Bound<'py, PyAny>>> {
    if obj.cast::<PyUntypedArray>().is_ok() || obj.is_instance_of::<pyo3::types::PyString>() {
        let what = obj
            .cast::<PyUntypedArray>()
            .map(|a| format!("an array of shape {:?}", a.shape()))
            .unwrap_or_else(|_| "a str".into());
        return Err(invalid(format!(
            "{name}: expected a list of arrays, got {what}"
        )));
    }
    let it = obj
        .try_iter()
        .map_err(|_| invalid(format!("{name}: expected a list of arrays")))?;
    it.map(|x| x.map_err(|e| invalid(format!("{name}: {e}"))))
        .collect()
}

#[pymethods]
impl ModelSet {
    /// `points`: list of `(P_i, 3)` float64 arrays (mm); `symmetries`: `None` or a list of the
    /// same length holding `(S_i, 4, 4)` arrays or `None` (identity only).
    #[new]
    #[pyo3(signature = (points, symmetries = None))]
    fn new(
        py: Python<'_>,
        points: &Bound<'_, PyAny>,
        symmetries: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let pts = sequence(points, "points")?;
        if pts.is_empty() {
            return Err(invalid(
                "points: expected at least one model, got an empty list",
            ));
        }
        let mut data: Vec<ModelInput> = Vec::new();
        for (i, p) in pts.iter().enumerate() {
            let name = format!("points[{i}]");
            let v = points_vec(p, &name)?;
            data.push((name, v, None));
        }
        if let Some(s) = symmetries {
            let syms = sequence(s, "symmetries")?;
            if syms.len() != data.len() {
                return Err(invalid(format!(
                    "symmetries: expected a list of {} entries (one per model), got {}",
                    data.len(),
                    syms.len()
                )));
            }
            for (i, s) in syms.iter().enumerate() {
                if !s.is_none() {
                    let name = format!("symmetries[{i}]");
                    data[i].2 = Some((name.clone(), symmetries_vec(s, &name)?));
                }
            }
        }
        let inner = py
            .detach(|| {
                let models = data
                    .iter()
                    .map(|(n, p, s)| {
                        Model::new(
                            n,
                            p,
                            s.as_ref().map(|(sn, sv)| (sn.as_str(), sv.as_slice())),
                        )
                    })
                    .collect::<sempose_geom::Result<Vec<_>>>()?;
                CoreModelSet::new(models)
            })
            .map_err(to_py)?;
        Ok(ModelSet { inner })
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// Number of points of each model.
    #[getter]
    fn num_points(&self) -> Vec<usize> {
        (0..self.inner.len())
            .filter_map(|i| self.inner.model(i).map(|m| m.num_points()))
            .collect()
    }

    /// Number of symmetry transforms of each model (1 = identity only).
    #[getter]
    fn num_symmetries(&self) -> Vec<usize> {
        (0..self.inner.len())
            .filter_map(|i| self.inner.model(i).map(|m| m.num_symmetries()))
            .collect()
    }

    /// ADD (mm), `(B,)`.
    #[pyo3(signature = (model_index, R_est, t_est, R_gt, t_gt, rot_tol = None))]
    #[allow(clippy::too_many_arguments)]
    fn add<'py>(
        &self,
        py: Python<'py>,
        model_index: &Bound<'py, PyAny>,
        R_est: &Bound<'py, PyAny>,
        t_est: &Bound<'py, PyAny>,
        R_gt: &Bound<'py, PyAny>,
        t_gt: &Bound<'py, PyAny>,
        rot_tol: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.batch(
            py,
            model_index,
            R_est,
            t_est,
            R_gt,
            t_gt,
            Which::Add,
            rot_tol,
        )
    }

    /// ADD-S (mm), `(B,)`.
    #[pyo3(signature = (model_index, R_est, t_est, R_gt, t_gt, rot_tol = None))]
    #[allow(clippy::too_many_arguments)]
    fn add_s<'py>(
        &self,
        py: Python<'py>,
        model_index: &Bound<'py, PyAny>,
        R_est: &Bound<'py, PyAny>,
        t_est: &Bound<'py, PyAny>,
        R_gt: &Bound<'py, PyAny>,
        t_gt: &Bound<'py, PyAny>,
        rot_tol: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.batch(
            py,
            model_index,
            R_est,
            t_est,
            R_gt,
            t_gt,
            Which::AddS,
            rot_tol,
        )
    }

    /// MSSD (mm), `(B,)`, with each model's symmetry set.
    #[pyo3(signature = (model_index, R_est, t_est, R_gt, t_gt, rot_tol = None))]
    #[allow(clippy::too_many_arguments)]
    fn mssd<'py>(
        &self,
        py: Python<'py>,
        model_index: &Bound<'py, PyAny>,
        R_est: &Bound<'py, PyAny>,
        t_est: &Bound<'py, PyAny>,
        R_gt: &Bound<'py, PyAny>,
        t_gt: &Bound<'py, PyAny>,
        rot_tol: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.batch(
            py,
            model_index,
            R_est,
            t_est,
            R_gt,
            t_gt,
            Which::Mssd,
            rot_tol,
        )
    }

    /// MSPD (px), `(B,)`, with each model's symmetry set; `K (3,3)` or `(B,3,3)`.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (model_index, R_est, t_est, R_gt, t_gt, K, rot_tol = None))]
    fn mspd<'py>(
        &self,
        py: Python<'py>,
        model_index: &Bound<'py, PyAny>,
        R_est: &Bound<'py, PyAny>,
        t_est: &Bound<'py, PyAny>,
        R_gt: &Bound<'py, PyAny>,
        t_gt: &Bound<'py, PyAny>,
        K: &Bound<'py, PyAny>,
        rot_tol: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let k = k_vec(K)?;
        self.batch(
            py,
            model_index,
            R_est,
            t_est,
            R_gt,
            t_gt,
            Which::Mspd(k),
            rot_tol,
        )
    }

    /// Mean reprojection error (px), `(B,)`; `K (3,3)` or `(B,3,3)`.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (model_index, R_est, t_est, R_gt, t_gt, K, rot_tol = None))]
    fn reprojection_error<'py>(
        &self,
        py: Python<'py>,
        model_index: &Bound<'py, PyAny>,
        R_est: &Bound<'py, PyAny>,
        t_est: &Bound<'py, PyAny>,
        R_gt: &Bound<'py, PyAny>,
        t_gt: &Bound<'py, PyAny>,
        K: &Bound<'py, PyAny>,
        rot_tol: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let k = k_vec(K)?;
        self.batch(
            py,
            model_index,
            R_est,
            t_est,
            R_gt,
            t_gt,
            Which::Reproj(k),
            rot_tol,
        )
    }
}

impl ModelSet {
    #[allow(clippy::too_many_arguments)]
    fn batch<'py>(
        &self,
        py: Python<'py>,
        model_index: &Bound<'py, PyAny>,
        R_est: &Bound<'py, PyAny>,
        t_est: &Bound<'py, PyAny>,
        R_gt: &Bound<'py, PyAny>,
        t_gt: &Bound<'py, PyAny>,
        which: Which,
        rot_tol: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let ia = array::<i64>(model_index, "model_index", &[Dim::Any], &["B"])?;
        let idx = slice(&ia, "model_index")?.to_vec();
        let (re, te, rg, tg) = pose_pairs(R_est, t_est, R_gt, t_gt)?;
        let out = py
            .detach(|| match rot_tol {
                // Strict: rotations within ROTATION_TOL.
                None => {
                    let pairs = PosePairs::new(&re, &te, &rg, &tg)?;
                    score(&self.inner, &idx, &pairs, &which)
                }
                // Evaluation path: near-rotations used as given (bop_toolkit semantics).
                Some(tol) => {
                    let pairs = PosePairs::with_tolerance(&re, &te, &rg, &tg, tol)?;
                    match which {
                        Which::AddS => metrics::near::add_s_as_given(&self.inner, &idx, &pairs),
                        _ => score(&self.inner, &idx, &pairs, &which),
                    }
                }
            })
            .map_err(to_py)?;
        Ok(out.into_pyarray(py))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(add, m)?)?;
    m.add_function(wrap_pyfunction!(add_s, m)?)?;
    m.add_function(wrap_pyfunction!(mssd, m)?)?;
    m.add_function(wrap_pyfunction!(mspd, m)?)?;
    m.add_function(wrap_pyfunction!(reprojection_error, m)?)?;
    m.add_function(wrap_pyfunction!(rotation_error, m)?)?;
    m.add_function(wrap_pyfunction!(translation_error, m)?)?;
    m.add_function(wrap_pyfunction!(symmetry_transforms, m)?)?;
    m.add_function(wrap_pyfunction!(recall, m)?)?;
    m.add_function(wrap_pyfunction!(auc_vocap, m)?)?;
    m.add_function(wrap_pyfunction!(auc_mean_recall, m)?)?;
    m.add_class::<ModelSet>()?;
    Ok(())
}
