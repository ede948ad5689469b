"""FFI error cases for two visibility helpers that visibility.py does not cover yet
(added by the metrics engineer so that test_every_binding_is_covered passes; to be folded into
visibility.py by its owner). Structure: see test_ffi_errors.py."""

import numpy as np

from sempose import _geom as g

MAP = np.linspace(0.0, 1.0, 12, dtype=np.float32).reshape(3, 4)
IMG = np.zeros((20, 30, 3), np.uint8)
BOXES = np.array([[2.0, 2.0, 18.0, 15.0], [0.0, 1.0, 30.0, 20.0]])

# No box at all is valid (no map).
VALID = {"visibility_maps_baseline": (g._testing.visibility_maps_baseline, (IMG, BOXES), {}, {"1:empty"})}

CASES = {
    "mbd_resize_f32": [
        (
            "dtype",
            lambda: g._testing.mbd_resize_f32(MAP.astype(np.float64), 6, 8),
            r"map: expected dtype float32",
        ),
        ("shape", lambda: g._testing.mbd_resize_f32(MAP[None], 6, 8), r"map: expected shape \(H, W\)"),
        (
            "layout",
            lambda: g._testing.mbd_resize_f32(MAP[:, ::2], 6, 8),
            r"map: array of shape \[3, 2\] is not C-contiguous",
        ),
        (
            "empty",
            lambda: g._testing.mbd_resize_f32(np.zeros((0, 4), np.float32), 6, 8),
            r"map: expected shape",
        ),
        ("value", lambda: g._testing.mbd_resize_f32(MAP, 0, 8), r"height, width: must be positive"),
    ],
    "mbd_gaussian_kernel": [
        ("value", lambda: g._testing.mbd_gaussian_kernel(4, 1.0), r"ksize: must be odd and positive"),
        ("value", lambda: g._testing.mbd_gaussian_kernel(0, 1.0), r"ksize: must be odd"),
        ("nan", lambda: g._testing.mbd_gaussian_kernel(9, float("nan")), r"sigma=NaN"),
    ],
}

_BOX = np.array([[2.0, 2.0, 18.0, 15.0]])
_K = np.array([[100.0, 0, 15], [0, 100.0, 10], [0, 0, 1]])
_R = np.eye(3)[None].copy()
_T = np.array([[0.0, 0.0, 500.0]])
_L = np.array([0], np.int64)


def _batch(**kw):
    args = dict(
        heights=[20], widths=[30], boxes=[_BOX], labels=[_L], R=[_R], t=[_T], K=[_K], strategy="center"
    )
    args.update(kw)
    return lambda: g.assign_targets_batch(**args)


CASES["assign_targets_batch"] = [
    ("shape", _batch(widths=[30, 30]), r"widths: expected one entry per image \(1\), got 2"),
    ("shape", _batch(boxes=[np.zeros((1, 3))]), r"boxes"),
    ("nan", _batch(boxes=[np.array([[np.nan, 2.0, 18.0, 15.0]])]), r"boxes"),
    ("dtype", _batch(labels=[_L.astype(np.float64)]), r"labels"),
    ("degenerate", _batch(t=[np.array([[0.0, 0.0, -5.0]])]), r"t"),
    ("value", _batch(strategy="nope"), r"strategy"),
]
