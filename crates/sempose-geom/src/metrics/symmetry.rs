//! Symmetry transformations of an object model, with bop_toolkit semantics
//! (`misc.get_symmetry_transformations`):
//!
//! - discrete set `D` = identity followed by every `symmetries_discrete` entry (4×4, t in mm);
//! - every continuous symmetry `{axis, offset}` is discretised into
//!   `n = ceil(π / max_sym_disc_step)` rotations by `i·2π/n`, `i = 0..n` (identity included),
//!   about the unit axis through `offset`: `R_i`, `t_i = offset − R_i·offset`; the steps of
//!   all continuous symmetries are concatenated into one list `C`;
//! - the result is `{(R_c R_d, R_c t_d + t_c) : d ∈ D, c ∈ C}` in that order (d outer),
//!   or `D` when there is no continuous symmetry. The identity is always the first entry.
//!
//! A symmetry `S = (R_s, t_s)` acts on model points; the symmetric GT pose is
//! `(R_g R_s, R_g t_s + t_g)`.

use crate::error::{check_finite, rows_of, GeomError, Result};
use crate::rotation::RotationDefect;
use nalgebra::{Matrix3, Vector3};

/// Tolerance of the rotation and last-row checks of a symmetry transform (models_info
/// stores them with a few decimals).
pub const SYMMETRY_TOL: f64 = 1e-3;

/// Upper bound on the number of transforms one model may have (memory guard).
pub const MAX_SYMMETRIES: usize = 1_000_000;

/// One symmetry transformation `x ↦ R x + t` of the model frame (t in mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Symmetry {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl Symmetry {
    pub fn identity() -> Self {
        Symmetry {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// Row-major 4×4 (16 values).
    #[rustfmt::skip]
    pub fn to_row_major(&self) -> [f64; 16] {
        let (r, t) = (&self.r, &self.t);
        [
            r[(0, 0)], r[(0, 1)], r[(0, 2)], t[0],
            r[(1, 0)], r[(1, 1)], r[(1, 2)], t[1],
            r[(2, 0)], r[(2, 1)], r[(2, 2)], t[2],
            0.0, 0.0, 0.0, 1.0,
        ]
    }
}

/// Parses and validates `S` row-major 4×4 transforms (`S×16` values), named `name` in errors.
pub fn parse_symmetries(name: &str, data: &[f64]) -> Result<Vec<Symmetry>> {
    let n = rows_of(name, data, 16, "(S, 4, 4)")?;
    if n == 0 {
        return Err(GeomError::Empty {
            name: name.into(),
            got: vec![0, 4, 4],
        });
    }
    if n > MAX_SYMMETRIES {
        return Err(GeomError::invalid(
            name,
            format!("{n} transforms exceed the limit of {MAX_SYMMETRIES}"),
        ));
    }
    check_finite(name, data)?;
    data.chunks_exact(16)
        .enumerate()
        .map(|(i, m)| {
            let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
            let last = [m[12], m[13], m[14], m[15] - 1.0];
            if last.iter().any(|v| v.abs() > SYMMETRY_TOL) {
                return Err(GeomError::degenerate(
                    name,
                    i,
                    format!("last row must be (0, 0, 0, 1), got {:?}", &m[12..16]),
                ));
            }
            let d = RotationDefect::of(&r);
            if !d.within(SYMMETRY_TOL) {
                return Err(GeomError::degenerate(
                    name,
                    i,
                    format!(
                        "upper-left 3×3 is not a rotation ({})",
                        d.describe(SYMMETRY_TOL)
                    ),
                ));
            }
            Ok(Symmetry {
                r,
                t: Vector3::new(m[3], m[7], m[11]),
            })
        })
        .collect()
}

/// Rotation by `angle` (rad) about the unit vector `d` (Rodrigues, as bop_toolkit's
/// `transform.rotation_matrix`).
fn axis_angle(d: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let k = Matrix3::new(0.0, -d[2], d[1], d[2], 0.0, -d[0], -d[1], d[0], 0.0);
    Matrix3::identity() * c + d * d.transpose() * (1.0 - c) + k * s
}

/// Symmetry transforms (`S×16`, row-major 4×4) from `symmetries_discrete` (`D×16`, may be
/// empty), continuous axes (`C×3`) and offsets (`C×3`, mm; may be empty) and the
/// discretisation step (radians; bop_toolkit's default 0.01 gives 315 steps per axis).
pub fn symmetry_transforms(
    discrete: &[f64],
    axes: &[f64],
    offsets: &[f64],
    max_sym_disc_step: f64,
) -> Result<Vec<f64>> {
    let mut disc = vec![Symmetry::identity()];
    if !discrete.is_empty() {
        disc.extend(parse_symmetries("symmetries_discrete", discrete)?);
    }
    let c = rows_of("continuous_axes", axes, 3, "(C, 3)")?;
    let c2 = rows_of("continuous_offsets", offsets, 3, "(C, 3)")?;
    if c2 != c {
        return Err(GeomError::shape(
            "continuous_offsets",
            format!("({c}, 3)"),
            &[c2, 3],
        ));
    }
    check_finite("continuous_axes", axes)?;
    check_finite("continuous_offsets", offsets)?;
    let mut cont: Vec<Symmetry> = Vec::new();
    if c > 0 {
        if !(max_sym_disc_step > 0.0) || !max_sym_disc_step.is_finite() {
            return Err(GeomError::invalid(
                "max_sym_disc_step",
                format!("must be a positive finite number, got {max_sym_disc_step}"),
            ));
        }
        let steps_f = (std::f64::consts::PI / max_sym_disc_step).ceil();
        if steps_f * (c * disc.len()) as f64 > MAX_SYMMETRIES as f64 {
            return Err(GeomError::invalid(
                "max_sym_disc_step",
                format!(
                    "{max_sym_disc_step} gives {steps_f} steps per axis; more than {MAX_SYMMETRIES} transforms in all"
                ),
            ));
        }
        let steps = steps_f as usize;
        let step = 2.0 * std::f64::consts::PI / steps as f64;
        for i in 0..c {
            let a = Vector3::new(axes[3 * i], axes[3 * i + 1], axes[3 * i + 2]);
            let norm = a.norm();
            if !(norm > 1e-12) {
                return Err(GeomError::degenerate(
                    "continuous_axes",
                    i,
                    format!("axis has norm {norm:.3e}"),
                ));
            }
            let d = a / norm;
            let o = Vector3::new(offsets[3 * i], offsets[3 * i + 1], offsets[3 * i + 2]);
            for k in 0..steps {
                let r = axis_angle(&d, k as f64 * step);
                cont.push(Symmetry { r, t: o - r * o });
            }
        }
    }
    let all: Vec<Symmetry> = if cont.is_empty() {
        disc
    } else {
        disc.iter()
            .flat_map(|d| {
                cont.iter().map(move |c| Symmetry {
                    r: c.r * d.r,
                    t: c.r * d.t + c.t,
                })
            })
            .collect()
    };
    Ok(all.iter().flat_map(|s| s.to_row_major()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_only_without_symmetries() {
        let s = symmetry_transforms(&[], &[], &[], 0.01).unwrap();
        assert_eq!(s, Symmetry::identity().to_row_major().to_vec());
    }

    #[test]
    fn continuous_axis_gives_ceil_pi_over_step_rotations() {
        let s = symmetry_transforms(&[], &[0.0, 0.0, 2.0], &[0.0, 0.0, 0.0], 0.01).unwrap();
        assert_eq!(s.len(), 315 * 16);
        assert_eq!(&s[..16], &Symmetry::identity().to_row_major());
        // Second step: rotation by 2π/315 about z.
        let a = 2.0 * std::f64::consts::PI / 315.0;
        assert!((s[16] - a.cos()).abs() < 1e-15 && (s[16 + 4] - a.sin()).abs() < 1e-15);
    }

    #[test]
    fn discrete_times_continuous_and_offsets() {
        let flip = Symmetry {
            r: Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
            t: Vector3::new(0.0, 0.0, 10.0),
        };
        let s = symmetry_transforms(
            &flip.to_row_major(),
            &[0.0, 0.0, 1.0],
            &[5.0, 0.0, 0.0],
            1.0,
        )
        .unwrap();
        assert_eq!(s.len(), 2 * 4 * 16);
        // Half-turn about z through (5,0,0) maps (5,0,0) to itself.
        let half = parse_symmetries("s", &s[2 * 16..3 * 16]).unwrap()[0];
        let p = half.r * Vector3::new(5.0, 0.0, 0.0) + half.t;
        assert!((p - Vector3::new(5.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(symmetry_transforms(&[], &[0.0; 3], &[0.0; 3], 0.01).is_err());
        assert!(symmetry_transforms(&[], &[0.0, 0.0, 1.0], &[0.0; 3], 0.0).is_err());
        assert!(symmetry_transforms(&[], &[0.0, 0.0, 1.0], &[0.0; 3], f64::NAN).is_err());
        assert!(symmetry_transforms(&[], &[0.0, 0.0, 1.0], &[0.0; 3], 1e-9).is_err());
        assert!(symmetry_transforms(&[], &[0.0, 0.0, 1.0], &[], 0.1).is_err());
        assert!(symmetry_transforms(&[2.0; 16], &[], &[], 0.1).is_err());
        assert!(symmetry_transforms(&[1.0; 15], &[], &[], 0.1).is_err());
    }
}
