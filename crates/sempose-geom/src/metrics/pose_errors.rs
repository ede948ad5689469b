//! Validated batches of pose pairs, per-sample intrinsics, and the pose-only errors
//! (rotation error in degrees, translation error in mm).

use crate::error::{check_finite, rows_of, GeomError, Result};
use crate::rotation::{check_rotation, check_tolerance, matrix_from_row_major, ROTATION_TOL};
use crate::translation::Intrinsics;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// One rigid pose `x ↦ R x + t` (t in mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

/// `B` validated (estimate, ground truth) pose pairs.
#[derive(Debug, Clone)]
pub struct PosePairs {
    pub est: Vec<Pose>,
    pub gt: Vec<Pose>,
}

/// Checks a rotation tolerance argument `rot_tol`: finite and in `[0, 0.5]`.
pub fn check_rotation_tol(tol: f64) -> Result<()> {
    check_tolerance("rot_tol", tol)
}

/// `(B, 3, 3)` rotations, each with `max|RᵀR − I| ≤ tol`, `|det R − 1| ≤ tol` and `det R > 0`.
fn rotations_within(name: &str, r: &[f64], tol: f64) -> Result<Vec<Matrix3<f64>>> {
    let n = rows_of(name, r, 9, "(B, 3, 3)")?;
    if n == 0 {
        return Err(GeomError::Empty {
            name: name.into(),
            got: vec![0, 3, 3],
        });
    }
    check_finite(name, r)?;
    (0..n)
        .map(|i| {
            let m = matrix_from_row_major(&r[i * 9..i * 9 + 9]);
            check_rotation(&m, tol, name, i).map(|()| m)
        })
        .collect()
}

fn translations(name: &str, t: &[f64], n: usize) -> Result<Vec<Vector3<f64>>> {
    let m = rows_of(name, t, 3, "(B, 3)")?;
    if m != n {
        return Err(GeomError::shape(name, format!("({n}, 3)"), &[m, 3]));
    }
    check_finite(name, t)?;
    Ok(t.chunks_exact(3)
        .map(|c| Vector3::new(c[0], c[1], c[2]))
        .collect())
}

/// Paired rotations (estimate, ground truth).
pub type RotationPairs = (Vec<Matrix3<f64>>, Vec<Matrix3<f64>>);

/// Rotations only: validates `R_est (B,3,3)` and `R_gt (B,3,3)` of equal length.
pub fn rotation_pairs(r_est: &[f64], r_gt: &[f64]) -> Result<RotationPairs> {
    rotation_pairs_within(r_est, r_gt, ROTATION_TOL)
}

/// As [`rotation_pairs`] with the rotation tolerance `tol` (see [`PosePairs::with_tolerance`]).
pub fn rotation_pairs_within(r_est: &[f64], r_gt: &[f64], tol: f64) -> Result<RotationPairs> {
    check_rotation_tol(tol)?;
    let re = rotations_within("R_est", r_est, tol)?;
    let rg = rotations_within("R_gt", r_gt, tol)?;
    if re.len() != rg.len() {
        return Err(GeomError::shape(
            "R_gt",
            format!("({}, 3, 3)", re.len()),
            &[rg.len(), 3, 3],
        ));
    }
    Ok((re, rg))
}

impl PosePairs {
    /// Validates `R_est (B,3,3)`, `t_est (B,3)`, `R_gt (B,3,3)`, `t_gt (B,3)`: equal `B ≥ 1`,
    /// finite, rotations within [`ROTATION_TOL`].
    pub fn new(r_est: &[f64], t_est: &[f64], r_gt: &[f64], t_gt: &[f64]) -> Result<Self> {
        Self::with_tolerance(r_est, t_est, r_gt, t_gt, ROTATION_TOL)
    }

    /// As [`PosePairs::new`] but accepts rotations orthonormal only to `tol`
    /// (`max|RᵀR − I| ≤ tol`, `|det R − 1| ≤ tol`, `det R > 0`; `tol` in `[0, 0.5]`): the
    /// evaluation path for real BOP files, whose matrices are orthonormal to about 1e-2.
    /// Such matrices are used as given (bop_toolkit semantics); ADD-S of a non-orthonormal
    /// estimate needs [`super::near::add_s_as_given`] to be exact.
    pub fn with_tolerance(
        r_est: &[f64],
        t_est: &[f64],
        r_gt: &[f64],
        t_gt: &[f64],
        tol: f64,
    ) -> Result<Self> {
        let (re, rg) = rotation_pairs_within(r_est, r_gt, tol)?;
        let n = re.len();
        let te = translations("t_est", t_est, n)?;
        let tg = translations("t_gt", t_gt, n)?;
        Ok(PosePairs {
            est: re.into_iter().zip(te).map(|(r, t)| Pose { r, t }).collect(),
            gt: rg.into_iter().zip(tg).map(|(r, t)| Pose { r, t }).collect(),
        })
    }

    pub fn len(&self) -> usize {
        self.est.len()
    }

    pub fn is_empty(&self) -> bool {
        self.est.is_empty()
    }
}

/// Intrinsics for `n` samples from a row-major `(3,3)` (shared) or `(n,3,3)` buffer.
pub fn intrinsics_for(name: &str, k: &[f64], n: usize) -> Result<Vec<Intrinsics>> {
    if k.len() == 9 && n != 1 {
        let one = Intrinsics::from_row_major(k, name)?;
        return Ok(vec![one; n]);
    }
    let m = rows_of(name, k, 9, "(3, 3) or (B, 3, 3)")?;
    if m != n {
        return Err(GeomError::shape(
            name,
            format!("(3, 3) or ({n}, 3, 3)"),
            &[m, 3, 3],
        ));
    }
    k.chunks_exact(9)
        .enumerate()
        .map(|(i, c)| {
            Intrinsics::from_row_major(c, name).map_err(|e| match e {
                GeomError::Invalid { name, reason } => GeomError::degenerate(&name, i, reason),
                other => other,
            })
        })
        .collect()
}

/// Rotation error in degrees: `acos(clip((tr(R_e R_gᵀ) − 1)/2, −1, 1))`, `(B,)`.
pub fn rotation_error_batch(r_est: &[f64], r_gt: &[f64]) -> Result<Vec<f64>> {
    let (re, rg) = rotation_pairs(r_est, r_gt)?;
    Ok(re
        .par_iter()
        .zip(rg.par_iter())
        .map(|(a, b)| rotation_error_deg(a, b))
        .collect())
}

/// Rotation error in degrees for rotations within `tol` of SO(3), as bop_toolkit's `re`:
/// `acos(clip((tr(R_e R_g⁻¹) − 1)/2, −1, 1))` with the matrices as given.
pub fn rotation_error_batch_within(r_est: &[f64], r_gt: &[f64], tol: f64) -> Result<Vec<f64>> {
    let (re, rg) = rotation_pairs_within(r_est, r_gt, tol)?;
    Ok(re
        .par_iter()
        .zip(rg.par_iter())
        .map(|(a, b)| {
            // det R_g > 1 - tol > 0 was checked, so the inverse exists.
            let inv = b.try_inverse().unwrap_or_else(|| b.transpose());
            let c = 0.5 * ((a * inv).trace() - 1.0);
            c.clamp(-1.0, 1.0).acos().to_degrees()
        })
        .collect())
}

pub fn rotation_error_deg(r_est: &Matrix3<f64>, r_gt: &Matrix3<f64>) -> f64 {
    let c = 0.5 * ((r_est * r_gt.transpose()).trace() - 1.0);
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// Translation error `‖t_e − t_g‖` (mm), `(B,)`.
pub fn translation_error_batch(t_est: &[f64], t_gt: &[f64]) -> Result<Vec<f64>> {
    let n = rows_of("t_est", t_est, 3, "(B, 3)")?;
    if n == 0 {
        return Err(GeomError::Empty {
            name: "t_est".into(),
            got: vec![0, 3],
        });
    }
    check_finite("t_est", t_est)?;
    let te = translations("t_est", t_est, n)?;
    let tg = translations("t_gt", t_gt, n)?;
    Ok(te.iter().zip(&tg).map(|(a, b)| (a - b).norm()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    fn rm(axis: [f64; 3], angle: f64) -> [f64; 9] {
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle);
        crate::rotation::matrix_to_row_major(r.matrix())
    }

    #[test]
    fn rotation_error_is_the_angle_in_degrees() {
        let a = rm([0.2, 1.0, -0.4], 0.3);
        let id = rm([1.0, 0.0, 0.0], 0.0);
        let e = rotation_error_batch(&a, &id).unwrap();
        assert!((e[0] - 0.3f64.to_degrees()).abs() < 1e-9);
    }

    #[test]
    fn non_rotations_and_mismatched_lengths_are_errors() {
        let mut bad = rm([1.0, 0.0, 0.0], 0.1);
        bad[0] = 2.0;
        let id = rm([1.0, 0.0, 0.0], 0.0);
        assert!(matches!(
            rotation_error_batch(&bad, &id),
            Err(GeomError::Degenerate { index: 0, .. })
        ));
        let two = [id, id].concat();
        assert!(matches!(
            rotation_error_batch(&id, &two),
            Err(GeomError::Shape { .. })
        ));
        assert!(matches!(
            translation_error_batch(&[], &[]),
            Err(GeomError::Empty { .. })
        ));
        assert!(PosePairs::new(&id, &[0.0, 0.0], &id, &[0.0; 3]).is_err());
    }

    #[test]
    fn near_rotations_pass_only_with_a_tolerance() {
        let id = rm([1.0, 0.0, 0.0], 0.0);
        let mut near = rm([0.3, 1.0, 0.2], 0.7);
        near[0] += 5e-3;
        let t = [0.0, 0.0, 500.0];
        assert!(PosePairs::new(&near, &t, &id, &t).is_err());
        let p = PosePairs::with_tolerance(&near, &t, &near, &t, 1e-2).unwrap();
        assert_eq!(p.est[0].r[(0, 0)], near[0]); // as given, not projected
        let mut flip = id;
        flip[8] = -1.0; // det = -1
        assert!(PosePairs::with_tolerance(&flip, &t, &id, &t, 0.5).is_err());
        assert!(PosePairs::with_tolerance(&id, &t, &id, &t, f64::NAN).is_err());
        assert!(PosePairs::with_tolerance(&id, &t, &id, &t, 0.6).is_err());
        let e = rotation_error_batch_within(&near, &near, 1e-2).unwrap();
        assert!(e[0].abs() < 1e-6);
    }

    #[test]
    fn intrinsics_broadcast_or_per_sample() {
        let k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0];
        assert_eq!(intrinsics_for("K", &k, 4).unwrap().len(), 4);
        assert!(intrinsics_for("K", &[k, k].concat(), 3).is_err());
        let mut bad = k;
        bad[4] = 0.0;
        assert!(matches!(
            intrinsics_for("K", &[k, bad].concat(), 2),
            Err(GeomError::Degenerate { index: 1, .. })
        ));
    }
}
