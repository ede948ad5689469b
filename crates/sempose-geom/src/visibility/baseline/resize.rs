//! Copy of `visibility::resize` as of commit adbf14b (before the speed work on the per-box path):
//! the baseline that benchmarks time in the same run and that the tests compare the fast path
//! with.

//! Step 3: bilinear resizes with OpenCV's `INTER_LINEAR` convention (8-bit fixed point for
//! `u8` images, float for the distance map).

/// Source index pair and fractional weight of each destination index (OpenCV convention
/// `x_src = (x_dst + 0.5)·src/dst − 0.5`). `clamp_weight`: at the borders the weight is set
/// to zero on the clamped index (OpenCV's horizontal pass); otherwise only the indices are
/// clamped and the weight kept (its vertical pass) — the same value in exact arithmetic,
/// different roundings in its 8-bit fixed point.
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

/// Bilinear resize of an interleaved `u8` image `(h, w, c)` to `(dh, dw, c)` with OpenCV's
/// `INTER_LINEAR` convention and its 8-bit fixed-point arithmetic (11-bit weights rounded half to even, as `cvRound`).
pub fn resize_bilinear_u8(
    src: &[u8],
    h: usize,
    w: usize,
    c: usize,
    dh: usize,
    dw: usize,
) -> Vec<u8> {
    const SCALE: f32 = 2048.0;
    let xs: Vec<(usize, usize, i32, i32)> = linear_coords(w, dw, true)
        .into_iter()
        .map(|(s0, s1, a)| {
            let a1 = (a * SCALE).round_ties_even() as i32;
            let a0 = ((1.0 - a) * SCALE).round_ties_even() as i32;
            (s0 * c, s1 * c, a0, a1)
        })
        .collect();
    let ys = linear_coords(h, dh, false);
    let row_len = dw * c;
    // Horizontal pass of every source row that is used.
    let mut used = vec![false; h];
    for &(s0, s1, _) in &ys {
        used[s0] = true;
        used[s1] = true;
    }
    // Stored as `sum >> 4` (OpenCV's vertical step only uses that; it fits i16:
    // 255·2048 >> 4 = 32640).
    let mut rows = vec![0i16; h * row_len];
    for y in 0..h {
        if !used[y] {
            continue;
        }
        let s = &src[y * w * c..(y + 1) * w * c];
        let r = &mut rows[y * row_len..(y + 1) * row_len];
        if c == 3 {
            for (d, &(o0, o1, a0, a1)) in r.chunks_exact_mut(3).zip(&xs) {
                let (p0, p1) = (&s[o0..o0 + 3], &s[o1..o1 + 3]);
                for k in 0..3 {
                    d[k] = ((p0[k] as i32 * a0 + p1[k] as i32 * a1) >> 4) as i16;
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
    let mut out = vec![0u8; dh * row_len];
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
    out
}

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
    let xs = linear_coords(w, dw, true);
    let ys = linear_coords(h, dh, false);
    let (ow, oh) = (cols.len(), rows.len());
    let mut out = vec![0.0f32; ow * oh];
    if ow == 0 || oh == 0 {
        return out;
    }
    // Horizontal pass of each needed source row, once.
    let (ylo, yhi) = (ys[rows.start].0, ys[rows.end - 1].1);
    let mut hrows = vec![0.0f32; (yhi - ylo + 1) * ow];
    for y in ylo..=yhi {
        let s = &src[y * w..(y + 1) * w];
        let dst = &mut hrows[(y - ylo) * ow..(y - ylo + 1) * ow];
        for (d, dx) in dst.iter_mut().zip(cols.clone()) {
            let (x0, x1, a) = xs[dx];
            *d = s[x0] * (1.0 - a) + s[x1] * a;
        }
    }
    for (oy, dy) in rows.enumerate() {
        let (y0, y1, b) = ys[dy];
        let r0 = &hrows[(y0 - ylo) * ow..(y0 - ylo + 1) * ow];
        let r1 = &hrows[(y1 - ylo) * ow..(y1 - ylo + 1) * ow];
        for ((o, &v0), &v1) in out[oy * ow..(oy + 1) * ow].iter_mut().zip(r0).zip(r1) {
            *o = v0 * (1.0 - b) + v1 * b;
        }
    }
    out
}
