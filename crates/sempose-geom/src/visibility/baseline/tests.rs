//! The fast per-box path against the baseline (bit for bit), and timing/profiling aids that
//! run both (ignored by default).

use super::super::*;
use super::v1;
use crate::visibility::baseline as base;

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
        std::hint::black_box(base::resize::resize_bilinear_u8(
            &crop, 220, 220, 3, 150, 150,
        ));
    });
    time("baseline blur", &mut || {
        std::hint::black_box(base::blur::gaussian_blur_u8(&resized, 150, 150, 3, 9, 0.0));
    });
    time("baseline fast_mbd", &mut || {
        std::hint::black_box(base::mbd::fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
    });
    time(
        "baseline resize f32 (with the f64 -> f32 copy)",
        &mut || {
            let d32: Vec<f32> = d64.iter().map(|&v| v as f32).collect();
            std::hint::black_box(base::resize::resize_bilinear_f32_window(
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
        std::hint::black_box(v1::fast_mbd_v1(&blurred, 150, 150, &seeds, 4, 2.5e-5));
    });
    time("fast_mbd", &mut || {
        std::hint::black_box(fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
    });
    assert_eq!(
        v1::fast_mbd_v1(&blurred, 150, 150, &seeds, 4, 2.5e-5),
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
        std::hint::black_box(base::box_map(&view, pb, &params));
    });
    time("box_map", &mut || {
        std::hint::black_box(box_map(&view, pb, &params));
    });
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
            std::hint::black_box(base::mbd::fast_mbd(&blurred, 150, 150, &seeds, 4, 2.5e-5));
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
            std::hint::black_box(base::box_map(&view, pb, &params));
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
                    base::box_map(&img, pb, p),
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
            let want = base::resize::resize_bilinear_u8(&img, h, w, c, dh, dw);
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
