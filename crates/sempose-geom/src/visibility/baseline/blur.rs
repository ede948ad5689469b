//! Copy of `visibility::blur` as of commit adbf14b (before the speed work on the per-box path):
//! the baseline that benchmarks time in the same run and that the tests compare the fast path
//! with.

//! Step 3: OpenCV's 8-bit Gaussian blur (bit-exact, `BORDER_REFLECT_101`).

// Index loops over slices cut to one length are the form the vectoriser handles best here.
#![allow(clippy::needless_range_loop)]

/// OpenCV's `getGaussianKernel(ksize, sigma)`: its fixed tables for `sigma <= 0` and
/// `ksize <= 9`, else `exp(−x²/2σ²)` normalised, with `σ = 0.3·((ksize − 1)·0.5 − 1) + 0.8`
/// when `sigma <= 0`.
pub fn gaussian_kernel(ksize: usize, sigma: f64) -> Vec<f64> {
    if sigma <= 0.0 {
        let table: Option<&[f64]> = match ksize {
            1 => Some(&[256.0]),
            3 => Some(&[64.0, 128.0, 64.0]),
            5 => Some(&[16.0, 64.0, 96.0, 64.0, 16.0]),
            7 => Some(&[8.0, 28.0, 56.0, 72.0, 56.0, 28.0, 8.0]),
            9 => Some(&[4.0, 13.0, 30.0, 51.0, 60.0, 51.0, 30.0, 13.0, 4.0]),
            _ => None,
        };
        if let Some(t) = table {
            return t.iter().map(|v| v / 256.0).collect();
        }
    }
    let s = if sigma > 0.0 {
        sigma
    } else {
        0.3 * ((ksize as f64 - 1.0) * 0.5 - 1.0) + 0.8
    };
    let half = (ksize as f64 - 1.0) * 0.5;
    let k: Vec<f64> = (0..ksize)
        .map(|i| {
            let x = i as f64 - half;
            (-(x * x) / (2.0 * s * s)).exp()
        })
        .collect();
    let sum: f64 = k.iter().sum();
    k.into_iter().map(|v| v / sum).collect()
}

/// The kernel of OpenCV's 8-bit Gaussian blur: [`gaussian_kernel`] in units of 1/256
/// (rounded, the centre tap absorbing the rounding so that the taps sum to 256).
pub fn gaussian_kernel_u8(ksize: usize, sigma: f64) -> Vec<u32> {
    let k = gaussian_kernel(ksize, sigma);
    let mut q: Vec<i64> = k.iter().map(|v| (v * 256.0).round() as i64).collect();
    let sum: i64 = q.iter().sum();
    q[ksize / 2] += 256 - sum;
    q.into_iter().map(|v| v.max(0) as u32).collect()
}

/// `BORDER_REFLECT_101` index (`gfedcb|abcdefgh|gfedcba`).
pub(super) fn reflect101(i: i64, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let n = n as i64;
    let period = 2 * (n - 1);
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - j;
    }
    j as usize
}

// Row kernels of the fast blur. Slices as arguments: the compiler then knows they do not
// overlap and vectorises the loops.

fn widen(dst: &mut [u16], src: &[u8]) {
    let src = &src[..dst.len()];
    for j in 0..dst.len() {
        dst[j] = src[j] as u16;
    }
}

fn scale_u16(acc: &mut [u16], p: &[u16], k: u16) {
    let p = &p[..acc.len()];
    for j in 0..acc.len() {
        acc[j] = k.wrapping_mul(p[j]);
    }
}

/// `acc += k·(lo + hi)`; never wraps for the kernels of [`gaussian_blur_u8_fast`].
fn mac_pair_u16(acc: &mut [u16], lo: &[u16], hi: &[u16], k: u16) {
    let (lo, hi) = (&lo[..acc.len()], &hi[..acc.len()]);
    for j in 0..acc.len() {
        acc[j] = acc[j].wrapping_add(k.wrapping_mul(lo[j].wrapping_add(hi[j])));
    }
}

fn to_f32(dst: &mut [f32], src: &[u16]) {
    let src = &src[..dst.len()];
    for j in 0..dst.len() {
        dst[j] = src[j] as f32;
    }
}

fn scale_f32(acc: &mut [f32], p: &[f32], k: f32, offset: f32) {
    let p = &p[..acc.len()];
    for j in 0..acc.len() {
        acc[j] = offset + k * p[j];
    }
}

fn mac_pair_f32(acc: &mut [f32], u: &[f32], v: &[f32], k: f32) {
    let (u, v) = (&u[..acc.len()], &v[..acc.len()]);
    for j in 0..acc.len() {
        acc[j] += k * (u[j] + v[j]);
    }
}

/// `dst = acc >> 16` (`acc`: exact integers below 2²⁴).
fn shift16_u8(dst: &mut [u8], acc: &[f32]) {
    let acc = &acc[..dst.len()];
    for j in 0..dst.len() {
        dst[j] = ((acc[j] as i32) >> 16) as u8;
    }
}

/// [`gaussian_blur_u8`] for a symmetric kernel `k` of taps summing to 256: the same integer
/// sums, computed faster. Horizontal pass in `u16` (every partial sum is at most
/// `255·256`, and `k[i]·(a + b) <= 128·510` for the folded off-centre taps), vertical pass in
/// `f32`, which is exact here: every partial sum is an integer below `255·256·256 + 2¹⁵ < 2²⁴`.
fn gaussian_blur_u8_fast(src: &[u8], h: usize, w: usize, c: usize, k: &[u32]) -> Vec<u8> {
    let ksize = k.len();
    let r = ksize / 2;
    let row_len = w * c;
    let k16: Vec<u16> = k.iter().map(|&v| v as u16).collect();
    let kf: Vec<f32> = k.iter().map(|&v| v as f32).collect();
    // Horizontal pass into f32 rows. (Index loops over slices cut to one length: the form
    // the vectoriser handles.)
    let mut tmp = vec![0.0f32; h * row_len];
    let mut padded = vec![0u16; (w + 2 * r) * c];
    let mut acc16 = vec![0u16; row_len];
    let border: Vec<(usize, usize)> = (0..r)
        .chain(r + w..w + 2 * r)
        .map(|px| (px, reflect101(px as i64 - r as i64, w)))
        .collect();
    for (s, t) in src.chunks_exact(row_len).zip(tmp.chunks_exact_mut(row_len)) {
        widen(&mut padded[r * c..(r + w) * c], s);
        for &(px, sx) in &border {
            for ch in 0..c {
                padded[px * c + ch] = s[sx * c + ch] as u16;
            }
        }
        let acc = &mut acc16[..row_len];
        scale_u16(acc, &padded[r * c..r * c + row_len], k16[r]);
        for (i, &ki) in k16[..r].iter().enumerate() {
            let lo = &padded[i * c..i * c + row_len];
            let hi = &padded[(ksize - 1 - i) * c..(ksize - 1 - i) * c + row_len];
            mac_pair_u16(acc, lo, hi, ki);
        }
        to_f32(t, acc);
    }
    // Vertical pass; source rows of each tap offset, reflected at the borders.
    let rows: Vec<usize> = (0..h + 2 * r)
        .map(|yy| reflect101(yy as i64 - r as i64, h))
        .collect();
    let row = |yy: usize| -> &[f32] { &tmp[rows[yy] * row_len..(rows[yy] + 1) * row_len] };
    let mut out = vec![0u8; h * row_len];
    let mut acc = vec![0.0f32; row_len];
    for (y, o) in out.chunks_exact_mut(row_len).enumerate() {
        // Padded row `y + r` is source row `y`.
        let acc = &mut acc[..row_len];
        scale_f32(acc, row(y + r), kf[r], 32768.0);
        for (i, &ki) in kf[..r].iter().enumerate() {
            mac_pair_f32(acc, row(y + i), row(y + ksize - 1 - i), ki);
        }
        shift16_u8(o, acc);
    }
    out
}

/// Separable Gaussian blur of an interleaved `u8` image `(h, w, c)` with OpenCV's 8-bit
/// kernel ([`gaussian_kernel_u8`]) and `BORDER_REFLECT_101`; exact integer arithmetic with
/// round-half-up, as OpenCV's bit-exact 8-bit path.
pub fn gaussian_blur_u8(
    src: &[u8],
    h: usize,
    w: usize,
    c: usize,
    ksize: usize,
    sigma: f64,
) -> Vec<u8> {
    let k = gaussian_kernel_u8(ksize, sigma);
    let r = ksize / 2;
    let symmetric = (0..r).all(|i| k[i] == k[ksize - 1 - i]);
    if symmetric && k.iter().sum::<u32>() == 256 {
        return gaussian_blur_u8_fast(src, h, w, c, &k);
    }
    gaussian_blur_u8_u32(src, h, w, c, &k)
}

/// [`gaussian_blur_u8`] for any kernel: straightforward `u32` sums.
pub(super) fn gaussian_blur_u8_u32(src: &[u8], h: usize, w: usize, c: usize, k: &[u32]) -> Vec<u8> {
    let r = k.len() / 2;
    let row_len = w * c;
    // Horizontal pass into u32 (max 255·256 per value).
    let mut tmp = vec![0u32; h * row_len];
    let mut padded = vec![0u32; (w + 2 * r) * c];
    for y in 0..h {
        let s = &src[y * row_len..(y + 1) * row_len];
        for (d, &v) in padded[r * c..(r + w) * c].iter_mut().zip(s) {
            *d = v as u32;
        }
        for px in (0..r).chain(r + w..w + 2 * r) {
            let sx = reflect101(px as i64 - r as i64, w);
            for ch in 0..c {
                padded[px * c + ch] = s[sx * c + ch] as u32;
            }
        }
        let t = &mut tmp[y * row_len..(y + 1) * row_len];
        for (i, &kv) in k.iter().enumerate() {
            let p = &padded[i * c..i * c + row_len];
            for (tv, &pv) in t.iter_mut().zip(p) {
                *tv += kv * pv;
            }
        }
    }
    // Vertical pass.
    let mut out = vec![0u8; h * row_len];
    let mut acc = vec![0u32; row_len];
    for y in 0..h {
        acc.iter_mut().for_each(|a| *a = 1 << 15);
        for (i, &kv) in k.iter().enumerate() {
            let sy = reflect101(y as i64 + i as i64 - r as i64, h);
            let t = &tmp[sy * row_len..(sy + 1) * row_len];
            for (a, &tv) in acc.iter_mut().zip(t) {
                *a += kv * tv;
            }
        }
        for (o, &a) in out[y * row_len..(y + 1) * row_len].iter_mut().zip(&acc) {
            *o = (a >> 16) as u8;
        }
    }
    out
}
