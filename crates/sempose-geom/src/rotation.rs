//! Rotation coding: 6D (first two **columns** of R, see "Conventions" in docs/design.md), unit
//! quaternions (scalar first: w, x, y, z), the geodesic angle, and the one rotation-validity
//! rule of the project ([`RotationDefect`], [`check_rotation`], [`first_non_rotation`]) with its
//! tolerances: every check of "is this a rotation?" (metrics, renderer, collision tests,
//! quaternions, and in Python the results files and the evaluator) goes through it.
//!
//! Batched functions take flat row-major buffers: `N×6` for 6D, `N×9` for
//! matrices (row-major 3×3), `N×4` for quaternions, and run over rows with rayon.

use crate::error::{check_finite, rows_of, GeomError, Result};
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

/// Norm below which a 6D column (or the orthogonalised second column) is degenerate.
pub const DEGENERATE_EPS: f64 = 1e-8;

/// Strict tolerance of the rotation check: what the metrics accept by default and what results
/// files are written with. The model-frame k-d tree of ADD-S relies on `R⁻¹ = Rᵀ`.
pub const ROTATION_TOL: f64 = 1e-4;

/// Default tolerance of the evaluation path (real BOP ground truth and result files are
/// orthonormal only to about 1e-2, and bop_toolkit scores them as given).
pub const EVAL_ROTATION_TOL: f64 = 0.1;

/// Tolerance for matrices applied as rigid motions to meshes and hulls (renderer, collision
/// tests): they come from the synthesis code's own rotations, exact to rounding, so a looser
/// matrix is a bug upstream rather than noise in a file.
pub const RIGID_ROTATION_TOL: f64 = 1e-6;

/// How far a 3×3 matrix is from SO(3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationDefect {
    /// `max|RᵀR − I|` over the nine entries.
    pub orthonormality: f64,
    /// `det R`.
    pub det: f64,
}

impl RotationDefect {
    pub fn of(r: &Matrix3<f64>) -> Self {
        RotationDefect {
            orthonormality: (r.transpose() * r - Matrix3::identity()).abs().max(),
            det: r.determinant(),
        }
    }

    /// The rule: `max|RᵀR − I| ≤ tol`, `|det R − 1| ≤ tol` and `det R > 0` (NaN never passes).
    pub fn within(&self, tol: f64) -> bool {
        self.orthonormality <= tol && (self.det - 1.0).abs() <= tol && self.det > 0.0
    }

    /// Why a matrix fails (or passes) the rule at `tol`, in the words of every error message:
    /// `max|R^T R - I| = 0.3, det R = 0.9; tolerance 0.1`.
    pub fn describe(&self, tol: f64) -> String {
        format!(
            "max|R^T R - I| = {}, det R = {}; tolerance {}",
            format_g(self.orthonormality, 3),
            format_g(self.det, 4),
            format_g(tol, 6)
        )
    }
}

/// `Ok` when `r` is a rotation within `tol` ([`RotationDefect::within`]), else a
/// [`GeomError::Degenerate`] naming `name` row `index`: `not a rotation (max|R^T R - I| = …)`.
pub fn check_rotation(r: &Matrix3<f64>, tol: f64, name: &str, index: usize) -> Result<()> {
    let d = RotationDefect::of(r);
    if d.within(tol) {
        Ok(())
    } else {
        Err(GeomError::degenerate(
            name,
            index,
            format!("not a rotation ({})", d.describe(tol)),
        ))
    }
}

/// Largest accepted rotation tolerance: beyond it a matrix may be far from any rotation and
/// still pass (up to 0.5, `|det R − 1| ≤ tol` keeps `det R ≥ 0.5`).
pub const MAX_ROTATION_TOL: f64 = 0.5;

/// Checks a rotation tolerance argument `name`: finite and in `[0, MAX_ROTATION_TOL]`.
pub fn check_tolerance(name: &str, tol: f64) -> Result<()> {
    if tol.is_finite() && (0.0..=MAX_ROTATION_TOL).contains(&tol) {
        Ok(())
    } else {
        Err(GeomError::invalid(
            name,
            format!("must be a finite number in [0, {MAX_ROTATION_TOL}], got {tol}"),
        ))
    }
}

/// The first matrix of `r (N, 3, 3)` (row-major, `N ≥ 0`; NaN/Inf count as "not a rotation")
/// that is not a rotation within `tol`, with [`RotationDefect::describe`]'s reason; `None`
/// when all are.
pub fn first_non_rotation(r: &[f64], tol: f64) -> Result<Option<(usize, String)>> {
    let n = rows_of("R", r, 9, "(N, 3, 3)")?;
    check_tolerance("tol", tol)?;
    Ok((0..n).find_map(|i| {
        let d = RotationDefect::of(&matrix_from_row_major(&r[i * 9..i * 9 + 9]));
        (!d.within(tol)).then(|| (i, d.describe(tol)))
    }))
}

/// `x` as Python's `format(x, f".{sig}g")` writes it (`0.0201`, `1e-05`, `-1`, `nan`): the
/// messages of the core and of the Python layer read the same.
pub fn format_g(x: f64, sig: usize) -> String {
    if !x.is_finite() {
        return if x.is_nan() {
            "nan".into()
        } else if x > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        };
    }
    let sig = sig.max(1);
    // Rounded to `sig` significant digits first: the exponent is the rounded value's.
    let sci = format!("{:.*e}", sig - 1, x);
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let strip = |s: &str| -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s.to_string()
        }
    };
    if exp < -4 || exp >= sig as i32 {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip(mantissa), exp.abs())
    } else {
        let decimals = (sig as i32 - 1 - exp).max(0) as usize;
        strip(&format!("{x:.decimals$}"))
    }
}

/// Layout of a 6D vector: `[a1x, a1y, a1z, a2x, a2y, a2z]` where `a1`, `a2` are
/// the first and second columns of R.
pub fn rot6d_to_matrix(r6: &[f64; 6], name: &str, index: usize) -> Result<Matrix3<f64>> {
    let a1 = Vector3::new(r6[0], r6[1], r6[2]);
    let a2 = Vector3::new(r6[3], r6[4], r6[5]);
    let n1 = a1.norm();
    if !(n1 > DEGENERATE_EPS) {
        return Err(GeomError::degenerate(
            name,
            index,
            format!("first column has norm {n1:.3e}"),
        ));
    }
    let e1 = a1 / n1;
    let u2 = a2 - e1 * e1.dot(&a2);
    let n2 = u2.norm();
    // Relative test: a2 parallel to a1 leaves only rounding noise in u2.
    if !(n2 > DEGENERATE_EPS * a2.norm().max(1.0)) {
        return Err(GeomError::degenerate(
            name,
            index,
            format!("second column is (anti)parallel to the first (residual norm {n2:.3e})"),
        ));
    }
    let e2 = u2 / n2;
    let e3 = e1.cross(&e2);
    Ok(Matrix3::from_columns(&[e1, e2, e3]))
}

pub fn matrix_to_rot6d(r: &Matrix3<f64>) -> [f64; 6] {
    [
        r[(0, 0)],
        r[(1, 0)],
        r[(2, 0)],
        r[(0, 1)],
        r[(1, 1)],
        r[(2, 1)],
    ]
}

/// Row-major 9 floats → matrix.
pub fn matrix_from_row_major(m: &[f64]) -> Matrix3<f64> {
    Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8])
}

/// Matrix → row-major 9 floats.
pub fn matrix_to_row_major(r: &Matrix3<f64>) -> [f64; 9] {
    [
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
    ]
}

/// Geodesic angle (radians) between two rotations: `acos(clip((tr(AᵀB) − 1)/2))`.
pub fn geodesic_angle(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let c = ((a.transpose() * b).trace() - 1.0) / 2.0;
    c.clamp(-1.0, 1.0).acos()
}

/// `(N, 6)` → `(N, 3, 3)`; degenerate rows are an error naming the row.
pub fn rot6d_to_matrix_batch(r6: &[f64], name: &str) -> Result<Vec<f64>> {
    let n = rows_of(name, r6, 6, "(N, 6)")?;
    check_finite(name, r6)?;
    let rows: Result<Vec<[f64; 9]>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut v = [0.0; 6];
            v.copy_from_slice(&r6[i * 6..i * 6 + 6]);
            rot6d_to_matrix(&v, name, i).map(|m| matrix_to_row_major(&m))
        })
        .collect();
    Ok(rows?.concat())
}

/// `(N, 3, 3)` → `(N, 6)`.
pub fn matrix_to_rot6d_batch(r: &[f64], name: &str) -> Result<Vec<f64>> {
    let n = rows_of(name, r, 9, "(N, 3, 3)")?;
    check_finite(name, r)?;
    Ok((0..n)
        .into_par_iter()
        .map(|i| matrix_to_rot6d(&matrix_from_row_major(&r[i * 9..i * 9 + 9])))
        .collect::<Vec<_>>()
        .concat())
}

/// `(N, 4)` quaternions (w, x, y, z; normalised here, zero norm is an error) → `(N, 3, 3)`.
pub fn quaternion_to_matrix_batch(q: &[f64], name: &str) -> Result<Vec<f64>> {
    let n = rows_of(name, q, 4, "(N, 4)")?;
    check_finite(name, q)?;
    let rows: Result<Vec<[f64; 9]>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let s = &q[i * 4..i * 4 + 4];
            let quat = Quaternion::new(s[0], s[1], s[2], s[3]);
            let norm = quat.norm();
            if !(norm > DEGENERATE_EPS) {
                return Err(GeomError::degenerate(
                    name,
                    i,
                    format!("quaternion has norm {norm:.3e}"),
                ));
            }
            let u = UnitQuaternion::from_quaternion(quat);
            Ok(matrix_to_row_major(u.to_rotation_matrix().matrix()))
        })
        .collect();
    Ok(rows?.concat())
}

/// `(N, 3, 3)` rotations → `(N, 4)` unit quaternions (w, x, y, z) with w ≥ 0.
/// Matrices are projected to the nearest rotation first; a matrix that is far from
/// a rotation (tolerance `tol`) is an error.
pub fn matrix_to_quaternion_batch(r: &[f64], name: &str, tol: f64) -> Result<Vec<f64>> {
    let n = rows_of(name, r, 9, "(N, 3, 3)")?;
    check_finite(name, r)?;
    let rows: Result<Vec<[f64; 4]>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let m = matrix_from_row_major(&r[i * 9..i * 9 + 9]);
            check_rotation(&m, tol, name, i)?;
            let u = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
            let mut c = [u.w, u.i, u.j, u.k];
            if c[0] < 0.0 {
                c.iter_mut().for_each(|v| *v = -*v);
            }
            Ok(c)
        })
        .collect();
    Ok(rows?.concat())
}

/// Geodesic angles (radians) between paired rotations `(N, 3, 3)` and `(N, 3, 3)`.
pub fn geodesic_angle_batch(a: &[f64], b: &[f64]) -> Result<Vec<f64>> {
    let n = rows_of("R_a", a, 9, "(N, 3, 3)")?;
    let m = rows_of("R_b", b, 9, "(N, 3, 3)")?;
    if n != m {
        return Err(GeomError::shape("R_b", format!("({n}, 3, 3)"), &[m, 3, 3]));
    }
    check_finite("R_a", a)?;
    check_finite("R_b", b)?;
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            geodesic_angle(
                &matrix_from_row_major(&a[i * 9..i * 9 + 9]),
                &matrix_from_row_major(&b[i * 9..i * 9 + 9]),
            )
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(axis: Vector3<f64>, angle: f64) -> Matrix3<f64> {
        *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix()
    }

    #[test]
    fn six_d_round_trip_uses_columns() {
        let r = rot(Vector3::new(0.3, -1.0, 0.5), 1.1);
        let v = matrix_to_rot6d(&r);
        assert_eq!(v[0], r[(0, 0)]);
        assert_eq!(v[1], r[(1, 0)]);
        let back = rot6d_to_matrix(&v, "r6d", 0).unwrap();
        assert!((back - r).abs().max() < 1e-12);
    }

    #[test]
    fn six_d_orthogonalises() {
        let v = [2.0, 0.0, 0.0, 1.0, 3.0, 0.0];
        let r = rot6d_to_matrix(&v, "r6d", 0).unwrap();
        assert!(RotationDefect::of(&r).within(1e-12));
        assert!((r - Matrix3::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn degenerate_six_d_is_an_error() {
        assert!(matches!(
            rot6d_to_matrix(&[0.0; 6], "r6d", 4),
            Err(GeomError::Degenerate { index: 4, .. })
        ));
        let parallel = [1.0, 2.0, 3.0, -2.0, -4.0, -6.0];
        assert!(rot6d_to_matrix(&parallel, "r6d", 0).is_err());
    }

    #[test]
    fn format_g_matches_python() {
        // Values and expectations from Python's `format(x, ".{sig}g")`.
        for (x, sig, want) in [
            (0.44, 3, "0.44"),
            (0.020_12, 3, "0.0201"),
            (-1.0, 4, "-1"),
            (1e-4, 6, "0.0001"),
            (1e-5, 6, "1e-05"),
            (0.1, 6, "0.1"),
            (0.0, 3, "0"),
            (123_456.0, 3, "1.23e+05"),
            (999.96, 4, "1000"),
            (0.999_96, 4, "1"),
            (2.5e-16, 3, "2.5e-16"),
            (-0.000_123_4, 3, "-0.000123"),
            (f64::NAN, 3, "nan"),
            (f64::NEG_INFINITY, 3, "-inf"),
        ] {
            assert_eq!(format_g(x, sig), want, "{x} .{sig}g");
        }
    }

    #[test]
    fn rotation_rule() {
        let r = rot(Vector3::new(0.2, 1.0, -0.4), 0.7);
        assert!(RotationDefect::of(&r).within(1e-12));
        // A scaled rotation: RᵀR − I = (s² − 1)·I, det = s³.
        let s = 1.01;
        let d = RotationDefect::of(&(r * s));
        assert!((d.orthonormality - (s * s - 1.0)).abs() < 1e-12);
        assert!((d.det - s * s * s).abs() < 1e-12);
        assert!(d.within(0.05) && !d.within(0.02));
        // |det R − 1| alone: orthonormality 0.0201 passes 0.025, det 1.0303 does not.
        assert!(!d.within(0.025));
        // A reflection is orthonormal but never a rotation, whatever the tolerance.
        let flip = r * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!(!RotationDefect::of(&flip).within(0.5));
        let nan = Matrix3::from_element(f64::NAN);
        assert!(!RotationDefect::of(&nan).within(0.5));
        assert_eq!(
            RotationDefect {
                orthonormality: 0.3,
                det: 0.9
            }
            .describe(0.1),
            "max|R^T R - I| = 0.3, det R = 0.9; tolerance 0.1"
        );
        let e = check_rotation(&flip, 0.1, "R_est", 3)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("R_est: degenerate input at row 3: not a rotation (max|R^T R - I| = "),
            "{e}"
        );
        assert!(e.ends_with("det R = -1; tolerance 0.1)"), "{e}");
    }

    #[test]
    fn first_non_rotation_finds_the_first() {
        let good = matrix_to_row_major(&rot(Vector3::new(1.0, 0.0, 1.0), 0.3));
        let mut bad = good;
        bad[0] += 0.3;
        let all: Vec<f64> = [good, good, bad, bad].concat();
        let (i, why) = first_non_rotation(&all, 0.1).unwrap().unwrap();
        assert_eq!(i, 2);
        assert!(why.starts_with("max|R^T R - I| = 0."), "{why}");
        assert!(why.ends_with("; tolerance 0.1"), "{why}");
        assert_eq!(first_non_rotation(&all[..18], 0.1).unwrap(), None);
        assert_eq!(first_non_rotation(&[], 0.1).unwrap(), None);
        assert!(first_non_rotation(&all[..10], 0.1).is_err());
        assert!(first_non_rotation(&all, f64::NAN).is_err());
        assert!(first_non_rotation(&all, 0.6).is_err());
    }

    #[test]
    fn quaternion_round_trip_and_geodesic() {
        let r = rot(Vector3::new(1.0, 2.0, 3.0), 2.5);
        let q = matrix_to_quaternion_batch(&matrix_to_row_major(&r), "R", 1e-6).unwrap();
        assert!(q[0] >= 0.0);
        let back = quaternion_to_matrix_batch(&q, "q").unwrap();
        assert!((matrix_from_row_major(&back) - r).abs().max() < 1e-12);
        let r2 = rot(Vector3::new(1.0, 2.0, 3.0), 2.5 + 0.4);
        assert!((geodesic_angle(&r, &r2) - 0.4).abs() < 1e-9);
    }
}
