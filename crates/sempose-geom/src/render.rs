//! CPU z-buffer triangle rasteriser (no OpenGL): depth (mm), instance ids and a
//! Lambert-shaded colour image for a set of resident meshes seen by a pinhole
//! camera, plus amodal silhouettes of single instances.
//!
//! Method:
//! 1. every instance's vertices are moved to the camera frame (`x_cam = R x + t`,
//!    mm) and projected once;
//! 2. triangle set-up: back faces are culled with the exact camera-space test
//!    `det(A, B, C) >= 0` (the camera sees the side the winding's normal points
//!    to, trimesh/OpenGL convention: counter-clockwise seen from outside);
//!    triangles crossing the near plane `z = near` or a guard band around the image
//!    are clipped in camera space (Sutherland–Hodgman), fully rejected ones dropped;
//!    screen vertices are snapped to 1/256 px so that edge functions are exact
//!    integers (no cracks, no double hits on shared edges: top-left fill rule,
//!    a pixel is covered when its centre `(x + 0.5, y + 0.5)` is inside);
//! 3. triangles are binned into bands of rows and the bands are rasterised in
//!    parallel (rayon), each band owning its rows of the buffers (deterministic:
//!    triangles are drawn in instance-then-face order and ties keep the first);
//!    depth is perspective-correct: `1/z` is affine in screen space and is
//!    interpolated with the screen-space barycentrics;
//! 4. deferred shading, in parallel over rows: only the winning triangle of each
//!    pixel is shaded, with barycentrics of the 3D point on the pixel ray, so that
//!    colour and normal interpolation are perspective-correct as well.
//!
//! Shading: `rgb = 255 · L ⊙ (m ⊙ c · (ambient + (1 − ambient) · max(0, n · l))
//! + s · max(0, n · h)^p)` with `c` the surface colour in `[0, 1]` (the
//! interpolated vertex colour, or the mesh's texture sampled bilinearly at the
//! perspective-correct interpolated UV), `n` the interpolated vertex normal rotated
//! to the camera frame (flipped on back faces when they are drawn), `l` the unit
//! direction from the surface **towards** the light and `h` the half vector of `l`
//! and the direction towards the camera, all in camera coordinates; `L` is the
//! light colour, and the instance's [`Material`] gives the tint `m`, the specular
//! weight `s` (only where `n · l > 0`) and the exponent `p`. The defaults (white
//! light, tint 1, `s = 0`) give plain Lambert shading.
//!
//! Texture lookup: `u` runs left to right and `v` bottom to top of the image (OpenGL
//! and BOP convention); texel centres sit at `((i + 0.5) / W, 1 − (j + 0.5) / H)`;
//! coordinates outside `[0, 1]` wrap (repeat), and samples are clamped to the edge
//! texels inside the image.

use crate::error::{check_finite, GeomError, Result};
use crate::rotation::{check_rotation, matrix_from_row_major, RIGID_ROTATION_TOL};
use rayon::prelude::*;

/// Sub-pixel precision of snapped screen coordinates: 1/256 px.
const SUBPIXEL_BITS: u32 = 8;
const SUBPIXEL: f64 = (1u32 << SUBPIXEL_BITS) as f64;
/// Guard band (px) around the image; geometry beyond it is clipped in camera space.
const GUARD_PX: f64 = 8192.0;
/// Rows per band of the parallel rasteriser.
const BAND_ROWS: usize = 16;
/// Largest accepted image side (keeps fixed-point products far inside i64).
pub const MAX_IMAGE_SIDE: usize = 1 << 15;
/// Largest accepted canvas (image, or image plus silhouette padding), in pixels.
pub const MAX_CANVAS_PIXELS: usize = 1 << 26;

/// One triangle mesh: vertices in mm, faces as vertex indices, per-vertex
/// colours in `[0, 1]`, per-vertex normals (normalised on use) and optionally
/// per-vertex texture coordinates with an RGB texture that replaces the colours.
#[derive(Debug, Clone)]
pub struct Mesh {
    vertices: Vec<[f64; 3]>,
    faces: Vec<[u32; 3]>,
    colors: Vec<[f32; 3]>,
    normals: Vec<[f64; 3]>,
    uvs: Vec<[f64; 2]>,
    texture: Option<Texture>,
    /// Never back-face culled (open, non-watertight surfaces show their inside).
    double_sided: bool,
}

/// A row-major RGB8 image (row 0 at the top) sampled by texture coordinates, with
/// its mip pyramid (2×2 box-filtered halvings down to 1×1).
#[derive(Debug, Clone)]
pub struct Texture {
    levels: Vec<MipLevel>,
}

#[derive(Debug, Clone)]
struct MipLevel {
    width: usize,
    height: usize,
    /// RGB plus one padding byte: a texel is one 32-bit load.
    data: Vec<[u8; 4]>,
}

impl MipLevel {
    fn halved(&self) -> MipLevel {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            let (y0, y1) = (
                (2 * y).min(self.height - 1),
                (2 * y + 1).min(self.height - 1),
            );
            for x in 0..w {
                let (x0, x1) = ((2 * x).min(self.width - 1), (2 * x + 1).min(self.width - 1));
                let mut px = [0u8; 4];
                for (ch, o) in px.iter_mut().take(3).enumerate() {
                    let sum: u32 = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
                        .iter()
                        .map(|&(xi, yi)| self.data[yi * self.width + xi][ch] as u32)
                        .sum();
                    *o = ((sum + 2) / 4) as u8;
                }
                data.push(px);
            }
        }
        MipLevel {
            width: w,
            height: h,
            data,
        }
    }
}

impl Texture {
    /// From `data (H·W·3)` RGB bytes, row-major with row 0 at the top of the image.
    pub fn new(data: &[u8], width: usize, height: usize, name: &str) -> Result<Texture> {
        if width == 0 || height == 0 || data.len() != width * height * 3 {
            return Err(GeomError::shape(
                name,
                "(H, W, 3) with H, W >= 1",
                &[height, width, data.len() / (width * height).max(1)],
            ));
        }
        if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
            return Err(GeomError::invalid(
                name,
                format!("sides must be <= {MAX_IMAGE_SIDE}, got {width}x{height}"),
            ));
        }
        let base = MipLevel {
            width,
            height,
            data: data
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2], 0])
                .collect(),
        };
        let mut levels = vec![base];
        while let Some(last) = levels.last() {
            if last.width == 1 && last.height == 1 {
                break;
            }
            let next = last.halved();
            levels.push(next);
        }
        Ok(Texture { levels })
    }

    /// The mip level whose texels best match the pixels of a triangle with doubled
    /// areas `uv_area2` (texture coordinates) and `screen_area2` (px²): level 0 when
    /// the texture is magnified, else the one nearest to one texel per pixel.
    #[inline]
    fn level_for(&self, uv_area2: f64, screen_area2: f64) -> usize {
        let base = &self.levels[0];
        let texels = uv_area2 * (base.width * base.height) as f64;
        if !(screen_area2 > 0.0) || !(texels > screen_area2) {
            return 0;
        }
        // round(log2(r) / 2) = floor(log2(2 r)) / 2, floor(log2) from the float's exponent
        // (a libm log2 per triangle shows in profiles).
        let e = (((2.0 * texels / screen_area2).to_bits() >> 52) & 0x7ff) as i64 - 1023;
        ((e.max(0) / 2) as usize).min(self.levels.len() - 1)
    }

    /// Bilinear RGB in `[0, 1]` at texture coordinates `(u, v)` of mip `level` (see the
    /// module docs).
    #[inline]
    fn sample(&self, level: usize, u: f64, v: f64) -> [f64; 3] {
        let lv = &self.levels[level];
        let wrap = |a: f64| {
            if (0.0..=1.0).contains(&a) {
                a
            } else {
                a - a.floor()
            }
        };
        let (u, v) = (wrap(u), wrap(v));
        let x = (u * lv.width as f64 - 0.5) as f32;
        let y = ((1.0 - v) * lv.height as f64 - 0.5) as f32;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let clamp_x = |i: f32| (i.max(0.0) as usize).min(lv.width - 1);
        let clamp_y = |j: f32| (j.max(0.0) as usize).min(lv.height - 1);
        let (xa, xb) = (clamp_x(x0), clamp_x(x0 + 1.0));
        let (ya, yb) = (clamp_y(y0), clamp_y(y0 + 1.0));
        let (ra, rb) = (ya * lv.width, yb * lv.width);
        let d = &lv.data;
        let (p00, p10, p01, p11) = (d[ra + xa], d[ra + xb], d[rb + xa], d[rb + xb]);
        let mut out = [0.0; 3];
        for (ch, o) in out.iter_mut().enumerate() {
            let top = p00[ch] as f32 + (p10[ch] as f32 - p00[ch] as f32) * fx;
            let bot = p01[ch] as f32 + (p11[ch] as f32 - p01[ch] as f32) * fx;
            *o = ((top + (bot - top) * fy) * (1.0 / 255.0)) as f64;
        }
        out
    }
}

fn triples(data: &[f64]) -> Vec<[f64; 3]> {
    data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

impl Mesh {
    /// Builds a mesh from flat row-major buffers: `vertices (V·3)` mm, `faces (F·3)`
    /// indices in `[0, V)`, `colors (V·3)` in `[0, 1]`, `normals (V·3)`.
    /// `name` (e.g. `"meshes[2]"`) prefixes error messages.
    pub fn new(
        vertices: &[f64],
        faces: &[i64],
        colors: &[f64],
        normals: &[f64],
        name: &str,
    ) -> Result<Mesh> {
        let vname = format!("{name}.vertices");
        if vertices.is_empty() || vertices.len() % 3 != 0 {
            return Err(GeomError::shape(
                &vname,
                "(V, 3) with V >= 1",
                &[vertices.len()],
            ));
        }
        check_finite(&vname, vertices)?;
        let nv = vertices.len() / 3;
        let fname = format!("{name}.faces");
        if faces.is_empty() || faces.len() % 3 != 0 {
            return Err(GeomError::shape(
                &fname,
                "(F, 3) with F >= 1",
                &[faces.len()],
            ));
        }
        if nv > u32::MAX as usize {
            return Err(GeomError::invalid(
                &vname,
                format!("too many vertices ({nv})"),
            ));
        }
        if let Some(i) = faces.iter().position(|&f| f < 0 || f as usize >= nv) {
            return Err(GeomError::invalid(
                &fname,
                format!(
                    "index {} at row {} is out of range for {nv} vertices",
                    faces[i],
                    i / 3
                ),
            ));
        }
        let cname = format!("{name}.colors");
        if colors.len() != vertices.len() {
            return Err(GeomError::shape(
                &cname,
                format!("({nv}, 3) like vertices"),
                &[colors.len() / 3, 3],
            ));
        }
        check_finite(&cname, colors)?;
        if let Some(i) = colors.iter().position(|&c| !(0.0..=1.0).contains(&c)) {
            return Err(GeomError::invalid(
                &cname,
                format!(
                    "values must lie in [0, 1], got {} at row {}",
                    colors[i],
                    i / 3
                ),
            ));
        }
        let nname = format!("{name}.normals");
        if normals.len() != vertices.len() {
            return Err(GeomError::shape(
                &nname,
                format!("({nv}, 3) like vertices"),
                &[normals.len() / 3, 3],
            ));
        }
        check_finite(&nname, normals)?;
        Ok(Mesh {
            vertices: triples(vertices),
            faces: faces
                .chunks_exact(3)
                .map(|f| [f[0] as u32, f[1] as u32, f[2] as u32])
                .collect(),
            colors: colors
                .chunks_exact(3)
                .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32])
                .collect(),
            normals: triples(normals),
            uvs: Vec::new(),
            texture: None,
            double_sided: false,
        })
    }

    /// Marks the mesh as double-sided: its back faces are drawn even when the render
    /// options cull back faces (for open surfaces, whose inside can be seen).
    pub fn with_double_sided(mut self, double_sided: bool) -> Mesh {
        self.double_sided = double_sided;
        self
    }

    /// Adds per-vertex texture coordinates `uvs (V·2)` and the texture they index;
    /// the texture then replaces the vertex colours in shading.
    pub fn with_texture(mut self, uvs: &[f64], texture: Texture, name: &str) -> Result<Mesh> {
        let uname = format!("{name}.uvs");
        let nv = self.vertices.len();
        if uvs.len() != 2 * nv {
            return Err(GeomError::shape(
                &uname,
                format!("({nv}, 2) like vertices"),
                &[uvs.len() / 2, 2],
            ));
        }
        check_finite(&uname, uvs)?;
        self.uvs = uvs.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        self.texture = Some(texture);
        Ok(self)
    }

    /// Whether the mesh is drawn with a texture.
    pub fn is_textured(&self) -> bool {
        self.texture.is_some()
    }

    pub fn num_vertices(&self) -> usize {
        self.vertices.len()
    }

    pub fn num_faces(&self) -> usize {
        self.faces.len()
    }
}

/// Pinhole camera `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` and image size (px).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub skew: f64,
    pub width: usize,
    pub height: usize,
}

impl Camera {
    /// From a row-major `K (3·3)`; rejects a non-pinhole last row, `fx, fy <= 0`
    /// and image sides outside `[1, MAX_IMAGE_SIDE]`.
    pub fn from_k(k: &[f64], width: usize, height: usize) -> Result<Camera> {
        if k.len() != 9 {
            return Err(GeomError::shape("K", "(3, 3)", &[k.len()]));
        }
        check_finite("K", k)?;
        if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(GeomError::invalid(
                "K",
                format!(
                    "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got rows 2-3 = {:?}",
                    &k[3..]
                ),
            ));
        }
        if !(k[0] > 0.0) || !(k[4] > 0.0) {
            return Err(GeomError::invalid(
                "K",
                format!("fx and fy must be > 0, got fx={} fy={}", k[0], k[4]),
            ));
        }
        for (name, v) in [("width", width), ("height", height)] {
            if v == 0 || v > MAX_IMAGE_SIDE {
                return Err(GeomError::invalid(
                    name,
                    format!("must be in [1, {MAX_IMAGE_SIDE}], got {v}"),
                ));
            }
        }
        if width * height > MAX_CANVAS_PIXELS {
            return Err(GeomError::invalid(
                "width",
                format!("image {width}x{height} exceeds {MAX_CANVAS_PIXELS} pixels"),
            ));
        }
        Ok(Camera {
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            skew: k[1],
            width,
            height,
        })
    }

    /// The same camera on a canvas enlarged by `pad` px on every side.
    fn padded(&self, pad: usize) -> Camera {
        Camera {
            cx: self.cx + pad as f64,
            cy: self.cy + pad as f64,
            width: self.width + 2 * pad,
            height: self.height + 2 * pad,
            ..*self
        }
    }

    /// Unit-depth ray direction `K⁻¹ (u, v, 1)` (z component 1).
    #[cfg(test)]
    #[inline]
    fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        let y = (v - self.cy) / self.fy;
        let x = (u - self.cx - self.skew * y) / self.fx;
        [x, y, 1.0]
    }
}

/// One object placement: mesh index and pose `x_cam = R x + t` (R row-major, t mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instance {
    pub mesh: usize,
    pub r: [f64; 9],
    pub t: [f64; 3],
}

impl Instance {
    /// Builds and checks `N` instances from `mesh_ids (N)`, `r (N·9)` and `t (N·3)`.
    pub fn batch(mesh_ids: &[i64], r: &[f64], t: &[f64], num_meshes: usize) -> Result<Vec<Self>> {
        let n = mesh_ids.len();
        if r.len() != 9 * n {
            return Err(GeomError::shape(
                "R",
                format!("({n}, 3, 3)"),
                &[r.len() / 9, 3, 3],
            ));
        }
        if t.len() != 3 * n {
            return Err(GeomError::shape(
                "t",
                format!("({n}, 3)"),
                &[t.len() / 3, 3],
            ));
        }
        check_finite("R", r)?;
        check_finite("t", t)?;
        (0..n)
            .map(|i| {
                let m = mesh_ids[i];
                if m < 0 || m as usize >= num_meshes {
                    return Err(GeomError::invalid(
                        "mesh_ids",
                        format!(
                            "index {m} at position {i} is out of range for {num_meshes} meshes"
                        ),
                    ));
                }
                let mut rr = [0.0; 9];
                rr.copy_from_slice(&r[9 * i..9 * i + 9]);
                check_rotation(&matrix_from_row_major(&rr), RIGID_ROTATION_TOL, "R", i)?;
                Ok(Instance {
                    mesh: m as usize,
                    r: rr,
                    t: [t[3 * i], t[3 * i + 1], t[3 * i + 2]],
                })
            })
            .collect()
    }
}

/// Shading and clipping options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Direction from the surface towards the light, camera frame (normalised on use).
    pub light_dir: [f64; 3],
    /// Ambient term in `[0, 1]`; the diffuse weight is `1 − ambient`.
    pub ambient: f64,
    /// Skip triangles whose front side faces away from the camera.
    pub cull_backfaces: bool,
    /// Near plane (mm, > 0): geometry with `z < near` is clipped away.
    pub near: f64,
    /// Light colour, a factor per RGB channel (`>= 0`).
    pub light_color: [f64; 3],
    /// Shade the colour image; without, only instance ids and the z-buffer depth
    /// (interpolated `1/z`, not the exact plane depth) are written, rgb stays 0.
    pub shade: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            light_dir: [0.0, 0.0, -1.0],
            ambient: 0.3,
            cull_backfaces: true,
            near: 1.0,
            light_color: [1.0; 3],
            shade: true,
        }
    }
}

/// Per-instance surface response: colour `tint` (factor per RGB channel, `>= 0`),
/// specular weight `specular` (`>= 0`) and Blinn–Phong exponent `shininess` (`>= 1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    pub tint: [f64; 3],
    pub specular: f64,
    pub shininess: f64,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            tint: [1.0; 3],
            specular: 0.0,
            shininess: 32.0,
        }
    }
}

impl Material {
    fn check(&self, index: usize) -> Result<()> {
        check_finite("materials", &self.tint)?;
        let ok = self.tint.iter().all(|&c| c >= 0.0)
            && self.specular >= 0.0
            && self.specular.is_finite()
            && self.shininess >= 1.0
            && self.shininess.is_finite();
        if !ok {
            return Err(GeomError::degenerate(
                "materials",
                index,
                format!(
                    "need tint >= 0, specular >= 0 and shininess >= 1, got {:?}",
                    self
                ),
            ));
        }
        Ok(())
    }
}

impl RenderOptions {
    fn checked(&self) -> Result<RenderOptions> {
        check_finite("light_dir", &self.light_dir)?;
        let n = norm(self.light_dir);
        if !(n > 1e-12) {
            return Err(GeomError::invalid("light_dir", "must be a non-zero vector"));
        }
        if !(0.0..=1.0).contains(&self.ambient) {
            return Err(GeomError::invalid(
                "ambient",
                format!("must be in [0, 1], got {}", self.ambient),
            ));
        }
        check_finite("light_color", &self.light_color)?;
        if self.light_color.iter().any(|&c| c < 0.0) {
            return Err(GeomError::invalid(
                "light_color",
                format!("must be >= 0, got {:?}", self.light_color),
            ));
        }
        if !(self.near > 0.0) || !self.near.is_finite() {
            return Err(GeomError::invalid(
                "near",
                format!("must be a finite value > 0 (mm), got {}", self.near),
            ));
        }
        Ok(RenderOptions {
            light_dir: scale(self.light_dir, 1.0 / n),
            ..*self
        })
    }
}

/// A rendered frame, row-major `H × W` (colour `H × W × 3`).
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    /// Depth `z` (mm) of the nearest surface, 0 for background.
    pub depth: Vec<f32>,
    /// Index of the instance seen at each pixel, −1 for background.
    pub instance: Vec<i32>,
    /// Shaded colour, RGB, 0 for background.
    pub rgb: Vec<u8>,
}

/// Amodal silhouettes of instances rendered one at a time (occluders ignored).
#[derive(Debug, Clone, PartialEq)]
pub struct Silhouettes {
    /// `N × H × W` 0/1 masks clipped to the image.
    pub masks: Vec<u8>,
    /// Per instance `(x_min, y_min, x_max, y_max)` inclusive pixel bounds of the
    /// silhouette on the image enlarged by `pad` (image coordinates, may lie outside
    /// the image); an empty silhouette has `x_max < x_min`.
    pub bbox: Vec<[i64; 4]>,
}

/// A set of resident meshes that instances refer to by index.
#[derive(Debug, Clone)]
pub struct MeshSet {
    meshes: Vec<Mesh>,
}

// ---------------------------------------------------------------------------
// small vector helpers

#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
fn mat_vec(r: &[f64; 9], v: [f64; 3]) -> [f64; 3] {
    [
        r[0] * v[0] + r[1] * v[1] + r[2] * v[2],
        r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
        r[6] * v[0] + r[7] * v[1] + r[8] * v[2],
    ]
}

// ---------------------------------------------------------------------------
// geometry of one instance in the camera frame

struct Posed<'a> {
    mesh: &'a Mesh,
    /// Camera-frame vertices (mm).
    cam: Vec<[f64; 3]>,
    /// Projected vertices `(u, v, 1/z)`, valid where `inside` is set.
    proj: Vec<[f64; 3]>,
    /// Vertex in front of the near plane and inside the guard band.
    inside: Vec<bool>,
}

fn pose_instance<'a>(mesh: &'a Mesh, inst: &Instance, cam: &Camera, near: f64) -> Posed<'a> {
    let n = mesh.vertices.len();
    let mut cam_v = Vec::with_capacity(n);
    let mut proj = Vec::with_capacity(n);
    let mut inside = Vec::with_capacity(n);
    let (umin, umax) = (-GUARD_PX, cam.width as f64 + GUARD_PX);
    let (vmin, vmax) = (-GUARD_PX, cam.height as f64 + GUARD_PX);
    for &v in &mesh.vertices {
        let p = mat_vec(&inst.r, v);
        let p = [p[0] + inst.t[0], p[1] + inst.t[1], p[2] + inst.t[2]];
        cam_v.push(p);
        if p[2] >= near {
            let iz = 1.0 / p[2];
            let u = (cam.fx * p[0] + cam.skew * p[1]) * iz + cam.cx;
            let w = cam.fy * p[1] * iz + cam.cy;
            proj.push([u, w, iz]);
            inside.push(u >= umin && u <= umax && w >= vmin && w <= vmax);
        } else {
            proj.push([0.0, 0.0, 0.0]);
            inside.push(false);
        }
    }
    Posed {
        mesh,
        cam: cam_v,
        proj,
        inside,
    }
}

/// A set-up screen triangle: snapped vertices (1/256 px), `1/z` at the vertices,
/// pixel bounding box clipped to the canvas, and the source (instance, face).
#[derive(Clone, Copy)]
struct Tri {
    x: [i64; 3],
    y: [i64; 3],
    iz: [f32; 3],
    inv_area: f64,
    bbox: [i32; 4],
    inst: u32,
    face: u32,
}

/// What deferred shading reads of a set-up triangle.
#[derive(Clone, Copy)]
struct TriMeta {
    inst: u32,
    face: u32,
    screen_area2: f32,
}

/// Camera-space clip planes `a·p + d >= 0`: near plane and guard band.
fn clip_planes(cam: &Camera, near: f64) -> [[f64; 4]; 5] {
    let (w, h, g) = (cam.width as f64, cam.height as f64, GUARD_PX);
    [
        [0.0, 0.0, 1.0, -near],
        [cam.fx, cam.skew, cam.cx + g, 0.0],
        [-cam.fx, -cam.skew, w + g - cam.cx, 0.0],
        [0.0, cam.fy, cam.cy + g, 0.0],
        [0.0, -cam.fy, h + g - cam.cy, 0.0],
    ]
}

#[inline]
fn plane_dist(pl: &[f64; 4], p: [f64; 3]) -> f64 {
    pl[0] * p[0] + pl[1] * p[1] + pl[2] * p[2] + pl[3]
}

fn project(cam: &Camera, p: [f64; 3]) -> [f64; 3] {
    let iz = 1.0 / p[2];
    [
        (cam.fx * p[0] + cam.skew * p[1]) * iz + cam.cx,
        cam.fy * p[1] * iz + cam.cy,
        iz,
    ]
}

/// Snaps and sets up a screen triangle; `None` if degenerate or off-canvas.
fn setup(cam: &Camera, p: [[f64; 3]; 3], inst: u32, face: u32) -> Option<Tri> {
    let snap = |v: f64| (v * SUBPIXEL).round() as i64;
    let mut x = [snap(p[0][0]), snap(p[1][0]), snap(p[2][0])];
    let mut y = [snap(p[0][1]), snap(p[1][1]), snap(p[2][1])];
    let mut iz = [p[0][2] as f32, p[1][2] as f32, p[2][2] as f32];
    let mut area = (x[1] - x[0]) * (y[2] - y[0]) - (y[1] - y[0]) * (x[2] - x[0]);
    if area == 0 {
        return None;
    }
    if area < 0 {
        x.swap(1, 2);
        y.swap(1, 2);
        iz.swap(1, 2);
        area = -area;
    }
    // Pixel (px, py) is sampled at its centre ((px + 0.5), (py + 0.5)) px.
    let half = 1i64 << (SUBPIXEL_BITS - 1);
    let first = |lo: i64| (lo - half + (1 << SUBPIXEL_BITS) - 1) >> SUBPIXEL_BITS;
    let last = |hi: i64| (hi - half) >> SUBPIXEL_BITS;
    let x0 = first(*x.iter().min()?).max(0);
    let x1 = last(*x.iter().max()?).min(cam.width as i64 - 1);
    let y0 = first(*y.iter().min()?).max(0);
    let y1 = last(*y.iter().max()?).min(cam.height as i64 - 1);
    if x0 > x1 || y0 > y1 {
        return None;
    }
    Some(Tri {
        x,
        y,
        iz,
        inv_area: 1.0 / area as f64,
        bbox: [x0 as i32, y0 as i32, x1 as i32, y1 as i32],
        inst,
        face,
    })
}

/// Sutherland–Hodgman clip of a convex polygon against one plane.
fn clip_polygon(poly: &[[f64; 3]], pl: &[f64; 4], out: &mut Vec<[f64; 3]>) {
    out.clear();
    let n = poly.len();
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        let (da, db) = (plane_dist(pl, a), plane_dist(pl, b));
        if da >= 0.0 {
            out.push(a);
        }
        if (da >= 0.0) != (db >= 0.0) {
            let s = da / (da - db);
            out.push([
                a[0] + s * (b[0] - a[0]),
                a[1] + s * (b[1] - a[1]),
                a[2] + s * (b[2] - a[2]),
            ]);
        }
    }
}

/// Appends the screen triangles of every visible face of `posed` to `tris`.
fn setup_instance(
    posed: &Posed,
    cam: &Camera,
    opts: &RenderOptions,
    inst: u32,
    tris: &mut Vec<Tri>,
) {
    let planes = clip_planes(cam, opts.near);
    let cull = opts.cull_backfaces && !posed.mesh.double_sided;
    let mut poly: Vec<[f64; 3]> = Vec::with_capacity(12);
    let mut tmp: Vec<[f64; 3]> = Vec::with_capacity(12);
    for (fi, f) in posed.mesh.faces.iter().enumerate() {
        let [a, b, c] = [f[0] as usize, f[1] as usize, f[2] as usize];
        let (pa, pb, pc) = (posed.cam[a], posed.cam[b], posed.cam[c]);
        // Front side faces the camera iff ((B−A)×(C−A))·(0 − A) > 0 ⟺ det(A,B,C) < 0.
        if cull && dot(pa, cross(pb, pc)) >= 0.0 {
            continue;
        }
        if posed.inside[a] && posed.inside[b] && posed.inside[c] {
            if let Some(t) = setup(
                cam,
                [posed.proj[a], posed.proj[b], posed.proj[c]],
                inst,
                fi as u32,
            ) {
                tris.push(t);
            }
            continue;
        }
        // Slow path: clip in camera space.
        if planes.iter().any(|pl| {
            plane_dist(pl, pa) < 0.0 && plane_dist(pl, pb) < 0.0 && plane_dist(pl, pc) < 0.0
        }) {
            continue;
        }
        poly.clear();
        poly.extend_from_slice(&[pa, pb, pc]);
        for pl in &planes {
            clip_polygon(&poly, pl, &mut tmp);
            std::mem::swap(&mut poly, &mut tmp);
            if poly.len() < 3 {
                break;
            }
        }
        if poly.len() < 3 {
            continue;
        }
        let p0 = project(cam, poly[0]);
        for k in 1..poly.len() - 1 {
            let (p1, p2) = (project(cam, poly[k]), project(cam, poly[k + 1]));
            if let Some(t) = setup(cam, [p0, p1, p2], inst, fi as u32) {
                tris.push(t);
            }
        }
    }
}

/// Calls `hit(px, py, 1/z)` for every covered pixel of `tri` in rows `[row0, row1]`.
#[inline(always)]
fn raster<F: FnMut(usize, usize, f32)>(tri: &Tri, row0: i32, row1: i32, mut hit: F) {
    let [bx0, by0, bx1, by1] = tri.bbox;
    let (ya, yb) = (by0.max(row0), by1.min(row1));
    if ya > yb {
        return;
    }
    let one = 1i64 << SUBPIXEL_BITS;
    let half = one >> 1;
    let (x, y) = (tri.x, tri.y);
    // Edge k is opposite vertex k: from vertex k+1 to vertex k+2.
    let mut dx = [0i64; 3];
    let mut dy = [0i64; 3];
    let mut bias = [0i64; 3];
    let mut row_w = [0i64; 3];
    let px0 = bx0 as i64 * one + half;
    let py0 = ya as i64 * one + half;
    for k in 0..3 {
        let (i, j) = ((k + 1) % 3, (k + 2) % 3);
        dx[k] = x[j] - x[i];
        dy[k] = y[j] - y[i];
        // Top-left rule for this orientation (positive area in y-down coordinates).
        let top_left = dy[k] < 0 || (dy[k] == 0 && dx[k] > 0);
        bias[k] = if top_left { 0 } else { -1 };
        row_w[k] = dx[k] * (py0 - y[i]) - dy[k] * (px0 - x[i]) + bias[k];
    }
    let iz = [tri.iz[0] as f64, tri.iz[1] as f64, tri.iz[2] as f64];
    // 1/z = (w0·iz0 + w1·iz1 + w2·iz2) / area, w without bias.
    let (sx, sy) = (
        [-dy[0] * one, -dy[1] * one, -dy[2] * one],
        [dx[0] * one, dx[1] * one, dx[2] * one],
    );
    for py in ya..=yb {
        let mut w = row_w;
        for px in bx0..=bx1 {
            if (w[0] | w[1] | w[2]) >= 0 {
                let z = ((w[0] - bias[0]) as f64 * iz[0]
                    + (w[1] - bias[1]) as f64 * iz[1]
                    + (w[2] - bias[2]) as f64 * iz[2])
                    * tri.inv_area;
                hit(px as usize, py as usize, z as f32);
            }
            w[0] += sx[0];
            w[1] += sx[1];
            w[2] += sx[2];
        }
        row_w[0] += sy[0];
        row_w[1] += sy[1];
        row_w[2] += sy[2];
    }
}

impl MeshSet {
    pub fn new(meshes: Vec<Mesh>) -> Result<MeshSet> {
        if meshes.is_empty() {
            return Err(GeomError::Empty {
                name: "meshes".into(),
                got: vec![0],
            });
        }
        Ok(MeshSet { meshes })
    }

    pub fn len(&self) -> usize {
        self.meshes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.meshes.is_empty()
    }

    pub fn mesh(&self, i: usize) -> Option<&Mesh> {
        self.meshes.get(i)
    }

    fn posed<'a>(
        &'a self,
        cam: &Camera,
        instances: &[Instance],
        near: f64,
    ) -> Result<Vec<Posed<'a>>> {
        instances
            .par_iter()
            .enumerate()
            .map(|(i, inst)| {
                let mesh = self.meshes.get(inst.mesh).ok_or_else(|| {
                    GeomError::invalid(
                        "mesh_ids",
                        format!(
                            "index {} at position {i} is out of range for {} meshes",
                            inst.mesh,
                            self.len()
                        ),
                    )
                })?;
                Ok(pose_instance(mesh, inst, cam, near))
            })
            .collect()
    }

    /// Renders all `instances` together: depth, instance ids and shaded colour.
    pub fn render(
        &self,
        cam: &Camera,
        instances: &[Instance],
        opts: &RenderOptions,
    ) -> Result<Frame> {
        self.render_with(cam, instances, opts, &[])
    }

    /// [`MeshSet::render`] with one [`Material`] per instance (`materials` empty:
    /// the default material for all).
    pub fn render_with(
        &self,
        cam: &Camera,
        instances: &[Instance],
        opts: &RenderOptions,
        materials: &[Material],
    ) -> Result<Frame> {
        let opts = opts.checked()?;
        if !materials.is_empty() && materials.len() != instances.len() {
            return Err(GeomError::shape(
                "materials",
                format!("({}, 5) like the instances", instances.len()),
                &[materials.len(), 5],
            ));
        }
        for (i, m) in materials.iter().enumerate() {
            m.check(i)?;
        }
        let default_material = Material::default();
        let posed = self.posed(cam, instances, opts.near)?;
        let per_inst: Vec<Vec<Tri>> = posed
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let mut v = Vec::with_capacity(p.mesh.faces.len() / 2 + 16);
                setup_instance(p, cam, &opts, i as u32, &mut v);
                v
            })
            .collect();
        let tris: Vec<Tri> = per_inst.into_iter().flatten().collect();

        let (w, h) = (cam.width, cam.height);
        let nbands = h.div_ceil(BAND_ROWS);
        let mut bins: Vec<Vec<u32>> = vec![Vec::new(); nbands];
        for (ti, t) in tris.iter().enumerate() {
            let (b0, b1) = (
                t.bbox[1] as usize / BAND_ROWS,
                t.bbox[3] as usize / BAND_ROWS,
            );
            for bin in &mut bins[b0..=b1] {
                bin.push(ti as u32);
            }
        }

        // Rasterise: per band, a 1/z buffer (0 = nothing) and the winning triangle.
        let mut izbuf = vec![0f32; w * h];
        let mut winner = vec![u32::MAX; w * h];
        izbuf
            .par_chunks_mut(BAND_ROWS * w)
            .zip(winner.par_chunks_mut(BAND_ROWS * w))
            .zip(bins.par_iter())
            .enumerate()
            .for_each(|(b, ((izc, winc), bin))| {
                let row0 = (b * BAND_ROWS) as i32;
                let row1 = (row0 as usize + izc.len() / w - 1) as i32;
                for &ti in bin {
                    let tri = &tris[ti as usize];
                    raster(tri, row0, row1, |px, py, iz| {
                        let k = (py - row0 as usize) * w + px;
                        if iz > izc[k] {
                            izc[k] = iz;
                            winc[k] = ti;
                        }
                    });
                }
            });

        // Deferred shading, row-parallel. The pixels' triangles are read from a compact
        // copy of what shading needs (12 bytes, not the 96 of a `Tri`): the random reads of
        // whole `Tri`s were the largest cache-miss cost of a frame.
        let meta: Vec<TriMeta> = tris
            .par_iter()
            .map(|t| TriMeta {
                inst: t.inst,
                face: t.face,
                screen_area2: (1.0 / (t.inv_area * SUBPIXEL * SUBPIXEL)) as f32,
            })
            .collect();
        drop(tris);
        let mut depth = vec![0f32; w * h];
        let mut instance = vec![-1i32; w * h];
        let mut rgb = vec![0u8; w * h * 3];
        if !opts.shade {
            depth
                .par_chunks_mut(w)
                .zip(instance.par_chunks_mut(w))
                .enumerate()
                .for_each(|(py, (drow, irow))| {
                    for px in 0..w {
                        let ti = winner[py * w + px];
                        if ti != u32::MAX {
                            irow[px] = meta[ti as usize].inst as i32;
                            drow[px] = 1.0 / izbuf[py * w + px];
                        }
                    }
                });
            return Ok(Frame {
                width: w,
                height: h,
                depth,
                instance,
                rgb,
            });
        }
        let normals_cam: Vec<Vec<[f64; 3]>> = posed
            .par_iter()
            .zip(instances.par_iter())
            .map(|(p, inst)| {
                p.mesh
                    .normals
                    .iter()
                    .map(|&n| mat_vec(&inst.r, n))
                    .collect()
            })
            .collect();
        depth
            .par_chunks_mut(w)
            .zip(instance.par_chunks_mut(w))
            .zip(rgb.par_chunks_mut(3 * w))
            .enumerate()
            .for_each(|(py, ((drow, irow), crow))| {
                let ray_y = (py as f64 + 0.5 - cam.cy) / cam.fy;
                let ray_x0 = (0.5 - cam.cx - cam.skew * ray_y) / cam.fx;
                let inv_fx = 1.0 / cam.fx;
                let mut cached = u32::MAX;
                let mut st = ShadeTri::default();
                let mut mat = &default_material;
                for px in 0..w {
                    let k = py * w + px;
                    let ti = winner[k];
                    if ti == u32::MAX {
                        continue;
                    }
                    let tri = &meta[ti as usize];
                    irow[px] = tri.inst as i32;
                    if ti != cached {
                        let p = &posed[tri.inst as usize];
                        st = ShadeTri::new(
                            p,
                            &normals_cam[tri.inst as usize],
                            p.mesh.faces[tri.face as usize],
                            tri.screen_area2 as f64,
                        );
                        mat = materials
                            .get(tri.inst as usize)
                            .unwrap_or(&default_material);
                        cached = ti;
                    }
                    let ray = [ray_x0 + px as f64 * inv_fx, ray_y, 1.0];
                    let (c, z) = st.shade(ray, 1.0 / izbuf[k] as f64, &opts, mat);
                    drow[px] = z as f32;
                    crow[3 * px..3 * px + 3].copy_from_slice(&c);
                }
            });
        Ok(Frame {
            width: w,
            height: h,
            depth,
            instance,
            rgb,
        })
    }

    /// Renders each instance alone (amodal: occluders ignored) into a 0/1 mask of
    /// the image, and returns the silhouette's pixel bounds on the image enlarged
    /// by `pad` px per side (so that truncated silhouettes keep their full box).
    /// Work is proportional to each silhouette's area; instances run in parallel.
    pub fn silhouettes(
        &self,
        cam: &Camera,
        instances: &[Instance],
        pad: usize,
        opts: &RenderOptions,
    ) -> Result<Silhouettes> {
        let opts = opts.checked()?;
        if pad > MAX_IMAGE_SIDE {
            return Err(GeomError::invalid(
                "pad",
                format!("must be <= {MAX_IMAGE_SIDE}, got {pad}"),
            ));
        }
        let big = cam.padded(pad);
        if big.width * big.height > MAX_CANVAS_PIXELS {
            return Err(GeomError::invalid(
                "pad",
                format!(
                    "padded canvas {}x{} exceeds {MAX_CANVAS_PIXELS} pixels",
                    big.width, big.height
                ),
            ));
        }
        let (w, h) = (cam.width, cam.height);
        let mut masks = vec![0u8; instances.len() * w * h];
        let posed = self.posed(&big, instances, opts.near)?;
        let bbox: Vec<[i64; 4]> = masks
            .par_chunks_mut(w * h)
            .zip(posed.par_iter())
            .map(|(mask, p)| silhouette_one(p, &big, &opts, pad, w, h, mask))
            .collect();
        Ok(Silhouettes { masks, bbox })
    }
}

fn silhouette_one(
    p: &Posed,
    big: &Camera,
    opts: &RenderOptions,
    pad: usize,
    w: usize,
    h: usize,
    mask: &mut [u8],
) -> [i64; 4] {
    let mut tris = Vec::with_capacity(p.mesh.faces.len() / 2 + 16);
    setup_instance(p, big, opts, 0, &mut tris);
    let empty = [0, 0, -1, -1];
    if tris.is_empty() {
        return empty;
    }
    let mut bb = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
    for t in &tris {
        bb[0] = bb[0].min(t.bbox[0]);
        bb[1] = bb[1].min(t.bbox[1]);
        bb[2] = bb[2].max(t.bbox[2]);
        bb[3] = bb[3].max(t.bbox[3]);
    }
    let lw = (bb[2] - bb[0] + 1) as usize;
    let lh = (bb[3] - bb[1] + 1) as usize;
    let mut local = vec![0u8; lw * lh];
    let mut ext = [i32::MAX, i32::MAX, i32::MIN, i32::MIN];
    for t in &tris {
        raster(t, bb[1], bb[3], |px, py, _| {
            local[(py - bb[1] as usize) * lw + px - bb[0] as usize] = 1;
        });
    }
    let pad_i = pad as i64;
    for ly in 0..lh {
        let row = &local[ly * lw..(ly + 1) * lw];
        let (Some(a), Some(b)) = (
            row.iter().position(|&v| v != 0),
            row.iter().rposition(|&v| v != 0),
        ) else {
            continue;
        };
        let gy = ly as i32 + bb[1];
        ext[0] = ext[0].min(bb[0] + a as i32);
        ext[2] = ext[2].max(bb[0] + b as i32);
        ext[1] = ext[1].min(gy);
        ext[3] = ext[3].max(gy);
        // Copy the part inside the image.
        let iy = gy as i64 - pad_i;
        if iy < 0 || iy >= h as i64 {
            continue;
        }
        for (lx, &v) in row.iter().enumerate().take(b + 1).skip(a) {
            let ix = (bb[0] as i64 + lx as i64) - pad_i;
            if v != 0 && ix >= 0 && (ix as usize) < w {
                mask[iy as usize * w + ix as usize] = 1;
            }
        }
    }
    if ext[0] > ext[2] {
        return empty;
    }
    [
        ext[0] as i64 - pad_i,
        ext[1] as i64 - pad_i,
        ext[2] as i64 - pad_i,
        ext[3] as i64 - pad_i,
    ]
}

/// Per-triangle shading data (camera frame), cached across the pixels of a triangle.
#[derive(Default, Clone, Copy)]
struct ShadeTri<'a> {
    a: [f64; 3],
    e0: [f64; 3],
    e1: [f64; 3],
    d00: f64,
    d01: f64,
    d11: f64,
    inv_den: f64,
    geo: [f64; 3],
    geo_a: f64,
    unit_geo: [f64; 3],
    /// −1 for a drawn back face (lit from its inner side), else 1.
    side: f64,
    n: [[f64; 3]; 3],
    c: [[f64; 3]; 3],
    uv: [[f64; 2]; 3],
    texture: Option<&'a Texture>,
    level: usize,
}

impl<'a> ShadeTri<'a> {
    /// `screen_area2`: doubled screen area (px²) of the drawn triangle (mip selection).
    fn new(p: &Posed<'a>, normals: &[[f64; 3]], f: [u32; 3], screen_area2: f64) -> ShadeTri<'a> {
        let [ia, ib, ic] = [f[0] as usize, f[1] as usize, f[2] as usize];
        let a = p.cam[ia];
        let (e0, e1) = (sub(p.cam[ib], a), sub(p.cam[ic], a));
        let geo = cross(e0, e1);
        let (d00, d01, d11) = (dot(e0, e0), dot(e0, e1), dot(e1, e1));
        let den = d00 * d11 - d01 * d01;
        let g = norm(geo);
        let col = |i: usize| {
            let c = p.mesh.colors[i];
            [c[0] as f64, c[1] as f64, c[2] as f64]
        };
        let geo_a = dot(geo, a);
        let (uv, level) = match &p.mesh.texture {
            Some(tex) => {
                let uv = [p.mesh.uvs[ia], p.mesh.uvs[ib], p.mesh.uvs[ic]];
                let (du1, du2) = (
                    [uv[1][0] - uv[0][0], uv[1][1] - uv[0][1]],
                    [uv[2][0] - uv[0][0], uv[2][1] - uv[0][1]],
                );
                let uv_area2 = (du1[0] * du2[1] - du1[1] * du2[0]).abs();
                (uv, tex.level_for(uv_area2, screen_area2))
            }
            None => ([[0.0; 2]; 3], 0),
        };
        ShadeTri {
            a,
            e0,
            e1,
            d00,
            d01,
            d11,
            inv_den: if den > 1e-300 { 1.0 / den } else { 0.0 },
            geo,
            geo_a,
            unit_geo: if g > 0.0 {
                scale(geo, 1.0 / g)
            } else {
                [0.0, 0.0, -1.0]
            },
            side: if geo_a > 0.0 { -1.0 } else { 1.0 },
            n: [normals[ia], normals[ib], normals[ic]],
            c: [col(ia), col(ib), col(ic)],
            uv,
            texture: p.mesh.texture.as_ref(),
            level,
        }
    }

    /// Colour and depth of the pixel whose unit-z `ray` hits this triangle. The depth is
    /// the exact ray–plane intersection; the z-buffer value `zbuf` (interpolated from
    /// snapped vertices) only decides visibility and is the fallback for edge-on faces.
    #[inline]
    fn shade(
        &self,
        ray: [f64; 3],
        zbuf: f64,
        opts: &RenderOptions,
        mat: &Material,
    ) -> ([u8; 3], f64) {
        let z_plane = self.geo_a / dot(self.geo, ray);
        let z = if z_plane.is_finite() && z_plane > 0.0 && (z_plane - zbuf).abs() <= 0.01 * zbuf {
            z_plane
        } else {
            zbuf
        };
        let e2 = sub(scale(ray, z), self.a);
        let (d20, d21) = (dot(e2, self.e0), dot(e2, self.e1));
        let (mut l1, mut l2) = if self.inv_den > 0.0 {
            (
                (self.d11 * d20 - self.d01 * d21) * self.inv_den,
                (self.d00 * d21 - self.d01 * d20) * self.inv_den,
            )
        } else {
            (1.0 / 3.0, 1.0 / 3.0)
        };
        l1 = l1.clamp(0.0, 1.0);
        l2 = l2.clamp(0.0, 1.0);
        let s = l1 + l2;
        if s > 1.0 {
            l1 /= s;
            l2 /= s;
        }
        let l0 = 1.0 - l1 - l2;
        let mut n = [0.0; 3];
        for (k, nk) in n.iter_mut().enumerate() {
            *nk = l0 * self.n[0][k] + l1 * self.n[1][k] + l2 * self.n[2][k];
        }
        let nn = norm(n);
        let n = if nn > 1e-12 {
            scale(n, self.side / nn)
        } else {
            scale(self.unit_geo, self.side)
        };
        let lambert = dot(n, opts.light_dir).max(0.0);
        let k = (opts.ambient + (1.0 - opts.ambient) * lambert) * 255.0;
        let spec = if mat.specular > 0.0 && lambert > 0.0 {
            // Blinn–Phong: half vector of the light and the view direction (−ray).
            let view = scale(ray, -1.0 / norm(ray));
            let hv = [
                opts.light_dir[0] + view[0],
                opts.light_dir[1] + view[1],
                opts.light_dir[2] + view[2],
            ];
            let hn = norm(hv);
            if hn > 1e-12 {
                mat.specular * (dot(n, hv) / hn).max(0.0).powf(mat.shininess) * 255.0
            } else {
                0.0
            }
        } else {
            0.0
        };
        let col = match self.texture {
            Some(tex) => {
                let u = l0 * self.uv[0][0] + l1 * self.uv[1][0] + l2 * self.uv[2][0];
                let v = l0 * self.uv[0][1] + l1 * self.uv[1][1] + l2 * self.uv[2][1];
                tex.sample(self.level, u, v)
            }
            None => {
                let mut c = [0.0; 3];
                for (ch, cc) in c.iter_mut().enumerate() {
                    *cc = l0 * self.c[0][ch] + l1 * self.c[1][ch] + l2 * self.c[2][ch];
                }
                c
            }
        };
        let mut out = [0u8; 3];
        for (ch, o) in out.iter_mut().enumerate() {
            let lc = opts.light_color[ch];
            *o = ((col[ch] * mat.tint[ch] * k + spec) * lc + 0.5).clamp(0.0, 255.0) as u8;
        }
        (out, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(z: f64, half: f64) -> Mesh {
        // Square in the plane z (model frame), wound so that its front faces −z.
        let v = [
            -half, -half, z, half, -half, z, half, half, z, -half, half, z,
        ];
        let f = [0i64, 2, 1, 0, 3, 2];
        let c = [1.0; 12];
        let n = [
            0.0, 0.0, -1.0, 0.0, 0.0, -1.0, 0.0, 0.0, -1.0, 0.0, 0.0, -1.0,
        ];
        Mesh::new(&v, &f, &c, &n, "quad").expect("valid quad")
    }

    fn cam() -> Camera {
        Camera::from_k(&[500.0, 0.0, 32.0, 0.0, 500.0, 24.0, 0.0, 0.0, 1.0], 64, 48).expect("K")
    }

    const EYE: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

    #[test]
    fn fronto_parallel_plane_has_constant_depth_and_covers_image() {
        let set = MeshSet::new(vec![quad(0.0, 1000.0)]).expect("set");
        let inst = Instance {
            mesh: 0,
            r: EYE,
            t: [0.0, 0.0, 800.0],
        };
        let f = set
            .render(&cam(), &[inst], &RenderOptions::default())
            .expect("render");
        assert!(f.depth.iter().all(|&d| (d - 800.0).abs() < 1e-3));
        assert!(f.instance.iter().all(|&i| i == 0));
        // Light from the camera on a camera-facing plane: full brightness.
        assert!(f.rgb.iter().all(|&c| c == 255));
    }

    #[test]
    fn backface_is_culled_unless_asked() {
        let set = MeshSet::new(vec![quad(0.0, 1000.0)]).expect("set");
        let flip = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];
        let inst = Instance {
            mesh: 0,
            r: flip,
            t: [0.0, 0.0, 800.0],
        };
        let f = set
            .render(&cam(), &[inst], &RenderOptions::default())
            .expect("render");
        assert!(f.instance.iter().all(|&i| i == -1));
        let opts = RenderOptions {
            cull_backfaces: false,
            ..Default::default()
        };
        let f = set.render(&cam(), &[inst], &opts).expect("render");
        assert!(f.instance.iter().all(|&i| i == 0));
    }

    #[test]
    fn plane_crossing_near_plane_is_clipped_not_dropped() {
        // A floor-like plane tilted by 60° about x through the image centre ray.
        let set = MeshSet::new(vec![quad(0.0, 5000.0)]).expect("set");
        let (s, c) = (60f64.to_radians().sin(), 60f64.to_radians().cos());
        let r = [1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c];
        let inst = Instance {
            mesh: 0,
            r,
            t: [0.0, 0.0, 1000.0],
        };
        let opts = RenderOptions {
            cull_backfaces: false,
            ..Default::default()
        };
        let camera = cam();
        let f = set.render(&camera, &[inst], &opts).expect("render");
        // Analytic depth: plane n·x = n·t with n = R e_z.
        let n = [0.0, -s, c];
        let d0 = dot(n, [0.0, 0.0, 1000.0]);
        let mut hits = 0;
        for py in 0..camera.height {
            for px in 0..camera.width {
                let ray = camera.ray(px as f64 + 0.5, py as f64 + 0.5);
                let z = d0 / dot(n, ray);
                let got = f.depth[py * camera.width + px] as f64;
                if got > 0.0 {
                    hits += 1;
                    assert!((got - z).abs() < 1e-3 * z, "{got} vs {z}");
                }
            }
        }
        assert_eq!(hits, camera.width * camera.height);
    }

    #[test]
    fn nearer_instance_wins_and_silhouette_is_amodal() {
        let set = MeshSet::new(vec![quad(0.0, 50.0)]).expect("set");
        let far = Instance {
            mesh: 0,
            r: EYE,
            t: [0.0, 0.0, 1000.0],
        };
        let near = Instance {
            mesh: 0,
            r: EYE,
            t: [0.0, 0.0, 900.0],
        };
        let camera = cam();
        let opts = RenderOptions::default();
        let f = set.render(&camera, &[far, near], &opts).expect("render");
        let center = 24 * 64 + 32;
        assert_eq!(f.instance[center], 1);
        assert!(!f.instance.contains(&0));
        let s = set
            .silhouettes(&camera, &[far, near], 4, &opts)
            .expect("sil");
        assert_eq!(s.masks[center], 1);
        assert_eq!(s.masks[64 * 48 + center], 1);
        // Far square: half side 25 px at f=500, z=1000 → pixels 7..=56 horizontally.
        assert_eq!(s.bbox[0], [7, -1, 56, 48]);
    }

    #[test]
    fn shared_edges_cover_every_pixel_exactly_once() {
        // A fan of triangles around an off-grid centre covering the image: every pixel is
        // hit exactly once (no cracks, no double hits on the shared edges).
        let camera = cam();
        let c = [31.37, 22.81, 0.001];
        let ring: Vec<[f64; 3]> = (0..7)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 7.0 + 0.3;
                [c[0] + 200.0 * a.cos(), c[1] + 170.0 * a.sin(), 0.001]
            })
            .collect();
        let mut count = vec![0u32; camera.width * camera.height];
        for k in 0..7 {
            let t = setup(&camera, [c, ring[k], ring[(k + 1) % 7]], 0, k as u32).expect("tri");
            raster(&t, 0, camera.height as i32 - 1, |px, py, _| {
                count[py * camera.width + px] += 1;
            });
        }
        assert!(
            count.iter().all(|&n| n == 1),
            "max {:?}",
            count.iter().max()
        );
    }

    #[test]
    fn texture_sampling_is_bilinear_between_texel_centres_and_mips_average() {
        // 2 x 2 texture: red channel 0, 100 (top row), 200, 40 (bottom row).
        let data = [0, 0, 0, 100, 0, 0, 200, 0, 0, 40, 0, 0];
        let tex = Texture::new(&data, 2, 2, "t").expect("texture");
        let red = |u: f64, v: f64| tex.sample(0, u, v)[0] * 255.0;
        // texel centres: u = 0.25, 0.75; v = 0.75 (top row), 0.25 (bottom row)
        assert!((red(0.25, 0.75) - 0.0).abs() < 1e-3);
        assert!((red(0.75, 0.25) - 40.0).abs() < 1e-3);
        assert!((red(0.5, 0.75) - 50.0).abs() < 1e-3);
        assert!((red(0.5, 0.5) - 85.0).abs() < 1e-3); // mean of the four
        assert!((red(0.0, 0.75) - 0.0).abs() < 1e-3); // clamped at the edge
        assert!((red(1.25, 0.75) - red(0.25, 0.75)).abs() < 1e-3); // repeats outside [0, 1]
        assert_eq!(tex.levels.len(), 2);
        assert_eq!(tex.levels[1].data[0][0], 85); // (0 + 100 + 200 + 40 + 2) / 4
                                                  // 4 texels on a 1-px triangle: one level up; magnified: level 0
        assert_eq!(tex.level_for(1.0, 1.0), 1);
        assert_eq!(tex.level_for(0.1, 1.0), 0);
    }

    #[test]
    fn default_material_and_white_light_shade_as_plain_lambert() {
        let set = MeshSet::new(vec![quad(0.0, 1000.0)]).expect("set");
        let inst = Instance {
            mesh: 0,
            r: EYE,
            t: [0.0, 0.0, 800.0],
        };
        let opts = RenderOptions {
            light_dir: [0.3, 0.2, -1.0],
            ..Default::default()
        };
        let a = set.render(&cam(), &[inst], &opts).expect("render");
        let b = set
            .render_with(&cam(), &[inst], &opts, &[Material::default()])
            .expect("render");
        assert_eq!(a, b);
        let c = set
            .render(
                &cam(),
                &[inst],
                &RenderOptions {
                    shade: false,
                    ..opts
                },
            )
            .expect("render");
        assert_eq!(c.instance, a.instance);
        assert!(c.rgb.iter().all(|&x| x == 0));
        assert!(c
            .depth
            .iter()
            .zip(&a.depth)
            .all(|(x, y)| (x - y).abs() < 1e-3));
    }

    #[test]
    fn double_sided_meshes_are_not_culled() {
        let flip = [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0];
        let inst = Instance {
            mesh: 0,
            r: flip,
            t: [0.0, 0.0, 800.0],
        };
        let set = MeshSet::new(vec![quad(0.0, 1000.0).with_double_sided(true)]).expect("set");
        let f = set
            .render(&cam(), &[inst], &RenderOptions::default())
            .expect("render");
        assert!(f.instance.iter().all(|&i| i == 0));
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(Mesh::new(&[0.0; 9], &[0, 1, 3], &[0.5; 9], &[0.0; 9], "m").is_err());
        assert!(Mesh::new(&[0.0; 9], &[0, 1, 2], &[1.5; 9], &[0.0; 9], "m").is_err());
        assert!(Camera::from_k(&[0.0; 9], 10, 10).is_err());
        let k = [500.0, 0.0, 32.0, 0.0, 500.0, 24.0, 0.0, 0.0, 1.0];
        assert!(Camera::from_k(&k, 20000, 20000).is_err());
        assert!(Instance::batch(&[0], &[2.0; 9], &[0.0; 3], 1).is_err());
        assert!(Instance::batch(&[3], &EYE, &[0.0; 3], 1).is_err());
        let opts = RenderOptions {
            ambient: 2.0,
            ..Default::default()
        };
        let set = MeshSet::new(vec![quad(0.0, 1.0)]).expect("set");
        assert!(set.render(&cam(), &[], &opts).is_err());
    }
}
