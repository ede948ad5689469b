"""The overlays of ``sempose predict`` (no ground truth), drawn as the report's: per detection the
contour of the projected model (when the models are known) or the projected 3D bounding box from
``models_info.json``, the 2D box, coloured per object id, labels that do not cover each other and
a legend strip of the objects. The overlays that compare with ground truth are
:mod:`sempose.overlay`'s."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from sempose.overlay import Model, draw_label, object_name, silhouette_contours, upscale_factor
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


def _as_model(obj_id: int, m: Any, info: Mapping[str, Any] | None) -> Model:
    """A :class:`sempose.overlay.Model` (mesh with faces) as is; model points ``(N, 3)`` as a
    point-only model (its silhouette is the points dilated and closed)."""
    if isinstance(m, Model):
        return m
    return Model(np.asarray(m, np.float64), None, 0.0, False, object_name(obj_id, info))


def _legend(width: int, entries: Sequence[tuple[tuple[int, int, int], str]], scale: float) -> np.ndarray:
    """A light strip below the image: one coloured line and name per object drawn, then what
    the lines are."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = 1 if scale < 0.7 else 2
    items = list(entries) + [(None, "contour / 3D box: estimated pose, thin box: 2D detection")]
    widths = [
        (36 if c is not None else 0) + cv2.getTextSize(t, font, scale, thick)[0][0] + 22 for c, t in items
    ]
    (_, th), base = cv2.getTextSize("Ag", font, scale, thick)
    row_h = th + base + 14
    rows: list[list[int]] = [[]]
    x = 8
    for i, wd in enumerate(widths):  # wrap onto further rows instead of shrinking the text
        if rows[-1] and x + wd > width - 8:
            rows.append([])
            x = 8
        rows[-1].append(i)
        x += wd
    strip = np.full((row_h * len(rows), width, 3), 235, np.uint8)
    for r, idx in enumerate(rows):
        x, y = 8, r * row_h + row_h // 2
        for i in idx:
            color, text = items[i]
            if color is not None:
                cv2.line(strip, (x, y), (x + 28, y), (60, 60, 60), 5, cv2.LINE_AA)
                cv2.line(strip, (x, y), (x + 28, y), color, 3, cv2.LINE_AA)
                x += 36
            cv2.putText(strip, text, (x, y + th // 2), font, scale, (20, 20, 20), thick, cv2.LINE_AA)
            x += widths[i] - (36 if color is not None else 0)
    return strip


def draw_overlay(
    image: np.ndarray,
    K: F64,
    detections: Iterable[Detection],
    model_points: Mapping[int, Any] | None = None,
    models_info: Mapping[int, Mapping[str, Any]] | None = None,
    legend: bool = True,
) -> np.ndarray:
    """RGB overlay drawn as the report's (:func:`sempose.overlay.draw_evaluated`): the image at an
    integer upscale (at least :data:`sempose.overlay.MIN_WIDTH` px wide), per detection the
    contour of its projected model (``model_points``: a :class:`sempose.overlay.Model` mesh, or
    model points ``(N, 3)`` mm) or else its projected 3D box from ``models_info``, and its 2D box,
    coloured per object; labels ``name score`` (models_info ``name``, else ``obj <id>``) in white
    on a dark box, placed so that none covers another; a legend strip of the objects below."""
    dets = list(detections)
    h, w = image.shape[:2]
    s = upscale_factor(w)
    out = cv2.resize(np.ascontiguousarray(image), (w * s, h * s), interpolation=cv2.INTER_CUBIC)
    out = np.ascontiguousarray(out)
    Ks = np.asarray(K, np.float64).copy()
    Ks[:2] *= s
    Ks[0, 2] += (s - 1) / 2.0  # pixel centres: the same scaling as the report's overlays
    Ks[1, 2] += (s - 1) / 2.0
    shape = (h * s, w * s)
    lw = max(2, round(1.5 * s))
    scale = max(0.55, min(1.0, shape[0] / 700.0))
    labels: list[tuple[str, tuple[int, int], tuple[int, int, int]]] = []
    for d in dets:
        color = object_color(d.obj_id)
        info = (models_info or {}).get(d.obj_id)
        m = (model_points or {}).get(d.obj_id)
        if m is not None:
            cs = silhouette_contours(_as_model(d.obj_id, m, info), d.R, d.t, Ks, shape)
            cv2.drawContours(out, cs, -1, (0, 0, 0), lw + 2, cv2.LINE_AA)  # dark rim
            cv2.drawContours(out, cs, -1, color, lw, cv2.LINE_AA)
        elif info is not None and all(k in info for k in ("min_x", "size_x")):
            uv, ok = project(box_corners(info), d.R, d.t, Ks)
            if ok.all() and np.all(np.isfinite(uv)):
                for a, b in _BOX_EDGES:
                    p = (int(round(uv[a][0])), int(round(uv[a][1])))
                    q = (int(round(uv[b][0])), int(round(uv[b][1])))
                    cv2.line(out, p, q, (0, 0, 0), lw + 2, cv2.LINE_AA)
                    cv2.line(out, p, q, color, lw, cv2.LINE_AA)
        x1, y1, x2, y2 = (int(round(v * s)) for v in d.box)
        cv2.rectangle(out, (x1, y1), (x2, y2), color, 1)
        labels.append((f"{object_name(d.obj_id, info)} {d.score:.2f}", (x1, y1 - 2), color))
    placed: list[tuple[int, int, int, int]] = []
    for text, anchor, color in labels:  # on top of every drawing, none over another
        draw_label(out, text, anchor, color, scale, avoid=placed)
    if legend:
        names = {d.obj_id: object_name(d.obj_id, (models_info or {}).get(d.obj_id)) for d in dets}
        entries = [(object_color(o), names[o]) for o in sorted(names)]
        out = np.concatenate([out, _legend(out.shape[1], entries, scale)], axis=0)
    return out


__all__ = ["box_corners", "draw_overlay", "object_color", "overlay_selection", "project"]
