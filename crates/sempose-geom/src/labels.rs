//! Positive-sample assignment over the FCOS levels and target encoding (paper Sec. 3.4;
//! "Visibility and labels" in docs/design.md).
//!
//! Points: the anchor points of every level ([`crate::translation::anchor_points`]: cell
//! centres, `ceil(H/s) × ceil(W/s)` cells), concatenated in level order, row-major within a
//! level; `P = Σ_l ceil(H/s_l)·ceil(W/s_l)`.
//!
//! Rules:
//! - Boxes `(x1, y1, x2, y2)` px (the amodal `bbox_obj`) are clipped to `[0, W] × [0, H]`.
//!   A box with no area left after clipping (entirely outside the image) gets no positive;
//!   NaN/Inf or `x2 < x1` / `y2 < y1` is an error naming `boxes[g]`.
//! - A point is a candidate of a box at level `l` if it is strictly inside the box
//!   (`l, t, r, b > 0`) and `lo_l <= max(l, t, r, b) <= hi_l` (ranges `(−1, 64), (64, 128),
//!   (128, 256), (256, 512), (512, ∞)`, inclusive as mmdetection's FCOS).
//! - Boxes are processed from the smallest clipped area to the largest (ties: lower index
//!   first); a point that became a positive of a smaller box is not available to a larger
//!   one (points a smaller box rejected as invisible stay available).
//! - `visible_mbd` / `visible_mask`: of the box's available candidates keep those with
//!   `P(c) = V̄(c) / max V̄ > threshold` (0.25), `V̄(c)` the mean of the box's visibility map
//!   over the cell's pixels (`[j·s, (j+1)·s) × [i·s, (i+1)·s)` clipped to the image; the map is
//!   zero outside its [`BoxMap`] rectangle); the max runs over the box's available candidates.
//!   `center`: FCOS centre sampling, candidates whose anchor is also strictly inside the box
//!   `centre ± center_radius·s` (intersected with the box).
//! - Never lose a GT: a box whose rule keeps nothing gets its best candidate (highest `V̄`,
//!   then nearest the box centre); a box with no available candidate at all (smaller than
//!   the cell spacing, or all taken) gets the available cell nearest its centre on the level
//!   whose range holds `max(w, h)/2`. Such a fallback point may lie outside a tiny box, so its
//!   `l, t, r, b` can be negative.
//!
//! Targets per positive point `p` of GT `g` at a level with stride `s`: `gt_index = g`,
//! `labels = label_g`, `box_targets = (l, t, r, b)/s` (to the clipped box), `rot6d =`
//! [`crate::rotation::matrix_to_rot6d`]`(R_g)`, `trans =`
//! [`crate::translation::encode_translation`]`(t_g, anchor, s, K, focal_ref)`; negatives have
//! `gt_index = labels = −1` and zero targets.

use crate::error::{check_finite, GeomError, Result};
use crate::rotation::{matrix_from_row_major, matrix_to_rot6d};
use crate::translation::{encode_translation, level_size, Intrinsics};
use crate::visibility::BoxMap;
use rayon::prelude::*;

/// Strides of the FCOS levels P3–P7.
pub const DEFAULT_STRIDES: [usize; 5] = [8, 16, 32, 64, 128];
/// Regress ranges of `max(l, t, r, b)` (px) per level.
pub const DEFAULT_REGRESS_RANGES: [(f64, f64); 5] = [
    (-1.0, 64.0),
    (64.0, 128.0),
    (128.0, 256.0),
    (256.0, 512.0),
    (512.0, f64::INFINITY),
];
/// Visibility ratio `P(c)` a cell must exceed to be kept.
pub const DEFAULT_THRESHOLD: f64 = 0.25;
/// Centre-sampling radius in strides (strategy `center`).
pub const DEFAULT_CENTER_RADIUS: f64 = 1.5;

/// Positive-sample strategy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Visible cells from the minimum-barrier visibility maps (paper default).
    VisibleMbd,
    /// Visible cells from the annotated visible masks (BOP `mask_visib`).
    VisibleMask,
    /// FCOS centre sampling (ablation E0).
    Center,
}

impl Strategy {
    pub const NAMES: [&'static str; 3] = ["visible_mbd", "visible_mask", "center"];

    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "visible_mbd" => Ok(Strategy::VisibleMbd),
            "visible_mask" => Ok(Strategy::VisibleMask),
            "center" => Ok(Strategy::Center),
            _ => Err(GeomError::invalid(
                "strategy",
                format!("expected one of {:?}, got {s:?}", Self::NAMES),
            )),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Strategy::VisibleMbd => "visible_mbd",
            Strategy::VisibleMask => "visible_mask",
            Strategy::Center => "center",
        }
    }

    /// Whether the strategy needs one visibility map per GT.
    pub fn needs_visibility(&self) -> bool {
        !matches!(self, Strategy::Center)
    }
}

/// Constants of the assignment (`Default`: the `DEFAULT_*` constants, the values of the module
/// docs).
#[derive(Debug, Clone, PartialEq)]
pub struct AssignParams {
    pub strides: Vec<usize>,
    pub regress_ranges: Vec<(f64, f64)>,
    pub threshold: f64,
    pub center_radius: f64,
    pub focal_ref: f64,
}

impl Default for AssignParams {
    fn default() -> Self {
        AssignParams {
            strides: DEFAULT_STRIDES.to_vec(),
            regress_ranges: DEFAULT_REGRESS_RANGES.to_vec(),
            threshold: DEFAULT_THRESHOLD,
            center_radius: DEFAULT_CENTER_RADIUS,
            focal_ref: crate::translation::DEFAULT_FOCAL_REF,
        }
    }
}

impl AssignParams {
    pub fn validate(&self) -> Result<()> {
        if self.strides.is_empty() || self.strides.contains(&0) {
            return Err(GeomError::invalid(
                "strides",
                format!("expected positive strides, got {:?}", self.strides),
            ));
        }
        if self.regress_ranges.len() != self.strides.len() {
            return Err(GeomError::invalid(
                "regress_ranges",
                format!(
                    "expected one (lo, hi) per stride ({}), got {}",
                    self.strides.len(),
                    self.regress_ranges.len()
                ),
            ));
        }
        if let Some((i, r)) = self
            .regress_ranges
            .iter()
            .enumerate()
            .find(|(_, r)| r.0.is_nan() || r.1.is_nan() || r.1 < r.0)
        {
            return Err(GeomError::invalid(
                "regress_ranges",
                format!("range {i} must satisfy lo <= hi, got {r:?}"),
            ));
        }
        if !self.threshold.is_finite() {
            return Err(GeomError::invalid("threshold", "must be finite"));
        }
        if !(self.center_radius.is_finite() && self.center_radius > 0.0) {
            return Err(GeomError::invalid(
                "center_radius",
                format!("must be finite and > 0, got {}", self.center_radius),
            ));
        }
        if !self.focal_ref.is_finite() {
            return Err(GeomError::invalid("focal_ref", "must be finite"));
        }
        Ok(())
    }
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// `(x1, y1, x2, y2)` px.
    pub bbox: [f64; 4],
    /// Class index.
    pub label: i64,
    /// Row-major `R` (model → camera).
    pub rotation: [f64; 9],
    /// `t` in mm.
    pub translation: [f64; 3],
}

/// Per-point targets of one image (see the module docs); flat row-major buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    pub num_points: usize,
    pub gt_index: Vec<i64>,
    pub labels: Vec<i64>,
    /// `(P, 4)`.
    pub box_targets: Vec<f32>,
    /// `(P, 6)`.
    pub rot6d: Vec<f32>,
    /// `(P, 3)`.
    pub trans: Vec<f32>,
    /// `(P, 2)` anchor `(x, y)` px.
    pub anchors: Vec<f32>,
    /// `(P,)`.
    pub strides: Vec<f32>,
}

#[derive(Clone, Copy)]
struct Level {
    stride: usize,
    rows: usize,
    cols: usize,
    offset: usize,
    lo: f64,
    hi: f64,
}

fn levels(height: usize, width: usize, params: &AssignParams) -> (Vec<Level>, usize) {
    let mut offset = 0;
    let lv = params
        .strides
        .iter()
        .zip(&params.regress_ranges)
        .map(|(&s, &(lo, hi))| {
            let l = Level {
                stride: s,
                rows: level_size(height, s),
                cols: level_size(width, s),
                offset,
                lo,
                hi,
            };
            offset += l.rows * l.cols;
            l
        })
        .collect();
    (lv, offset)
}

/// Number of points `P` of an image over the levels of `strides`.
pub fn num_points(height: usize, width: usize, strides: &[usize]) -> usize {
    strides
        .iter()
        .map(|&s| level_size(height, s) * level_size(width, s))
        .sum()
}

/// Summed-area table of a [`BoxMap`] for the mean over cell rectangles.
struct Integral<'a> {
    map: &'a BoxMap,
    sums: Vec<f64>,
}

impl<'a> Integral<'a> {
    fn new(map: &'a BoxMap) -> Self {
        let (w, h) = (map.width, map.height);
        let mut sums = vec![0.0f64; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0.0f64;
            for x in 0..w {
                row += map.data[y * w + x] as f64;
                sums[(y + 1) * (w + 1) + x + 1] = sums[y * (w + 1) + x + 1] + row;
            }
        }
        Integral { map, sums }
    }

    /// Sum of the map over image pixels `[x0, x1) × [y0, y1)` (zero outside the map).
    fn sum(&self, x0: usize, y0: usize, x1: usize, y1: usize) -> f64 {
        let m = self.map;
        let cx0 = x0.max(m.x0).min(m.x0 + m.width) - m.x0;
        let cx1 = x1.max(m.x0).min(m.x0 + m.width) - m.x0;
        let cy0 = y0.max(m.y0).min(m.y0 + m.height) - m.y0;
        let cy1 = y1.max(m.y0).min(m.y0 + m.height) - m.y0;
        if cx1 <= cx0 || cy1 <= cy0 {
            return 0.0;
        }
        let w1 = m.width + 1;
        self.sums[cy1 * w1 + cx1] - self.sums[cy0 * w1 + cx1] - self.sums[cy1 * w1 + cx0]
            + self.sums[cy0 * w1 + cx0]
    }
}

#[derive(Clone, Copy)]
struct Candidate {
    point: usize,
    level: usize,
    ltrb: [f64; 4],
    score: f64,
    centre_dist: f64,
}

/// Checks and clips a box; `Ok(None)` when nothing of it is inside the image.
fn clip_box(b: [f64; 4], height: usize, width: usize, g: usize) -> Result<Option<[f64; 4]>> {
    let name = format!("boxes[{g}]");
    if let Some(i) = b.iter().position(|v| !v.is_finite()) {
        return Err(GeomError::NonFinite {
            name,
            index: g * 4 + i,
        });
    }
    if b[2] < b[0] || b[3] < b[1] {
        return Err(GeomError::invalid(
            &name,
            format!("expected x1 <= x2 and y1 <= y2 (x1, y1, x2, y2 px), got {b:?}"),
        ));
    }
    let (w, h) = (width as f64, height as f64);
    let c = [
        b[0].clamp(0.0, w),
        b[1].clamp(0.0, h),
        b[2].clamp(0.0, w),
        b[3].clamp(0.0, h),
    ];
    if c[2] <= c[0] || c[3] <= c[1] {
        return Ok(None);
    }
    Ok(Some(c))
}

/// Assigns positives and encodes targets for one `height × width` image (module docs).
/// `k` is the row-major 3×3 K; `visibility` holds one map per GT (required by the
/// `visible_*` strategies, ignored by `center`).
pub fn assign_targets(
    height: usize,
    width: usize,
    gts: &[GroundTruth],
    k: &[f64],
    strategy: Strategy,
    visibility: Option<&[BoxMap]>,
    params: &AssignParams,
) -> Result<Targets> {
    if height == 0 || width == 0 {
        return Err(GeomError::invalid(
            "image_size",
            format!("height and width must be positive, got ({height}, {width})"),
        ));
    }
    params.validate()?;
    let kk = Intrinsics::from_row_major(k, "K")?;
    let maps = if strategy.needs_visibility() {
        let v = visibility.ok_or_else(|| {
            GeomError::invalid(
                "visibility",
                format!(
                    "strategy {:?} needs one visibility map per GT",
                    strategy.name()
                ),
            )
        })?;
        if v.len() != gts.len() {
            return Err(GeomError::invalid(
                "visibility",
                format!("expected {} maps (one per GT), got {}", gts.len(), v.len()),
            ));
        }
        for (g, m) in v.iter().enumerate() {
            m.validate(&format!("visibility[{g}]"))?;
        }
        Some(v)
    } else {
        None
    };
    // Validate every GT first (errors name the GT).
    let mut clipped = Vec::with_capacity(gts.len());
    let mut rot6 = Vec::with_capacity(gts.len());
    for (g, gt) in gts.iter().enumerate() {
        clipped.push(clip_box(gt.bbox, height, width, g)?);
        check_finite(&format!("R[{g}]"), &gt.rotation)?;
        check_finite(&format!("t[{g}]"), &gt.translation)?;
        if !(gt.translation[2] > 0.0) {
            return Err(GeomError::degenerate(
                "t",
                g,
                format!("t_z must be > 0 mm, got {}", gt.translation[2]),
            ));
        }
        rot6.push(matrix_to_rot6d(&matrix_from_row_major(&gt.rotation)));
    }

    let (lv, n) = levels(height, width, params);
    let mut t = Targets {
        num_points: n,
        gt_index: vec![-1; n],
        labels: vec![-1; n],
        box_targets: vec![0.0; 4 * n],
        rot6d: vec![0.0; 6 * n],
        trans: vec![0.0; 3 * n],
        anchors: vec![0.0; 2 * n],
        strides: vec![0.0; n],
    };
    for l in &lv {
        let s = l.stride as f64;
        for i in 0..l.rows {
            for j in 0..l.cols {
                let p = l.offset + i * l.cols + j;
                t.anchors[2 * p] = ((j as f64 + 0.5) * s) as f32;
                t.anchors[2 * p + 1] = ((i as f64 + 0.5) * s) as f32;
                t.strides[p] = s as f32;
            }
        }
    }

    // Smallest clipped area first; stable, so ties keep GT order.
    let mut order: Vec<usize> = (0..gts.len()).filter(|&g| clipped[g].is_some()).collect();
    let area = |g: usize| {
        let b = clipped[g].unwrap_or([0.0; 4]);
        (b[2] - b[0]) * (b[3] - b[1])
    };
    order.sort_by(|&a, &b| area(a).total_cmp(&area(b)));

    let mut positives: Vec<(usize, usize, [f64; 4])> = Vec::new();
    for &g in &order {
        let Some(b) = clipped[g] else { continue };
        let (cx, cy) = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]));
        let integral = maps.map(|m| Integral::new(&m[g]));
        let mut cands: Vec<Candidate> = Vec::new();
        for (li, l) in lv.iter().enumerate() {
            let s = l.stride as f64;
            let j0 = ((b[0] / s - 0.5).floor().max(0.0)) as usize;
            let j1 = ((b[2] / s - 0.5).ceil().max(0.0) as usize + 1).min(l.cols);
            let i0 = ((b[1] / s - 0.5).floor().max(0.0)) as usize;
            let i1 = ((b[3] / s - 0.5).ceil().max(0.0) as usize + 1).min(l.rows);
            for i in i0..i1 {
                let ay = (i as f64 + 0.5) * s;
                for j in j0..j1 {
                    let ax = (j as f64 + 0.5) * s;
                    let ltrb = [ax - b[0], ay - b[1], b[2] - ax, b[3] - ay];
                    if !(ltrb.iter().all(|&v| v > 0.0)) {
                        continue;
                    }
                    let m = ltrb.iter().fold(f64::MIN, |a, &v| a.max(v));
                    if !(m >= l.lo && m <= l.hi) {
                        continue;
                    }
                    if strategy == Strategy::Center {
                        let r = params.center_radius * s;
                        let (x0, y0) = ((cx - r).max(b[0]), (cy - r).max(b[1]));
                        let (x1, y1) = ((cx + r).min(b[2]), (cy + r).min(b[3]));
                        if !(ax > x0 && ax < x1 && ay > y0 && ay < y1) {
                            continue;
                        }
                    }
                    let p = l.offset + i * l.cols + j;
                    if t.gt_index[p] >= 0 {
                        continue;
                    }
                    let score = match &integral {
                        Some(ig) => {
                            let (px0, py0) = (j * l.stride, i * l.stride);
                            let px1 = ((j + 1) * l.stride).min(width);
                            let py1 = ((i + 1) * l.stride).min(height);
                            let count = ((px1 - px0) * (py1 - py0)) as f64;
                            ig.sum(px0, py0, px1, py1) / count
                        }
                        None => 1.0,
                    };
                    cands.push(Candidate {
                        point: p,
                        level: li,
                        ltrb,
                        score,
                        centre_dist: ((ax - cx) / s).powi(2) + ((ay - cy) / s).powi(2),
                    });
                }
            }
        }
        let before = positives.len();
        if !cands.is_empty() {
            if strategy.needs_visibility() {
                let vmax = cands.iter().fold(f64::MIN, |a, c| a.max(c.score));
                if vmax > 0.0 {
                    for c in &cands {
                        if c.score / vmax > params.threshold {
                            positives.push((c.point, c.level, c.ltrb));
                        }
                    }
                }
                if positives.len() == before {
                    // Best cell: highest V̄, then nearest the centre, then first.
                    let best = cands.iter().fold(None::<&Candidate>, |a, c| match a {
                        None => Some(c),
                        Some(a)
                            if c.score > a.score
                                || (c.score == a.score && c.centre_dist < a.centre_dist) =>
                        {
                            Some(c)
                        }
                        keep => keep,
                    });
                    if let Some(c) = best {
                        positives.push((c.point, c.level, c.ltrb));
                    }
                }
            } else {
                positives.extend(cands.iter().map(|c| (c.point, c.level, c.ltrb)));
            }
        } else if let Some((p, li)) = fallback_point(&lv, &t.gt_index, b) {
            let l = &lv[li];
            let q = p - l.offset;
            let s = l.stride as f64;
            let (ax, ay) = (
                ((q % l.cols) as f64 + 0.5) * s,
                ((q / l.cols) as f64 + 0.5) * s,
            );
            positives.push((p, li, [ax - b[0], ay - b[1], b[2] - ax, b[3] - ay]));
        }
        for &(p, _, _) in &positives[before..] {
            t.gt_index[p] = g as i64;
        }
    }

    // Encode the targets of the positives.
    for &(p, li, ltrb) in &positives {
        let g = t.gt_index[p] as usize;
        let gt = &gts[g];
        let s = lv[li].stride as f64;
        t.labels[p] = gt.label;
        for (d, v) in t.box_targets[4 * p..4 * p + 4].iter_mut().zip(ltrb) {
            *d = (v / s) as f32;
        }
        for (d, v) in t.rot6d[6 * p..6 * p + 6].iter_mut().zip(rot6[g]) {
            *d = v as f32;
        }
        let anchor = [t.anchors[2 * p] as f64, t.anchors[2 * p + 1] as f64];
        let code = encode_translation(gt.translation, anchor, s, &kk, params.focal_ref)
            .ok_or_else(|| GeomError::degenerate("t", g, "t_z must be > 0 mm"))?;
        for (d, v) in t.trans[3 * p..3 * p + 3].iter_mut().zip(code) {
            *d = v as f32;
        }
    }
    Ok(t)
}

/// The available point nearest the box centre on the level whose range holds
/// `max(w, h)/2` (then the other levels, nearest first).
fn fallback_point(lv: &[Level], taken: &[i64], b: [f64; 4]) -> Option<(usize, usize)> {
    let half = 0.5 * (b[2] - b[0]).max(b[3] - b[1]);
    let preferred = lv
        .iter()
        .position(|l| half >= l.lo && half <= l.hi)
        .unwrap_or(if half < lv[0].lo { 0 } else { lv.len() - 1 });
    let mut level_order: Vec<usize> = (0..lv.len()).collect();
    level_order.sort_by_key(|&li| (li as i64 - preferred as i64).abs());
    let (cx, cy) = (0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3]));
    for li in level_order {
        let l = &lv[li];
        let s = l.stride as f64;
        let mut best: Option<(f64, usize)> = None;
        for i in 0..l.rows {
            for j in 0..l.cols {
                let p = l.offset + i * l.cols + j;
                if taken[p] >= 0 {
                    continue;
                }
                let d = ((j as f64 + 0.5) * s - cx).powi(2) + ((i as f64 + 0.5) * s - cy).powi(2);
                if best.map_or(true, |(bd, _)| d < bd) {
                    best = Some((d, p));
                }
            }
        }
        if let Some((_, p)) = best {
            return Some((p, li));
        }
    }
    None
}

/// One image of [`assign_targets_batch`].
pub struct ImageGts<'a> {
    pub height: usize,
    pub width: usize,
    pub gts: Vec<GroundTruth>,
    pub k: Vec<f64>,
    pub visibility: Option<&'a [BoxMap]>,
}

/// [`assign_targets`] over many images in parallel (rayon); errors name the image.
pub fn assign_targets_batch(
    images: &[ImageGts<'_>],
    strategy: Strategy,
    params: &AssignParams,
) -> Result<Vec<Targets>> {
    images
        .par_iter()
        .enumerate()
        .map(|(i, im)| {
            assign_targets(
                im.height,
                im.width,
                &im.gts,
                &im.k,
                strategy,
                im.visibility,
                params,
            )
            .map_err(|e| GeomError::invalid(&format!("images[{i}]"), e.to_string()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: [f64; 9] = [500.0, 0.0, 160.0, 0.0, 500.0, 120.0, 0.0, 0.0, 1.0];
    const I3: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

    fn gt(b: [f64; 4], label: i64) -> GroundTruth {
        GroundTruth {
            bbox: b,
            label,
            rotation: I3,
            translation: [10.0, -5.0, 800.0],
        }
    }

    fn ones(b: [usize; 4]) -> BoxMap {
        BoxMap {
            x0: b[0],
            y0: b[1],
            width: b[2] - b[0],
            height: b[3] - b[1],
            data: vec![1.0; (b[2] - b[0]) * (b[3] - b[1])],
        }
    }

    #[test]
    fn layout_and_counts() {
        let t = assign_targets(
            240,
            320,
            &[],
            &K,
            Strategy::Center,
            None,
            &AssignParams::default(),
        )
        .unwrap();
        assert_eq!(t.num_points, 30 * 40 + 15 * 20 + 8 * 10 + 4 * 5 + 2 * 3);
        assert_eq!(&t.anchors[..4], &[4.0, 4.0, 12.0, 4.0]);
        assert!(t.gt_index.iter().all(|&g| g == -1));
        assert_eq!(t.strides[30 * 40], 16.0);
    }

    #[test]
    fn smaller_box_wins_overlap_and_targets_encode() {
        let gts = [
            gt([10.0, 10.0, 100.0, 100.0], 3),
            gt([40.0, 40.0, 90.0, 90.0], 5),
        ];
        let t = assign_targets(
            240,
            320,
            &gts,
            &K,
            Strategy::Center,
            None,
            &AssignParams::default(),
        )
        .unwrap();
        // P3 point (j=7, i=7) anchor (60, 60): inside both, the smaller box (1) takes it.
        let p = 7 * 40 + 7;
        assert_eq!(t.gt_index[p], 1);
        assert_eq!(t.labels[p], 5);
        let bt = &t.box_targets[4 * p..4 * p + 4];
        assert_eq!(bt, &[20.0 / 8.0, 20.0 / 8.0, 30.0 / 8.0, 30.0 / 8.0]);
        assert_eq!(&t.rot6d[6 * p..6 * p + 6], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        let want = encode_translation(
            [10.0, -5.0, 800.0],
            [60.0, 60.0],
            8.0,
            &Intrinsics::from_row_major(&K, "K").unwrap(),
            crate::translation::DEFAULT_FOCAL_REF,
        )
        .unwrap();
        for (got, w) in t.trans[3 * p..3 * p + 3].iter().zip(want) {
            assert!((*got as f64 - w).abs() < 1e-6);
        }
        assert!(t.gt_index.contains(&0));
    }

    #[test]
    fn visibility_threshold_selects_visible_half() {
        // Box 0..64 × 0..64; visible only on its left half.
        let b = [0.0, 0.0, 64.0, 64.0];
        let mut m = ones([0, 0, 64, 64]);
        for y in 0..64 {
            for x in 32..64 {
                m.data[y * 64 + x] = 0.0;
            }
        }
        let t = assign_targets(
            128,
            128,
            &[gt(b, 0)],
            &K,
            Strategy::VisibleMbd,
            Some(&[m]),
            &AssignParams::default(),
        )
        .unwrap();
        let pos: Vec<usize> = (0..t.num_points).filter(|&p| t.gt_index[p] == 0).collect();
        assert!(!pos.is_empty());
        assert!(pos.iter().all(|&p| t.anchors[2 * p] < 32.0));
    }

    #[test]
    fn never_lose_a_gt() {
        // Tiny box between anchors, and an invisible box.
        let gts = [gt([1.0, 1.0, 3.0, 3.0], 0), gt([50.0, 50.0, 90.0, 90.0], 1)];
        let mut zero = ones([50, 50, 90, 90]);
        zero.data.iter_mut().for_each(|v| *v = 0.0);
        let maps = [ones([1, 1, 3, 3]), zero];
        let t = assign_targets(
            128,
            128,
            &gts,
            &K,
            Strategy::VisibleMask,
            Some(&maps),
            &AssignParams::default(),
        )
        .unwrap();
        for g in 0..2 {
            assert_eq!(t.gt_index.iter().filter(|&&v| v == g).count(), 1, "gt {g}");
        }
    }

    #[test]
    fn bad_input() {
        let p = AssignParams::default();
        let nan = [gt([f64::NAN, 0.0, 5.0, 5.0], 0)];
        assert!(assign_targets(64, 64, &nan, &K, Strategy::Center, None, &p).is_err());
        let flipped = [gt([5.0, 0.0, 1.0, 5.0], 0)];
        assert!(assign_targets(64, 64, &flipped, &K, Strategy::Center, None, &p).is_err());
        let outside = [gt([100.0, 100.0, 120.0, 120.0], 0)];
        let t = assign_targets(64, 64, &outside, &K, Strategy::Center, None, &p).unwrap();
        assert!(t.gt_index.iter().all(|&g| g == -1));
        assert!(assign_targets(64, 64, &outside, &K, Strategy::VisibleMbd, None, &p).is_err());
        let mut behind = gt([1.0, 1.0, 30.0, 30.0], 0);
        behind.translation[2] = -1.0;
        assert!(assign_targets(64, 64, &[behind], &K, Strategy::Center, None, &p).is_err());
    }
}
