//! ADD-S for estimates whose rotation is orthonormal only approximately (real BOP result
//! files and ground truth: to about 1e-2), scored with the matrix **as given**, as
//! bop_toolkit's `adi` does: a k-d tree on the estimate-posed points `R_e y + t_e`, queried
//! with the GT-posed points `R_g x + t_g`.
//!
//! The fast path of [`ModelSet::add_s`] queries one model-frame tree with `R_eᵀ(…)`, which
//! is exact only when `R_e⁻¹ = R_eᵀ`. Here pairs whose `R_e` is orthonormal to
//! [`EXACT_TOL`] take that fast path (its error is then below `EXACT_TOL·|x|`, i.e. below
//! 1e-6 mm for a 1 m object); every other pair builds its own tree on the posed points
//! (`O(P log P)` per pair, as bop_toolkit).

use super::model_set::ModelSet;
use super::pose_errors::{Pose, PosePairs};
use crate::error::{GeomError, Result};
use crate::rotation::RotationDefect;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::SquaredEuclidean;
use nalgebra::Vector3;
use rayon::prelude::*;

type PosedTree = ImmutableKdTree<f64, u32, 3, 32>;

/// `max|RᵀR − I|` below which the model-frame tree of [`ModelSet::add_s`] is used.
pub const EXACT_TOL: f64 = 1e-9;

fn add_s_posed(points: &[Vector3<f64>], e: &Pose, g: &Pose) -> f64 {
    let posed: Vec<[f64; 3]> = points
        .iter()
        .map(|y| {
            let p = e.r * y + e.t;
            [p[0], p[1], p[2]]
        })
        .collect();
    let tree = PosedTree::new_from_slice(&posed);
    points
        .iter()
        .map(|x| {
            let q = g.r * x + g.t;
            tree.nearest_one::<SquaredEuclidean>(&[q[0], q[1], q[2]])
                .distance
                .sqrt()
        })
        .sum::<f64>()
        / points.len() as f64
}

/// ADD-S (mm) of every pair with the rotations as given (see the module docs).
/// `model_index (B,)` selects the model of each pair; errors as [`ModelSet::add_s`].
pub fn add_s_as_given(set: &ModelSet, model_index: &[i64], pairs: &PosePairs) -> Result<Vec<f64>> {
    let n = pairs.len();
    if model_index.len() != n {
        return Err(GeomError::shape(
            "model_index",
            format!("({n},)"),
            &[model_index.len()],
        ));
    }
    let exact: Vec<bool> = pairs
        .est
        .iter()
        .map(|p| RotationDefect::of(&p.r).orthonormality <= EXACT_TOL)
        .collect();
    let mut out = vec![0.0; n];
    let fast: Vec<usize> = (0..n).filter(|&i| exact[i]).collect();
    if !fast.is_empty() {
        let sub = PosePairs {
            est: fast.iter().map(|&i| pairs.est[i]).collect(),
            gt: fast.iter().map(|&i| pairs.gt[i]).collect(),
        };
        let idx: Vec<i64> = fast.iter().map(|&i| model_index[i]).collect();
        for (k, v) in fast.iter().zip(set.add_s(&idx, &sub)?) {
            out[*k] = v;
        }
    }
    let slow: Vec<usize> = (0..n).filter(|&i| !exact[i]).collect();
    let m = set.len();
    let models = slow
        .iter()
        .map(|&i| {
            let v = model_index[i];
            usize::try_from(v)
                .ok()
                .and_then(|u| set.model(u))
                .ok_or_else(|| {
                    GeomError::invalid(
                        "model_index",
                        format!("value {v} at index {i} is out of range [0, {m})"),
                    )
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let vals: Vec<f64> = slow
        .par_iter()
        .zip(models.par_iter())
        .map(|(&i, model)| add_s_posed(model.points(), &pairs.est[i], &pairs.gt[i]))
        .collect();
    for (k, v) in slow.iter().zip(vals) {
        out[*k] = v;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Model;
    use crate::rotation::matrix_to_row_major;
    use nalgebra::{Rotation3, Unit};

    fn cloud(n: usize) -> Vec<f64> {
        let mut s = 7u64;
        (0..3 * n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                100.0 * (((s >> 11) as f64) / ((1u64 << 53) as f64)) - 50.0
            })
            .collect()
    }

    #[test]
    fn near_rotation_is_scored_as_given() {
        let pts = cloud(400);
        let set = ModelSet::new(vec![Model::new("p", &pts, None).unwrap()]).unwrap();
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, 1.0, 0.1)), 0.4);
        let mut re = matrix_to_row_major(r.matrix());
        re[1] += 8e-3; // defect ~1e-2, as in real BOP files
        let rg = matrix_to_row_major(
            Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 0.2, 0.0)), 0.3)
                .matrix(),
        );
        let (te, tg) = ([3.0, -2.0, 700.0], [0.0, 0.0, 705.0]);
        let both_re = [re, rg].concat();
        let both_rg = [rg, rg].concat();
        let both_te = [te, te].concat();
        let both_tg = [tg, tg].concat();
        let pairs = PosePairs::with_tolerance(&both_re, &both_te, &both_rg, &both_tg, 0.1).unwrap();
        let got = add_s_as_given(&set, &[0, 0], &pairs).unwrap();
        // brute force with the matrices as given
        let v: Vec<Vector3<f64>> = pts
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        for (k, &got_k) in got.iter().enumerate() {
            let (e, g) = (&pairs.est[k], &pairs.gt[k]);
            let brute = v
                .iter()
                .map(|x| {
                    let q = g.r * x + g.t;
                    v.iter()
                        .map(|y| (e.r * y + e.t - q).norm())
                        .fold(f64::INFINITY, f64::min)
                })
                .sum::<f64>()
                / v.len() as f64;
            assert!((got_k - brute).abs() < 1e-9, "{k}: {got_k} vs {brute}");
        }
        assert!(add_s_as_given(&set, &[0, 1], &pairs).is_err());
        assert!(add_s_as_given(&set, &[0], &pairs).is_err());
    }
}
