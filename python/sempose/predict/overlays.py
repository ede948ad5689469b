"""The overlays of ``sempose predict`` (no ground truth): per detection the projected model points
(when the models are known) or the projected 3D bounding box from ``models_info.json``, the 2D
box, coloured per object id (as the paper's qualitative figure), and a label. The overlays that
compare with ground truth are :mod:`sempose.overlay`'s."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from sempose.overlay import draw_label, object_name
from sempose.predict.predictor import Detection

F64 = npt.NDArray[np.float64]


def object_color(obj_id: int) -> tuple[int, int, int]:
    """A fixed RGB colour per object id (matplotlib tab20, then a golden-ratio hue walk)."""
    tab20 = [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
        (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120),
        (152, 223, 138), (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210),
        (199, 199, 199), (219, 219, 141), (158, 218, 229),
    ]  # fmt: skip
    if 1 <= obj_id <= len(tab20):
        return tab20[obj_id - 1]
    hue = int((obj_id * 0.618033988749895 % 1.0) * 179)
    bgr = cv2.cvtColor(np.array([[[hue, 200, 230]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[2]), int(bgr[1]), int(bgr[0])


def box_corners(info: Mapping[str, Any]) -> F64:
    """The 8 corners ``(8, 3)`` mm of a models_info bounding box (min_x/y/z, size_x/y/z)."""
    mn = np.array([info["min_x"], info["min_y"], info["min_z"]], np.float64)
    sz = np.array([info["size_x"], info["size_y"], info["size_z"]], np.float64)
    return mn + sz * np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], np.float64)


_BOX_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7)]


def project(points: F64, R: F64, t: F64, K: F64) -> tuple[F64, npt.NDArray[np.bool_]]:
    """Pixel coordinates ``(N, 2)`` of model points and whether each is in front of the camera."""
    cam = points @ R.T + t
    z = cam[:, 2]
    ok = z > 1e-6
    uv = (cam @ K.T)[:, :2] / np.where(ok, z, 1.0)[:, None]
    return uv, ok


def overlay_selection(detections: Iterable[Detection], min_score: float = 0.5) -> list[Detection]:
    """The detections worth drawing: per ``obj_id`` the best-scoring one, plus any other of the same
    object scoring at least ``min_score`` (predictions are written at a low threshold because BOP
    matching keeps the best per object; drawing all of them would hide the image)."""
    best: dict[int, Detection] = {}
    for d in detections:
        if d.obj_id not in best or d.score > best[d.obj_id].score:
            best[d.obj_id] = d
    keep = {id(d) for d in best.values()}
    return [d for d in detections if id(d) in keep or d.score >= min_score]


def draw_overlay(
    image: np.ndarray,
    K: F64,
    detections: Iterable[Detection],
    model_points: Mapping[int, F64] | None = None,
    models_info: Mapping[int, Mapping[str, Any]] | None = None,
) -> np.ndarray:
    """RGB overlay: projected model points (when given for the object) or 3D box, plus the 2D box,
    coloured per object, and a label ``name score`` (models_info ``name``, else ``obj <id>``) in
    white on a dark box (:func:`sempose.overlay.draw_label`)."""
    out = np.ascontiguousarray(image.copy())
    h, w = out.shape[:2]
    labels: list[tuple[str, tuple[int, int], tuple[int, int, int]]] = []
    for d in detections:
        color = object_color(d.obj_id)
        pts = (model_points or {}).get(d.obj_id)
        if pts is not None:
            uv, ok = project(pts, d.R, d.t, K)
            uv = np.round(uv[ok]).astype(np.int64)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            uv = uv[inside]
            out[uv[:, 1], uv[:, 0]] = color
        elif models_info is not None and d.obj_id in models_info:
            uv, ok = project(box_corners(models_info[d.obj_id]), d.R, d.t, K)
            if ok.all():
                for a, b in _BOX_EDGES:
                    p, q = uv[a], uv[b]
                    cv2.line(
                        out,
                        (int(round(p[0])), int(round(p[1]))),
                        (int(round(q[0])), int(round(q[1]))),
                        color,
                        1,
                        cv2.LINE_AA,
                    )
        x1, y1, x2, y2 = (int(round(v)) for v in d.box)
        cv2.rectangle(out, (x1, y1), (x2, y2), color, 1)
        name = object_name(d.obj_id, (models_info or {}).get(d.obj_id))
        labels.append((f"{name} {d.score:.2f}", (x1, y1 - 1), color))
    for text, anchor, color in labels:  # on top of every drawing
        draw_label(out, text, anchor, color)
    return out


__all__ = ["box_corners", "draw_overlay", "object_color", "overlay_selection", "project"]
