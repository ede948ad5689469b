//! Exact nearest-neighbour distances for ADD-S: a bounding-box k-d tree over the model points,
//! queried leaf by leaf (a simple dual-tree search).
//!
//! The queries of one pose pair are the model points moved rigidly (`a x + b`), so the
//! queries of one leaf form a compact group whose answers lie close together. Per group:
//!
//! 1. one ordinary search for a representative query (seeded with its own correspondence
//!    and the previous group's answer) gives a model point `p`;
//! 2. every query's bound is its distance to `p` or to its own correspondence;
//! 3. one tree walk collects the leaves whose box comes closer to the group's box than the
//!    largest of these bounds — no other leaf can hold a closer point for any query;
//! 4. each query scans only those candidates whose box is closer than its best so far.
//!
//! Leaves hold [`LEAF`] points as structure of arrays, so the distance loop runs on
//! [`LANES`] independent minima that the compiler vectorises.
//!
//! Exactness: every bound is the computed squared distance of a real point, and a box (of a
//! node, or of two boxes) is skipped only when its squared distance is `>=` the best so far.
//! Rounding is monotone, so the box distance computed in floating point never exceeds the
//! computed distance of any point inside it (same operations, same order:
//! `((d0² + d1²) + d2²)`), and the result is bit for bit the minimum of the computed squared
//! distances over all points: what a brute-force loop (or `kiddo`'s k-d tree, which uses the
//! same formula) returns. The mean sums the distances in the points' given order.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// Points per leaf; every leaf but the last is full (the last is padded with copies of one
/// of its points, which leaves every minimum unchanged).
const LEAF: usize = 32;
/// Independent minima in the distance loop (a multiple of the SIMD width).
const LANES: usize = 4;
/// Leaves per parallel task (about a thousand queries): one pose pair keeps both cores
/// busy, and many pairs split over them too.
const TASK_LEAVES: usize = 32;

const _: () = assert!(LEAF % LANES == 0);

#[derive(Clone, Copy)]
struct Aabb {
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Aabb {
    fn of<'a>(points: impl IntoIterator<Item = &'a Vector3<f64>>) -> Self {
        let mut bb = Aabb {
            lo: [f64::INFINITY; 3],
            hi: [f64::NEG_INFINITY; 3],
        };
        for p in points {
            for k in 0..3 {
                bb.lo[k] = bb.lo[k].min(p[k]);
                bb.hi[k] = bb.hi[k].max(p[k]);
            }
        }
        bb
    }

    /// The axis along which the box is longest.
    fn longest(&self) -> usize {
        (0..3)
            .max_by(|&a, &b| (self.hi[a] - self.lo[a]).total_cmp(&(self.hi[b] - self.lo[b])))
            .unwrap_or(0)
    }

    /// Squared distance from the point `q` to the box.
    #[inline(always)]
    fn d2_point(&self, q: &[f64; 3]) -> f64 {
        let mut s = 0.0;
        for ((&lo, &hi), &qk) in self.lo.iter().zip(&self.hi).zip(q) {
            let g = gap(lo - qk, qk - hi);
            s += g * g;
        }
        s
    }

    /// Squared distance between two boxes (a lower bound of every point pair's).
    #[inline(always)]
    fn d2_box(&self, o: &Aabb) -> f64 {
        let mut s = 0.0;
        for k in 0..3 {
            let g = gap(self.lo[k] - o.hi[k], o.lo[k] - self.hi[k]);
            s += g * g;
        }
        s
    }
}

/// The gap along one axis, `max(below, above, 0)`, branch-free (`maxpd`). For a box
/// (`lo <= hi`) at most one of `below = lo - q`, `above = q - hi` is positive, and then it
/// is the value the distance of a point on that side starts from (monotone rounding).
#[inline(always)]
fn gap(below: f64, above: f64) -> f64 {
    let m = if below > above { below } else { above };
    if m > 0.0 {
        m
    } else {
        0.0
    }
}

/// A tree node: internal nodes hold the index of their left child (the right one follows
/// it), leaves the index of their leaf.
struct Node {
    bb: Aabb,
    child: u32,
    leaf: u32,
}

const NONE: u32 = u32::MAX;

/// The candidate leaves' boxes as structure of arrays, so that one query's distances to
/// all of them are computed in one vectorised loop.
#[derive(Default)]
struct Cands {
    lo: [Vec<f64>; 3],
    hi: [Vec<f64>; 3],
    d2: Vec<f64>,
}

impl Cands {
    fn clear(&mut self) {
        for k in 0..3 {
            self.lo[k].clear();
            self.hi[k].clear();
        }
    }

    /// `d2[c]`: squared distance from `q` to candidate box `c` (as [`Aabb::d2_point`]).
    #[inline(always)]
    fn box_d2(&mut self, q: &[f64; 3]) {
        let n = self.d2.len();
        let (lx, ly, lz) = (&self.lo[0][..n], &self.lo[1][..n], &self.lo[2][..n]);
        let (hx, hy, hz) = (&self.hi[0][..n], &self.hi[1][..n], &self.hi[2][..n]);
        for c in 0..n {
            let gx = gap(lx[c] - q[0], q[0] - hx[c]);
            let gy = gap(ly[c] - q[1], q[1] - hy[c]);
            let gz = gap(lz[c] - q[2], q[2] - hz[c]);
            self.d2[c] = gx * gx + gy * gy + gz * gz;
        }
    }
}

pub(crate) struct NnTree {
    nodes: Vec<Node>,
    /// Leaf boxes, in leaf order (the candidate lists index them).
    leaf_bb: Vec<Aabb>,
    /// The points in leaf order: leaf `k` holds `k * LEAF .. (k + 1) * LEAF` (padded).
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    /// The real points in leaf order (the queries, `n` of them).
    pts: Vec<Vector3<f64>>,
    /// `pos[i]`: where the given point `i` sits in leaf order.
    pos: Vec<u32>,
}

#[inline(always)]
fn d2(q: &[f64; 3], x: f64, y: f64, z: f64) -> f64 {
    let (a, b, c) = (x - q[0], y - q[1], z - q[2]);
    a * a + b * b + c * c
}

impl NnTree {
    /// Builds the tree over `points` (at least one, at most `u32::MAX`).
    pub(crate) fn new(points: &[Vector3<f64>]) -> Self {
        let n = points.len();
        let mut idx: Vec<u32> = (0..n as u32).collect();
        let mut tree = NnTree {
            nodes: Vec::with_capacity(2 * n / LEAF + 2),
            leaf_bb: Vec::with_capacity(n / LEAF + 1),
            xs: Vec::with_capacity(n + LEAF),
            ys: Vec::with_capacity(n + LEAF),
            zs: Vec::with_capacity(n + LEAF),
            pts: Vec::with_capacity(n),
            pos: vec![0; n],
        };
        tree.nodes.push(Node {
            bb: Aabb::of(points),
            child: NONE,
            leaf: NONE,
        });
        tree.build(0, points, &mut idx);
        tree
    }

    fn build(&mut self, node: usize, points: &[Vector3<f64>], idx: &mut [u32]) {
        let bb = self.nodes[node].bb;
        if idx.len() <= LEAF {
            self.nodes[node].leaf = self.leaf_bb.len() as u32;
            self.leaf_bb.push(bb);
            for k in 0..LEAF {
                // pad with the last point: a duplicate changes no minimum
                let i = idx[k.min(idx.len() - 1)] as usize;
                if k < idx.len() {
                    self.pos[i] = self.pts.len() as u32;
                    self.pts.push(points[i]);
                }
                self.xs.push(points[i][0]);
                self.ys.push(points[i][1]);
                self.zs.push(points[i][2]);
            }
            return;
        }
        let dim = bb.longest();
        // split near the median at a multiple of LEAF, so that all leaves but the last are
        // full (left < len since len > LEAF)
        let mid = LEAF * idx.len().div_ceil(LEAF).div_ceil(2);
        idx.select_nth_unstable_by(mid, |&a, &b| {
            points[a as usize][dim].total_cmp(&points[b as usize][dim])
        });
        let (l, r) = idx.split_at_mut(mid);
        let left = self.nodes.len();
        for part in [&*l, &*r] {
            self.nodes.push(Node {
                bb: Aabb::of(part.iter().map(|&i| &points[i as usize])),
                child: NONE,
                leaf: NONE,
            });
        }
        self.nodes[node].child = left as u32;
        self.build(left, points, l);
        self.build(left + 1, points, r);
    }

    /// Minimum squared distance from `q` to the points of leaf `k` (vectorised).
    #[inline(always)]
    fn scan(&self, q: &[f64; 3], k: usize) -> f64 {
        let s = k * LEAF;
        let (xs, ys, zs) = (
            &self.xs[s..s + LEAF],
            &self.ys[s..s + LEAF],
            &self.zs[s..s + LEAF],
        );
        let mut m = [f64::INFINITY; LANES];
        for ((x, y), z) in xs
            .chunks_exact(LANES)
            .zip(ys.chunks_exact(LANES))
            .zip(zs.chunks_exact(LANES))
        {
            for l in 0..LANES {
                let d = d2(q, x[l], y[l], z[l]);
                m[l] = if d < m[l] { d } else { m[l] };
            }
        }
        m.iter().fold(f64::INFINITY, |a, &b| a.min(b))
    }

    /// The minimum squared distance from `q` to the points and the position (in leaf
    /// order) of a point at that distance, searched below `(bound, at)`: `bound` is the
    /// squared distance from `q` to the point at position `at`.
    #[inline(always)]
    fn search(&self, q: &[f64; 3], bound: f64, at: usize) -> (f64, usize) {
        let (mut best, mut arg) = (bound, at);
        let mut stack = [0u32; 64];
        let mut top = 0usize;
        let mut node = 0usize;
        loop {
            let n = &self.nodes[node];
            if n.leaf != NONE {
                let s = n.leaf as usize * LEAF;
                for j in s..s + LEAF {
                    let d = d2(q, self.xs[j], self.ys[j], self.zs[j]);
                    if d < best {
                        (best, arg) = (d, j);
                    }
                }
            } else {
                let l = n.child as usize;
                let (dl, dr) = (
                    self.nodes[l].bb.d2_point(q),
                    self.nodes[l + 1].bb.d2_point(q),
                );
                let (near, far, dn, df) = if dl <= dr {
                    (l, l + 1, dl, dr)
                } else {
                    (l + 1, l, dr, dl)
                };
                if dn < best {
                    if df < best {
                        // at most one pending sibling per level: each split halves a node
                        // (up to LEAF), so the depth stays below 34 for up to 2^32 points
                        stack[top] = far as u32;
                        top += 1;
                    }
                    node = near;
                    continue;
                }
            }
            // pop the next node that may still hold a closer point
            loop {
                if top == 0 {
                    // `arg` is a padded slot: map it to the real point it copies
                    return (best, self.real(arg));
                }
                top -= 1;
                let c = stack[top] as usize;
                if self.nodes[c].bb.d2_point(q) < best {
                    node = c;
                    break;
                }
            }
        }
    }

    /// The real point a storage slot holds (padding repeats the last real point).
    fn real(&self, slot: usize) -> usize {
        slot.min(self.pts.len() - 1)
    }

    /// Leaves whose box is closer than `bound` (squared) to `qb`, nearest first.
    #[inline(always)]
    fn candidates(&self, qb: &Aabb, bound: f64, out: &mut Vec<(f64, u32)>, soa: &mut Cands) {
        out.clear();
        let mut stack = [0u32; 64];
        let mut top = 1usize;
        while top > 0 {
            top -= 1;
            let n = &self.nodes[stack[top] as usize];
            if n.bb.d2_box(qb) >= bound {
                continue;
            }
            if n.leaf != NONE {
                out.push((n.bb.d2_box(qb), n.leaf));
            } else {
                stack[top] = n.child;
                stack[top + 1] = n.child + 1;
                top += 2;
            }
        }
        out.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        soa.clear();
        for &(_, c) in out.iter() {
            let bb = &self.leaf_bb[c as usize];
            for k in 0..3 {
                soa.lo[k].push(bb.lo[k]);
                soa.hi[k].push(bb.hi[k]);
            }
        }
        soa.d2.resize(out.len(), 0.0);
    }

    /// The nearest-neighbour distances of the queries of leaves `leaves` (in leaf order)
    /// into `out`.
    fn leaf_group(
        &self,
        leaves: std::ops::Range<usize>,
        a: &Matrix3<f64>,
        b: &Vector3<f64>,
        out: &mut [f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { self.leaf_group_avx2(leaves, a, b, out) };
            return;
        }
        self.leaf_group_any(leaves, a, b, out);
    }

    /// [`Self::leaf_group_any`] compiled for AVX2 (4-wide f64 instead of SSE2's 2). No FMA:
    /// the arithmetic, and so every value, is the same as on any other CPU.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn leaf_group_avx2(
        &self,
        leaves: std::ops::Range<usize>,
        a: &Matrix3<f64>,
        b: &Vector3<f64>,
        out: &mut [f64],
    ) {
        self.leaf_group_any(leaves, a, b, out);
    }

    #[inline(always)]
    fn leaf_group_any(
        &self,
        leaves: std::ops::Range<usize>,
        a: &Matrix3<f64>,
        b: &Vector3<f64>,
        out: &mut [f64],
    ) {
        let n = self.pts.len();
        let mut cands = Vec::new();
        let mut soa = Cands::default();
        let mut prev = None;
        let mut o = 0;
        for k in leaves {
            let own = &self.pts[k * LEAF..((k + 1) * LEAF).min(n)];
            let mut qs = [[0.0; 3]; LEAF];
            for (q, x) in qs.iter_mut().zip(own) {
                let v = a * x + b;
                *q = [v[0], v[1], v[2]];
            }
            let qs = &qs[..own.len()];
            // 1. the representative: its own correspondence or the previous answer
            let r = qs.len() / 2;
            let (mut bound, mut at) = (d2(&qs[r], own[r][0], own[r][1], own[r][2]), k * LEAF + r);
            if let Some(p) = prev {
                let y: &Vector3<f64> = &self.pts[p];
                let d = d2(&qs[r], y[0], y[1], y[2]);
                if d < bound {
                    (bound, at) = (d, p);
                }
            }
            let (_, p) = self.search(&qs[r], bound, at);
            prev = Some(p);
            // 2. every query's bound: the representative's answer or its own point
            let y = self.pts[p];
            let mut bounds = [0.0; LEAF];
            let mut qb = Aabb {
                lo: [f64::INFINITY; 3],
                hi: [f64::NEG_INFINITY; 3],
            };
            let mut widest = 0.0f64;
            for ((q, x), bd) in qs.iter().zip(own).zip(bounds.iter_mut()) {
                *bd = d2(q, y[0], y[1], y[2]).min(d2(q, x[0], x[1], x[2]));
                widest = widest.max(*bd);
                for (d, &qd) in q.iter().enumerate() {
                    qb.lo[d] = qb.lo[d].min(qd);
                    qb.hi[d] = qb.hi[d].max(qd);
                }
            }
            // 3. the leaves that may beat some query's bound
            self.candidates(&qb, widest, &mut cands, &mut soa);
            // 4. each query against the candidates still closer than its best
            for (q, &bd) in qs.iter().zip(&bounds) {
                let mut best = bd;
                soa.box_d2(q);
                for (&(_, c), &dc) in cands.iter().zip(&soa.d2) {
                    if dc < best {
                        best = best.min(self.scan(q, c as usize));
                    }
                }
                out[o] = best.sqrt();
                o += 1;
            }
        }
    }

    /// Mean, over the tree's points `x` in their given order, of the exact distance from the
    /// query `a x + b` to the nearest tree point.
    pub(crate) fn mean_nn_distance(&self, a: &Matrix3<f64>, b: &Vector3<f64>) -> f64 {
        let n = self.pts.len();
        let mut dist = vec![0.0; n];
        let leaves = self.leaf_bb.len();
        dist.par_chunks_mut(TASK_LEAVES * LEAF)
            .enumerate()
            .for_each(|(t, out)| {
                let k0 = t * TASK_LEAVES;
                self.leaf_group(k0..(k0 + TASK_LEAVES).min(leaves), a, b, out);
            });
        self.pos.iter().map(|&p| dist[p as usize]).sum::<f64>() / n as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    fn lcg(s: &mut u64) -> f64 {
        *s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*s >> 11) as f64) / ((1u64 << 53) as f64)
    }

    /// The reference: every query against every point, the squared distance written out,
    /// the mean in the given order.
    fn brute(pts: &[Vector3<f64>], a: &Matrix3<f64>, b: &Vector3<f64>) -> f64 {
        pts.iter()
            .map(|x| {
                let q = a * x + b;
                pts.iter()
                    .map(|y| {
                        let (d0, d1, d2) = (y[0] - q[0], y[1] - q[1], y[2] - q[2]);
                        d0 * d0 + d1 * d1 + d2 * d2
                    })
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .sum::<f64>()
            / pts.len() as f64
    }

    fn rotation(s: &mut u64, angle: f64) -> Matrix3<f64> {
        let axis = Vector3::new(lcg(s) - 0.5, lcg(s) - 0.5, lcg(s) - 0.4);
        *Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle).matrix()
    }

    /// Transforms of both pose distributions (near: mm / deg; gross: any rotation, 80 mm),
    /// far-away queries and non-rigid maps (a scale, a projection, a collapse to a point).
    fn transforms(s: &mut u64) -> Vec<(&'static str, Matrix3<f64>, Vector3<f64>)> {
        let mut v = vec![];
        for _ in 0..3 {
            let angle = 0.035 * (lcg(s) - 0.5);
            let near = rotation(s, angle);
            let t = Vector3::new(lcg(s) - 0.5, lcg(s) - 0.5, lcg(s) - 0.5);
            v.push(("near", near, 16.0 * t));
            let angle = 6.0 * lcg(s);
            let gross = rotation(s, angle);
            v.push(("gross", gross, 160.0 * t));
        }
        let r = rotation(s, 1.0);
        v.push(("far", r, Vector3::new(3e3, -1e4, 2e5)));
        v.push(("scaled", 2.5 * r, Vector3::new(1.0, 2.0, 3.0)));
        v.push((
            "plane",
            Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
            Vector3::zeros(),
        ));
        v.push(("point", Matrix3::zeros(), Vector3::new(5.0, -7.0, 1.0)));
        v
    }

    fn check(name: &str, pts: &[Vector3<f64>], s: &mut u64) {
        let tree = NnTree::new(pts);
        for (what, a, b) in transforms(s) {
            let got = tree.mean_nn_distance(&a, &b);
            let want = brute(pts, &a, &b);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "{name}, {what}: {got} vs {want}"
            );
        }
    }

    fn cloud(n: usize, s: &mut u64, f: impl Fn(f64, f64, f64) -> [f64; 3]) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| Vector3::from(f(lcg(s), lcg(s), lcg(s))))
            .collect()
    }

    #[test]
    fn random_clouds_of_every_leaf_fill_are_bitwise_brute_force() {
        let mut s = 3;
        // one point, two, around one and two leaves, and a few thousand
        for n in [1, 2, 3, LEAF - 1, LEAF, LEAF + 1, 2 * LEAF + 1, 333, 2500] {
            let pts = cloud(n, &mut s, |x, y, z| {
                [100.0 * x - 50.0, 80.0 * y - 40.0, 50.0 * z]
            });
            check(&format!("cube {n}"), &pts, &mut s);
        }
        // a surface (like mesh vertices), far from the origin
        let pts = cloud(1500, &mut s, |x, y, z| {
            let v = Vector3::new(x - 0.5, y - 0.5, z - 0.5).normalize();
            [60.0 * v[0] + 1e5, 40.0 * v[1], 25.0 * v[2] - 3e4]
        });
        check("far surface", &pts, &mut s);
    }

    #[test]
    fn degenerate_clouds_are_bitwise_brute_force() {
        let mut s = 11;
        let same = vec![Vector3::new(1.0, -2.0, 3.0); 150];
        check("all identical", &same, &mut s);
        let mut dup = cloud(200, &mut s, |x, y, z| [x, y, z]);
        let head: Vec<_> = dup[..100].to_vec();
        dup.extend(head);
        check("every point twice", &dup, &mut s);
        let plane = cloud(300, &mut s, |x, y, _| [50.0 * x, 30.0 * y, 0.0]);
        check("plane", &plane, &mut s);
        let line = cloud(300, &mut s, |x, _, _| [10.0 * x, -20.0 * x, 5.0 * x]);
        check("line", &line, &mut s);
        // a coarse grid: many exact ties between distances
        let grid: Vec<_> = (0..343)
            .map(|i| Vector3::new((i % 7) as f64, ((i / 7) % 7) as f64, (i / 49) as f64))
            .collect();
        check("grid", &grid, &mut s);
    }
}
