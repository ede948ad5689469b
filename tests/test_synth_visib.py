"""``sempose synth`` ground truth of an object cut by the image border: ``px_count_all``
counts the whole silhouette and ``visib_fract`` = visible / whole, as bop_toolkit's
``calc_gt_info``. Reference: the convex hull of the cube's projected corners
(its exact silhouette), clipped to the image by Sutherland-Hodgman, areas by the shoelace
formula."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

import sempose.synth.scenes as scenes
from sempose.render import Renderer
from sempose.synth.scenes import CameraSpec, SceneConfig, compose_image


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _clip(poly: np.ndarray, axis: int, value: float, keep_above: bool) -> np.ndarray:
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        ina = (a[axis] >= value) if keep_above else (a[axis] <= value)
        inb = (b[axis] >= value) if keep_above else (b[axis] <= value)
        if ina:
            out.append(a)
        if ina != inb:
            out.append(a + (b - a) * (value - a[axis]) / (b[axis] - a[axis]))
    return np.array(out).reshape(-1, 2)


@pytest.mark.parametrize("u_centre", [0.0, 8.0, 80.0])
def test_object_cut_by_the_border(monkeypatch, u_centre):
    f, w, h, side, z = 200.0, 160, 120, 100.0, 800.0
    camera = CameraSpec(w, h, f, f, w / 2, h / 2)
    box = trimesh.creation.box(extents=(side, side, side))
    x = (u_centre - w / 2) * z / f  # centre projects to column u_centre (0 = on the left border)
    R = np.eye(3)[None]
    t = np.array([[x, 0.0, z]])
    # the one pose, placed (R, t and the indices of the placed objects)
    monkeypatch.setattr(scenes, "sample_poses", lambda rng, radii, cam, cfg, **kw: (R, t, np.arange(1)))
    cfg = SceneConfig(min_objects=1, max_objects=1, min_visib_fract=0.01)
    img = compose_image(Renderer([box]), np.random.default_rng(0), [1], np.array([87.0]), camera, cfg)
    info = img.gt_info[0]
    corners = np.array(box.vertices) + t[0]
    uv = corners[:, :2] / corners[:, 2:] * f + [w / 2, h / 2]
    hull = uv[ConvexHull(uv).vertices]
    whole = _area(hull)
    clipped = hull
    for axis, value, above in ((0, 0.0, True), (0, w, False), (1, 0.0, True), (1, h, False)):
        clipped = _clip(clipped, axis, value, above)
    inside = _area(clipped) if len(clipped) >= 3 else 0.0
    assert (inside < whole - 1) == (u_centre < 20)  # cut by the left border, or not
    assert info["px_count_all"] == pytest.approx(whole, rel=0.06)
    assert info["px_count_visib"] == pytest.approx(inside, rel=0.06)
    assert info["visib_fract"] == pytest.approx(inside / whole, abs=0.03)
    assert info["visib_fract"] == pytest.approx(info["px_count_visib"] / info["px_count_all"])
    # the amodal box keeps the part outside the image
    x0, y0, bw, bh = info["bbox_obj"]
    assert x0 == pytest.approx(hull[:, 0].min(), abs=1.5)
    assert bw == pytest.approx(np.ptp(hull[:, 0]), abs=2)
    assert img.masks[0].shape == (h, w)
