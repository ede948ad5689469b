"""``sempose._geom._testing`` (the dev build's test and benchmark scaffolding): importable both
ways, absent from the public ``_geom`` namespace, and its visibility baseline gives the fast
path's maps bit for bit."""

from __future__ import annotations

import importlib
import sys

import numpy as np
import pytest

from sempose import _geom
from sempose._geom import _testing

HOOKS = (
    "visibility_maps_baseline",
    "mbd_resize_u8",
    "mbd_resize_f32",
    "mbd_gaussian_blur",
    "mbd_gaussian_kernel",
    "mbd_border_seeds",
    "mbd_distance",
)


def test_importable_as_a_submodule() -> None:
    mod = importlib.import_module("sempose._geom._testing")
    assert mod is _testing is sys.modules["sempose._geom._testing"] is _geom._testing
    assert mod.__name__ == "sempose._geom._testing"
    assert sorted(n for n in vars(mod) if not n.startswith("_")) == sorted(HOOKS)


def test_scaffolding_is_not_public() -> None:
    assert not [n for n in HOOKS if hasattr(_geom, n)]
    img = np.zeros((40, 40, 3), np.uint8)
    with pytest.raises(TypeError, match="baseline"):
        _geom.visibility_maps(img, np.array([[1.0, 1.0, 30.0, 30.0]]), baseline=True)


def test_baseline_gives_the_same_maps() -> None:
    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    img[30:90, 40:120] = (200, 60, 30)
    # inside, beyond the top-left and bottom-right borders, and one small box (all ones)
    boxes = np.array(
        [
            [35.0, 25.0, 125.0, 95.0],
            [-10.0, -5.0, 60.0, 70.0],
            [100.5, 80.2, 170.0, 130.0],
            [3.0, 4.0, 20.0, 18.0],
        ]
    )
    for kw in ({}, {"short_edge": 41, "passes": 3, "blur_ksize": 5}):
        fast = _geom.visibility_maps(img, boxes, **kw)
        base = _testing.visibility_maps_baseline(img, boxes, **kw)
        assert len(fast) == len(base) == len(boxes)
        for (x0, y0, m), (bx0, by0, bm) in zip(fast, base, strict=True):
            assert (x0, y0) == (bx0, by0)
            np.testing.assert_array_equal(m, bm)
        assert float(fast[0][2].min()) < 0.5 and np.all(fast[3][2] == 1.0)
