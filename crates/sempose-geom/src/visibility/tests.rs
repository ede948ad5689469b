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

/// Timing of the stages of one 200×200 box, the baseline's and the current ones (`cargo test --release -p sempose-geom
/// bench_box_stages -- --ignored --nocapture`); not an assertion.
#[test]
#[ignore]
fn bench_box_stages() {
    let (ih, iw) = (480usize, 640usize);
    let mut z = 7u64;
    let mut raw = vec![0u8; ih * iw * 3];
    for v in raw.iter_mut() {
        z = splitmix64(z);
        *v = (z & 0xff) as u8;
    }
    let img = gaussian_blur_u8(&raw, ih, iw, 3, 9, 0.0);
    let view = ImageView::new(&img, ih, iw, "img").unwrap();
    let params = MbdParams::default();
    let pb = pixel_box([100.0, 100.0, 300.0, 300.0], ih, iw, 0).unwrap();
    let crop = gaussian_blur_u8(&raw[..220 * 220 * 3], 220, 220, 3, 9, 0.0);
    // Minimum over batches of the mean time per call: robust to other load on the machine.
    let time = |name: &str, f: &mut dyn FnMut()| {
        f();
        let mut best = f64::INFINITY;
        for _ in 0..30 {
            let t = std::time::Instant::now();
            for _ in 0..10 {
                f();
            }
            best = best.min(t.elapsed().as_secs_f64() / 10.0 * 1e3);
        }
        println!("{name}: {best:.4} ms");
    };
    let resized = resize_bilinear_u8(&crop, 220, 220, 3, 150, 150);
    let blurred = gaussian_blur_u8(&resized, 150, 150, 3, 9, 0.0);
    let seeds = border_seeds(150, 150, 3);
    let d64 = fast_mbd(&blurred, 150, 150, &seeds, 4, 0.1 * 0.1 / 400.0);
    let d: Vec<f32> = d64.iter().map(|&v| v as f32).collect();
    time("baseline resize u8", &mut || {
        std::hint::black_box(baseline::resize::resize_bilinear_u8(
            &crop, 220, 220, 3, 150, 150,
        ));
    });
    time("baseline blur", &mut || {
        std::hint::black_box(baseline::blur::gaussian_blur_u8(
            &resized, 150, 150, 3, 9, 0.0,
        ));
    });
    time("baseline fast_mbd", &mut || {
        std::hint::black_box(baseline::fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
    });
    time(
        "baseline resize f32 (with the f64 -> f32 copy)",
        &mut || {
            let d32: Vec<f32> = d64.iter().map(|&v| v as f32).collect();
            std::hint::black_box(baseline::resize::resize_bilinear_f32_window(
                &d32,
                150,
                150,
                220,
                220,
                10..210,
                10..210,
            ));
        },
    );
    time("resize f64 -> f32", &mut || {
        std::hint::black_box(resize::resize_bilinear_f64_window(
            &d64,
            150,
            150,
            220,
            220,
            10..210,
            10..210,
            &mut Vec::new(),
        ));
    });
    time("resize u8", &mut || {
        std::hint::black_box(resize_bilinear_u8(&crop, 220, 220, 3, 150, 150));
    });
    time("blur", &mut || {
        std::hint::black_box(gaussian_blur_u8(&resized, 150, 150, 3, 9, 0.0));
    });
    time("fast_mbd (previous)", &mut || {
        std::hint::black_box(baseline::v1::fast_mbd_v1(
            &blurred, 150, 150, &seeds, 4, 2.5e-5,
        ));
    });
    time("fast_mbd", &mut || {
        std::hint::black_box(fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
    });
    assert_eq!(
        baseline::v1::fast_mbd_v1(&blurred, 150, 150, &seeds, 4, 2.5e-5),
        fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5)
    );
    time("resize f32", &mut || {
        std::hint::black_box(resize_bilinear_f32_window(
            &d,
            150,
            150,
            220,
            220,
            10..210,
            10..210,
        ));
    });
    time("box_map (baseline)", &mut || {
        std::hint::black_box(baseline::box_map(&view, pb, &params));
    });
    time("box_map", &mut || {
        std::hint::black_box(box_map(&view, pb, &params));
    });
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

/// Profiling aid: `fast_mbd` on the stage-bench input, many times (not an assertion).
#[test]
#[ignore]
fn profile_fast_mbd() {
    let mut z = 7u64;
    let mut raw = vec![0u8; 220 * 220 * 3];
    for v in raw.iter_mut() {
        z = splitmix64(z);
        *v = (z & 0xff) as u8;
    }
    let crop = gaussian_blur_u8(&raw, 220, 220, 3, 9, 0.0);
    let resized = resize_bilinear_u8(&crop, 220, 220, 3, 150, 150);
    let blurred = gaussian_blur_u8(&resized, 150, 150, 3, 9, 0.0);
    let seeds = border_seeds(150, 150, 3);
    let base = std::env::var_os("SEMPOSE_PROFILE_BASELINE").is_some();
    for _ in 0..2000 {
        if base {
            std::hint::black_box(baseline::fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
        } else {
            std::hint::black_box(fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
        }
    }
}

/// Profiling aid: the whole procedure for one 200×200 box, many times (not an assertion).
#[test]
#[ignore]
fn profile_box_map() {
    let (ih, iw) = (480usize, 640usize);
    let mut z = 7u64;
    let mut raw = vec![0u8; ih * iw * 3];
    for v in raw.iter_mut() {
        z = splitmix64(z);
        *v = (z & 0xff) as u8;
    }
    let img = gaussian_blur_u8(&raw, ih, iw, 3, 9, 0.0);
    let view = ImageView::new(&img, ih, iw, "img").unwrap();
    let params = MbdParams::default();
    let pb = pixel_box([100.0, 100.0, 300.0, 300.0], ih, iw, 0).unwrap();
    // `SEMPOSE_PROFILE_BASELINE=1`: the baseline path instead.
    let base = std::env::var_os("SEMPOSE_PROFILE_BASELINE").is_some();
    for _ in 0..2000 {
        if base {
            std::hint::black_box(baseline::box_map(&view, pb, &params));
        } else {
            std::hint::black_box(box_map(&view, pb, &params));
        }
    }
}

/// An RGB test image: smooth blobs (as photographs: long runs where FastMBD paths stay the
/// same) plus noise, or a constant colour when `constant`.
fn test_image(h: usize, w: usize, seed: u64, constant: bool) -> Vec<u8> {
    let mut z = seed;
    let mut next = || {
        z = splitmix64(z);
        z
    };
    if constant {
        let v = next();
        return (0..h * w * 3).map(|i| (v >> (8 * (i % 3))) as u8).collect();
    }
    let blobs: Vec<[f64; 6]> = (0..6)
        .map(|_| {
            let mut r = |n: u64| (next() % n) as f64;
            [
                r(w as u64),
                r(h as u64),
                5.0 + r(60),
                r(256),
                r(256),
                r(256),
            ]
        })
        .collect();
    let mut img = vec![0u8; h * w * 3];
    for y in 0..h {
        for x in 0..w {
            let mut c = [40.0f64, 60.0, 80.0];
            for b in &blobs {
                let d2 = (x as f64 - b[0]).powi(2) + (y as f64 - b[1]).powi(2);
                if d2 < b[2] * b[2] {
                    c = [b[3], b[4], b[5]];
                }
            }
            let noise = next();
            for k in 0..3 {
                let v = c[k] + ((noise >> (8 * k)) & 0x1f) as f64 - 16.0;
                img[(y * w + x) * 3 + k] = v.clamp(0.0, 255.0) as u8;
            }
        }
    }
    img
}

/// The fast per-box path gives the baseline's maps bit for bit: random boxes of many sizes
/// (odd, tiny, thin, larger than the image, at and beyond the borders), random and constant
/// images, default and changed parameters.
#[test]
fn box_map_equals_baseline() {
    let mut z = 99u64;
    let mut next = || {
        z = splitmix64(z);
        z
    };
    let (mut checked, mut interior) = (0, 0);
    for (ih, iw, constant) in [
        (97usize, 131usize, false),
        (64, 64, true),
        (203, 157, false),
    ] {
        let data = test_image(ih, iw, ih as u64, constant);
        let img = ImageView::new(&data, ih, iw, "img").unwrap();
        let mut boxes: Vec<[f64; 4]> = vec![
            [0.0, 0.0, iw as f64, ih as f64],
            [-20.0, -30.0, iw as f64 + 15.0, ih as f64 + 9.0],
            [0.0, 0.0, 33.0, 31.0],
            [iw as f64 - 41.0, ih as f64 - 37.0, iw as f64, ih as f64],
            [2.0, 3.0, iw as f64 - 1.0, 9.5],
            [5.0, 1.0, 8.0, ih as f64],
            [10.3, 11.7, 10.9, 12.1],
            // Inside with their margins (read in place), and just not (one margin pixel out).
            [20.0, 15.0, 60.0, 50.0],
            [3.0, 3.0, iw as f64 - 3.0, ih as f64 - 3.0],
            [4.5, 2.0, iw as f64 - 4.2, ih as f64 - 2.0],
            [2.0, 3.0, iw as f64 - 3.0, ih as f64 - 3.0],
        ];
        for _ in 0..14 {
            let r = |v: u64, n: usize| {
                (v % (n as u64 + 40)) as f64 - 20.0 + (v >> 40) as f64 / (1u64 << 24) as f64
            };
            let (a, b, c, d) = (next(), next(), next(), next());
            let (x1, y1) = (r(a, iw), r(b, ih));
            boxes.push([x1, y1, x1 + 1.0 + r(c, iw).abs(), y1 + 1.0 + r(d, ih).abs()]);
        }
        let params = [
            MbdParams::default(),
            MbdParams {
                short_edge: 37,
                passes: 3,
                seed_step: 2,
                blur_ksize: 5,
                k_area: 1000,
                ..MbdParams::default()
            },
        ];
        for p in &params {
            for (i, b) in boxes.iter().enumerate() {
                let Ok(pb) = pixel_box(*b, ih, iw, i) else {
                    continue;
                };
                assert_eq!(
                    box_map(&img, pb, p),
                    baseline::box_map(&img, pb, p),
                    "{b:?} {p:?}"
                );
                checked += 1;
                let (mx, my) = (
                    (p.margin * pb.width() as f64).ceil() as usize,
                    (p.margin * pb.height() as f64).ceil() as usize,
                );
                let small = (pb.width() + 1) * (pb.height() + 1) <= p.small_box_area;
                interior += (!small && interior_window(&img, &pb, mx, my).is_some()) as usize;
            }
        }
    }
    // Both paths (read in place / margin copy) are compared.
    assert!(
        checked > 80 && interior >= 10 && checked - interior >= 40,
        "{checked} {interior}"
    );
}

/// The RGB fast path of the 8-bit resize (pixel pairs, shifted at the borders) equals the
/// baseline's, for up- and downscaling and widths down to 1.
#[test]
fn resize_u8_equals_baseline() {
    let mut z = 5u64;
    for (h, w, dh, dw) in [
        (220usize, 220usize, 150usize, 150usize),
        (3, 2, 150, 101),
        (1, 1, 7, 9),
        (17, 1, 150, 3),
        (5, 3, 150, 250),
        (151, 149, 150, 150),
        (40, 333, 18, 150),
    ] {
        for c in [1usize, 3] {
            let img: Vec<u8> = (0..h * w * c)
                .map(|_| {
                    z = splitmix64(z);
                    (z & 0xff) as u8
                })
                .collect();
            let want = baseline::resize::resize_bilinear_u8(&img, h, w, c, dh, dw);
            assert_eq!(
                resize_bilinear_u8(&img, h, w, c, dh, dw),
                want,
                "{h}x{w}x{c} -> {dh}x{dw}"
            );
            // The same image as a window of a wider one, read in place.
            let stride = (w + 5) * c;
            let mut wide = vec![0u8; 2 + h * stride];
            for y in 0..h {
                let o = 2 + y * stride;
                wide[o..o + w * c].copy_from_slice(&img[y * w * c..(y + 1) * w * c]);
            }
            let (mut rows, mut out) = (Vec::new(), Vec::new());
            let src = &wide[2..];
            resize::resize_bilinear_u8_window_into(
                src, stride, h, w, c, dh, dw, &mut rows, &mut out,
            );
            assert_eq!(out, want, "window {h}x{w}x{c} -> {dh}x{dw}");
        }
    }
    // The AVX2 horizontal step covers most of the 220 -> 150 row of the per-box procedure
    // (so the comparisons above exercise it), where the CPU has AVX2.
    #[cfg(target_arch = "x86_64")]
    if let Some(n) = resize::avx2_coverage(220, 3, 150) {
        assert!(n >= 400, "{n} of 450");
    }
}
