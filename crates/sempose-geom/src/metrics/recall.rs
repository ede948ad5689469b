//! Recall at thresholds and the two AUC variants (VOCap and mean recall; "Metrics and protocols"
//! in docs/design.md).
//!
//! Errors may be `+inf` (a missed target counts as an error of `+inf`), never NaN or
//! negative. An estimate is correct when its error is **strictly below** the threshold.

use crate::error::{GeomError, Result};

fn check_errors(errors: &[f64]) -> Result<()> {
    if errors.is_empty() {
        return Err(GeomError::Empty {
            name: "errors".into(),
            got: vec![0],
        });
    }
    if let Some(index) = errors.iter().position(|e| !(*e >= 0.0)) {
        return Err(GeomError::invalid(
            "errors",
            format!(
                "must be >= 0 or +inf (missed targets), got {} at index {index}",
                errors[index]
            ),
        ));
    }
    Ok(())
}

fn check_thresholds(name: &str, thresholds: &[f64]) -> Result<()> {
    if thresholds.is_empty() {
        return Err(GeomError::Empty {
            name: name.into(),
            got: vec![0],
        });
    }
    if let Some(index) = thresholds
        .iter()
        .position(|t| !(*t > 0.0) || !t.is_finite())
    {
        return Err(GeomError::invalid(
            name,
            format!(
                "must be positive and finite, got {} at index {index}",
                thresholds[index]
            ),
        ));
    }
    Ok(())
}

/// Fraction of `errors` strictly below each threshold, in `[0, 1]`, one per threshold.
pub fn recall(errors: &[f64], thresholds: &[f64]) -> Result<Vec<f64>> {
    check_errors(errors)?;
    check_thresholds("thresholds", thresholds)?;
    let mut sorted = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    Ok(thresholds
        .iter()
        .map(|&th| sorted.partition_point(|&e| e < th) as f64 / n)
        .collect())
}

/// Mean of [`recall`] over `thresholds`, in `[0, 100]` (GDR-Net's YCB-V "AUC": recalls at
/// 1, 2, …, 10 cm, i.e. thresholds 10, 20, …, 100 mm).
pub fn auc_mean_recall(errors: &[f64], thresholds: &[f64]) -> Result<f64> {
    let r = recall(errors, thresholds)?;
    Ok(100.0 * r.iter().sum::<f64>() / r.len() as f64)
}

/// Area under the accuracy–threshold curve up to `max_error`, in `[0, 100]`
/// (PoseCNN's `VOCap`, the YCB-V AUC of PoseCNN/VOCap papers with `max_error` = 0.1 m).
///
/// Errors above `max_error` become failures; the sorted errors `d_1 ≤ … ≤ d_m` (finite ones)
/// with cumulative accuracy `k/n` are closed by `(0, 0)` and `(max_error, m/n)`, and the
/// curve is integrated as VOCap does: `Σ_i (r_i − r_{i−1})·p_i` over the indices where the
/// recall abscissa changes, divided by `max_error`.
pub fn auc_vocap(errors: &[f64], max_error: f64) -> Result<f64> {
    check_errors(errors)?;
    check_thresholds("max_error", &[max_error])?;
    let n = errors.len() as f64;
    let mut d: Vec<f64> = errors.iter().copied().filter(|&e| e <= max_error).collect();
    if d.is_empty() {
        return Ok(0.0);
    }
    d.sort_by(f64::total_cmp);
    let m = d.len();
    // mrec = [0, d_1..d_m, max]; mpre = [0, 1/n..m/n, m/n] (already monotone).
    let mrec = |i: usize| -> f64 {
        if i == 0 {
            0.0
        } else if i <= m {
            d[i - 1]
        } else {
            max_error
        }
    };
    let mpre = |i: usize| -> f64 { i.min(m) as f64 / n };
    let mut area = 0.0;
    for i in 1..=m + 1 {
        let (a, b) = (mrec(i - 1), mrec(i));
        if a != b {
            area += (b - a) * mpre(i);
        }
    }
    Ok(100.0 * area / max_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recall_is_strictly_below() {
        let r = recall(&[1.0, 2.0, 3.0, f64::INFINITY], &[2.0, 3.5]).unwrap();
        assert_eq!(r, vec![0.25, 0.75]);
    }

    #[test]
    fn vocap_by_hand() {
        // Sorted errors 20, 50 of n = 4 (two failures): 20·1/4 + 30·2/4 + 50·2/4 = 45 over 100.
        let auc = auc_vocap(&[50.0, f64::INFINITY, 20.0, 150.0], 100.0).unwrap();
        assert!((auc - 45.0).abs() < 1e-12);
        assert_eq!(auc_vocap(&[f64::INFINITY], 100.0).unwrap(), 0.0);
        assert!((auc_vocap(&[0.0; 3], 100.0).unwrap() - 100.0).abs() < 1e-12);
    }

    #[test]
    fn mean_recall_and_errors() {
        let th: Vec<f64> = (1..=10).map(|i| 10.0 * i as f64).collect();
        let auc = auc_mean_recall(&[5.0, 55.0], &th).unwrap();
        // Recall 0.5 at 10..50 mm, 1.0 at 60..100 mm.
        assert!((auc - 75.0).abs() < 1e-12);
        assert!(recall(&[f64::NAN], &[1.0]).is_err());
        assert!(recall(&[-1.0], &[1.0]).is_err());
        assert!(recall(&[], &[1.0]).is_err());
        assert!(recall(&[1.0], &[]).is_err());
        assert!(auc_vocap(&[1.0], 0.0).is_err());
    }
}
