"""Visibility maps (docs/design.md, "Visibility and labels"): each step against OpenCV / independent
numpy references, the whole procedure against a transcription built from cv2 + a Python FastMBD,
occlusion scenes, determinism and bad boxes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sempose import InvalidInputError, _geom
from sempose.labels import MbdParams, VisibilityMap, visibility_maps, visibility_maps_batch
from support.scenes import occlusion_scene

RNG = np.random.default_rng(1234)


# ---- step 3: resize and blur match OpenCV ---------------------------------------------------
@pytest.mark.parametrize(
    "src,dst", [((220, 220), (150, 150)), ((300, 520), (150, 260)), ((300, 300), (150, 150))]
)
def test_resize_u8_downscale_equals_cv2(src, dst) -> None:
    im = RNG.integers(0, 256, (*src, 3), dtype=np.uint8)
    ours = _geom._testing.mbd_resize_u8(im, *dst)
    ref = cv2.resize(im, (dst[1], dst[0]), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(ours, ref)


@pytest.mark.parametrize("src,dst", [((44, 44), (150, 150)), ((40, 90), (150, 338)), ((97, 61), (239, 150))])
def test_resize_u8_upscale_equals_cv2(src, dst) -> None:
    im = RNG.integers(0, 256, (*src, 3), dtype=np.uint8)
    np.testing.assert_array_equal(_geom._testing.mbd_resize_u8(im, *dst), cv2.resize(im, (dst[1], dst[0])))


def test_resize_f32_matches_cv2() -> None:
    m = RNG.random((150, 187), dtype=np.float32)
    for dh, dw in [(220, 274), (90, 112), (150, 187)]:
        np.testing.assert_allclose(
            _geom._testing.mbd_resize_f32(m, dh, dw), cv2.resize(m, (dw, dh)), rtol=1e-4, atol=1e-5
        )


@pytest.mark.parametrize("ksize", [3, 5, 7, 9])
def test_gaussian_kernel_and_blur_equal_cv2(ksize) -> None:
    np.testing.assert_allclose(
        _geom._testing.mbd_gaussian_kernel(ksize, 0.0), cv2.getGaussianKernel(ksize, 0).ravel(), atol=1e-12
    )
    im = RNG.integers(0, 256, (61, 83, 3), dtype=np.uint8)
    np.testing.assert_array_equal(
        _geom._testing.mbd_gaussian_blur(im, ksize, 0.0), cv2.GaussianBlur(im, (ksize, ksize), 0)
    )


def test_default_blur_sigma_is_opencv_rule() -> None:
    # σ = 0.3·((9 − 1)·0.5 − 1) + 0.8 = 1.7; an explicit σ of 1.7 gives the same 8-bit blur.
    assert math.isclose(0.3 * ((9 - 1) * 0.5 - 1) + 0.8, 1.7)
    im = RNG.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    np.testing.assert_array_equal(
        _geom._testing.mbd_gaussian_blur(im, 9, 1.7), cv2.GaussianBlur(im, (9, 9), 1.7)
    )
    np.testing.assert_array_equal(_geom._testing.mbd_gaussian_blur(im), cv2.GaussianBlur(im, (9, 9), 0))


# ---- step 4: seeds -------------------------------------------------------------------------
def seeds_reference(h: int, w: int, step: int = 3) -> set[tuple[int, int]]:
    xs = set(range(0, w, step)) | {w - 1}
    s = {(x, 0) for x in xs} | {(x, h - 1) for x in xs}
    s |= {(0, y) for y in range(1, h - 1, step)} | {(w - 1, y) for y in range(1, h - 1, step)}
    return s


@pytest.mark.parametrize("h,w", [(150, 150), (150, 232), (301, 150), (7, 8)])
def test_border_seeds(h, w) -> None:
    got = {(int(x), int(y)) for x, y in _geom._testing.mbd_border_seeds(h, w, 3)}
    assert got == seeds_reference(h, w)


# ---- step 5: FastMBD against a Python transcription ------------------------------------------
def mbd_reference(img: np.ndarray, seeds: np.ndarray, factor: float, passes: int = 4) -> np.ndarray:
    """Step 5 transcribed literally (Python scalars, no vectorisation)."""
    h, w = img.shape[:2]
    I = [[tuple(int(c) for c in img[y, x]) for x in range(w)] for y in range(h)]
    D = [[255.0] * w for _ in range(h)]
    S: list[list[tuple[int, int] | None]] = [[None] * w for _ in range(h)]
    Hm = [row[:] for row in I]
    Lm = [row[:] for row in I]
    for x, y in seeds:
        D[y][x] = 0.0
        S[y][x] = (int(x), int(y))
    for it in range(passes):
        fwd = it % 2 == 0
        ys = range(h) if fwd else range(h - 1, -1, -1)
        xs = list(range(w) if fwd else range(w - 1, -1, -1))
        offs = ((0, -1), (-1, 0)) if fwd else ((0, 1), (1, 0))
        for y in ys:
            Dy, Sy, Hy, Ly, Iy = D[y], S[y], Hm[y], Lm[y], I[y]
            for x in xs:
                ip = Iy[x]
                for ox, oy in offs:
                    nx, ny = x + ox, y + oy
                    if not (0 <= nx < w and 0 <= ny < h) or S[ny][nx] is None:
                        continue
                    hn, ln = Hm[ny][nx], Lm[ny][nx]
                    hi = (max(hn[0], ip[0]), max(hn[1], ip[1]), max(hn[2], ip[2]))
                    lo = (min(ln[0], ip[0]), min(ln[1], ip[1]), min(ln[2], ip[2]))
                    c = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 255.0
                    c = c * c
                    sx, sy = S[ny][nx]
                    c += factor * float((sy - y) ** 2 + (sx - x) ** 2)
                    if c < Dy[x]:
                        Dy[x], Sy[x], Hy[x], Ly[x] = c, (sx, sy), hi, lo
    return np.array(D)


def test_fast_mbd_equals_reference() -> None:
    img = cv2.GaussianBlur(RNG.integers(0, 256, (19, 23, 3), dtype=np.uint8), (3, 3), 0)
    img[5:12, 6:15] = (200, 40, 90)
    seeds = _geom._testing.mbd_border_seeds(19, 23, 3)
    for passes in (1, 2, 4):
        np.testing.assert_array_equal(
            _geom._testing.mbd_distance(img, seeds, 0.01 / 400, passes),
            mbd_reference(img, seeds, 0.01 / 400, passes),
        )


# ---- the whole procedure -----------------------------------------------------------------------
def procedure_reference(image: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The visibility procedure after the box (docs/design.md, "Visibility and labels"): crop with a
    5 % margin, resize to 150 px on the short side, blur, FastMBD from the border seeds, resize
    back, from cv2 and the Python FastMBD, for a box whose margin is inside the image."""
    x0, y0 = math.floor(box[0]), math.floor(box[1])
    x1, y1 = math.ceil(box[2]), math.ceil(box[3])
    w, h = x1 - x0, y1 - y0
    mx, my = math.ceil(0.05 * w), math.ceil(0.05 * h)
    crop = image[y0 - my : y1 + my, x0 - mx : x1 + mx]
    ch, cw = crop.shape[:2]
    s = 150 / min(ch, cw)
    rh, rw = (150, round(cw * s)) if ch <= cw else (round(ch * s), 150)
    r = cv2.GaussianBlur(cv2.resize(crop, (rw, rh), interpolation=cv2.INTER_LINEAR), (9, 9), 0)
    k = 400.0 if rh * rw < 300**2 else 400.0 * (rh * rw // 90000)
    seeds = np.array(sorted(seeds_reference(rh, rw)))
    d = mbd_reference(r, seeds, 0.1**2 / k).astype(np.float32)
    back = cv2.resize(d, (cw, ch), interpolation=cv2.INTER_LINEAR)
    return back[my : my + h, mx : mx + w]


def test_procedure_equals_transcription() -> None:
    # Crop larger than 150 px (downscaled).
    s = occlusion_scene(seed=2)
    box = np.array([[40.0, 30.5, 215.0, 200.0]])  # 175×170 px → crop 193×188 → 150×154
    (m,) = visibility_maps(s.image, box)
    assert (m.x0, m.y0, m.width, m.height) == (40, 30, 175, 170)
    np.testing.assert_allclose(m.values, procedure_reference(s.image, box[0]), rtol=1e-4, atol=1e-5)


def test_procedure_upscaled_crop_equals_transcription() -> None:
    img = cv2.GaussianBlur(RNG.integers(0, 256, (90, 100, 3), dtype=np.uint8), (5, 5), 0)
    img[30:60, 35:70] = (230, 210, 60)
    box = np.array([[25.0, 20.5, 80.0, 70.0]])  # 55×50 px → crop 61×56 → upscaled to 150×163
    (m,) = visibility_maps(img, box)
    np.testing.assert_allclose(m.values, procedure_reference(img, box[0]), rtol=1e-4, atol=1e-5)


def test_occluded_object_map() -> None:
    s = occlusion_scene()
    maps = visibility_maps(s.image, s.boxes)
    full = maps[0].full(*s.image.shape[:2])
    x1, y1, x2, y2 = s.boxes[0].astype(int)
    inbox = np.zeros_like(s.occluder)
    inbox[y1:y2, x1:x2] = True
    vis_mean = full[s.visible[0]].mean()
    occ_mean = full[inbox & s.occluder].mean()
    bg_mean = full[inbox & ~s.occluder & ~s.visible[0]].mean()
    assert vis_mean > 4 * occ_mean and vis_mean > 4 * bg_mean, (vis_mean, occ_mean, bg_mean)
    # Pixel-level: a threshold at a quarter of the maximum separates visible from the rest.
    thr = 0.25 * full.max()
    assert (full[s.visible[0]] > thr).mean() > 0.9
    assert (full[inbox & ~s.visible[0]] > thr).mean() < 0.1
    # The unoccluded ellipse: high inside, low in its box corners.
    f1 = maps[1].full(*s.image.shape[:2])
    assert f1[s.visible[1]].mean() > 4 * f1[(f1 > 0) & ~s.visible[1]].mean()


def test_deterministic_batch_and_threads() -> None:
    s = occlusion_scene(seed=3)
    a = visibility_maps(s.image, s.boxes, num_threads=1)
    b = visibility_maps(s.image, s.boxes, num_threads=2)
    c = visibility_maps_batch([s.image, s.image[:, ::-1].copy()], [s.boxes, s.boxes[:1]], num_threads=2)[0]
    for x, y, z in zip(a, b, c, strict=True):
        assert (x.x0, x.y0) == (y.x0, y.y0) == (z.x0, z.y0)
        np.testing.assert_array_equal(x.values, y.values)
        np.testing.assert_array_equal(x.values, z.values)


def test_small_box_is_all_ones_and_params_exposed() -> None:
    img = RNG.integers(0, 256, (50, 50, 3), dtype=np.uint8)
    (m,) = visibility_maps(img, np.array([[10.0, 10.0, 41.0, 41.0]]))  # 31×31: (32·32) <= 32²
    assert m.values.shape == (31, 31) and np.all(m.values == 1.0)
    (m2,) = visibility_maps(img, np.array([[10.0, 10.0, 42.0, 41.0]]))  # 32×31: 33·32 > 32²
    assert not np.all(m2.values == 1.0)
    (m3,) = visibility_maps(img, np.array([[10.0, 10.0, 42.0, 41.0]]), MbdParams(small_box_area=33 * 32))
    assert np.all(m3.values == 1.0)
    assert MbdParams() == MbdParams(1024, 0.05, 150, 9, 0.0, 3, 4, 0.1, 400.0, 90000, 0)


def test_margin_outside_image_uses_seeded_fill() -> None:
    s = occlusion_scene(seed=5)
    box = np.array([[0.0, 0.0, 120.0, 90.0]])  # margin falls outside the image
    a = visibility_maps(s.image, box)[0].values
    b = visibility_maps(s.image, box)[0].values
    c = visibility_maps(s.image, box, MbdParams(fill_seed=99))[0].values
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_bad_boxes() -> None:
    img = RNG.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    ok = [5.0, 5.0, 30.0, 30.0]
    with pytest.raises(InvalidInputError, match=r"boxes\[1\].*non-finite"):
        visibility_maps(img, np.array([ok, [np.nan, 1, 2, 3]]))
    with pytest.raises(InvalidInputError, match=r"boxes\[0\].*x1 <= x2"):
        visibility_maps(img, np.array([[30.0, 5.0, 5.0, 30.0]]))
    with pytest.raises(InvalidInputError, match=r"boxes\[0\].*no pixel inside"):
        visibility_maps(img, np.array([[70.0, 5.0, 90.0, 30.0]]))
    with pytest.raises(InvalidInputError, match=r"boxes\[0\].*no pixel inside"):
        visibility_maps(img, np.array([[10.0, 5.0, 10.0, 30.0]]))
    with pytest.raises(InvalidInputError, match="image"):
        visibility_maps(img[..., 0], np.array([ok]))
    with pytest.raises(InvalidInputError, match="boxes"):
        visibility_maps(img, np.zeros((2, 3)))
    with pytest.raises(InvalidInputError, match="short_edge"):
        visibility_maps(img, np.array([ok]), MbdParams(short_edge=1))
    # Partly outside: clipped to the image (documented).
    (m,) = visibility_maps(img, np.array([[-10.0, 30.5, 100.0, 55.0]]))
    assert (m.x0, m.y0, m.width, m.height) == (0, 30, 60, 10)
    assert visibility_maps(img, np.zeros((0, 4))) == []


def test_visibility_map_full() -> None:
    m = VisibilityMap(2, 1, np.ones((2, 3), np.float32))
    f = m.full(4, 4)
    assert f.sum() == 4 and f[1, 2] == 1 and f[1, 1] == 0 and m.rect == (2, 1, 5, 3)
