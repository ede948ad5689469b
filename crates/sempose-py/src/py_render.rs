//! Bindings of `sempose_geom::render`: a `MeshSet` class holding resident meshes,
//! rendered many times without re-copying them.

use crate::convert::{array, f64_array, slice, to_py, Dim};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use sempose_geom::render::{
    Camera, Instance, Material, Mesh, MeshSet as CoreMeshSet, RenderOptions, Texture,
};

type RenderOut<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<i32>>,
    Bound<'py, PyArray3<u8>>,
);

type SilhouetteOut<'py> = (Bound<'py, PyArray3<u8>>, Bound<'py, PyArray2<i64>>);

/// Resident triangle meshes for the CPU z-buffer renderer.
///
/// `MeshSet(vertices, faces, colors, normals, uvs=None, textures=None)`: equal-length
/// lists, one entry per mesh: `vertices (V, 3) float64` mm, `faces (F, 3) int64` vertex
/// indices, `colors (V, 3) float64` in [0, 1], `normals (V, 3) float64` (normalised on
/// use); optionally `uvs[i] (V, 2) float64` texture coordinates and `textures[i]
/// (H, W, 3) uint8` RGB (row 0 at the top), both given or both `None` per mesh: a
/// textured mesh is coloured by its texture instead of `colors`; `double_sided[i]`: never
/// cull the back faces of mesh `i` (open surfaces).
/// Instances refer to meshes by their list index.
#[pyclass(module = "sempose._geom", frozen)]
pub struct MeshSet {
    inner: CoreMeshSet,
}

fn vec3(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; 3]> {
    let a = f64_array(obj, name, &[Dim::Is(3)], &[])?;
    let s = slice(&a, name)?;
    Ok([s[0], s[1], s[2]])
}

fn options(
    light_dir: Option<&Bound<'_, PyAny>>,
    ambient: f64,
    cull_backfaces: bool,
    near: f64,
    light_color: Option<&Bound<'_, PyAny>>,
    shade: bool,
) -> PyResult<RenderOptions> {
    let mut o = RenderOptions {
        ambient,
        cull_backfaces,
        near,
        shade,
        ..Default::default()
    };
    if let Some(l) = light_dir {
        o.light_dir = vec3(l, "light_dir")?;
    }
    if let Some(c) = light_color {
        o.light_color = vec3(c, "light_color")?;
    }
    Ok(o)
}

/// `materials (N, 5) float64` rows `(tint_r, tint_g, tint_b, specular, shininess)`.
fn materials(obj: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Vec<Material>> {
    let Some(obj) = obj else {
        return Ok(Vec::new());
    };
    let a = f64_array(obj, "materials", &[Dim::Is(n), Dim::Is(5)], &[])?;
    Ok(slice(&a, "materials")?
        .chunks_exact(5)
        .map(|m| Material {
            tint: [m[0], m[1], m[2]],
            specular: m[3],
            shininess: m[4],
        })
        .collect())
}

fn optional_list<'py>(
    list: Option<Vec<Option<Bound<'py, PyAny>>>>,
    name: &str,
    n: usize,
) -> PyResult<Vec<Option<Bound<'py, PyAny>>>> {
    match list {
        None => Ok(vec![None; n]),
        Some(l) if l.len() == n => Ok(l),
        Some(l) => Err(crate::convert::invalid(format!(
            "{name}: expected a list of {n} entries like vertices, got {}",
            l.len()
        ))),
    }
}

fn non_negative(name: &str, v: i64) -> PyResult<usize> {
    usize::try_from(v)
        .map_err(|_| crate::convert::invalid(format!("{name}: must be >= 0, got {v}")))
}

fn camera_and_instances(
    set: &CoreMeshSet,
    K: &Bound<'_, PyAny>,
    width: i64,
    height: i64,
    mesh_ids: &Bound<'_, PyAny>,
    R: &Bound<'_, PyAny>,
    t: &Bound<'_, PyAny>,
) -> PyResult<(Camera, Vec<Instance>)> {
    let width = non_negative("width", width)?;
    let height = non_negative("height", height)?;
    let ka = f64_array(K, "K", &[Dim::Is(3), Dim::Is(3)], &[])?;
    let cam = Camera::from_k(slice(&ka, "K")?, width, height).map_err(to_py)?;
    let ma = array::<i64>(mesh_ids, "mesh_ids", &[Dim::AnyOrEmpty], &["N"])?;
    let n = ma.shape()[0];
    let ra = f64_array(R, "R", &[Dim::Is(n), Dim::Is(3), Dim::Is(3)], &[])?;
    let ta = f64_array(t, "t", &[Dim::Is(n), Dim::Is(3)], &[])?;
    let inst = Instance::batch(
        slice(&ma, "mesh_ids")?,
        slice(&ra, "R")?,
        slice(&ta, "t")?,
        set.len(),
    )
    .map_err(to_py)?;
    Ok((cam, inst))
}

#[pymethods]
impl MeshSet {
    #[new]
    #[pyo3(signature = (vertices, faces, colors, normals, uvs=None, textures=None, double_sided=None))]
    fn new<'py>(
        vertices: Vec<Bound<'py, PyAny>>,
        faces: Vec<Bound<'py, PyAny>>,
        colors: Vec<Bound<'py, PyAny>>,
        normals: Vec<Bound<'py, PyAny>>,
        uvs: Option<Vec<Option<Bound<'py, PyAny>>>>,
        textures: Option<Vec<Option<Bound<'py, PyAny>>>>,
        double_sided: Option<Vec<bool>>,
    ) -> PyResult<Self> {
        let n = vertices.len();
        let double_sided = double_sided.unwrap_or_else(|| vec![false; n]);
        if double_sided.len() != n {
            return Err(crate::convert::invalid(format!(
                "double_sided: expected a list of {n} booleans like vertices, got {}",
                double_sided.len()
            )));
        }
        let uvs = optional_list(uvs, "uvs", n)?;
        let textures = optional_list(textures, "textures", n)?;
        for (name, len) in [
            ("faces", faces.len()),
            ("colors", colors.len()),
            ("normals", normals.len()),
        ] {
            if len != n {
                return Err(crate::convert::invalid(format!(
                    "{name}: expected a list of {n} arrays like vertices, got {len}"
                )));
            }
        }
        let mut meshes = Vec::with_capacity(n);
        for i in 0..n {
            let tag = format!("meshes[{i}]");
            let vn = format!("vertices[{i}]");
            let fname = format!("faces[{i}]");
            let cn = format!("colors[{i}]");
            let nn = format!("normals[{i}]");
            let v = f64_array(&vertices[i], &vn, &[Dim::Any, Dim::Is(3)], &["V"])?;
            let f = array::<i64>(&faces[i], &fname, &[Dim::Any, Dim::Is(3)], &["F"])?;
            let c = f64_array(&colors[i], &cn, &[Dim::Any, Dim::Is(3)], &["V"])?;
            let nr = f64_array(&normals[i], &nn, &[Dim::Any, Dim::Is(3)], &["V"])?;
            let mut mesh = Mesh::new(
                slice(&v, &vn)?,
                slice(&f, &fname)?,
                slice(&c, &cn)?,
                slice(&nr, &nn)?,
                &tag,
            )
            .map_err(to_py)?;
            match (&uvs[i], &textures[i]) {
                (None, None) => {}
                (Some(uv), Some(tex)) => {
                    let un = format!("uvs[{i}]");
                    let tn = format!("textures[{i}]");
                    let uv = f64_array(uv, &un, &[Dim::Any, Dim::Is(2)], &["V"])?;
                    let tex =
                        array::<u8>(tex, &tn, &[Dim::Any, Dim::Any, Dim::Is(3)], &["H", "W"])?;
                    let (th, tw) = (tex.shape()[0], tex.shape()[1]);
                    let texture = Texture::new(slice(&tex, &tn)?, tw, th, &tn).map_err(to_py)?;
                    mesh = mesh
                        .with_texture(slice(&uv, &un)?, texture, &tag)
                        .map_err(to_py)?;
                }
                _ => {
                    return Err(crate::convert::invalid(format!(
                        "{tag}: uvs and textures must both be given or both be None"
                    )))
                }
            }
            meshes.push(mesh.with_double_sided(double_sided[i]));
        }
        let inner = CoreMeshSet::new(meshes).map_err(to_py)?;
        Ok(MeshSet { inner })
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// Number of faces of every mesh, in order.
    #[getter]
    fn num_faces(&self) -> Vec<usize> {
        (0..self.inner.len())
            .filter_map(|i| self.inner.mesh(i).map(|m| m.num_faces()))
            .collect()
    }

    /// Number of vertices of every mesh, in order.
    #[getter]
    fn num_vertices(&self) -> Vec<usize> {
        (0..self.inner.len())
            .filter_map(|i| self.inner.mesh(i).map(|m| m.num_vertices()))
            .collect()
    }

    /// Renders instances `(mesh_ids (N,) int64, R (N,3,3), t (N,3) mm)` seen by `K (3,3)`
    /// into `(depth (H,W) float32 mm with 0 = background, instance (H,W) int32 with
    /// -1 = background, rgb (H,W,3) uint8)`. `light_color (3,)`: factor per channel;
    /// `materials (N,5)`: per instance `(tint_r, tint_g, tint_b, specular, shininess)`;
    /// `shade=False`: instance ids and the z-buffer depth only (rgb all 0).
    #[pyo3(signature = (K, width, height, mesh_ids, R, t, light_dir=None, ambient=0.3, cull_backfaces=true, near=1.0, light_color=None, materials=None, shade=true))]
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        K: &Bound<'py, PyAny>,
        width: i64,
        height: i64,
        mesh_ids: &Bound<'py, PyAny>,
        R: &Bound<'py, PyAny>,
        t: &Bound<'py, PyAny>,
        light_dir: Option<&Bound<'py, PyAny>>,
        ambient: f64,
        cull_backfaces: bool,
        near: f64,
        light_color: Option<&Bound<'py, PyAny>>,
        materials: Option<&Bound<'py, PyAny>>,
        shade: bool,
    ) -> PyResult<RenderOut<'py>> {
        let (cam, inst) = camera_and_instances(&self.inner, K, width, height, mesh_ids, R, t)?;
        let opts = options(light_dir, ambient, cull_backfaces, near, light_color, shade)?;
        let mats = self::materials(materials, inst.len())?;
        let inner = &self.inner;
        let frame = py
            .detach(|| inner.render_with(&cam, &inst, &opts, &mats))
            .map_err(to_py)?;
        let (h, w) = (frame.height, frame.width);
        Ok((
            frame.depth.into_pyarray(py).reshape([h, w])?,
            frame.instance.into_pyarray(py).reshape([h, w])?,
            frame.rgb.into_pyarray(py).reshape([h, w, 3])?,
        ))
    }

    /// Amodal silhouettes: every instance rendered alone (occluders ignored).
    /// Returns `(masks (N,H,W) uint8 0/1, bbox (N,4) int64)` with bbox =
    /// `(x_min, y_min, x_max, y_max)` inclusive pixel bounds of the silhouette on the
    /// image enlarged by `pad` px per side (may lie outside the image; empty
    /// silhouette: `x_max < x_min`).
    #[pyo3(signature = (K, width, height, mesh_ids, R, t, pad=0, cull_backfaces=true, near=1.0))]
    #[allow(clippy::too_many_arguments)]
    fn silhouettes<'py>(
        &self,
        py: Python<'py>,
        K: &Bound<'py, PyAny>,
        width: i64,
        height: i64,
        mesh_ids: &Bound<'py, PyAny>,
        R: &Bound<'py, PyAny>,
        t: &Bound<'py, PyAny>,
        pad: i64,
        cull_backfaces: bool,
        near: f64,
    ) -> PyResult<SilhouetteOut<'py>> {
        let (cam, inst) = camera_and_instances(&self.inner, K, width, height, mesh_ids, R, t)?;
        let pad = non_negative("pad", pad)?;
        let opts = options(None, 0.3, cull_backfaces, near, None, false)?;
        let inner = &self.inner;
        let sil = py
            .detach(|| inner.silhouettes(&cam, &inst, pad, &opts))
            .map_err(to_py)?;
        let n = inst.len();
        let bbox: Vec<i64> = sil.bbox.iter().flatten().copied().collect();
        let bbox: Bound<'py, PyArray1<i64>> = bbox.into_pyarray(py);
        Ok((
            sil.masks
                .into_pyarray(py)
                .reshape([n, cam.height, cam.width])?,
            bbox.reshape([n, 4])?,
        ))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<MeshSet>()?;
    Ok(())
}
