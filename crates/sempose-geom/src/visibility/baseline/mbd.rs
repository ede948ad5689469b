//! Copy of `visibility::mbd` as of commit adbf14b (before the speed work on the per-box path):
//! the baseline that benchmarks time in the same run and that the tests compare the fast path
//! with.

//! Steps 4–5: border seeds and FastMBD.

// Index loops over slices cut to one length are the form the vectoriser handles best here.
#![allow(clippy::needless_range_loop)]

use super::super::INITIAL_DISTANCE;

/// Border seeds `(x, y)` of an `h × w` crop (step 4).
pub fn border_seeds(h: usize, w: usize, step: usize) -> Vec<(usize, usize)> {
    let step = step.max(1);
    let mut xs: Vec<usize> = (0..w).step_by(step).collect();
    if xs.last() != Some(&(w - 1)) {
        xs.push(w - 1);
    }
    let mut seeds = Vec::with_capacity(2 * xs.len() + 2 * h / step + 2);
    for &x in &xs {
        seeds.push((x, 0));
    }
    for &x in &xs {
        seeds.push((x, h - 1));
    }
    for y in (1..h.saturating_sub(1)).step_by(step) {
        seeds.push((0, y));
        seeds.push((w - 1, y));
    }
    seeds
}

/// Seed coordinate of an unreached pixel. Its offers cost `∞` (or NaN when `factor = 0`):
/// never below a distance, so never taken, with no test.
const NO_SEED: f64 = f64::INFINITY;

/// `(b / 255)²` exactly as step 5 computes it.
#[inline(always)]
fn barrier_cost(b: u8) -> f64 {
    let v = b as f64 / 255.0;
    v * v
}

/// FastMBD state, structure of arrays (row-major, one entry per pixel): distance `d`, seed
/// `sx`, `sy`, per-channel running max `hi[c]` / min `lo[c]` along the path (one plane per
/// channel), and the colour planes `img[c]`.
///
/// Seeds are kept in image coordinates for every pass: the squared seed distance is the same
/// in the frame of the inverse raster pass (the image turned by 180°), so the inverse pass
/// runs in place, rows bottom to top and pixels right to left, with the neighbours below and
/// to the right.
///
/// A row of a pass is done in three steps with the same result as the pixel-by-pixel order
/// (each pixel is offered the same paths, in the same order, as in that order):
/// 1. the offers of the vertical neighbours (row above / below, final for this pass), which
///    depend on nothing else in the row: branch-free loops over plain slices, vectorised by
///    the compiler ([`offer_costs`], [`take_offers`]);
/// 2. the cost of offering each pixel the path of its predecessor in the row *as step 1 left
///    it*, also vectorised ([`offer_costs`]): that is the predecessor's final path whenever
///    the scan below did not change it;
/// 3. the scan in row order ([`row_scan`]), the only sequential part: a pixel whose
///    predecessor kept its step-1 path compares the precomputed cost with its distance;
///    only after a change (the minority) is the cost computed again from the new path.
struct MbdState {
    w: usize,
    /// `0, 1, …, w − 1` as `f64`.
    xs: Vec<f64>,
    d: Vec<f64>,
    sx: Vec<f64>,
    sy: Vec<f64>,
    hi: [Vec<u8>; 3],
    lo: [Vec<u8>; 3],
    img: [Vec<u8>; 3],
    /// Row scratch, reused by every row of every pass.
    scratch: Scratch,
}

/// Per-row buffers of steps 1–2 (`w` entries each).
struct Scratch {
    cand_hi: [Vec<u8>; 3],
    cand_lo: [Vec<u8>; 3],
    bar: Vec<u8>,
    cost: Vec<f64>,
    take8: Vec<u8>,
    /// Step 2: at pixel `x`, the cost of its predecessor's step-1 path (`∞` where none).
    left: Vec<f64>,
}

/// Paths (seed and running max / min per channel) of a run of pixels.
struct Paths<'a> {
    sx: &'a [f64],
    sy: &'a [f64],
    hi: [&'a [u8]; 3],
    lo: [&'a [u8]; 3],
}

/// Mutable state of one row.
struct RowMut<'a> {
    d: &'a mut [f64],
    sx: &'a mut [f64],
    sy: &'a mut [f64],
    hi: [&'a mut [u8]; 3],
    lo: [&'a mut [u8]; 3],
}

/// Row `p` of `v` (mutable) and row `q` (shared), `p != q`, rows of `n` items.
fn row_pair<T>(v: &mut [T], n: usize, p: usize, q: usize) -> (&mut [T], &[T]) {
    if q < p {
        let (a, b) = v.split_at_mut(p * n);
        (&mut b[..n], &a[q * n..(q + 1) * n])
    } else {
        let (a, b) = v.split_at_mut(q * n);
        (&mut a[p * n..(p + 1) * n], &b[..n])
    }
}

// Row kernels. Slices as arguments: the compiler then knows they do not overlap and
// vectorises the loops.

/// Candidate max / min of one channel.
fn cand_plane(ch: &mut [u8], cl: &mut [u8], nh: &[u8], nl: &[u8], im: &[u8]) {
    let n = ch.len();
    let (cl, nh, nl, im) = (&mut cl[..n], &nh[..n], &nl[..n], &im[..n]);
    for i in 0..n {
        ch[i] = nh[i].max(im[i]);
        cl[i] = nl[i].min(im[i]);
    }
}

/// Barrier: max over the channels of max − min.
fn barrier(bar: &mut [u8], h: [&[u8]; 3], l: [&[u8]; 3]) {
    let n = bar.len();
    let (h0, h1, h2) = (&h[0][..n], &h[1][..n], &h[2][..n]);
    let (l0, l1, l2) = (&l[0][..n], &l[1][..n], &l[2][..n]);
    for i in 0..n {
        bar[i] = (h0[i] - l0[i]).max(h1[i] - l1[i]).max(h2[i] - l2[i]);
    }
}

/// `cost = lut[bar]` (a scalar look-up: cheaper than the vector division it replaces).
fn lookup(cost: &mut [f64], bar: &[u8], lut: &[f64; 256]) {
    let bar = &bar[..cost.len()];
    for i in 0..cost.len() {
        cost[i] = lut[bar[i] as usize];
    }
}

/// `cost += factor·((sx − x)² + (sy − y)²)`.
fn add_distance(cost: &mut [f64], sx: &[f64], sy: &[f64], xs: &[f64], y: f64, factor: f64) {
    let n = cost.len();
    let (sx, sy, xs) = (&sx[..n], &sy[..n], &xs[..n]);
    for i in 0..n {
        let dx = sx[i] - xs[i];
        let dy = sy[i] - y;
        cost[i] += factor * (dx * dx + dy * dy);
    }
}

/// Where `cost < d`: take the cost; `take` is the mask (all ones where taken).
fn decide(take: &mut [u8], d: &mut [f64], cost: &[f64]) {
    let n = take.len();
    let (d, cost) = (&mut d[..n], &cost[..n]);
    for i in 0..n {
        let t = cost[i] < d[i];
        take[i] = (t as u8).wrapping_neg();
        d[i] = if t { cost[i] } else { d[i] };
    }
}

/// `(sx, sy) = (nsx, nsy)` where the mask `m` is all ones.
fn select_seeds(sx: &mut [f64], sy: &mut [f64], nsx: &[f64], nsy: &[f64], m: &[u8]) {
    let n = sx.len();
    let (sy, nsx, nsy, m) = (&mut sy[..n], &nsx[..n], &nsy[..n], &m[..n]);
    for i in 0..n {
        let m = m[i] as i8 as i64 as u64;
        sx[i] = f64::from_bits((nsx[i].to_bits() & m) | (sx[i].to_bits() & !m));
        sy[i] = f64::from_bits((nsy[i].to_bits() & m) | (sy[i].to_bits() & !m));
    }
}

/// `dst = src` where the mask `m` is all ones.
fn select_u8(dst: &mut [u8], src: &[u8], m: &[u8]) {
    let n = dst.len();
    let (src, m) = (&src[..n], &m[..n]);
    for i in 0..n {
        dst[i] = (src[i] & m[i]) | (dst[i] & !m[i]);
    }
}

/// The cost of offering the paths `nb` to the pixels of colours `img` at `x = xs[0], xs[1],
/// …` of row `y` (all slices of one length `n`) into `sc.cost[..n]` (`∞` or NaN where a path
/// is unseeded), the candidate max / min per channel in `sc.cand_hi` / `sc.cand_lo`.
/// Branch-free loops that vectorise (but for the look-up of the barrier cost in `lut`, the
/// table of [`barrier_cost`]). The seed coordinates are integers held in `f64`, and the
/// squared seed distance is computed in `f64`: exact (every coordinate difference is below
/// 2²⁶, so the squares and their sum are integers below 2⁵³), hence equal to the integer sum
/// converted, as step 5 has it.
fn offer_costs(
    sc: &mut Scratch,
    nb: &Paths<'_>,
    img: [&[u8]; 3],
    xs: &[f64],
    y: f64,
    factor: f64,
    lut: &[f64; 256],
) {
    let n = nb.sx.len();
    for c in 0..3 {
        let (ch, cl) = (&mut sc.cand_hi[c][..n], &mut sc.cand_lo[c][..n]);
        cand_plane(ch, cl, nb.hi[c], nb.lo[c], img[c]);
    }
    let [h0, h1, h2] = &sc.cand_hi;
    let [l0, l1, l2] = &sc.cand_lo;
    barrier(&mut sc.bar[..n], [h0, h1, h2], [l0, l1, l2]);
    lookup(&mut sc.cost[..n], &sc.bar, lut);
    add_distance(&mut sc.cost[..n], nb.sx, nb.sy, xs, y, factor);
}

/// Step 1's decision: the pixels of `row` whose distance is above `sc.cost` take the offered
/// paths (`nb`, candidates in `sc`). Branch-free (selects): the taken / refused pattern is
/// close to random in the first passes.
fn take_offers(sc: &mut Scratch, row: &mut RowMut<'_>, nb: &Paths<'_>) {
    let n = row.d.len();
    let take = &mut sc.take8[..n];
    decide(take, row.d, &sc.cost);
    select_seeds(row.sx, row.sy, nb.sx, nb.sy, take);
    for c in 0..3 {
        select_u8(row.hi[c], &sc.cand_hi[c], &sc.take8);
        select_u8(row.lo[c], &sc.cand_lo[c], &sc.take8);
    }
}

/// Max / min of a path extended by colour `c`, and the barrier of the extended path.
#[inline(always)]
fn extend(hi: [u8; 3], lo: [u8; 3], c: [u8; 3]) -> ([u8; 3], [u8; 3], u8) {
    let m = [hi[0].max(c[0]), hi[1].max(c[1]), hi[2].max(c[2])];
    let k = [lo[0].min(c[0]), lo[1].min(c[1]), lo[2].min(c[2])];
    let bar = (m[0] - k[0]).max(m[1] - k[1]).max(m[2] - k[2]);
    (m, k, bar)
}

/// Step 3 of a row (see [`MbdState`]): each pixel, in scan order (`REV`: right to left), is
/// offered the path of the previous one in its final state of this pass. `left[x]` is the
/// cost of the previous pixel's step-1 path; the cost is recomputed (with the table `lut` of
/// [`barrier_cost`]) only when the previous pixel has just taken a new path.
#[allow(clippy::too_many_arguments)]
fn row_scan<const REV: bool>(
    row: &mut RowMut<'_>,
    img: [&[u8]; 3],
    left: &[f64],
    y: f64,
    factor: f64,
    lut: &[f64; 256],
) {
    let n = row.d.len();
    let (d, sx, sy) = (&mut row.d[..n], &mut row.sx[..n], &mut row.sy[..n]);
    let [h0, h1, h2] = &mut row.hi;
    let [l0, l1, l2] = &mut row.lo;
    let (h0, h1, h2) = (&mut h0[..n], &mut h1[..n], &mut h2[..n]);
    let (l0, l1, l2) = (&mut l0[..n], &mut l1[..n], &mut l2[..n]);
    let (i0, i1, i2, left) = (&img[0][..n], &img[1][..n], &img[2][..n], &left[..n]);
    // The previous pixel's path when the scan has just changed it.
    let mut changed = false;
    let (mut psx, mut psy) = (NO_SEED, NO_SEED);
    let (mut phi, mut plo) = ([0u8; 3], [0u8; 3]);
    for i in 1..n {
        let (x, xp) = if REV { (n - 1 - i, n - i) } else { (i, i - 1) };
        if changed {
            let (m, k, bar) = extend(phi, plo, [i0[x], i1[x], i2[x]]);
            let dx = psx - x as f64;
            let dy = psy - y;
            let cost = lut[bar as usize] + factor * (dx * dx + dy * dy);
            if cost < d[x] {
                (d[x], sx[x], sy[x]) = (cost, psx, psy);
                (h0[x], h1[x], h2[x]) = (m[0], m[1], m[2]);
                (l0[x], l1[x], l2[x]) = (k[0], k[1], k[2]);
                (phi, plo) = (m, k);
            } else {
                changed = false;
            }
        } else if left[x] < d[x] {
            (psx, psy) = (sx[xp], sy[xp]);
            let (m, k, _) = extend(
                [h0[xp], h1[xp], h2[xp]],
                [l0[xp], l1[xp], l2[xp]],
                [i0[x], i1[x], i2[x]],
            );
            (d[x], sx[x], sy[x]) = (left[x], psx, psy);
            (h0[x], h1[x], h2[x]) = (m[0], m[1], m[2]);
            (l0[x], l1[x], l2[x]) = (k[0], k[1], k[2]);
            (phi, plo) = (m, k);
            changed = true;
        }
    }
}

impl MbdState {
    /// Row `y`'s state, colours, the scratch and [`MbdState::xs`].
    fn row_mut(&mut self, y: usize) -> (RowMut<'_>, [&[u8]; 3], &mut Scratch, &[f64]) {
        let w = self.w;
        let r = y * w..(y + 1) * w;
        let [h0, h1, h2] = &mut self.hi;
        let [l0, l1, l2] = &mut self.lo;
        let [i0, i1, i2] = &self.img;
        (
            RowMut {
                d: &mut self.d[r.clone()],
                sx: &mut self.sx[r.clone()],
                sy: &mut self.sy[r.clone()],
                hi: [&mut h0[r.clone()], &mut h1[r.clone()], &mut h2[r.clone()]],
                lo: [&mut l0[r.clone()], &mut l1[r.clone()], &mut l2[r.clone()]],
            },
            [&i0[r.clone()], &i1[r.clone()], &i2[r]],
            &mut self.scratch,
            &self.xs,
        )
    }

    /// Step 1 of row `p`: offers of row `q`.
    fn vertical_offers(&mut self, p: usize, q: usize, factor: f64, lut: &[f64; 256]) {
        let w = self.w;
        let (d, _) = row_pair(&mut self.d, w, p, q);
        let (sx, qsx) = row_pair(&mut self.sx, w, p, q);
        let (sy, qsy) = row_pair(&mut self.sy, w, p, q);
        let [h0, h1, h2] = &mut self.hi;
        let [l0, l1, l2] = &mut self.lo;
        let ((h0, qh0), (h1, qh1), (h2, qh2)) = (
            row_pair(h0, w, p, q),
            row_pair(h1, w, p, q),
            row_pair(h2, w, p, q),
        );
        let ((l0, ql0), (l1, ql1), (l2, ql2)) = (
            row_pair(l0, w, p, q),
            row_pair(l1, w, p, q),
            row_pair(l2, w, p, q),
        );
        let r = p * w..(p + 1) * w;
        let img = [
            &self.img[0][r.clone()],
            &self.img[1][r.clone()],
            &self.img[2][r],
        ];
        let nb = Paths {
            sx: qsx,
            sy: qsy,
            hi: [qh0, qh1, qh2],
            lo: [ql0, ql1, ql2],
        };
        let mut row = RowMut {
            d,
            sx,
            sy,
            hi: [h0, h1, h2],
            lo: [l0, l1, l2],
        };
        offer_costs(&mut self.scratch, &nb, img, &self.xs, p as f64, factor, lut);
        take_offers(&mut self.scratch, &mut row, &nb);
    }

    /// Steps 2–3 of row `y`.
    fn scan<const REV: bool>(&mut self, y: usize, factor: f64, lut: &[f64; 256]) {
        let w = self.w;
        if w < 2 {
            return;
        }
        let (mut row, img, sc, xs) = self.row_mut(y);
        // Step 2: predecessor of `x` is `x − 1` (raster) or `x + 1` (inverse raster).
        let (pred, tgt) = if REV {
            (1..w, 0..w - 1)
        } else {
            (0..w - 1, 1..w)
        };
        let nb = Paths {
            sx: &row.sx[pred.clone()],
            sy: &row.sy[pred.clone()],
            hi: [
                &row.hi[0][pred.clone()],
                &row.hi[1][pred.clone()],
                &row.hi[2][pred.clone()],
            ],
            lo: [
                &row.lo[0][pred.clone()],
                &row.lo[1][pred.clone()],
                &row.lo[2][pred],
            ],
        };
        let timg = [
            &img[0][tgt.clone()],
            &img[1][tgt.clone()],
            &img[2][tgt.clone()],
        ];
        offer_costs(sc, &nb, timg, &xs[tgt.clone()], y as f64, factor, lut);
        sc.left[tgt.clone()].copy_from_slice(&sc.cost[..w - 1]);
        row_scan::<REV>(&mut row, img, &sc.left, y as f64, factor, lut);
    }

    /// One pass: raster (`REV = false`: rows top to bottom, pixels left to right, neighbours
    /// above then left) or inverse raster (`REV = true`: the reverse order, neighbours below
    /// then right).
    fn pass<const REV: bool>(&mut self, h: usize, factor: f64, lut: &[f64; 256]) {
        for yi in 0..h {
            let y = if REV { h - 1 - yi } else { yi };
            if yi > 0 {
                self.vertical_offers(y, if REV { y + 1 } else { y - 1 }, factor, lut);
            }
            self.scan::<REV>(y, factor, lut);
        }
    }
}

/// FastMBD (step 5) on an interleaved RGB `u8` image `(h, w, 3)` from `seeds` `(x, y)`:
/// the distance map `(h, w)` (unreached pixels keep [`INITIAL_DISTANCE`]). Passes alternate
/// raster (neighbour above, then left) and inverse raster (below, then right); a pixel takes
/// a neighbour's path when its cost is strictly lower.
pub fn fast_mbd(
    img: &[u8],
    h: usize,
    w: usize,
    seeds: &[(usize, usize)],
    passes: usize,
    factor: f64,
) -> Vec<f64> {
    let n = h * w;
    let plane = |c: usize| -> Vec<u8> { img.chunks_exact(3).map(|p| p[c]).collect() };
    let planes = [plane(0), plane(1), plane(2)];
    let row8 = || vec![0u8; w];
    let mut st = MbdState {
        w,
        xs: (0..w).map(|x| x as f64).collect(),
        d: vec![INITIAL_DISTANCE; n],
        sx: vec![NO_SEED; n],
        sy: vec![NO_SEED; n],
        hi: planes.clone(),
        lo: planes.clone(),
        img: planes,
        scratch: Scratch {
            cand_hi: [row8(), row8(), row8()],
            cand_lo: [row8(), row8(), row8()],
            bar: row8(),
            cost: vec![0.0; w],
            take8: row8(),
            left: vec![f64::INFINITY; w],
        },
    };
    for &(x, y) in seeds {
        if x < w && y < h {
            let p = y * w + x;
            st.d[p] = 0.0;
            st.sx[p] = x as f64;
            st.sy[p] = y as f64;
        }
    }
    let mut lut = [0.0f64; 256];
    for (b, v) in lut.iter_mut().enumerate() {
        *v = barrier_cost(b as u8);
    }
    for pass in 0..passes {
        if pass % 2 == 0 {
            st.pass::<false>(h, factor, &lut);
        } else {
            st.pass::<true>(h, factor, &lut);
        }
    }
    st.d
}
