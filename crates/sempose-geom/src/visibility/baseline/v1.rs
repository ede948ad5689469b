//! Bench-only copy of the FastMBD implementation before commit 81dd534 (the structure-of-arrays
//! version), so that `bench_box_stages` times the earlier versions in the same run.

use super::super::INITIAL_DISTANCE;

/// FastMBD state, one record per pixel (array of structures: a pixel's whole state is one
/// load / store). Seeds are kept in image coordinates for every pass: the squared seed distance is the same in the frame of
/// the inverse raster pass (the image turned by 180°), so the inverse pass runs in place, in
/// reverse index order, with the neighbours below and to the right.
struct MbdState {
    /// Path state per pixel.
    px: Vec<Px>,
    /// Pixel colours, packed as [`Px::hi`].
    img: Vec<u32>,
}

const NO_SEED: i32 = i32::MIN / 4;

/// `(b / 255)²` exactly as step 5 computes it.
#[inline(always)]
fn barrier_cost(b: u8) -> f64 {
    let v = b as f64 / 255.0;
    v * v
}

/// Path state of one pixel carried through a pass; `hi` / `lo` hold the three channels in
/// bytes 0, 1, 2 (one register each instead of six bytes).
#[derive(Clone, Copy)]
struct Px {
    d: f64,
    sx: i32,
    sy: i32,
    hi: u32,
    lo: u32,
}

#[inline(always)]
fn pack(c: [u8; 3]) -> u32 {
    c[0] as u32 | (c[1] as u32) << 8 | (c[2] as u32) << 16
}

/// Offers pixel `(x, y)` with colour `i` (channels) and state `cur` the path of neighbour `n`
/// (step 5's update rule, strict `<`). `cost` is `lut[barrier] + factor·dist²` with the
/// integer squared distance converted once (exact in `f64`: the same value as summing the
/// squares in `f64`). Branchy on purpose: after the first pass most offers are refused and
/// predicted so.
#[inline(always)]
fn relax(cur: &mut Px, n: Px, i: [u32; 3], x: i32, y: i32, factor: f64, lut: &[f64; 256]) {
    let m0 = (n.hi & 0xff).max(i[0]);
    let m1 = ((n.hi >> 8) & 0xff).max(i[1]);
    let m2 = (n.hi >> 16).max(i[2]);
    let l0 = (n.lo & 0xff).min(i[0]);
    let l1 = ((n.lo >> 8) & 0xff).min(i[1]);
    let l2 = (n.lo >> 16).min(i[2]);
    let bar = (m0 - l0).max(m1 - l1).max(m2 - l2);
    let dx = n.sx as i64 - x as i64;
    let dy = n.sy as i64 - y as i64;
    let cost = lut[(bar & 0xff) as usize] + factor * (dx * dx + dy * dy) as f64;
    if n.sx != NO_SEED && cost < cur.d {
        *cur = Px {
            d: cost,
            sx: n.sx,
            sy: n.sy,
            hi: m0 | m1 << 8 | m2 << 16,
            lo: l0 | l1 << 8 | l2 << 16,
        };
    }
}

impl MbdState {
    /// One pass: raster (`REV = false`: rows top to bottom, pixels left to right, neighbours
    /// above then left) or inverse raster (`REV = true`: the reverse order, neighbours below
    /// then right). Per pixel the "vertical" neighbour first, then the previous pixel of the
    /// row, whose final state of this pass is carried in registers.
    fn pass<const REV: bool>(&mut self, h: usize, w: usize, factor: f64, lut: &[f64; 256]) {
        let px = &mut self.px[..h * w];
        let img = &self.img[..h * w];
        for yi in 0..h {
            let y = if REV { h - 1 - yi } else { yi };
            let mut prev = Px {
                d: 0.0,
                sx: NO_SEED,
                sy: NO_SEED,
                hi: 0,
                lo: 0,
            };
            for xi in 0..w {
                let x = if REV { w - 1 - xi } else { xi };
                let p = y * w + x;
                let c = img[p];
                let i = [c & 0xff, (c >> 8) & 0xff, c >> 16];
                let mut cur = px[p];
                if yi > 0 {
                    let q = if REV { p + w } else { p - w };
                    relax(&mut cur, px[q], i, x as i32, y as i32, factor, lut);
                }
                // `prev` is unseeded (never taken) at the row start.
                relax(&mut cur, prev, i, x as i32, y as i32, factor, lut);
                px[p] = cur;
                prev = cur;
            }
        }
    }
}

/// FastMBD (step 5) on an interleaved RGB `u8` image `(h, w, 3)` from `seeds` `(x, y)`:
/// the distance map `(h, w)` (unreached pixels keep [`INITIAL_DISTANCE`]). Passes alternate
/// raster (neighbour above, then left) and inverse raster (below, then right); a pixel takes
/// a neighbour's path when its cost is strictly lower.
pub fn fast_mbd_v1(
    img: &[u8],
    h: usize,
    w: usize,
    seeds: &[(usize, usize)],
    passes: usize,
    factor: f64,
) -> Vec<f64> {
    let mut st = MbdState {
        px: img
            .chunks_exact(3)
            .map(|c| Px {
                d: INITIAL_DISTANCE,
                sx: NO_SEED,
                sy: NO_SEED,
                hi: pack([c[0], c[1], c[2]]),
                lo: pack([c[0], c[1], c[2]]),
            })
            .collect(),
        img: img
            .chunks_exact(3)
            .map(|c| pack([c[0], c[1], c[2]]))
            .collect(),
    };
    for &(x, y) in seeds {
        if x < w && y < h {
            let p = y * w + x;
            st.px[p].d = 0.0;
            st.px[p].sx = x as i32;
            st.px[p].sy = y as i32;
        }
    }
    let mut lut = [0.0f64; 256];
    for (b, v) in lut.iter_mut().enumerate() {
        *v = barrier_cost(b as u8);
    }
    for pass in 0..passes {
        if pass % 2 == 0 {
            st.pass::<false>(h, w, factor, &lut);
        } else {
            st.pass::<true>(h, w, factor, &lut);
        }
    }
    st.px.iter().map(|p| p.d).collect()
}
