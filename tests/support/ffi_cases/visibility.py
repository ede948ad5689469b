"""Bad-input cases of the visibility and label bindings, for the FFI error harness
(tests/test_ffi_errors.py). Each case: ``(name, call, exception, message regex)``; ``call`` takes
no argument and must raise ``exception`` (a ``ValueError`` subclass) whose message matches —
never crash, hang or panic across the boundary. Also run by tests/test_visibility_ffi.py."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sempose import InvalidInputError, _geom

IMG = np.zeros((20, 30, 3), np.uint8)
BOX = np.array([[2.0, 2.0, 18.0, 15.0]])
K = np.array([[100.0, 0, 15], [0, 100.0, 10], [0, 0, 1]])
R = np.eye(3)[None].copy()
T = np.array([[0.0, 0.0, 500.0]])
L = np.array([0], np.int64)

Case = tuple[str, Callable[[], object], type[BaseException], str]


def _assign(**kw: object) -> Callable[[], object]:
    args: dict[str, object] = {
        "height": 20,
        "width": 30,
        "boxes": BOX,
        "labels": L,
        "R": R,
        "t": T,
        "K": K,
        "strategy": "center",
    }
    args.update(kw)
    return lambda: _geom.assign_targets(**args)  # type: ignore[arg-type]


CASES: list[Case] = [
    (
        "visibility: image wrong dtype",
        lambda: _geom.visibility_maps(IMG.astype(np.float32), BOX),
        InvalidInputError,
        "image.*dtype",
    ),
    (
        "visibility: image 2-D",
        lambda: _geom.visibility_maps(IMG[..., 0], BOX),
        InvalidInputError,
        r"image.*shape",
    ),
    (
        "visibility: image not contiguous",
        lambda: _geom.visibility_maps(IMG[:, ::2], BOX),
        InvalidInputError,
        "contiguous",
    ),
    (
        "visibility: boxes wrong shape",
        lambda: _geom.visibility_maps(IMG, np.zeros((1, 3))),
        InvalidInputError,
        r"boxes.*\(G, 4\)",
    ),
    (
        "visibility: boxes int dtype",
        lambda: _geom.visibility_maps(IMG, BOX.astype(np.int64)),
        InvalidInputError,
        "boxes.*dtype",
    ),
    (
        "visibility: NaN box",
        lambda: _geom.visibility_maps(IMG, np.array([[np.nan, 0, 5, 5]])),
        InvalidInputError,
        r"boxes\[0\].*non-finite",
    ),
    (
        "visibility: Inf box",
        lambda: _geom.visibility_maps(IMG, np.array([[0, 0, np.inf, 5]])),
        InvalidInputError,
        r"boxes\[0\]",
    ),
    (
        "visibility: reversed box",
        lambda: _geom.visibility_maps(IMG, np.array([[9.0, 0, 5, 5]])),
        InvalidInputError,
        "x1 <= x2",
    ),
    (
        "visibility: box outside",
        lambda: _geom.visibility_maps(IMG, np.array([[40.0, 0, 50, 5]])),
        InvalidInputError,
        "no pixel inside",
    ),
    (
        "visibility: zero-size box",
        lambda: _geom.visibility_maps(IMG, np.array([[4.0, 4, 4, 9]])),
        InvalidInputError,
        "no pixel inside",
    ),
    (
        "visibility: even ksize",
        lambda: _geom.visibility_maps(IMG, BOX, blur_ksize=8),
        InvalidInputError,
        "blur_ksize",
    ),
    (
        "visibility: seed_step 0",
        lambda: _geom.visibility_maps(IMG, BOX, seed_step=0),
        InvalidInputError,
        "seed_step",
    ),
    (
        "visibility: negative alpha",
        lambda: _geom.visibility_maps(IMG, BOX, alpha=-1.0),
        InvalidInputError,
        "alpha",
    ),
    (
        "visibility: NaN margin",
        lambda: _geom.visibility_maps(IMG, BOX, margin=float("nan")),
        InvalidInputError,
        "margin",
    ),
    (
        "batch: length mismatch",
        lambda: _geom.visibility_maps_batch([IMG], [BOX, BOX]),
        InvalidInputError,
        "one box array per image",
    ),
    ("batch: not a list", lambda: _geom.visibility_maps_batch(3, [BOX]), InvalidInputError, "images"),
    (
        "batch: bad image i",
        lambda: _geom.visibility_maps_batch([IMG, IMG[..., :2]], [BOX, BOX]),
        InvalidInputError,
        r"images\[1\]",
    ),
    (
        "batch: bad box names image",
        lambda: _geom.visibility_maps_batch([IMG, IMG], [BOX, np.array([[np.nan, 0, 1, 1]])]),
        InvalidInputError,
        r"images\[1\]\.boxes\[0\]",
    ),
    (
        "distance: seed outside",
        lambda: _geom._testing.mbd_distance(IMG, np.array([[30, 0]]), 1e-5),
        InvalidInputError,
        r"seeds\[0\]",
    ),
    (
        "distance: NaN factor",
        lambda: _geom._testing.mbd_distance(IMG, np.array([[0, 0]]), float("nan")),
        InvalidInputError,
        "factor",
    ),
    ("resize: zero size", lambda: _geom._testing.mbd_resize_u8(IMG, 0, 5), InvalidInputError, "positive"),
    ("blur: even ksize", lambda: _geom._testing.mbd_gaussian_blur(IMG, 4), InvalidInputError, "ksize"),
    ("seeds: zero step", lambda: _geom._testing.mbd_border_seeds(5, 5, 0), InvalidInputError, "positive"),
    ("assign: unknown strategy", _assign(strategy="atss"), InvalidInputError, "strategy"),
    ("assign: labels length", _assign(labels=np.array([0, 1], np.int64)), InvalidInputError, "labels"),
    ("assign: R shape", _assign(R=np.eye(3)), InvalidInputError, r"R.*shape"),
    ("assign: NaN t", _assign(t=np.array([[0.0, np.nan, 500.0]])), InvalidInputError, "t.*non-finite"),
    ("assign: t_z <= 0", _assign(t=np.array([[0.0, 0.0, 0.0]])), InvalidInputError, "t_z"),
    (
        "assign: K skew",
        _assign(K=np.array([[100.0, 1.0, 15], [0, 100.0, 10], [0, 0, 1]])),
        InvalidInputError,
        "K",
    ),
    ("assign: NaN box", _assign(boxes=np.array([[np.nan, 0, 5, 5]])), InvalidInputError, r"boxes\[0\]"),
    ("assign: zero image", _assign(height=0), InvalidInputError, "image_size"),
    ("assign: missing maps", _assign(strategy="visible_mbd"), InvalidInputError, "visibility"),
    (
        "assign: wrong map count",
        _assign(strategy="visible_mask", visibility=[]),
        InvalidInputError,
        "expected 1 maps",
    ),
    (
        "assign: bad map item",
        _assign(strategy="visible_mask", visibility=[(0, 0)]),
        InvalidInputError,
        r"visibility\[0\]",
    ),
    (
        "assign: negative map origin",
        _assign(strategy="visible_mask", visibility=[(-1, 0, np.ones((2, 2), np.float32))]),
        InvalidInputError,
        r"visibility\[0\]",
    ),
    (
        "assign: NaN map",
        _assign(strategy="visible_mask", visibility=[(0, 0, np.full((2, 2), np.nan, np.float32))]),
        InvalidInputError,
        r"visibility\[0\].*non-finite",
    ),
    (
        "assign: map dtype",
        _assign(strategy="visible_mask", visibility=[(0, 0, np.ones((2, 2)))]),
        InvalidInputError,
        r"visibility\[0\].*dtype",
    ),
    ("assign: stride 0", _assign(strides=[0, 16, 32, 64, 128]), InvalidInputError, "strides"),
    ("assign: ranges count", _assign(regress_ranges=[(0.0, 1.0)]), InvalidInputError, "regress_ranges"),
    ("assign: radius 0", _assign(center_radius=0.0), InvalidInputError, "center_radius"),
]
