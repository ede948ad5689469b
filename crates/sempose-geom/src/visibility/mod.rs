//! Minimum-barrier visibility maps of ground-truth boxes (paper Sec. 3.4, the FastMBD procedure
//! as RADet parameterises it; "Visibility and labels" in docs/design.md). High values mean "visible object".
//!
//! For one box of an RGB image (row-major `(H, W, 3)` `u8`):
//! 1. The box is rounded outwards to whole pixels and clipped to the image: columns
//!    `floor(x1) .. ceil(x2)` (exclusive end), rows likewise; `w`, `h` are its pixel width
//!    and height. If `(w + 1)(h + 1) <= small_box_area` (32²) the map is all ones.
//! 2. The box is cropped with a margin of `ceil(margin·w)` / `ceil(margin·h)` pixels on each
//!    side (margin 0.05); margin pixels outside the image take one random colour drawn from
//!    `fill_seed` and the box (so a box gets the same colour whatever its index or batch).
//! 3. The crop is resized bilinearly (OpenCV `INTER_LINEAR` pixel-centre convention
//!    `x_src = (x_dst + 0.5)·src/dst − 0.5`, clamped, and OpenCV's 8-bit fixed-point arithmetic:
//!    bit-exact with `cv2.resize(..., INTER_LINEAR)` on `uint8`) so that its short edge is `short_edge` (150) px, the long edge
//!    `round(long·short_edge/short)`; then blurred with a `blur_ksize`² (9×9) Gaussian, σ from
//!    the kernel size as OpenCV does for σ = 0 (1.7 for 9; OpenCV's 8-bit path quantises the
//!    kernel to 1/256, which for 9 taps is its table `[4, 13, 30, 51, 60, 51, 30, 13, 4]/256`),
//!    border `BORDER_REFLECT_101`.
//! 4. Seeds every `seed_step` (3) px on the border of the resized crop (`h`, `w` now its size):
//!    top and bottom rows at `x = 0, 3, 6, … < w` and `x = w − 1`; left and right columns at
//!    `y = 1, 4, 7, … < h − 1`.
//! 5. FastMBD, `passes` (4) passes alternating raster (neighbours up, then left) and inverse
//!    raster (down, then right). Per pixel: distance `D` (255, seeds 0), its seed, per-channel
//!    running max `H` / min `L` along the path (initially the pixel). For pixel `p`, neighbour
//!    `n` (already reached): `cost = (max_c[max(H_n, I_p) − min(L_n, I_p)] / 255)² +
//!    f·‖p − seed(n)‖²`, `f = α²/k`, `α = 0.1`, `k = k_base` (400) if `h·w < k_area` (300²)
//!    else `k_base·⌊w·h / k_area⌋`. If `cost < D_p` the pixel takes it, the seed, `H` and `L`.
//! 6. The distance map is resized back (bilinear, float) to the padded crop, the margin is cut.
//!
//! The result of one box is a [`BoxMap`]: the values on the box's pixel rectangle; the
//! full-image map is this crop pasted into zeros. Boxes run in parallel (rayon), and so do all
//! boxes of all images in [`visibility_maps_batch`].

#[cfg(feature = "testing")]
pub mod baseline;
mod blur;
mod mbd;
mod resize;
mod simd;
#[cfg(test)]
mod tests;

pub use blur::{gaussian_blur_u8, gaussian_kernel, gaussian_kernel_u8};
pub use mbd::{border_seeds, fast_mbd};
pub use resize::{resize_bilinear_f32, resize_bilinear_f32_window, resize_bilinear_u8};

use crate::error::{GeomError, Result};
use rayon::prelude::*;
use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

/// `(w + 1)(h + 1)` at or below which a box's map is all ones (32²).
pub const DEFAULT_SMALL_BOX_AREA: usize = 32 * 32;
/// Margin on each side, as a fraction of the box width / height (rounded up to pixels).
pub const DEFAULT_MARGIN: f64 = 0.05;
/// Short edge (px) of the resized crop.
pub const DEFAULT_SHORT_EDGE: usize = 150;
/// Gaussian blur kernel size (odd).
pub const DEFAULT_BLUR_KSIZE: usize = 9;
/// Gaussian σ; `<= 0` means "from the kernel size" as OpenCV: `0.3·((k − 1)·0.5 − 1) + 0.8`.
pub const DEFAULT_BLUR_SIGMA: f64 = 0.0;
/// Spacing (px) of the seeds on the crop border.
pub const DEFAULT_SEED_STEP: usize = 3;
/// Number of FastMBD passes (raster, inverse raster, …).
pub const DEFAULT_PASSES: usize = 4;
/// Balance `α` of the colour barrier and the squared seed distance (`f = α²/k`).
pub const DEFAULT_ALPHA: f64 = 0.1;
/// Base of the size factor `k`.
pub const DEFAULT_K_BASE: f64 = 400.0;
/// Area (px²) of the size factor: `k = k_base` below it, `k_base·⌊h·w / k_area⌋` from it on.
pub const DEFAULT_K_AREA: usize = 300 * 300;
/// Seed of the random fill colour of margin pixels outside the image.
pub const DEFAULT_FILL_SEED: u64 = 0;
/// Initial distance of unreached pixels.
pub const INITIAL_DISTANCE: f64 = 255.0;

/// Every constant of the procedure (module docs); `Default` gives the values listed there.
#[derive(Debug, Clone, PartialEq)]
pub struct MbdParams {
    pub small_box_area: usize,
    pub margin: f64,
    pub short_edge: usize,
    pub blur_ksize: usize,
    pub blur_sigma: f64,
    pub seed_step: usize,
    pub passes: usize,
    pub alpha: f64,
    pub k_base: f64,
    pub k_area: usize,
    pub fill_seed: u64,
}

impl Default for MbdParams {
    fn default() -> Self {
        MbdParams {
            small_box_area: DEFAULT_SMALL_BOX_AREA,
            margin: DEFAULT_MARGIN,
            short_edge: DEFAULT_SHORT_EDGE,
            blur_ksize: DEFAULT_BLUR_KSIZE,
            blur_sigma: DEFAULT_BLUR_SIGMA,
            seed_step: DEFAULT_SEED_STEP,
            passes: DEFAULT_PASSES,
            alpha: DEFAULT_ALPHA,
            k_base: DEFAULT_K_BASE,
            k_area: DEFAULT_K_AREA,
            fill_seed: DEFAULT_FILL_SEED,
        }
    }
}

impl MbdParams {
    /// Rejects values the procedure cannot run with (each message names the parameter).
    pub fn validate(&self) -> Result<()> {
        if !(self.margin >= 0.0 && self.margin.is_finite()) {
            return Err(GeomError::invalid(
                "margin",
                format!("must be finite and >= 0, got {}", self.margin),
            ));
        }
        if self.short_edge < 2 {
            return Err(GeomError::invalid(
                "short_edge",
                format!("must be >= 2, got {}", self.short_edge),
            ));
        }
        if self.blur_ksize == 0 || self.blur_ksize % 2 == 0 {
            return Err(GeomError::invalid(
                "blur_ksize",
                format!("must be odd and positive, got {}", self.blur_ksize),
            ));
        }
        if !self.blur_sigma.is_finite() {
            return Err(GeomError::invalid("blur_sigma", "must be finite"));
        }
        if self.seed_step == 0 {
            return Err(GeomError::invalid("seed_step", "must be >= 1, got 0"));
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return Err(GeomError::invalid(
                "alpha",
                format!("must be finite and >= 0, got {}", self.alpha),
            ));
        }
        if !(self.k_base.is_finite() && self.k_base > 0.0) {
            return Err(GeomError::invalid(
                "k_base",
                format!("must be finite and > 0, got {}", self.k_base),
            ));
        }
        if self.k_area == 0 {
            return Err(GeomError::invalid("k_area", "must be >= 1, got 0"));
        }
        Ok(())
    }

    /// `f = α²/k` for a resized crop of `h × w` px (step 5).
    pub fn distance_factor(&self, h: usize, w: usize) -> f64 {
        let area = h * w;
        let k = if area < self.k_area {
            self.k_base
        } else {
            self.k_base * (area / self.k_area) as f64
        };
        self.alpha * self.alpha / k
    }
}

/// A borrowed RGB image, row-major `(height, width, 3)`.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub data: &'a [u8],
    pub height: usize,
    pub width: usize,
}

impl<'a> ImageView<'a> {
    pub fn new(data: &'a [u8], height: usize, width: usize, name: &str) -> Result<Self> {
        if height == 0 || width == 0 || data.len() != height * width * 3 {
            return Err(GeomError::shape(
                name,
                "(H, W, 3) with H, W >= 1",
                &[height, width, data.len() / (height * width).max(1)],
            ));
        }
        Ok(ImageView {
            data,
            height,
            width,
        })
    }
}

/// Values of one map on a pixel rectangle `x0 .. x0 + width`, `y0 .. y0 + height` of the
/// image (row-major); the map is zero outside it.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxMap {
    pub x0: usize,
    pub y0: usize,
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl BoxMap {
    /// Checks that `data` has `width·height` finite values.
    pub fn validate(&self, name: &str) -> Result<()> {
        if self.data.len() != self.width * self.height {
            return Err(GeomError::shape(
                name,
                format!("({}, {})", self.height, self.width),
                &[self.data.len()],
            ));
        }
        if let Some(i) = self.data.iter().position(|v| !v.is_finite()) {
            return Err(GeomError::NonFinite {
                name: name.to_string(),
                index: i,
            });
        }
        Ok(())
    }

    /// The map pasted into a zero `(height, width)` image.
    pub fn to_full(&self, height: usize, width: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; height * width];
        for y in 0..self.height {
            let yy = self.y0 + y;
            if yy >= height {
                break;
            }
            for x in 0..self.width {
                let xx = self.x0 + x;
                if xx >= width {
                    break;
                }
                out[yy * width + xx] = self.data[y * self.width + x];
            }
        }
        out
    }
}

/// Pixel rectangle `[x0, x1) × [y0, y1)` of a box after rounding outwards and clipping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelBox {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl PixelBox {
    pub fn width(&self) -> usize {
        self.x1 - self.x0
    }
    pub fn height(&self) -> usize {
        self.y1 - self.y0
    }
}

/// Checks a box `(x1, y1, x2, y2)` (px) and returns its pixel rectangle in a `height × width`
/// image: columns `floor(x1) .. ceil(x2)` clipped to `0 .. width` (rows likewise).
/// NaN/Inf, `x2 < x1` / `y2 < y1`, and boxes with no pixel inside the image are errors naming
/// `boxes[index]`.
pub fn pixel_box(b: [f64; 4], height: usize, width: usize, index: usize) -> Result<PixelBox> {
    let name = format!("boxes[{index}]");
    if let Some(i) = b.iter().position(|v| !v.is_finite()) {
        return Err(GeomError::NonFinite {
            name,
            index: index * 4 + i,
        });
    }
    if b[2] < b[0] || b[3] < b[1] {
        return Err(GeomError::invalid(
            &name,
            format!("expected x1 <= x2 and y1 <= y2 (x1, y1, x2, y2 px), got {b:?}"),
        ));
    }
    let clip = |v: f64, hi: usize| v.clamp(0.0, hi as f64) as usize;
    let pb = PixelBox {
        x0: clip(b[0].floor(), width),
        y0: clip(b[1].floor(), height),
        x1: clip(b[2].ceil(), width),
        y1: clip(b[3].ceil(), height),
    };
    if pb.x1 <= pb.x0 || pb.y1 <= pb.y0 {
        return Err(GeomError::invalid(
            &name,
            format!(
                "box {b:?} has no pixel inside the {width}x{height} image (zero size or outside)"
            ),
        ));
    }
    Ok(pb)
}

// ---------------------------------------------------------------------------------------
// Thread pools
// ---------------------------------------------------------------------------------------

fn pools() -> &'static Mutex<HashMap<usize, Arc<rayon::ThreadPool>>> {
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    POOLS.get_or_init(|| Mutex::new(HashMap::new()))
}

/// Runs `f` on a rayon pool of `threads` threads (cached per count); `0` = the global pool.
pub fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> Result<T> {
    if threads == 0 {
        return Ok(f());
    }
    let pool = {
        let mut map = pools()
            .lock()
            .map_err(|_| GeomError::invalid("num_threads", "thread-pool cache is poisoned"))?;
        match map.get(&threads) {
            Some(p) => p.clone(),
            None => {
                let p = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| GeomError::invalid("num_threads", e.to_string()))?;
                let p = Arc::new(p);
                map.insert(threads, p.clone());
                p
            }
        }
    };
    Ok(pool.install(f))
}

// ---------------------------------------------------------------------------------------
// The whole procedure
// ---------------------------------------------------------------------------------------

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random fill colour of a box's out-of-image margin: a function of `seed` and the
/// box's pixel rectangle only.
pub fn fill_colour(seed: u64, pb: &PixelBox) -> [u8; 3] {
    let mut z = splitmix64(seed);
    for v in [pb.x0, pb.y0, pb.x1, pb.y1] {
        z = splitmix64(z ^ v as u64);
    }
    [
        (z & 0xFF) as u8,
        ((z >> 8) & 0xFF) as u8,
        ((z >> 16) & 0xFF) as u8,
    ]
}

/// Size `(rh, rw)` of the resized crop: short edge `short_edge`, long edge
/// `round(long·short_edge/short)` (at least 1).
pub fn resized_size(ch: usize, cw: usize, short_edge: usize) -> (usize, usize) {
    let scale_long = |long: usize, short: usize| -> usize {
        ((long as f64 * short_edge as f64 / short as f64).round() as usize).max(1)
    };
    if ch <= cw {
        (short_edge, scale_long(cw, ch))
    } else {
        (scale_long(ch, cw), short_edge)
    }
}

/// The box `pb` with `mx` / `my` margin pixels on each side (step 2), row-major `(ch, cw, 3)`;
/// pixels outside the image take `fill`. (The fast path crops into reused memory.)
#[cfg(any(test, feature = "testing"))]
fn margin_crop(img: &ImageView<'_>, pb: &PixelBox, mx: usize, my: usize, fill: [u8; 3]) -> Vec<u8> {
    let mut crop = Vec::new();
    margin_crop_into(img, pb, mx, my, fill, &mut crop);
    crop
}

/// [`margin_crop`] into `out` (its memory reused; every byte is written).
fn margin_crop_into(
    img: &ImageView<'_>,
    pb: &PixelBox,
    mx: usize,
    my: usize,
    fill: [u8; 3],
    out: &mut Vec<u8>,
) {
    let (w, h) = (pb.width(), pb.height());
    let (cw, ch) = (w + 2 * mx, h + 2 * my);
    let crop = scratch(out, cw * ch * 3);
    let ox = pb.x0 as i64 - mx as i64;
    let oy = pb.y0 as i64 - my as i64;
    // Columns of the crop inside the image: `cx_lo .. cx_hi`.
    let cx_lo = (-ox).clamp(0, cw as i64) as usize;
    let cx_hi = (img.width as i64 - ox).clamp(cx_lo as i64, cw as i64) as usize;
    for cy in 0..ch {
        let iy = oy + cy as i64;
        let row = &mut crop[cy * cw * 3..(cy + 1) * cw * 3];
        if iy >= 0 && (iy as usize) < img.height {
            // Inside rows: the fill on both sides, the image row segment copied.
            let (left, rest) = row.split_at_mut(cx_lo * 3);
            let (mid, right) = rest.split_at_mut((cx_hi - cx_lo) * 3);
            for px in left.chunks_exact_mut(3).chain(right.chunks_exact_mut(3)) {
                px.copy_from_slice(&fill);
            }
            let o = (iy as usize * img.width) as i64 + ox;
            let (a, b) = (
                (o + cx_lo as i64) as usize * 3,
                (o + cx_hi as i64) as usize * 3,
            );
            mid.copy_from_slice(&img.data[a..b]);
            continue;
        }
        for cx in 0..cw {
            let ix = ox + cx as i64;
            let v = if iy >= 0 && ix >= 0 && (iy as usize) < img.height && (ix as usize) < img.width
            {
                let o = (iy as usize * img.width + ix as usize) * 3;
                [img.data[o], img.data[o + 1], img.data[o + 2]]
            } else {
                fill
            };
            row[cx * 3..cx * 3 + 3].copy_from_slice(&v);
        }
    }
}

/// Where the box `pb` with `mx` / `my` margin pixels on each side lies wholly inside the
/// image: the byte offset of its first pixel in `img.data` and the image's row stride (bytes).
fn interior_window(
    img: &ImageView<'_>,
    pb: &PixelBox,
    mx: usize,
    my: usize,
) -> Option<(usize, usize)> {
    let inside = pb.x0 >= mx && pb.y0 >= my && pb.x1 + mx <= img.width && pb.y1 + my <= img.height;
    inside.then(|| (((pb.y0 - my) * img.width + pb.x0 - mx) * 3, img.width * 3))
}

/// Working memory of [`box_map`], kept per thread: no allocation per box (and no zeroing of
/// memory that is overwritten).
#[derive(Default)]
struct BoxScratch {
    rows: Vec<i16>,
    resized: Vec<u8>,
    blur_tmp: Vec<f32>,
    blurred: Vec<u8>,
    mbd: mbd::MbdState,
    hrows: Vec<f32>,
    crop: Vec<u8>,
}

impl BoxScratch {
    /// Frees the memory of a large box (a thread should not hold on to it).
    fn shrink(&mut self) {
        if self.blur_tmp.capacity() > 1 << 22 {
            *self = BoxScratch::default();
        }
        self.mbd.shrink();
    }
}

thread_local! {
    static SCRATCH: RefCell<BoxScratch> = RefCell::new(BoxScratch::default());
}

/// Visibility map of one box (already validated as `pb`).
fn box_map(img: &ImageView<'_>, pb: PixelBox, params: &MbdParams) -> BoxMap {
    let (w, h) = (pb.width(), pb.height());
    if (w + 1) * (h + 1) <= params.small_box_area {
        return BoxMap {
            x0: pb.x0,
            y0: pb.y0,
            width: w,
            height: h,
            data: vec![1.0; w * h],
        };
    }
    // Step 2: margin crop with the random fill outside the image.
    let mx = (params.margin * w as f64).ceil() as usize;
    let my = (params.margin * h as f64).ceil() as usize;
    let (cw, ch) = (w + 2 * mx, h + 2 * my);
    let fill = fill_colour(params.fill_seed, &pb);
    let (rh, rw) = resized_size(ch, cw, params.short_edge);
    let seeds = border_seeds(rh, rw, params.seed_step);
    let factor = params.distance_factor(rh, rw);
    let window = interior_window(img, &pb, mx, my);
    let run = |sc: &mut BoxScratch| {
        // Step 3: resize (short edge) and blur. A padded crop inside the image is read in
        // place (the same pixels as its copy).
        if let Some((start, stride)) = window {
            let src = &img.data[start..];
            let (rows, out) = (&mut sc.rows, &mut sc.resized);
            resize::resize_bilinear_u8_window_into(src, stride, ch, cw, 3, rh, rw, rows, out);
        } else {
            margin_crop_into(img, &pb, mx, my, fill, &mut sc.crop);
            let crop = &sc.crop;
            resize::resize_bilinear_u8_into(crop, ch, cw, 3, rh, rw, &mut sc.rows, &mut sc.resized);
        }
        let (ksize, sigma) = (params.blur_ksize, params.blur_sigma);
        let (resized, tmp, blurred) = (&sc.resized, &mut sc.blur_tmp, &mut sc.blurred);
        blur::gaussian_blur_u8_into(resized, (rh, rw, 3), ksize, sigma, tmp, blurred);
        // Steps 4–5.
        mbd::fast_mbd_with(
            &sc.blurred,
            rh,
            rw,
            &seeds,
            params.passes,
            factor,
            &mut sc.mbd,
        );
        // Step 6: back to the padded crop, without the margin.
        let d = sc.mbd.distances();
        let (rows, cols) = (my..my + h, mx..mx + w);
        let data = resize::resize_bilinear_f64_window(d, rh, rw, ch, cw, rows, cols, &mut sc.hrows);
        sc.shrink();
        data
    };
    let data = SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut sc) => run(&mut sc),
        Err(_) => run(&mut BoxScratch::default()),
    });
    BoxMap {
        x0: pb.x0,
        y0: pb.y0,
        width: w,
        height: h,
        data,
    }
}

/// `v` with length `n`, its memory reused (grown, never zeroed again): the contents are
/// stale, for buffers that are written before they are read.
fn scratch<T: Clone + Default>(v: &mut Vec<T>, n: usize) -> &mut [T] {
    if v.len() < n {
        v.resize(n, T::default());
    } else {
        v.truncate(n);
    }
    v
}

/// Validates `boxes` (see [`pixel_box`]) of `img` into pixel rectangles.
pub fn pixel_boxes(img: &ImageView<'_>, boxes: &[[f64; 4]]) -> Result<Vec<PixelBox>> {
    boxes
        .iter()
        .enumerate()
        .map(|(i, b)| pixel_box(*b, img.height, img.width, i))
        .collect()
}

/// Visibility maps of all `boxes` `(x1, y1, x2, y2)` px of one image, boxes in parallel.
pub fn visibility_maps(
    img: &ImageView<'_>,
    boxes: &[[f64; 4]],
    params: &MbdParams,
) -> Result<Vec<BoxMap>> {
    params.validate()?;
    let pbs = pixel_boxes(img, boxes)?;
    Ok(pbs
        .into_par_iter()
        .map(|pb| box_map(img, pb, params))
        .collect())
}

/// Visibility maps of many images: `boxes[i]` belongs to `images[i]`; all boxes of all images
/// run in parallel. Errors name the image: `images[i]` / `boxes[i][j]`.
pub fn visibility_maps_batch(
    images: &[ImageView<'_>],
    boxes: &[Vec<[f64; 4]>],
    params: &MbdParams,
) -> Result<Vec<Vec<BoxMap>>> {
    params.validate()?;
    if images.len() != boxes.len() {
        return Err(GeomError::invalid(
            "boxes",
            format!(
                "expected one box array per image ({}), got {}",
                images.len(),
                boxes.len()
            ),
        ));
    }
    let mut jobs = Vec::new();
    for (i, (img, bs)) in images.iter().zip(boxes).enumerate() {
        let pbs = pixel_boxes(img, bs).map_err(|e| match e {
            GeomError::Invalid { name, reason } => GeomError::Invalid {
                name: format!("images[{i}].{name}"),
                reason,
            },
            GeomError::NonFinite { name, index } => GeomError::NonFinite {
                name: format!("images[{i}].{name}"),
                index,
            },
            other => other,
        })?;
        jobs.extend(pbs.into_iter().map(|pb| (i, pb)));
    }
    let maps: Vec<(usize, BoxMap)> = jobs
        .into_par_iter()
        .map(|(i, pb)| (i, box_map(&images[i], pb, params)))
        .collect();
    let mut out: Vec<Vec<BoxMap>> = boxes.iter().map(|b| Vec::with_capacity(b.len())).collect();
    for (i, m) in maps {
        out[i].push(m);
    }
    Ok(out)
}
