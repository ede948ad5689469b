//! Step 3: bilinear resizes with OpenCV's `INTER_LINEAR` convention (8-bit fixed point for
//! `u8` images, float for the distance map).

/// Source index pair and fractional weight of each destination index (OpenCV convention
/// `x_src = (x_dst + 0.5)·src/dst − 0.5`). `clamp_weight`: at the borders the weight is set
/// to zero on the clamped index (OpenCV's horizontal pass); otherwise only the indices are
/// clamped and the weight kept (its vertical pass) — the same value in exact arithmetic,
/// different roundings in its 8-bit fixed point.
use super::scratch;
use super::simd::avx2_dispatch;

#[inline(always)]
fn linear_coords(src: usize, dst: usize, clamp_weight: bool) -> Vec<(usize, usize, f32)> {
    // As OpenCV: the inverse of the (double) scale factor dst/src.
    let scale = 1.0 / (dst as f64 / src as f64);
    let last = src as i64 - 1;
    (0..dst)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let s = f.floor() as i64;
            let a = f - s as f32;
            if clamp_weight {
                if s < 0 {
                    return (0, 0, 0.0);
                }
                if s >= last {
                    return (last as usize, last as usize, 0.0);
                }
                (s as usize, s as usize + 1, a)
            } else {
                (
                    s.clamp(0, last) as usize,
                    (s + 1).clamp(0, last) as usize,
                    a,
                )
            }
        })
        .collect()
}

/// The horizontal step of the 8-bit resize in blocks of 16 output values with AVX2: each
/// value `j` of a row is `(s[o0]·a0 + s[o1]·a1) >> 4` (the scalar code's integer sums). A block
/// is 4 groups of 4 values; a group reads one 16-byte window of the source row at `base` and
/// shuffles its bytes into `(s[o0], s[o1])` `i16` pairs, multiplied by the `(a0, a1)` pairs and
/// added in `i32` (`pmaddwd`: exact, the products are below 2¹⁹), shifted and packed to `i16`
/// (the values are at most 32640: no saturation). Blocks whose offsets do not fit one window
/// per group, or whose window would end past the row, are left to the scalar code.
#[cfg(target_arch = "x86_64")]
struct HBlocks {
    blocks: Vec<HBlock>,
    /// The values that no block computes (left to the scalar code), increasing.
    rest: Vec<usize>,
    /// Lengths of a source row and of an output row.
    src_len: usize,
    row_len: usize,
}

/// One block of [`HBlocks`]: its first value `j0`; per group (in the order the kernel loads
/// them) the window start, the shuffle mask and the weight pairs.
#[cfg(target_arch = "x86_64")]
struct HBlock {
    j0: usize,
    bases: [usize; 4],
    masks: [[u8; 16]; 4],
    weights: [[i16; 8]; 4],
}

#[cfg(target_arch = "x86_64")]
impl HBlocks {
    /// The blocks of a row of `row_len` values from a source row of `src_len` bytes, value `j`
    /// from `v(j) = (o0, o1, a0, a1)`; `None` when the CPU lacks AVX2.
    fn new(
        row_len: usize,
        src_len: usize,
        v: impl Fn(usize) -> (usize, usize, i32, i32),
    ) -> Option<Self> {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return None;
        }
        let mut blocks = Vec::new();
        let mut covered = vec![false; row_len];
        let mut vals = Vec::with_capacity(4);
        'block: for j0 in (0..row_len / 16).map(|b| b * 16) {
            let (mut bases, mut masks, mut weights) = ([0; 4], [[0u8; 16]; 4], [[0i16; 8]; 4]);
            // Lanes of the two vectors the kernel packs: (g0, g2) and (g1, g3).
            for (slot, g) in [0usize, 2, 1, 3].into_iter().enumerate() {
                vals.clear();
                vals.extend((0..4).map(|i| v(j0 + 4 * g + i)));
                let base = vals.iter().map(|q| q.0.min(q.1)).min().unwrap_or(0);
                if base + 16 > src_len {
                    continue 'block;
                }
                for (i, &(o0, o1, a0, a1)) in vals.iter().enumerate() {
                    let (r0, r1) = (o0 - base, o1.wrapping_sub(base));
                    if r0 >= 16 || r1 >= 16 || a0 > i16::MAX as i32 || a1 > i16::MAX as i32 {
                        continue 'block;
                    }
                    masks[slot][4 * i..4 * i + 4]
                        .copy_from_slice(&[r0 as u8, 0x80, r1 as u8, 0x80]);
                    weights[slot][2 * i..2 * i + 2].copy_from_slice(&[a0 as i16, a1 as i16]);
                }
                bases[slot] = base;
            }
            covered[j0..j0 + 16].iter_mut().for_each(|c| *c = true);
            blocks.push(HBlock {
                j0,
                bases,
                masks,
                weights,
            });
        }
        let rest = (0..row_len).filter(|&j| !covered[j]).collect();
        Some(HBlocks {
            blocks,
            rest,
            src_len,
            row_len,
        })
    }

    /// [`HBlocks::new`] for the coefficients `xs` of [`u8_coords`].
    #[inline(always)]
    fn for_coords(
        xs: &[(usize, usize, i32, i32)],
        c: usize,
        row_len: usize,
        src_len: usize,
    ) -> Option<Self> {
        HBlocks::new(row_len, src_len, |j| {
            let (o0, o1, a0, a1) = xs[j / c];
            (o0 + j % c, o1 + j % c, a0, a1)
        })
    }

    /// The covered values of one row: `s` is the source row, `r` the output row; `false`
    /// (nothing done) unless they have the lengths given to [`HBlocks::new`].
    fn run(&self, s: &[u8], r: &mut [i16]) -> bool {
        if s.len() != self.src_len || r.len() != self.row_len {
            return false;
        }
        // SAFETY: `new` returned `Some` only on a CPU with AVX2; the lengths are checked above.
        unsafe { self.run_avx2(s, r) };
        true
    }

    /// # Safety
    /// AVX2 is available, `s.len() == src_len` and `r.len() == row_len`: [`HBlocks::new`] put
    /// every window `base .. base + 16` inside `0 .. src_len` and every block `j0 .. j0 + 16`
    /// inside `0 .. row_len`, so the raw loads and stores stay inside the slices.
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&self, s: &[u8], r: &mut [i16]) {
        use std::arch::x86_64::*;
        let p = s.as_ptr();
        for HBlock {
            j0,
            bases,
            masks,
            weights,
        } in &self.blocks
        {
            let out = r.as_mut_ptr().add(*j0);
            let win = |k: usize| _mm_loadu_si128(p.add(bases[k]) as *const __m128i);
            let a = _mm256_set_m128i(win(1), win(0));
            let b = _mm256_set_m128i(win(3), win(2));
            let ld = |m: &[u8; 16], n: &[u8; 16]| {
                _mm256_set_m128i(
                    _mm_loadu_si128(n.as_ptr() as *const __m128i),
                    _mm_loadu_si128(m.as_ptr() as *const __m128i),
                )
            };
            let ldw = |m: &[i16; 8], n: &[i16; 8]| {
                _mm256_set_m128i(
                    _mm_loadu_si128(n.as_ptr() as *const __m128i),
                    _mm_loadu_si128(m.as_ptr() as *const __m128i),
                )
            };
            let sa = _mm256_shuffle_epi8(a, ld(&masks[0], &masks[1]));
            let sb = _mm256_shuffle_epi8(b, ld(&masks[2], &masks[3]));
            let va = _mm256_srai_epi32(_mm256_madd_epi16(sa, ldw(&weights[0], &weights[1])), 4);
            let vb = _mm256_srai_epi32(_mm256_madd_epi16(sb, ldw(&weights[2], &weights[3])), 4);
            // Lane 0: g0, g1; lane 1: g2, g3.
            let packed = _mm256_packs_epi32(va, vb);
            _mm256_storeu_si256(out as *mut __m256i, packed);
        }
    }
}

avx2_dispatch! {
    /// [`resize_bilinear_u8`] into `out`, with the reused working memory `rows` (both resized
    /// as needed; no zeroing of memory that is overwritten).
    pub(super) fn resize_bilinear_u8_into(
        src: &[u8],
        h: usize,
        w: usize,
        c: usize,
        dh: usize,
        dw: usize,
        rows: &mut Vec<i16>,
        out: &mut Vec<u8>,
    ) {
        resize_u8_strided(src, w * c, h, w, c, dh, dw, rows, out)
    }
}

avx2_dispatch! {
    /// [`resize_bilinear_u8_into`] of an image whose row `y` starts at byte `y·stride` of
    /// `src` (`stride >= w·c`): a window of a larger image, read in place.
    pub(super) fn resize_bilinear_u8_window_into(
        src: &[u8],
        stride: usize,
        h: usize,
        w: usize,
        c: usize,
        dh: usize,
        dw: usize,
        rows: &mut Vec<i16>,
        out: &mut Vec<u8>,
    ) {
        resize_u8_strided(src, stride, h, w, c, dh, dw, rows, out)
    }
}

/// Horizontal coefficients of the 8-bit resize: per output pixel the byte offsets of its two
/// source pixels and their 11-bit weights.
#[inline(always)]
fn u8_coords(w: usize, dw: usize, c: usize) -> Vec<(usize, usize, i32, i32)> {
    const SCALE: f32 = 2048.0;
    linear_coords(w, dw, true)
        .into_iter()
        .map(|(s0, s1, a)| {
            let a1 = (a * SCALE).round_ties_even() as i32;
            let a0 = ((1.0 - a) * SCALE).round_ties_even() as i32;
            (s0 * c, s1 * c, a0, a1)
        })
        .collect()
}

/// How many values of a row the AVX2 horizontal step computes when resizing rows of `w`
/// pixels of `c` channels to `dw` (`None` without AVX2).
#[cfg(all(test, feature = "testing", target_arch = "x86_64"))]
pub(super) fn avx2_coverage(w: usize, c: usize, dw: usize) -> Option<usize> {
    let hb = HBlocks::for_coords(&u8_coords(w, dw, c), c, dw * c, w * c)?;
    Some(dw * c - hb.rest.len())
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn resize_u8_strided(
    src: &[u8],
    stride: usize,
    h: usize,
    w: usize,
    c: usize,
    dh: usize,
    dw: usize,
    rows: &mut Vec<i16>,
    out: &mut Vec<u8>,
) {
    const SCALE: f32 = 2048.0;
    let xs = u8_coords(w, dw, c);
    // For RGB rows of 2 or more pixels: each output pixel as `(o, a0, a1)`, the weighted
    // sum of the pixels at byte offsets `o` and `o + 3`. Where OpenCV clamps at the borders
    // (one source pixel, the other weight zero), the pair is shifted inside the row with the
    // zero weight on the added pixel: the same integer sums.
    let pairs3: Option<Vec<(usize, i32, i32)>> = (c == 3 && w >= 2).then(|| {
        xs.iter()
            .map(|&(o0, o1, a0, a1)| {
                if o1 == o0 + 3 {
                    (o0, a0, a1)
                } else if o0 + 3 < w * 3 {
                    (o0, a0 + a1, 0)
                } else {
                    (o0 - 3, 0, a0 + a1)
                }
            })
            .collect()
    });
    let ys = linear_coords(h, dh, false);
    let row_len = dw * c;
    #[cfg(target_arch = "x86_64")]
    let hblocks = HBlocks::for_coords(&xs, c, row_len, w * c);
    // Horizontal pass of every source row that is used.
    let mut used = vec![false; h];
    for &(s0, s1, _) in &ys {
        used[s0] = true;
        used[s1] = true;
    }
    // Stored as `sum >> 4` (OpenCV's vertical step only uses that; it fits i16:
    // 255·2048 >> 4 = 32640).
    // (Rows that are not used are not written, nor read.)
    let rows = scratch(rows, h * row_len);
    for y in 0..h {
        if !used[y] {
            continue;
        }
        let s = &src[y * stride..y * stride + w * c];
        let r = &mut rows[y * row_len..(y + 1) * row_len];
        #[cfg(target_arch = "x86_64")]
        if let Some(hb) = hblocks.as_ref().filter(|hb| hb.run(s, r)) {
            for &j in &hb.rest {
                let (o0, o1, a0, a1) = xs[j / c];
                let k = j % c;
                r[j] = ((s[o0 + k] as i32 * a0 + s[o1 + k] as i32 * a1) >> 4) as i16;
            }
            continue;
        }
        if let Some(pairs) = &pairs3 {
            // RGB: both source pixels of an output pixel in one 6-byte read.
            for (d, &(o, a0, a1)) in r.chunks_exact_mut(3).zip(pairs) {
                let q = &s[o..o + 6];
                for k in 0..3 {
                    d[k] = ((q[k] as i32 * a0 + q[k + 3] as i32 * a1) >> 4) as i16;
                }
            }
        } else {
            for (dx, &(o0, o1, a0, a1)) in xs.iter().enumerate() {
                for k in 0..c {
                    r[dx * c + k] = ((s[o0 + k] as i32 * a0 + s[o1 + k] as i32 * a1) >> 4) as i16;
                }
            }
        }
    }
    let out = scratch(out, dh * row_len);
    for (dy, &(s0, s1, b)) in ys.iter().enumerate() {
        let b1 = (b * SCALE).round_ties_even() as i32;
        let b0 = ((1.0 - b) * SCALE).round_ties_even() as i32;
        let r0 = &rows[s0 * row_len..(s0 + 1) * row_len];
        let r1 = &rows[s1 * row_len..(s1 + 1) * row_len];
        let o = &mut out[dy * row_len..(dy + 1) * row_len];
        for ((ov, &v0), &v1) in o.iter_mut().zip(r0).zip(r1) {
            // OpenCV's vectorised vertical step: mulhi of (row >> 4) by the 11-bit weight.
            let v = ((v0 as i32 * b0) >> 16) + ((v1 as i32 * b1) >> 16);
            *ov = ((v + 2) >> 2).clamp(0, 255) as u8;
        }
    }
}

/// Bilinear resize of an interleaved `u8` image `(h, w, c)` to `(dh, dw, c)` with OpenCV's
/// `INTER_LINEAR` convention and its 8-bit fixed-point arithmetic (11-bit weights rounded half
/// to even, as `cvRound`).
pub fn resize_bilinear_u8(
    src: &[u8],
    h: usize,
    w: usize,
    c: usize,
    dh: usize,
    dw: usize,
) -> Vec<u8> {
    let mut out = Vec::new();
    resize_bilinear_u8_into(src, h, w, c, dh, dw, &mut Vec::new(), &mut out);
    out
}

/// A map value read by the float resize: `f32`, or `f64` rounded to `f32` on reading (the same
/// values as converting the whole map first).
trait MapValue: Copy {
    fn f32(self) -> f32;
}

impl MapValue for f32 {
    #[inline(always)]
    fn f32(self) -> f32 {
        self
    }
}

impl MapValue for f64 {
    #[inline(always)]
    fn f32(self) -> f32 {
        self as f32
    }
}

/// [`resize_bilinear_f32_window`] of a map of `f32` or `f64` values.
#[inline(always)]
fn resize_window<T: MapValue>(
    src: &[T],
    (h, w): (usize, usize),
    (dh, dw): (usize, usize),
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    hrows: &mut Vec<f32>,
) -> Vec<f32> {
    let ys = linear_coords(h, dh, false);
    let (ow, oh) = (cols.len(), rows.len());
    if ow == 0 || oh == 0 {
        return vec![0.0f32; ow * oh];
    }
    // Written row by row (not zeroed first).
    let mut out = Vec::with_capacity(ow * oh);
    // Coefficient table of the window's columns.
    let xs = linear_coords(w, dw, true);
    let xs = &xs[cols];
    // Horizontal pass of each needed source row, once.
    let (ylo, yhi) = (ys[rows.start].0, ys[rows.end - 1].1);
    let hrows = scratch(hrows, (yhi - ylo + 1) * ow);
    for (y, dst) in (ylo..=yhi).zip(hrows.chunks_exact_mut(ow)) {
        let s = &src[y * w..(y + 1) * w];
        for (d, &(x0, x1, a)) in dst.iter_mut().zip(xs) {
            *d = s[x0].f32() * (1.0 - a) + s[x1].f32() * a;
        }
    }
    for dy in rows {
        let (y0, y1, b) = ys[dy];
        let r0 = &hrows[(y0 - ylo) * ow..(y0 - ylo + 1) * ow];
        let r1 = &hrows[(y1 - ylo) * ow..(y1 - ylo + 1) * ow];
        out.extend(r0.iter().zip(r1).map(|(&v0, &v1)| v0 * (1.0 - b) + v1 * b));
    }
    out
}

avx2_dispatch! {
    /// Bilinear resize of a single-channel `f32` map `(h, w)` to `(dh, dw)` (OpenCV convention,
    /// float weights), computing only the output window `rows × cols` (half-open ranges).
    pub fn resize_bilinear_f32_window(
        src: &[f32],
        h: usize,
        w: usize,
        dh: usize,
        dw: usize,
        rows: std::ops::Range<usize>,
        cols: std::ops::Range<usize>,
    ) -> Vec<f32> {
        resize_window(src, (h, w), (dh, dw), rows, cols, &mut Vec::new())
    }
}

avx2_dispatch! {
    /// [`resize_bilinear_f32_window`] of an `f64` map, each value rounded to `f32` as read;
    /// `hrows`: reused working memory.
    pub(super) fn resize_bilinear_f64_window(
        src: &[f64],
        h: usize,
        w: usize,
        dh: usize,
        dw: usize,
        rows: std::ops::Range<usize>,
        cols: std::ops::Range<usize>,
        hrows: &mut Vec<f32>,
    ) -> Vec<f32> {
        resize_window(src, (h, w), (dh, dw), rows, cols, hrows)
    }
}

/// Full bilinear resize of an `f32` map (see [`resize_bilinear_f32_window`]).
pub fn resize_bilinear_f32(src: &[f32], h: usize, w: usize, dh: usize, dw: usize) -> Vec<f32> {
    resize_bilinear_f32_window(src, h, w, dh, dw, 0..dh, 0..dw)
}
