"""``models_info.json``: reading it with its sanity checks, and computing an entry from a mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose.data.bop.files import int_keys, load_json
from sempose.errors import DatasetError, InvalidInputError

__all__ = [
    "DIAMETER_FACTOR",
    "MAX_DIAMETER_MM",
    "MODEL_EXTENT_MM",
    "check_depth_scale",
    "check_model_units",
    "compute_model_info",
    "read_models_info",
]

#: Largest plausible object diameter (mm): 10 m. BOP objects are 40-500 mm; a larger value is
#: a unit error (e.g. µm) or a corrupt file, and would make every pose pass the ADD(-S) test.
MAX_DIAMETER_MM = 1.0e4
#: Plausible vertex extent (bounding-box diagonal, mm) of a model: 1 mm to 10 m.
MODEL_EXTENT_MM = (1.0, MAX_DIAMETER_MM)
#: Largest accepted ratio between ``models_info``'s diameter and the model's vertex extent.
DIAMETER_FACTOR = 2.0


def _number(v: Any) -> float | None:
    """``v`` as a float when it is a JSON number (a bool is not: ``true`` is not 1 mm)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v)


def read_models_info(path: Path) -> dict[int, dict[str, Any]]:
    """``obj_id -> info`` as in the file; every object needs a ``diameter`` that is a finite
    number in ``(0, MAX_DIAMETER_MM]`` mm (the ADD(-S) thresholds are fractions of it)."""
    info = int_keys(load_json(path), path)
    for oid, v in info.items():
        if not isinstance(v, dict) or "diameter" not in v:
            raise DatasetError(f"{path}: object {oid}: missing diameter")
        d = _number(v["diameter"])
        if d is None:
            raise DatasetError(f"{path}: object {oid}: diameter is not a number, got {v['diameter']!r}")
        if not np.isfinite(d) or d <= 0 or d > MAX_DIAMETER_MM:
            raise DatasetError(
                f"{path}: object {oid}: diameter must be positive and at most {MAX_DIAMETER_MM:g} mm, got {d}"
            )
    return info


def check_model_units(
    points: npt.NDArray[np.float64], diameter: float, info_path: Path, model_path: Path, obj_id: int
) -> None:
    """Unit checks of one model against its ``models_info`` entry (both must be in mm):

    - the model's vertex extent (bounding-box diagonal) is within :data:`MODEL_EXTENT_MM` (a PLY
      in metres has extents below 1 mm);
    - ``diameter`` agrees with it within :data:`DIAMETER_FACTOR` (the true diameter lies between
      diagonal / sqrt(3) and the diagonal; a diameter in metres or in µm is 1000x off).

    Raises :class:`sempose.DatasetError` naming the file and the object."""
    pts = np.asarray(points, np.float64)
    extent = float(np.linalg.norm(pts.max(0) - pts.min(0))) if len(pts) else 0.0
    lo, hi = MODEL_EXTENT_MM
    if not lo <= extent <= hi:
        hint = " (a model in metres? BOP models are in mm)" if 0 < extent < lo else ""
        raise DatasetError(
            f"{model_path}: obj_id {obj_id}: vertex extent {extent:.4g} mm is outside the plausible "
            f"[{lo:g}, {hi:g}] mm{hint}"
        )
    if not extent / DIAMETER_FACTOR <= diameter <= extent * DIAMETER_FACTOR:
        raise DatasetError(
            f"{info_path}: obj_id {obj_id}: diameter {diameter:.6g} mm disagrees with the vertex extent "
            f"{extent:.6g} mm of {model_path.name} (more than a factor {DIAMETER_FACTOR:g}; "
            "both must be in mm)"
        )


def check_depth_scale(v: Any, path: Path, what: str = "") -> float:
    """``depth_scale`` (mm per depth-image unit) as a float when finite and > 0, else
    :class:`sempose.DatasetError` naming the file (VSD on zero or negative depth is meaningless)."""
    d = _number(v)
    if d is None or not np.isfinite(d) or d <= 0:
        where = f"{what} " if what else ""
        raise DatasetError(f"{path}: {where}depth_scale must be a finite number > 0, got {v!r}")
    return d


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
