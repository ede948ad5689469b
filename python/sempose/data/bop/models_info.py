"""``models_info.json``: reading it with its sanity checks, and computing an entry from a mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sempose.data.bop.files import int_keys, load_json
from sempose.errors import DatasetError, InvalidInputError

__all__ = ["MAX_DIAMETER_MM", "compute_model_info", "read_models_info"]

#: Largest plausible object diameter (mm): 10 m. BOP objects are 40-500 mm; a larger value is
#: a unit error (e.g. µm) or a corrupt file, and would make every pose pass the ADD(-S) test.
MAX_DIAMETER_MM = 1.0e4


def read_models_info(path: Path) -> dict[int, dict[str, Any]]:
    """``obj_id -> info`` as in the file; every object needs a finite ``diameter`` in
    ``(0, MAX_DIAMETER_MM]`` mm (the ADD(-S) thresholds are fractions of it)."""
    info = int_keys(load_json(path), path)
    for oid, v in info.items():
        if not isinstance(v, dict) or "diameter" not in v:
            raise DatasetError(f"{path}: object {oid}: missing diameter")
        try:
            d = float(v["diameter"])
        except (TypeError, ValueError):
            raise DatasetError(f"{path}: object {oid}: diameter is not a number") from None
        if not np.isfinite(d) or d <= 0 or d > MAX_DIAMETER_MM:
            raise DatasetError(
                f"{path}: object {oid}: diameter must be positive and at most "
                f"{MAX_DIAMETER_MM:g} mm, got {d}"
            )
    return info


def compute_model_info(mesh: Any) -> dict[str, float]:
    """``models_info`` entry of a mesh (mm): ``diameter`` (largest distance between two vertices,
    exact, over the convex hull), ``min_x/y/z`` and ``size_x/y/z`` of the bounding box."""
    from scipy.spatial.distance import pdist

    pts = np.asarray(mesh.vertices, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InvalidInputError(f"mesh: expected vertices of shape (P, 3), got {pts.shape}")
    cand = pts
    if len(pts) > 4:
        try:
            from scipy.spatial import ConvexHull

            cand = pts[ConvexHull(pts).vertices]
        except Exception:  # flat or degenerate point sets: fall back to all points
            cand = pts
    diameter = float(pdist(cand).max()) if len(cand) > 1 else 0.0
    lo, hi = pts.min(0), pts.max(0)
    size = hi - lo
    return {
        "diameter": diameter,
        "min_x": float(lo[0]),
        "min_y": float(lo[1]),
        "min_z": float(lo[2]),
        "size_x": float(size[0]),
        "size_y": float(size[1]),
        "size_z": float(size[2]),
    }
