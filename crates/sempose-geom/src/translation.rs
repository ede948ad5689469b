//! Translation coding ("Conventions" in docs/design.md) and the anchor points of the FCOS
//! levels.
//!
//! Conventions fixed here, used by the label assigner, the torch coder and decoding:
//! - **Anchor point** of feature cell `(i, j)` at stride `s` is the cell centre
//!   `((j + 0.5)·s, (i + 0.5)·s)` in input-image pixels. A level of an `H×W` input has
//!   `ceil(H/s) × ceil(W/s)` cells (what stride-2 3×3/pad-1 convs produce).
//! - **Offsets** `(Δx, Δy)` from the anchor to the projected object origin
//!   `c = K t / t_z` are divided by the stride.
//! - **Depth** is coded as `ln(t_z / 1000 · f_ref / f)`: log-depth in metres, made
//!   focal-invariant by `f = (f_x + f_y)/2` and a reference focal length `f_ref`
//!   (so that a zoomed image and a closer object look alike to the network). With
//!   `f_ref <= 0` the focal normalisation is off: `ln(t_z / 1000)`.
//! - `K` must have zero skew and last row `(0, 0, 1)`; t is in millimetres.
//!
//! Decoding inverts it exactly: `t_z = exp(code)·1000·f/f_ref`,
//! `t_x = (a_x + Δx·s − p_x)·t_z / f_x`, `t_y = (a_y + Δy·s − p_y)·t_z / f_y`.

use crate::error::{check_finite, rows_of, GeomError, Result};
use rayon::prelude::*;

/// Default reference focal length (px) of the depth code.
pub const DEFAULT_FOCAL_REF: f64 = 1000.0;

/// Pinhole intrinsics read from a row-major 3×3 K.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub px: f64,
    pub py: f64,
}

impl Intrinsics {
    /// Validates and reads a row-major K (9 values).
    pub fn from_row_major(k: &[f64], name: &str) -> Result<Self> {
        if k.len() != 9 {
            return Err(GeomError::shape(name, "(3, 3)", &[k.len()]));
        }
        check_finite(name, k)?;
        let (fx, fy) = (k[0], k[4]);
        if !(fx > 0.0 && fy > 0.0) {
            return Err(GeomError::invalid(
                name,
                format!("focal lengths must be positive, got fx={fx}, fy={fy}"),
            ));
        }
        if k[1].abs() > 1e-9 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(GeomError::invalid(
                name,
                format!("expected [[fx,0,px],[0,fy,py],[0,0,1]], got {k:?}"),
            ));
        }
        Ok(Intrinsics {
            fx,
            fy,
            px: k[2],
            py: k[5],
        })
    }

    pub fn focal(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// Projects a camera-frame point (mm) to pixels.
    pub fn project(&self, p: [f64; 3]) -> [f64; 2] {
        [
            self.fx * p[0] / p[2] + self.px,
            self.fy * p[1] / p[2] + self.py,
        ]
    }
}

/// Scale applied to metric depth before the log: `f_ref / f` (or 1 when off).
fn depth_scale(k: &Intrinsics, focal_ref: f64) -> f64 {
    if focal_ref > 0.0 {
        focal_ref / k.focal()
    } else {
        1.0
    }
}

/// Encodes `t` (mm) at `anchor` (px) of a level with `stride` into `[Δx/s, Δy/s, depth code]`.
pub fn encode_translation(
    t: [f64; 3],
    anchor: [f64; 2],
    stride: f64,
    k: &Intrinsics,
    focal_ref: f64,
) -> Option<[f64; 3]> {
    if !(t[2] > 0.0) || !(stride > 0.0) {
        return None;
    }
    let c = k.project(t);
    Some([
        (c[0] - anchor[0]) / stride,
        (c[1] - anchor[1]) / stride,
        (t[2] / 1000.0 * depth_scale(k, focal_ref)).ln(),
    ])
}

/// Inverse of [`encode_translation`].
pub fn decode_translation(
    code: [f64; 3],
    anchor: [f64; 2],
    stride: f64,
    k: &Intrinsics,
    focal_ref: f64,
) -> [f64; 3] {
    let tz = code[2].exp() * 1000.0 / depth_scale(k, focal_ref);
    let cx = anchor[0] + code[0] * stride;
    let cy = anchor[1] + code[1] * stride;
    [(cx - k.px) * tz / k.fx, (cy - k.py) * tz / k.fy, tz]
}

/// Reads one K for all rows (`(3, 3)`, 9 values) or one per row (`(N, 3, 3)`).
pub fn intrinsics_per_row(k: &[f64], n: usize, name: &str) -> Result<Vec<Intrinsics>> {
    if k.len() == 9 {
        let one = Intrinsics::from_row_major(k, name)?;
        return Ok(vec![one; n]);
    }
    if k.len() != 9 * n {
        return Err(GeomError::shape(
            name,
            format!("(3, 3) or ({n}, 3, 3)"),
            &[k.len()],
        ));
    }
    k.chunks_exact(9)
        .map(|c| Intrinsics::from_row_major(c, name))
        .collect()
}

fn check_rows(name: &str, data: &[f64], row: usize, n: usize, expected: &str) -> Result<()> {
    let m = rows_of(name, data, row, expected)?;
    if m != n {
        return Err(GeomError::shape(
            name,
            expected.replace('N', &n.to_string()),
            &[m, row],
        ));
    }
    check_finite(name, data)
}

/// `focal_ref` must be finite (NaN would silently switch the focal normalisation off).
fn check_focal_ref(focal_ref: f64) -> Result<()> {
    if focal_ref.is_finite() {
        Ok(())
    } else {
        Err(GeomError::invalid(
            "focal_ref",
            format!("must be finite, got {focal_ref}"),
        ))
    }
}

/// Batched encode: `t (N,3)` mm, `anchors (N,2)` px, `strides (N,)`, K `(3,3)` or `(N,3,3)`.
/// A row with `t_z <= 0` is an error naming the row.
pub fn encode_translation_batch(
    t: &[f64],
    anchors: &[f64],
    strides: &[f64],
    k: &[f64],
    focal_ref: f64,
) -> Result<Vec<f64>> {
    let n = rows_of("t", t, 3, "(N, 3)")?;
    check_finite("t", t)?;
    check_focal_ref(focal_ref)?;
    check_rows("anchors", anchors, 2, n, "(N, 2)")?;
    check_rows("strides", strides, 1, n, "(N,)")?;
    let ks = intrinsics_per_row(k, n, "K")?;
    let rows: Result<Vec<[f64; 3]>> = (0..n)
        .into_par_iter()
        .map(|i| {
            encode_translation(
                [t[3 * i], t[3 * i + 1], t[3 * i + 2]],
                [anchors[2 * i], anchors[2 * i + 1]],
                strides[i],
                &ks[i],
                focal_ref,
            )
            .ok_or_else(|| {
                GeomError::degenerate(
                    "t",
                    i,
                    format!(
                        "t_z must be > 0 and stride > 0 (t_z={}, stride={})",
                        t[3 * i + 2],
                        strides[i]
                    ),
                )
            })
        })
        .collect();
    Ok(rows?.concat())
}

/// Batched decode: `codes (N,3)`, `anchors (N,2)`, `strides (N,)`, K `(3,3)` or `(N,3,3)` → t `(N,3)` mm.
pub fn decode_translation_batch(
    codes: &[f64],
    anchors: &[f64],
    strides: &[f64],
    k: &[f64],
    focal_ref: f64,
) -> Result<Vec<f64>> {
    let n = rows_of("codes", codes, 3, "(N, 3)")?;
    check_finite("codes", codes)?;
    check_focal_ref(focal_ref)?;
    check_rows("anchors", anchors, 2, n, "(N, 2)")?;
    check_rows("strides", strides, 1, n, "(N,)")?;
    let ks = intrinsics_per_row(k, n, "K")?;
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            decode_translation(
                [codes[3 * i], codes[3 * i + 1], codes[3 * i + 2]],
                [anchors[2 * i], anchors[2 * i + 1]],
                strides[i],
                &ks[i],
                focal_ref,
            )
        })
        .collect::<Vec<_>>()
        .concat())
}

/// Number of cells of a level: `ceil(size / stride)`.
pub fn level_size(size: usize, stride: usize) -> usize {
    size.div_ceil(stride)
}

/// Anchor points `(ceil(H/s)·ceil(W/s), 2)` of one level, row-major over cells (x, y).
pub fn anchor_points(height: usize, width: usize, stride: usize) -> Vec<[f64; 2]> {
    let (h, w) = (level_size(height, stride), level_size(width, stride));
    let s = stride as f64;
    (0..h)
        .flat_map(|i| (0..w).map(move |j| [(j as f64 + 0.5) * s, (i as f64 + 0.5) * s]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics::from_row_major(
            &[
                1066.778, 0.0, 312.9869, 0.0, 1067.487, 241.3109, 0.0, 0.0, 1.0,
            ],
            "K",
        )
        .unwrap()
    }

    #[test]
    fn round_trip() {
        for focal_ref in [0.0, DEFAULT_FOCAL_REF] {
            let t = [-120.5, 33.0, 845.0];
            let code = encode_translation(t, [300.0, 260.0], 16.0, &k(), focal_ref).unwrap();
            let back = decode_translation(code, [300.0, 260.0], 16.0, &k(), focal_ref);
            for a in 0..3 {
                assert!((back[a] - t[a]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn matches_design_formula() {
        let kk = k();
        let code = [0.25, -1.5, (0.9f64).ln()];
        let t = decode_translation(code, [100.0, 50.0], 8.0, &kk, 0.0);
        assert!((t[2] - 900.0).abs() < 1e-9);
        let tx = (100.0 + 0.25 * 8.0 - kk.px) * 900.0 / kk.fx;
        assert!((t[0] - tx).abs() < 1e-9);
    }

    #[test]
    fn bad_intrinsics_and_depth() {
        assert!(Intrinsics::from_row_major(&[0.0; 9], "K").is_err());
        assert!(encode_translation([0.0, 0.0, -5.0], [0.0, 0.0], 8.0, &k(), 0.0).is_none());
        let err = encode_translation_batch(
            &[0.0, 0.0, -5.0],
            &[0.0, 0.0],
            &[8.0],
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            0.0,
        );
        assert!(matches!(err, Err(GeomError::Degenerate { index: 0, .. })));
    }

    #[test]
    fn anchors_are_cell_centres() {
        let a = anchor_points(20, 30, 8);
        assert_eq!(a.len(), 3 * 4);
        assert_eq!(a[0], [4.0, 4.0]);
        assert_eq!(a[1], [12.0, 4.0]);
        assert_eq!(a[4], [4.0, 12.0]);
    }
}
