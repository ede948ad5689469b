//! The per-box path as it was before its speed work (commit adbf14b), kept verbatim (less the
//! functions that path never called): the baseline that `benchmarks/bench_visibility.py` times in the same run, and the reference
//! that the tests compare the fast path with (bit for bit). Only with the `testing` feature
//! (tests, benchmarks, the dev build's `sempose._geom._testing`), never in the wheel.

mod blur;
mod mbd;
mod resize;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod v1;

use super::{
    fill_colour, margin_crop, pixel_boxes, resized_size, BoxMap, ImageView, MbdParams, PixelBox,
};
use crate::error::Result;
use rayon::prelude::*;

/// [`super::visibility_maps`] by the implementation before the speed work (the same values,
/// bit for bit): the baseline that benchmarks time in the same run.
pub fn visibility_maps(
    img: &ImageView<'_>,
    boxes: &[[f64; 4]],
    params: &MbdParams,
) -> Result<Vec<BoxMap>> {
    params.validate()?;
    let pbs = pixel_boxes(img, boxes)?;
    Ok(pbs
        .into_par_iter()
        .map(|pb| box_map(img, pb, params))
        .collect())
}

/// Visibility map of one box (already validated as `pb`) by the previous implementation.
fn box_map(img: &ImageView<'_>, pb: PixelBox, params: &MbdParams) -> BoxMap {
    let (w, h) = (pb.width(), pb.height());
    if (w + 1) * (h + 1) <= params.small_box_area {
        return BoxMap {
            x0: pb.x0,
            y0: pb.y0,
            width: w,
            height: h,
            data: vec![1.0; w * h],
        };
    }
    let mx = (params.margin * w as f64).ceil() as usize;
    let my = (params.margin * h as f64).ceil() as usize;
    let (cw, ch) = (w + 2 * mx, h + 2 * my);
    let fill = fill_colour(params.fill_seed, &pb);
    let crop = margin_crop(img, &pb, mx, my, fill);
    let (rh, rw) = resized_size(ch, cw, params.short_edge);
    let resized = resize::resize_bilinear_u8(&crop, ch, cw, 3, rh, rw);
    let blurred = blur::gaussian_blur_u8(&resized, rh, rw, 3, params.blur_ksize, params.blur_sigma);
    let seeds = mbd::border_seeds(rh, rw, params.seed_step);
    let d = mbd::fast_mbd(
        &blurred,
        rh,
        rw,
        &seeds,
        params.passes,
        params.distance_factor(rh, rw),
    );
    let d32: Vec<f32> = d.iter().map(|&v| v as f32).collect();
    let data = resize::resize_bilinear_f32_window(&d32, rh, rw, ch, cw, my..my + h, mx..mx + w);
    BoxMap {
        x0: pb.x0,
        y0: pb.y0,
        width: w,
        height: h,
        data,
    }
}
