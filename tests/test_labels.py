"""Label assignment: output contract, an independent numpy reference of the FCOS rules, target
encoding through the geometry coders, visible-part selection on occlusion scenes, never losing
a GT, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sempose import InvalidInputError, geometry
from sempose.labels import assign_targets, assign_targets_batch, mask_maps, num_points, visibility_maps
from support.scenes import occlusion_scene

K = np.array([[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])
STRIDES = (8, 16, 32, 64, 128)
RANGES = ((-1, 64), (64, 128), (128, 256), (256, 512), (512, np.inf))
KEYS = {"gt_index", "labels", "box_targets", "rot6d", "trans", "anchors", "strides"}


def poses(g: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    R = Rotation.random(g, random_state=rng).as_matrix().reshape(g, 3, 3)
    t = np.column_stack([rng.uniform(-50, 50, g), rng.uniform(-50, 50, g), rng.uniform(400, 900, g)])
    return R, t


def reference_points(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    anchors, strides = [], []
    for s in STRIDES:
        a = geometry.anchor_points(h, w, s)
        anchors.append(a)
        strides.append(np.full(len(a), s, float))
    return np.concatenate(anchors), np.concatenate(strides)


def reference_center(h: int, w: int, boxes: np.ndarray, radius: float = 1.5) -> np.ndarray:
    """FCOS centre sampling with min-area disambiguation, vectorised over points (numpy)."""
    a, s = reference_points(h, w)
    b = boxes.copy()
    b[:, [0, 2]] = b[:, [0, 2]].clip(0, w)
    b[:, [1, 3]] = b[:, [1, 3]].clip(0, h)
    lo = np.array([RANGES[STRIDES.index(int(v))][0] for v in s])
    hi = np.array([RANGES[STRIDES.index(int(v))][1] for v in s])
    ltrb = np.stack(
        [
            a[:, None, 0] - b[None, :, 0],
            a[:, None, 1] - b[None, :, 1],
            b[None, :, 2] - a[:, None, 0],
            b[None, :, 3] - a[:, None, 1],
        ],
        -1,
    )
    inside = ltrb.min(-1) > 0
    m = ltrb.max(-1)
    in_range = (m >= lo[:, None]) & (m <= hi[:, None])
    c = 0.5 * (b[:, :2] + b[:, 2:])
    r = radius * s[:, None]
    cx0 = np.maximum(c[None, :, 0] - r, b[None, :, 0])
    cy0 = np.maximum(c[None, :, 1] - r, b[None, :, 1])
    cx1 = np.minimum(c[None, :, 0] + r, b[None, :, 2])
    cy1 = np.minimum(c[None, :, 1] + r, b[None, :, 3])
    in_c = (a[:, None, 0] > cx0) & (a[:, None, 0] < cx1) & (a[:, None, 1] > cy0) & (a[:, None, 1] < cy1)
    ok = inside & in_range & in_c
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    cost = np.where(ok, area[None, :], np.inf)
    gi = np.argmin(cost, 1)
    return np.where(np.isfinite(cost.min(1)), gi, -1)


def test_contract_shapes_dtypes_and_anchors() -> None:
    h, w = 240, 320
    boxes = np.array([[10.0, 20.0, 150.0, 200.0], [100.0, 50.0, 300.0, 230.0]])
    R, t = poses(2)
    out = assign_targets((h, w), boxes, np.array([4, 7]), R, t, K, strategy="center")
    assert set(out) == KEYS
    P = num_points((h, w))
    assert P == 30 * 40 + 15 * 20 + 8 * 10 + 4 * 5 + 2 * 3
    for k, (shape, dt) in {
        "gt_index": ((P,), np.int64),
        "labels": ((P,), np.int64),
        "box_targets": ((P, 4), np.float32),
        "rot6d": ((P, 6), np.float32),
        "trans": ((P, 3), np.float32),
        "anchors": ((P, 2), np.float32),
        "strides": ((P,), np.float32),
    }.items():
        assert out[k].shape == shape and out[k].dtype == dt, k
    a, s = reference_points(h, w)
    np.testing.assert_array_equal(out["anchors"], a.astype(np.float32))
    np.testing.assert_array_equal(out["strides"], s.astype(np.float32))
    neg = out["gt_index"] < 0
    assert np.all(out["labels"][neg] == -1)
    for k in ("box_targets", "rot6d", "trans"):
        assert np.all(out[k][neg] == 0)


def test_center_equals_numpy_reference_and_targets_encode() -> None:
    h, w = 480, 640
    rng = np.random.default_rng(7)
    g = 10
    xy = rng.uniform(-40, 560, (g, 2))
    wh = rng.uniform(20, 400, (g, 2))
    boxes = np.concatenate([xy, xy + wh], 1)
    labels = rng.integers(0, 21, g)
    R, t = poses(g, 1)
    out = assign_targets((h, w), boxes, labels, R, t, K, strategy="center")
    ref = reference_center(h, w, boxes)
    # Where the rule assigns a point, ours agrees exactly; GTs with no point got a fallback.
    assigned = ref >= 0
    np.testing.assert_array_equal(out["gt_index"][assigned], ref[assigned])
    extra = (out["gt_index"] >= 0) & ~assigned
    assert set(out["gt_index"][extra]) <= set(range(g)) - set(ref[assigned])
    # Every GT with some area inside the image has a positive; the others none.
    cb = boxes.copy()
    cb[:, [0, 2]] = cb[:, [0, 2]].clip(0, w)
    cb[:, [1, 3]] = cb[:, [1, 3]].clip(0, h)
    inside = {i for i in range(g) if cb[i, 2] > cb[i, 0] and cb[i, 3] > cb[i, 1]}
    assert len(inside) >= 5
    assert set(out["gt_index"][out["gt_index"] >= 0]) == inside
    # Targets through the geometry coders.
    pos = np.flatnonzero(out["gt_index"] >= 0)
    gi = out["gt_index"][pos]
    a = out["anchors"][pos].astype(np.float64)
    s = out["strides"][pos].astype(np.float64)
    b = boxes[gi].copy()
    b[:, [0, 2]] = b[:, [0, 2]].clip(0, w)
    b[:, [1, 3]] = b[:, [1, 3]].clip(0, h)
    ltrb = (
        np.stack([a[:, 0] - b[:, 0], a[:, 1] - b[:, 1], b[:, 2] - a[:, 0], b[:, 3] - a[:, 1]], 1) / s[:, None]
    )
    np.testing.assert_allclose(out["box_targets"][pos], ltrb, rtol=1e-6, atol=1e-5)
    np.testing.assert_array_equal(out["labels"][pos], labels[gi])
    np.testing.assert_allclose(out["rot6d"][pos], geometry.matrix_to_rot6d(R[gi]), atol=1e-7)
    np.testing.assert_allclose(
        out["trans"][pos], geometry.encode_translation(t[gi], a, s, K), rtol=1e-5, atol=1e-5
    )


def reference_visible(h, w, box, vmap, thr=0.25):
    """Single GT: candidates by the FCOS rules, V̄ per cell from the full map, P(c) > thr."""
    a, s = reference_points(h, w)
    ltrb = np.stack([a[:, 0] - box[0], a[:, 1] - box[1], box[2] - a[:, 0], box[3] - a[:, 1]], 1)
    lo = np.array([RANGES[STRIDES.index(int(v))][0] for v in s])
    hi = np.array([RANGES[STRIDES.index(int(v))][1] for v in s])
    cand = (ltrb.min(1) > 0) & (ltrb.max(1) >= lo) & (ltrb.max(1) <= hi)
    vbar = np.zeros(len(a))
    for p in np.flatnonzero(cand):
        st = int(s[p])
        j, i = int(a[p, 0] // st), int(a[p, 1] // st)
        vbar[p] = vmap[i * st : (i + 1) * st, j * st : (j + 1) * st].mean()
    keep = cand & (vbar / vbar[cand].max() > thr)
    return keep


def test_visible_threshold_equals_reference() -> None:
    h, w = 200, 240
    rng = np.random.default_rng(3)
    box = np.array([30.0, 25.0, 190.0, 170.0])
    full = np.zeros((h, w), np.float32)
    ramp = (np.arange(160) / 160.0)[None, :] ** 2
    full[25:170, 30:190] = ramp * (0.5 + 0.5 * rng.random((145, 160)))
    R, t = poses(1)
    out = assign_targets((h, w), box[None], [2], R, t, K, strategy="visible_mask", visibility=full[None])
    np.testing.assert_array_equal(out["gt_index"] == 0, reference_visible(h, w, box, full))
    out2 = assign_targets(
        (h, w), box[None], [2], R, t, K, strategy="visible_mask", visibility=full[None], threshold=0.6
    )
    assert (out2["gt_index"] == 0).sum() < (out["gt_index"] == 0).sum()


@pytest.mark.parametrize("strategy", ["visible_mbd", "visible_mask"])
def test_positives_on_visible_pixels(strategy) -> None:
    fracs = []
    for seed in range(3):
        s = occlusion_scene(seed=seed)
        h, w = s.image.shape[:2]
        R, t = poses(2, seed)
        vis = s.visible if strategy == "visible_mask" else None
        out = assign_targets(
            (h, w), s.boxes, [0, 1], R, t, K, strategy=strategy, visibility=vis, image=s.image
        )
        pos = np.flatnonzero(out["gt_index"] >= 0)
        a = out["anchors"][pos].astype(int)
        on = s.visible[out["gt_index"][pos], a[:, 1], a[:, 0]]
        fracs.append(on.mean())
        assert set(out["gt_index"][pos]) == {0, 1}
    assert min(fracs) >= 0.9, fracs
    # The centre strategy, blind to occlusion, puts many positives on the occluder.
    s = occlusion_scene(seed=0)
    out = assign_targets(s.image.shape[:2], s.boxes, [0, 1], *poses(2), K, strategy="center")
    pos = np.flatnonzero(out["gt_index"] == 0)
    a = out["anchors"][pos].astype(int)
    assert s.visible[0][a[:, 1], a[:, 0]].mean() < 0.8


def test_precomputed_maps_equal_image_path_and_deterministic() -> None:
    s = occlusion_scene(seed=4)
    R, t = poses(2)
    maps = visibility_maps(s.image, s.boxes)
    a = assign_targets(s.image.shape[:2], s.boxes, [0, 1], R, t, K, visibility=maps)
    b = assign_targets(s.image.shape[:2], s.boxes, [0, 1], R, t, K, image=s.image)
    c = assign_targets(s.image.shape[:2], s.boxes, [0, 1], R, t, K, visibility=[m.as_tuple() for m in maps])
    for k in KEYS:
        np.testing.assert_array_equal(a[k], b[k])
        np.testing.assert_array_equal(a[k], c[k])


def test_never_lose_a_gt() -> None:
    h, w = 120, 160
    boxes = np.array([[2.0, 2.0, 5.0, 5.0], [40.0, 40.0, 100.0, 100.0], [50.0, 50.0, 60.0, 60.0]])
    masks = np.zeros((3, h, w), bool)
    masks[0, 2:5, 2:5] = True  # tiny box: no anchor strictly inside at stride 8
    # GT 1 fully occluded (empty mask); GT 2 visible, inside GT 1.
    masks[2, 50:60, 50:60] = True
    R, t = poses(3)
    out = assign_targets((h, w), boxes, [0, 1, 2], R, t, K, strategy="visible_mask", visibility=masks)
    counts = np.bincount(out["gt_index"][out["gt_index"] >= 0], minlength=3)
    assert np.all(counts >= 1), counts
    assert counts[1] == 1  # only its best cell


def test_box_outside_image_gets_nothing_and_bad_input() -> None:
    R, t = poses(2)
    out = assign_targets(
        (64, 64), np.array([[100.0, 100, 120, 120], [5, 5, 40, 40]]), [0, 1], R, t, K, strategy="center"
    )
    assert 0 not in out["gt_index"] and 1 in out["gt_index"]
    with pytest.raises(InvalidInputError, match=r"boxes\[1\]"):
        assign_targets(
            (64, 64), np.array([[1.0, 1, 9, 9], [np.nan, 0, 5, 5]]), [0, 1], R, t, K, strategy="center"
        )
    with pytest.raises(InvalidInputError, match="strategy"):
        assign_targets((64, 64), np.zeros((0, 4)), [], [], [], K, strategy="atss")
    with pytest.raises(InvalidInputError, match="image"):
        assign_targets((64, 64), np.array([[1.0, 1, 30, 30]]), [0], R[:1], t[:1], K)
    with pytest.raises(InvalidInputError, match="visibility"):
        assign_targets((64, 64), np.array([[1.0, 1, 30, 30]]), [0], R[:1], t[:1], K, strategy="visible_mask")
    bad_t = t[:1].copy()
    bad_t[0, 2] = -5
    with pytest.raises(InvalidInputError, match="t_z"):
        assign_targets((64, 64), np.array([[1.0, 1, 30, 30]]), [0], R[:1], bad_t, K, strategy="center")
    with pytest.raises(InvalidInputError, match="K"):
        assign_targets(
            (64, 64), np.array([[1.0, 1, 30, 30]]), [0], R[:1], t[:1], np.eye(2), strategy="center"
        )
    with pytest.raises(InvalidInputError, match="labels"):  # -1 is the 'negative' code
        assign_targets((64, 64), np.array([[1.0, 1, 30, 30]]), [-1], R[:1], t[:1], K, strategy="center")
    with pytest.raises(InvalidInputError, match="image_size"):  # not an OverflowError
        assign_targets((-64, 64), np.array([[1.0, 1, 30, 30]]), [0], R[:1], t[:1], K, strategy="center")
    empty = assign_targets((64, 64), np.zeros((0, 4)), [], [], [], K, strategy="center")
    assert np.all(empty["gt_index"] == -1)


def test_mask_maps_crop() -> None:
    m = np.zeros((10, 12), bool)
    m[2:5, 3:7] = True
    (vm,) = mask_maps(m[None], np.array([[2.5, 1.0, 8.0, 6.0]]))
    assert (vm.x0, vm.y0, vm.width, vm.height) == (2, 1, 6, 5)
    np.testing.assert_array_equal(vm.full(10, 12) > 0, m)


def test_batch_equals_single() -> None:
    scenes = [occlusion_scene(seed=k) for k in range(3)]
    Rs, ts = zip(*[poses(2, k) for k in range(3)], strict=True)
    sizes = [s.image.shape[:2] for s in scenes]
    for strategy, kw in (
        ("visible_mbd", {"images": [s.image for s in scenes]}),
        ("visible_mask", {"visibility": [s.visible for s in scenes]}),
        ("center", {}),
    ):
        batch = assign_targets_batch(
            sizes,
            [s.boxes for s in scenes],
            [[0, 1]] * 3,
            Rs,
            ts,
            [K] * 3,
            strategy=strategy,
            num_threads=2,
            **kw,
        )
        for k, s in enumerate(scenes):
            single = assign_targets(
                sizes[k],
                s.boxes,
                [0, 1],
                Rs[k],
                ts[k],
                K,
                strategy=strategy,
                image=s.image,
                visibility=s.visible if strategy == "visible_mask" else None,
            )
            for key in KEYS:
                np.testing.assert_array_equal(batch[k][key], single[key])
    with pytest.raises(InvalidInputError, match="boxes"):
        assign_targets_batch(sizes, [scenes[0].boxes], [[0, 1]] * 3, Rs, ts, [K] * 3, strategy="center")
    with pytest.raises(InvalidInputError, match=r"labels\[2\]"):
        assign_targets_batch(
            sizes, [s.boxes for s in scenes], [[0, 1], [0, 1], [0, -3]], Rs, ts, [K] * 3, strategy="center"
        )
    with pytest.raises(InvalidInputError, match=r"image_sizes\[0\]"):
        assign_targets_batch(
            [(0, 64)] + list(sizes[1:]),
            [s.boxes for s in scenes],
            [[0, 1]] * 3,
            Rs,
            ts,
            [K] * 3,
            strategy="center",
        )
    with pytest.raises(InvalidInputError, match=r"images\[1\]"):
        bad = [s.boxes.copy() for s in scenes]
        bad[1][0, 0] = np.nan
        assign_targets_batch(sizes, bad, [[0, 1]] * 3, Rs, ts, [K] * 3, strategy="center")
