"""FFI error cases of the convex-hull collision binding (``sempose._geom.HullSet``, used by
``sempose synth`` placement); see tests/test_ffi_errors.py for the structure: ``VALID`` calls whose
array arguments are mutated one by one (each mutation must raise ``InvalidInputError``) and explicit
``CASES`` ``(kind, thunk, regex)`` whose message must name the argument at fault."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sempose import _geom

CUBE = np.array([[x, y, z] for x in (0.0, 10.0) for y in (0.0, 10.0) for z in (0.0, 10.0)])
IDS = np.array([0, 0], dtype=np.int64)
R = np.eye(3)[None].repeat(2, 0)
T = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
HS = _geom.HullSet([CUBE])


def _nan(a: np.ndarray) -> np.ndarray:
    b = a.copy()
    b.flat[1] = np.nan
    return b


def _pairs(**kw) -> Callable[[], object]:
    args = {"mesh_ids": IDS, "R": R, "t": T}
    args.update(kw)
    return lambda: HS.intersecting_pairs(**args)


VALID = {
    "HullSet.intersecting_pairs": (HS.intersecting_pairs, (IDS, R, T), {}, set()),
}

CASES: dict[str, list[tuple[str, Callable[[], object], str]]] = {
    "HullSet": [
        ("shape", lambda: _geom.HullSet([CUBE[:, :2].copy()]), r"points\[0\].*shape"),
        ("nan", lambda: _geom.HullSet([_nan(CUBE)]), r"points\[0\].*non-finite"),
        (
            "degenerate",
            lambda: _geom.HullSet([np.c_[CUBE[:, :2], np.zeros(8)]]),
            r"points\[0\]: no 3D convex hull",
        ),
    ],
    "HullSet.intersecting_pairs": [
        ("value", _pairs(mesh_ids=np.array([0, 1], dtype=np.int64)), r"mesh_ids: entry 1"),
        ("degenerate", _pairs(R=2 * R), r"R: degenerate input at row 0: not a rotation"),
        ("shape", _pairs(t=np.zeros((3, 3))), r"t: expected shape \(2, 3\)"),
        ("value", lambda: HS.intersecting_pairs(IDS, R, T, only=5), r"only: index 5 is out of range"),
    ],
}
