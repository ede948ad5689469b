//! [`ModelSet`]: object models prepared once (points, a k-d tree in the model frame,
//! symmetry transforms) and scored for many pose pairs in parallel (rayon).
//!
//! Errors, for model points `x` (mm), estimate `(R_e, t_e)`, ground truth `(R_g, t_g)`,
//! symmetries `S = (R_s, t_s)` (the set always holds the identity when built by
//! [`super::symmetry_transforms`]) and intrinsics `K` with projection `π`:
//!
//! - ADD   = mean_x ‖(R_e x + t_e) − (R_g x + t_g)‖
//! - ADD-S = mean_x min_y ‖(R_g x + t_g) − (R_e y + t_e)‖, exact nearest neighbour. The tree
//!   is built once on the model points; a rigid motion preserves distances, so the query
//!   is `R_eᵀ(R_g x + t_g − t_e)`.
//! - MSSD  = min_S max_x ‖(R_e x + t_e) − (R_g (R_s x + t_s) + t_g)‖
//! - MSPD  = min_S max_x ‖π(R_e x + t_e) − π(R_g (R_s x + t_s) + t_g)‖ (px)
//! - reprojection = mean_x ‖π(R_e x + t_e) − π(R_g x + t_g)‖ (px)
//!
//! A projection of a point with `z ≤ 0` (behind the camera) is undefined: MSPD and the
//! reprojection error are then `+inf` (such an estimate is never correct).
//!
//! MSSD/MSPD with many symmetries (e.g. 315 steps of a continuous axis) are computed
//! exactly but with pruning: a lower bound of every symmetry's max from the 64 points
//! farthest from the model origin orders the symmetries; each full max stops as soon as
//! it reaches the best value found so far.

use super::nn_tree::NnTree;
use super::pose_errors::{intrinsics_for, Pose, PosePairs};
use super::symmetry::{parse_symmetries, Symmetry};
use crate::error::{check_finite, rows_of, GeomError, Result};
use crate::translation::Intrinsics;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::sync::{Arc, OnceLock};

/// Number of far points used for the symmetry lower bounds of MSSD/MSPD.
const PRUNE_POINTS: usize = 64;

/// Symmetry sets up to this size are scored by MSSD/MSPD directly over all points (no
/// preparation); larger ones with the pruned search over the far-first point order.
const DIRECT_MAX_SYMS: usize = 4;

/// One object model. Only the points are prepared on construction (checked and copied);
/// what a metric needs beyond them is built on its first use and kept: ADD and the
/// reprojection error need nothing, ADD-S a k-d tree, MSSD/MSPD with many symmetries a
/// far-first order.
pub struct Model {
    /// Points in the given order (ADD, reprojection, MSSD/MSPD with few symmetries).
    points: Vec<Vector3<f64>>,
    /// The points sorted by distance from the model origin, farthest first (pruned MSSD/MSPD).
    far: OnceLock<Vec<Vector3<f64>>>,
    /// Bounding-box k-d tree on the model points, built on first use of ADD-S.
    tree: OnceLock<NnTree>,
    syms: Vec<Symmetry>,
}

impl Model {
    /// `points`: `P×3` mm (`P ≥ 1`, finite); `symmetries`: `S×16` row-major 4×4 or `None`
    /// (identity only). `name` labels errors.
    pub fn new(name: &str, points: &[f64], symmetries: Option<(&str, &[f64])>) -> Result<Self> {
        let p = rows_of(name, points, 3, "(P, 3)")?;
        if p == 0 {
            return Err(GeomError::Empty {
                name: name.into(),
                got: vec![0, 3],
            });
        }
        if p > u32::MAX as usize {
            return Err(GeomError::invalid(
                name,
                format!("{p} points exceed 2^32 - 1"),
            ));
        }
        check_finite(name, points)?;
        let pts: Vec<Vector3<f64>> = points
            .chunks_exact(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        let syms = match symmetries {
            None => vec![Symmetry::identity()],
            Some((sname, s)) => parse_symmetries(sname, s)?,
        };
        Ok(Model {
            points: pts,
            far: OnceLock::new(),
            tree: OnceLock::new(),
            syms,
        })
    }

    /// The points farthest from the model origin first (built on first use).
    fn far(&self) -> &[Vector3<f64>] {
        self.far.get_or_init(|| {
            let mut far = self.points.clone();
            far.sort_by(|a, b| b.norm_squared().total_cmp(&a.norm_squared()));
            far
        })
    }

    pub fn num_points(&self) -> usize {
        self.points.len()
    }

    pub fn num_symmetries(&self) -> usize {
        self.syms.len()
    }

    /// The model points (mm, model frame; in the order given).
    pub fn points(&self) -> &[Vector3<f64>] {
        &self.points
    }

    fn tree(&self) -> &NnTree {
        self.tree.get_or_init(|| NnTree::new(&self.points))
    }

    fn mean_of(&self, f: impl Fn(&Vector3<f64>) -> f64) -> f64 {
        self.points.iter().map(f).sum::<f64>() / self.points.len() as f64
    }

    pub fn add(&self, e: &Pose, g: &Pose) -> f64 {
        let (m, c) = (e.r - g.r, e.t - g.t);
        self.mean_of(|x| (m * x + c).norm())
    }

    pub fn add_s(&self, e: &Pose, g: &Pose) -> f64 {
        let rt = e.r.transpose();
        let (a, b) = (rt * g.r, rt * (g.t - e.t));
        self.tree().mean_nn_distance(&a, &b)
    }

    /// Exact `min_s max_x f_s(x)`; `f` returns a squared distance (or +inf). Few symmetries:
    /// directly over all points; many: with pruning (the same value: a max is exact).
    fn min_max(&self, per_sym: &[impl Fn(&Vector3<f64>) -> f64 + Sync]) -> f64 {
        if per_sym.len() <= DIRECT_MAX_SYMS {
            let best = per_sym
                .iter()
                .map(|f| self.points.iter().map(f).fold(0.0, f64::max))
                .fold(f64::INFINITY, f64::min);
            return best.sqrt();
        }
        let far = self.far();
        let l = PRUNE_POINTS.min(far.len());
        let (head, tail) = far.split_at(l);
        let mut bounds: Vec<(f64, usize)> = per_sym
            .iter()
            .enumerate()
            .map(|(s, f)| (head.iter().map(f).fold(0.0, f64::max), s))
            .collect();
        bounds.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = f64::INFINITY;
        for (lb, s) in bounds {
            if lb >= best {
                break;
            }
            let f = &per_sym[s];
            let mut run = lb;
            for x in tail {
                let v = f(x);
                if v > run {
                    run = v;
                    if run >= best {
                        break;
                    }
                }
            }
            if run < best {
                best = run;
            }
        }
        best.sqrt()
    }

    pub fn mssd(&self, e: &Pose, g: &Pose) -> f64 {
        let fs: Vec<_> = self
            .syms
            .iter()
            .map(|s| {
                let m: Matrix3<f64> = e.r - g.r * s.r;
                let c: Vector3<f64> = e.t - (g.r * s.t + g.t);
                move |x: &Vector3<f64>| (m * x + c).norm_squared()
            })
            .collect();
        self.min_max(&fs)
    }

    pub fn mspd(&self, e: &Pose, g: &Pose, k: &Intrinsics) -> f64 {
        let k = *k;
        let (re, te) = (e.r, e.t);
        let fs: Vec<_> = self
            .syms
            .iter()
            .map(|s| {
                let (rg, tg) = (g.r * s.r, g.r * s.t + g.t);
                move |x: &Vector3<f64>| squared_pixel_distance(&k, re * x + te, rg * x + tg)
            })
            .collect();
        self.min_max(&fs)
    }

    pub fn reprojection(&self, e: &Pose, g: &Pose, k: &Intrinsics) -> f64 {
        self.mean_of(|x| squared_pixel_distance(k, e.r * x + e.t, g.r * x + g.t).sqrt())
    }
}

/// Squared pixel distance of the projections of two camera-frame points; +inf when a
/// point is not in front of the camera.
fn squared_pixel_distance(k: &Intrinsics, a: Vector3<f64>, b: Vector3<f64>) -> f64 {
    if !(a[2] > 0.0 && b[2] > 0.0) {
        return f64::INFINITY;
    }
    let (pa, pb) = (k.project([a[0], a[1], a[2]]), k.project([b[0], b[1], b[2]]));
    let (du, dv) = (pa[0] - pb[0], pa[1] - pb[1]);
    du * du + dv * dv
}

/// Object models built once, scored in batches: `model_index[i]` selects the model of pose
/// pair `i`.
pub struct ModelSet {
    models: Vec<Arc<Model>>,
}

impl ModelSet {
    pub fn new(models: Vec<Model>) -> Result<Self> {
        Self::from_shared(models.into_iter().map(Arc::new).collect())
    }

    /// A set of models shared with other sets (what a model prepared lazily, e.g. its k-d
    /// tree, is then kept for all of them).
    pub fn from_shared(models: Vec<Arc<Model>>) -> Result<Self> {
        if models.is_empty() {
            return Err(GeomError::Empty {
                name: "points".into(),
                got: vec![0],
            });
        }
        Ok(ModelSet { models })
    }

    pub fn len(&self) -> usize {
        self.models.len()
    }

    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }

    pub fn model(&self, i: usize) -> Option<&Model> {
        self.models.get(i).map(|m| m.as_ref())
    }

    fn indices(&self, model_index: &[i64], n: usize) -> Result<Vec<usize>> {
        if model_index.len() != n {
            return Err(GeomError::shape(
                "model_index",
                format!("({n},)"),
                &[model_index.len()],
            ));
        }
        let m = self.models.len();
        model_index
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                if v >= 0 && (v as u64) < m as u64 {
                    Ok(v as usize)
                } else {
                    Err(GeomError::invalid(
                        "model_index",
                        format!("value {v} at index {i} is out of range [0, {m})"),
                    ))
                }
            })
            .collect()
    }

    fn run(
        &self,
        model_index: &[i64],
        pairs: &PosePairs,
        f: impl Fn(&Model, &Pose, &Pose, usize) -> f64 + Sync,
    ) -> Result<Vec<f64>> {
        let idx = self.indices(model_index, pairs.len())?;
        Ok(idx
            .par_iter()
            .enumerate()
            .map(|(i, &m)| f(&self.models[m], &pairs.est[i], &pairs.gt[i], i))
            .collect())
    }

    pub fn add(&self, model_index: &[i64], pairs: &PosePairs) -> Result<Vec<f64>> {
        self.run(model_index, pairs, |m, e, g, _| m.add(e, g))
    }

    pub fn add_s(&self, model_index: &[i64], pairs: &PosePairs) -> Result<Vec<f64>> {
        self.run(model_index, pairs, |m, e, g, _| m.add_s(e, g))
    }

    pub fn mssd(&self, model_index: &[i64], pairs: &PosePairs) -> Result<Vec<f64>> {
        self.run(model_index, pairs, |m, e, g, _| m.mssd(e, g))
    }

    /// `k`: row-major `(3,3)` shared or `(B,3,3)` per pair.
    pub fn mspd(&self, model_index: &[i64], pairs: &PosePairs, k: &[f64]) -> Result<Vec<f64>> {
        let ks = intrinsics_for("K", k, pairs.len())?;
        self.run(model_index, pairs, |m, e, g, i| m.mspd(e, g, &ks[i]))
    }

    pub fn reprojection(
        &self,
        model_index: &[i64],
        pairs: &PosePairs,
        k: &[f64],
    ) -> Result<Vec<f64>> {
        let ks = intrinsics_for("K", k, pairs.len())?;
        self.run(model_index, pairs, |m, e, g, i| {
            m.reprojection(e, g, &ks[i])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::matrix_to_row_major;
    use nalgebra::{Rotation3, Unit};

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
    }

    fn cloud(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..3 * n).map(|_| 100.0 * lcg(&mut s) - 50.0).collect()
    }

    fn pose(axis: [f64; 3], angle: f64, t: [f64; 3]) -> ([f64; 9], [f64; 3]) {
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle);
        (matrix_to_row_major(r.matrix()), t)
    }

    fn pairs(n: usize) -> PosePairs {
        let mut re = vec![];
        let mut te = vec![];
        let mut rg = vec![];
        let mut tg = vec![];
        for i in 0..n {
            let f = i as f64;
            let (a, b) = pose([1.0, f, 0.3], 0.05 * f, [f, -2.0, 800.0 + f]);
            let (c, d) = pose([0.2, 1.0, f], 0.1, [0.0, 0.0, 810.0]);
            re.extend(a);
            te.extend(b);
            rg.extend(c);
            tg.extend(d);
        }
        PosePairs::new(&re, &te, &rg, &tg).unwrap()
    }

    fn brute_add_s(pts: &[f64], e: &Pose, g: &Pose) -> f64 {
        let v: Vec<Vector3<f64>> = pts
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        v.iter()
            .map(|x| {
                let q = g.r * x + g.t;
                v.iter()
                    .map(|y| (e.r * y + e.t - q).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / v.len() as f64
    }

    #[test]
    fn add_s_matches_brute_force_and_is_below_add() {
        let pts = cloud(300, 1);
        let set = ModelSet::new(vec![Model::new("p", &pts, None).unwrap()]).unwrap();
        let pp = pairs(6);
        let idx = vec![0i64; 6];
        let adds = set.add_s(&idx, &pp).unwrap();
        let add = set.add(&idx, &pp).unwrap();
        for i in 0..6 {
            let b = brute_add_s(&pts, &pp.est[i], &pp.gt[i]);
            assert!(
                (adds[i] - b).abs() <= 1e-9 * b.max(1.0),
                "{} vs {b}",
                adds[i]
            );
            assert!(adds[i] <= add[i] + 1e-12);
        }
    }

    /// Surface points of an ellipsoid (like mesh vertices), some duplicated.
    fn surface(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        let mut out = Vec::with_capacity(3 * n);
        while out.len() < 3 * n {
            let v = Vector3::new(
                2.0 * lcg(&mut s) - 1.0,
                2.0 * lcg(&mut s) - 1.0,
                2.0 * lcg(&mut s) - 1.0,
            );
            let r = v.norm();
            if r > 1e-3 && r <= 1.0 {
                out.extend([60.0 * v[0] / r, 40.0 * v[1] / r, 25.0 * v[2] / r]);
            }
        }
        let dup: Vec<f64> = out[..30].to_vec();
        out[90..120].copy_from_slice(&dup);
        out
    }

    /// Pose pairs near the truth (`scale` mm / rad per axis) or gross (`None`).
    fn perturbed(n: usize, seed: u64, scale: Option<f64>) -> PosePairs {
        let mut s = seed;
        let (mut re, mut te, mut rg, mut tg) = (vec![], vec![], vec![], vec![]);
        for _ in 0..n {
            let mut u = || 2.0 * lcg(&mut s) - 1.0;
            let axis = [u(), u(), u() + 0.1];
            let (g, gt) = pose(
                axis,
                3.0 * u(),
                [100.0 * u(), 100.0 * u(), 900.0 + 100.0 * u()],
            );
            let (e, et) = match scale {
                Some(k) => {
                    let rg3 = Rotation3::from_matrix_unchecked(matrix_from(&g));
                    let d = Rotation3::from_axis_angle(
                        &Unit::new_normalize(Vector3::new(u(), u(), u() + 0.1)),
                        0.05 * k * u(),
                    );
                    let r = d * rg3;
                    (
                        matrix_to_row_major(r.matrix()),
                        [gt[0] + k * u(), gt[1] + k * u(), gt[2] + k * u()],
                    )
                }
                None => pose(
                    [u(), u() + 0.2, u()],
                    3.0 * u(),
                    [gt[0] + 80.0 * u(), gt[1] + 80.0 * u(), gt[2] + 80.0 * u()],
                ),
            };
            re.extend(e);
            te.extend(et);
            rg.extend(g);
            tg.extend(gt);
        }
        PosePairs::new(&re, &te, &rg, &tg).unwrap()
    }

    fn matrix_from(r: &[f64; 9]) -> Matrix3<f64> {
        Matrix3::from_row_slice(r)
    }

    /// The reference: every query against every point with kiddo's formula, in the given order.
    fn brute_bits(model: &Model, e: &Pose, g: &Pose) -> u64 {
        let rt = e.r.transpose();
        let (a, b) = (rt * g.r, rt * (g.t - e.t));
        let pts = model.points();
        let mean = pts
            .iter()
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
            / pts.len() as f64;
        mean.to_bits()
    }

    fn kiddo_bits(model: &Model, e: &Pose, g: &Pose) -> u64 {
        use kiddo::immutable::float::kdtree::ImmutableKdTree;
        use kiddo::SquaredEuclidean;
        let pts = model.points();
        let flat: Vec<[f64; 3]> = pts.iter().map(|p| [p[0], p[1], p[2]]).collect();
        let tree: ImmutableKdTree<f64, u32, 3, 32> = ImmutableKdTree::new_from_slice(&flat);
        let rt = e.r.transpose();
        let (a, b) = (rt * g.r, rt * (g.t - e.t));
        let mean = pts
            .iter()
            .map(|x| {
                let q = a * x + b;
                tree.nearest_one::<SquaredEuclidean>(&[q[0], q[1], q[2]])
                    .distance
                    .sqrt()
            })
            .sum::<f64>()
            / pts.len() as f64;
        mean.to_bits()
    }

    #[test]
    fn add_s_is_bitwise_the_exact_nearest_neighbour_mean() {
        // near-truth (mm / deg scale), cm scale and gross errors; a surface with duplicates
        let pts = surface(1000, 7);
        let model = Model::new("p", &pts, None).unwrap();
        for (seed, scale) in [(1, Some(1.0)), (2, Some(8.0)), (3, Some(40.0)), (4, None)] {
            let pp = perturbed(6, seed, scale);
            for i in 0..pp.len() {
                let (e, g) = (&pp.est[i], &pp.gt[i]);
                let got = model.add_s(e, g).to_bits();
                assert_eq!(
                    got,
                    brute_bits(&model, e, g),
                    "brute force, {scale:?} pair {i}"
                );
                assert_eq!(got, kiddo_bits(&model, e, g), "kiddo, {scale:?} pair {i}");
            }
        }
        // the same pose twice: every query lands on its own point (up to R^T R = I rounding)
        let id = perturbed(1, 9, Some(0.0));
        assert!(model.add_s(&id.gt[0], &id.gt[0]) < 1e-12);
    }

    #[test]
    fn direct_and_pruned_min_max_agree_bitwise() {
        let pts = surface(800, 3);
        let syms =
            super::super::symmetry_transforms(&[], &[0.0, 0.0, 1.0], &[0.0; 3], 0.05).unwrap();
        let many = Model::new("p", &pts, Some(("s", &syms))).unwrap();
        assert!(many.num_symmetries() > DIRECT_MAX_SYMS);
        let pp = perturbed(4, 5, Some(8.0));
        for i in 0..pp.len() {
            let (e, g) = (&pp.est[i], &pp.gt[i]);
            for chunk in many.syms.chunks(DIRECT_MAX_SYMS) {
                // a model with these few symmetries takes the direct path ...
                let flat: Vec<f64> = chunk
                    .iter()
                    .flat_map(|s| {
                        let (r, t) = (s.r, s.t);
                        [
                            r[(0, 0)],
                            r[(0, 1)],
                            r[(0, 2)],
                            t[0],
                            r[(1, 0)],
                            r[(1, 1)],
                            r[(1, 2)],
                            t[1],
                            r[(2, 0)],
                            r[(2, 1)],
                            r[(2, 2)],
                            t[2],
                            0.0,
                            0.0,
                            0.0,
                            1.0,
                        ]
                    })
                    .collect();
                let few = Model::new("p", &pts, Some(("s", &flat))).unwrap();
                assert_eq!(few.num_symmetries(), chunk.len());
                // ... and the same symmetries padded beyond the limit take the pruned one
                let mut padded = flat.clone();
                while padded.len() / 16 <= DIRECT_MAX_SYMS {
                    padded.extend_from_slice(&flat[..16]);
                }
                let pruned = Model::new("p", &pts, Some(("s", &padded))).unwrap();
                assert_eq!(few.mssd(e, g).to_bits(), pruned.mssd(e, g).to_bits());
                let k = Intrinsics {
                    fx: 500.0,
                    fy: 500.0,
                    px: 320.0,
                    py: 240.0,
                };
                assert_eq!(
                    few.mspd(e, g, &k).to_bits(),
                    pruned.mspd(e, g, &k).to_bits()
                );
            }
        }
    }

    #[test]
    fn mssd_prunes_exactly() {
        let pts = cloud(500, 2);
        let syms =
            super::super::symmetry_transforms(&[], &[0.0, 0.0, 1.0], &[0.0; 3], 0.05).unwrap();
        let model = Model::new("p", &pts, Some(("s", &syms))).unwrap();
        let pp = pairs(5);
        let v: Vec<Vector3<f64>> = pts
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        for i in 0..5 {
            let (e, g) = (&pp.est[i], &pp.gt[i]);
            let brute = model
                .syms
                .iter()
                .map(|s| {
                    v.iter()
                        .map(|x| ((e.r * x + e.t) - (g.r * (s.r * x + s.t) + g.t)).norm())
                        .fold(0.0, f64::max)
                })
                .fold(f64::INFINITY, f64::min);
            let got = model.mssd(e, g);
            assert!((got - brute).abs() <= 1e-9 * brute, "{got} vs {brute}");
        }
    }

    #[test]
    fn degenerate_clouds_and_bad_indices() {
        // All points identical: the tree must still answer.
        let pts = [1.0, 2.0, 3.0].repeat(200);
        let set = ModelSet::new(vec![Model::new("p", &pts, None).unwrap()]).unwrap();
        let pp = pairs(2);
        assert!(set
            .add_s(&[0, 0], &pp)
            .unwrap()
            .iter()
            .all(|v| v.is_finite()));
        assert!(set.add(&[0, 1], &pp).is_err());
        assert!(set.add(&[-1, 0], &pp).is_err());
        assert!(set.add(&[0], &pp).is_err());
        assert!(Model::new("p", &[], None).is_err());
        assert!(Model::new("p", &[f64::NAN; 3], None).is_err());
        assert!(ModelSet::new(vec![]).is_err());
    }

    #[test]
    fn behind_the_camera_is_infinite_pixel_error() {
        let pts = cloud(50, 3);
        let model = Model::new("p", &pts, None).unwrap();
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            px: 320.0,
            py: 240.0,
        };
        let e = Pose {
            r: Matrix3::identity(),
            t: Vector3::new(0.0, 0.0, -500.0),
        };
        let g = Pose {
            r: Matrix3::identity(),
            t: Vector3::new(0.0, 0.0, 500.0),
        };
        assert_eq!(model.mspd(&e, &g, &k), f64::INFINITY);
        assert_eq!(model.reprojection(&e, &g, &k), f64::INFINITY);
        assert_eq!(model.mspd(&g, &g, &k), 0.0);
    }
}
