"""FFI error cases of the renderer binding (py_render.rs, ``sempose._geom.MeshSet``); see
tests/test_ffi_errors.py for the structure: ``VALID`` calls whose array and float arguments are
mutated one by one (each mutation must raise ``InvalidInputError``) and explicit ``CASES``
``(kind, thunk, regex)`` whose message must name the argument at fault."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sempose import _geom

V = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
F = np.array([[0, 1, 2]], dtype=np.int64)
C = np.full((3, 3), 0.5)
N = np.tile([0.0, 0.0, -1.0], (3, 1))
K = np.array([[500.0, 0.0, 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]])
IDS = np.array([0, 0], dtype=np.int64)
R = np.eye(3)[None].repeat(2, 0)
T = np.array([[0.0, 0.0, 500.0], [5.0, 0.0, 400.0]])
LIGHT = np.array([0.2, -0.3, -1.0])


def _set() -> _geom.MeshSet:
    return _geom.MeshSet([V], [F], [C], [N])


def _mesh(v=V, f=F, c=C, n=N) -> Callable[[], object]:
    return lambda: _geom.MeshSet([v], [f], [c], [n])


def _render(**kw) -> Callable[[], object]:
    args = {"K": K, "width": 64, "height": 48, "mesh_ids": IDS, "R": R, "t": T}
    args.update(kw)
    return lambda: _set().render(**args)


def _sil(**kw) -> Callable[[], object]:
    args = {"K": K, "width": 64, "height": 48, "mesh_ids": IDS, "R": R, "t": T}
    args.update(kw)
    return lambda: _set().silhouettes(**args)


def _nan(a: np.ndarray) -> np.ndarray:
    b = a.copy()
    b.flat[1] = np.nan
    return b


MS = _set()

VALID = {
    "MeshSet.render": (
        MS.render,
        (K, 64, 48, IDS, R, T),
        {"light_dir": LIGHT, "ambient": 0.3, "near": 1.0},
        set(),
    ),
    "MeshSet.silhouettes": (MS.silhouettes, (K, 64, 48, IDS, R, T), {"pad": 10, "near": 1.0}, set()),
}

CASES: dict[str, list[tuple[str, Callable[[], object], str]]] = {
    "MeshSet": [
        ("shape", _mesh(v=V[:, :2].copy()), r"vertices\[0\].*shape"),  # vertices-shape
        ("type", _mesh(v=V.tolist()), r"vertices\[0\].*numpy array"),  # vertices-list
        ("layout", _mesh(v=np.asfortranarray(V)), r"vertices\[0\].*contiguous"),  # vertices-noncontig
        ("nan", _mesh(v=_nan(V)), r"vertices\[0\].*non-finite"),  # vertices-nan
        ("dtype", _mesh(f=F.astype(np.float64)), r"faces\[0\].*dtype"),  # faces-dtype
        ("value", _mesh(f=np.array([[0, 1, 3]], dtype=np.int64)), r"faces.*out of range"),  # faces-range
        ("value", _mesh(f=np.array([[0, -1, 2]], dtype=np.int64)), r"faces.*out of range"),  # faces-negative
        ("value", _mesh(c=C * 3), r"colors.*\[0, 1\]"),  # colors-range
        ("shape", _mesh(c=C[:2].copy()), r"colors"),  # colors-rows
        ("nan", _mesh(n=_nan(N)), r"normals\[0\].*non-finite"),  # normals-nan
        (
            "value",
            lambda: _geom.MeshSet([V, V], [F], [C], [N]),
            r"faces: expected a list of 2",
        ),  # lists-length
        ("empty", lambda: _geom.MeshSet([], [], [], []), r"meshes"),  # empty-set
    ],
    "MeshSet.render": [
        ("shape", _render(K=K[:2].copy()), r"K.*shape"),  # K-shape
        (
            "value",
            _render(K=np.array([[500.0, 0, 32], [0, 500, 24], [0, 0.1, 1]])),
            r"K: expected \[\[fx",
        ),  # K-row
        ("value", _render(K=np.diag([-1.0, 500.0, 1.0])), r"K: fx and fy must be > 0"),  # K-focal
        ("value", _render(width=0), r"width"),  # width-zero
        ("value", _render(width=-5), r"width: must be >= 0"),  # width-negative
        ("value", _render(height=10**6), r"height"),  # height-huge
        ("value", _render(mesh_ids=np.array([0, 1], dtype=np.int64)), r"mesh_ids.*out of range"),  # ids-range
        ("dtype", _render(mesh_ids=np.array([0.0, 0.0])), r"mesh_ids.*dtype"),  # ids-dtype
        ("shape", _render(R=np.repeat(R, 2, 0)), r"R.*shape"),  # R-count
        ("degenerate", _render(R=2 * R), r"R: degenerate input at row 0: not a rotation"),  # R-not-rotation
        (
            "degenerate",
            _render(R=np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0])])),
            r"R:.*not a rotation",
        ),  # R-reflection
        ("nan", _render(t=_nan(T)), r"t: contains a non-finite"),  # t-nan
        ("degenerate", _render(light_dir=np.zeros(3)), r"light_dir"),  # light-zero
        ("shape", _render(light_dir=np.ones(2)), r"light_dir.*shape"),  # light-shape
        ("value", _render(ambient=1.5), r"ambient"),  # ambient-range
        ("value", _render(near=0.0), r"near"),  # near-zero
        ("nan", _render(near=float("nan")), r"near"),  # near-nan
        ("value", _render(width=20_000, height=20_000), r"exceeds"),  # image-area
    ],
    "MeshSet.silhouettes": [
        ("value", _sil(pad=-1), r"pad: must be >= 0"),  # pad-negative
        ("value", _sil(pad=10**6), r"pad"),  # pad-huge
        ("value", _sil(pad=10_000), r"pad: padded canvas"),  # pad-canvas
    ],
}
