//! Unit tests of the visibility procedure and its steps.

use super::blur::{gaussian_blur_u8_u32, reflect101};
use super::*;

#[test]
fn kernel_matches_opencv_rule() {
    let k = gaussian_kernel(9, 0.0);
    assert_eq!(
        gaussian_kernel_u8(9, 0.0),
        vec![4, 13, 30, 51, 60, 51, 30, 13, 4]
    );
    assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // σ = 1.7 from the formula quantises to the same 8-bit kernel.
    assert_eq!(gaussian_kernel_u8(9, 1.7), gaussian_kernel_u8(9, 0.0));
    let k11 = gaussian_kernel(11, 0.0);
    let s: f64 = 0.3 * (5.0 - 1.0) + 0.8;
    assert!((k11[5] / k11[4] - (1.0 / (2.0 * s * s)).exp()).abs() < 1e-12);
}

#[test]
fn reflect_101() {
    let idx: Vec<usize> = (-3..8).map(|i| reflect101(i, 5)).collect();
    assert_eq!(idx, vec![3, 2, 1, 0, 1, 2, 3, 4, 3, 2, 1]);
}

#[test]
fn seeds_follow_design() {
    let s = border_seeds(7, 8, 3);
    // top row x = 0, 3, 6, 7; bottom the same; sides y = 1, 4.
    assert_eq!(&s[..4], &[(0, 0), (3, 0), (6, 0), (7, 0)]);
    assert_eq!(&s[4..8], &[(0, 6), (3, 6), (6, 6), (7, 6)]);
    assert_eq!(&s[8..], &[(0, 1), (7, 1), (0, 4), (7, 4)]);
}

#[test]
fn size_factor() {
    let p = MbdParams::default();
    assert!((p.distance_factor(150, 150) - 0.01 / 400.0).abs() < 1e-15);
    assert!((p.distance_factor(150, 1300) - 0.01 / 800.0).abs() < 1e-15);
}

#[test]
fn mbd_constant_image_is_distance_only() {
    let (h, w) = (10, 12);
    let img = vec![77u8; h * w * 3];
    let d = fast_mbd(&img, h, w, &[(0, 0)], 4, 0.5);
    // One seed, no colour barrier: cost = f·‖p − seed‖².
    for y in 0..h {
        for x in 0..w {
            let want = 0.5 * (x * x + y * y) as f64;
            assert!((d[y * w + x] - want).abs() < 1e-12, "{x} {y}");
        }
    }
}

/// Straightforward transcription of step 5 (raster loops, branchy) for comparison.
fn fast_mbd_reference(
    img: &[u8],
    h: usize,
    w: usize,
    seeds: &[(usize, usize)],
    passes: usize,
    f: f64,
) -> Vec<f64> {
    let n = h * w;
    let mut d = vec![255.0f64; n];
    let mut seed: Vec<Option<(i64, i64)>> = vec![None; n];
    let mut hi: Vec<[u8; 3]> = (0..n)
        .map(|p| [img[3 * p], img[3 * p + 1], img[3 * p + 2]])
        .collect();
    let mut lo = hi.clone();
    for &(x, y) in seeds {
        d[y * w + x] = 0.0;
        seed[y * w + x] = Some((x as i64, y as i64));
    }
    for pass in 0..passes {
        let fwd = pass % 2 == 0;
        let ys: Vec<usize> = if fwd {
            (0..h).collect()
        } else {
            (0..h).rev().collect()
        };
        let xs: Vec<usize> = if fwd {
            (0..w).collect()
        } else {
            (0..w).rev().collect()
        };
        let off: [(i64, i64); 2] = if fwd {
            [(0, -1), (-1, 0)]
        } else {
            [(0, 1), (1, 0)]
        };
        for &y in &ys {
            for &x in &xs {
                let p = y * w + x;
                for (ox, oy) in off {
                    let (nx, ny) = (x as i64 + ox, y as i64 + oy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let q = ny as usize * w + nx as usize;
                    let Some((sx, sy)) = seed[q] else { continue };
                    let mut mx = [0u8; 3];
                    let mut mn = [0u8; 3];
                    let mut b = 0u8;
                    for c in 0..3 {
                        mx[c] = hi[q][c].max(img[3 * p + c]);
                        mn[c] = lo[q][c].min(img[3 * p + c]);
                        b = b.max(mx[c] - mn[c]);
                    }
                    let mut cost = b as f64 / 255.0;
                    cost *= cost;
                    cost += f * ((sy - y as i64).pow(2) + (sx - x as i64).pow(2)) as f64;
                    if cost < d[p] {
                        d[p] = cost;
                        seed[p] = Some((sx, sy));
                        hi[p] = mx;
                        lo[p] = mn;
                    }
                }
            }
        }
    }
    d
}

#[test]
fn fast_mbd_matches_reference() {
    for (h, w, seed) in [(37usize, 53usize, 3u64), (60, 41, 9), (5, 150, 1)] {
        let mut z = seed;
        let mut img = vec![0u8; h * w * 3];
        for v in img.iter_mut() {
            z = splitmix64(z);
            *v = (z & 0x3f) as u8 + if (z >> 20) % 7 == 0 { 150 } else { 0 };
        }
        let img = gaussian_blur_u8(&img, h, w, 3, 3, 0.0);
        let seeds = border_seeds(h, w, 3);
        for passes in [1, 2, 3, 4, 5, 8] {
            let a = fast_mbd(&img, h, w, &seeds, passes, 1e-4);
            let b = fast_mbd_reference(&img, h, w, &seeds, passes, 1e-4);
            assert_eq!(a, b, "{h}x{w} passes {passes}");
        }
    }
}

#[test]
fn fast_blur_equals_u32_sums() {
    for (h, w, c, seed) in [
        (37usize, 53usize, 3usize, 5u64),
        (9, 4, 1, 2),
        (150, 150, 3, 8),
    ] {
        let mut z = seed;
        let img: Vec<u8> = (0..h * w * c)
            .map(|_| {
                z = splitmix64(z);
                (z & 0xff) as u8
            })
            .collect();
        for (ksize, sigma) in [(3usize, 0.0), (5, 0.0), (9, 0.0), (7, 2.5), (11, 0.0)] {
            let k = gaussian_kernel_u8(ksize, sigma);
            let a = gaussian_blur_u8(&img, h, w, c, ksize, sigma);
            let b = gaussian_blur_u8_u32(&img, h, w, c, &k);
            assert_eq!(a, b, "{h}x{w}x{c} k{ksize} s{sigma}");
        }
    }
}

#[test]
fn margin_crop_matches_pixelwise() {
    let (ih, iw) = (23usize, 31usize);
    let data: Vec<u8> = (0..ih * iw * 3).map(|i| (i * 7 % 251) as u8).collect();
    let img = ImageView::new(&data, ih, iw, "img").unwrap();
    let fill = [1u8, 2, 3];
    for b in [
        [0.0, 0.0, 10.0, 9.0],
        [20.0, 15.0, 31.0, 23.0],
        [3.0, 4.0, 28.0, 20.0],
        [0.0, 5.0, 31.0, 8.0],
    ] {
        let pb = pixel_box(b, ih, iw, 0).unwrap();
        let (mx, my) = (3usize, 2usize);
        let crop = margin_crop(&img, &pb, mx, my, fill);
        let (cw, ch) = (pb.width() + 2 * mx, pb.height() + 2 * my);
        assert_eq!(crop.len(), cw * ch * 3);
        for cy in 0..ch {
            for cx in 0..cw {
                let (ix, iy) = (
                    pb.x0 as i64 - mx as i64 + cx as i64,
                    pb.y0 as i64 - my as i64 + cy as i64,
                );
                let want = if ix >= 0 && iy >= 0 && (ix as usize) < iw && (iy as usize) < ih {
                    let o = (iy as usize * iw + ix as usize) * 3;
                    [data[o], data[o + 1], data[o + 2]]
                } else {
                    fill
                };
                let o = (cy * cw + cx) * 3;
                assert_eq!(crop[o..o + 3], want, "{b:?} {cx} {cy}");
            }
        }
    }
}

#[test]
fn bright_square_is_visible() {
    let (h, w) = (80, 90);
    let mut img = vec![20u8; h * w * 3];
    for y in 30..50 {
        for x in 30..60 {
            img[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&[220, 200, 210]);
        }
    }
    let view = ImageView::new(&img, h, w, "image").unwrap();
    let maps = visibility_maps(&view, &[[25.0, 25.0, 65.0, 55.0]], &MbdParams::default()).unwrap();
    let m = &maps[0];
    assert_eq!((m.x0, m.y0, m.width, m.height), (25, 25, 40, 30));
    let inside = m.data[(40 - 25) * m.width + (45 - 25)];
    let outside = m.data[2 * m.width + 2];
    assert!(inside > 0.5 && outside < 0.1, "{inside} {outside}");
}

#[test]
fn bad_boxes() {
    let img = vec![0u8; 10 * 10 * 3];
    let view = ImageView::new(&img, 10, 10, "image").unwrap();
    let p = MbdParams::default();
    assert!(matches!(
        visibility_maps(&view, &[[f64::NAN, 0.0, 5.0, 5.0]], &p),
        Err(GeomError::NonFinite { .. })
    ));
    assert!(visibility_maps(&view, &[[5.0, 0.0, 2.0, 5.0]], &p).is_err());
    assert!(visibility_maps(&view, &[[20.0, 20.0, 30.0, 30.0]], &p).is_err());
    assert!(visibility_maps(&view, &[[3.0, 3.0, 3.0, 8.0]], &p).is_err());
    // Partly outside: clipped.
    let m = visibility_maps(&view, &[[-5.0, 2.0, 4.5, 20.0]], &p).unwrap();
    assert_eq!((m[0].x0, m[0].y0, m[0].width, m[0].height), (0, 2, 5, 8));
}
