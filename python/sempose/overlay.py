"""Overlays that show right and wrong: ground truth and estimates as projected model contours.

For an image with ground truth (a BOP split and a results CSV), :func:`draw_evaluated` draws

- every target GT instance as a thin white contour of its projected model,
- the **scored** estimates only (per image and object the top ``inst_count`` by score, as the
  evaluator keeps them; ``all_estimates=True`` draws every estimate of a target object), each as
  a contour, **solid green** when its ADD(-S) error (ADD-S for symmetric objects) to the GT it
  is matched to is below ``0.1 × diameter`` and **dashed red** otherwise (the evaluator's
  matching, :func:`sempose.evaluation.matching.greedy_match`: by descending score to the
  unmatched GT with the lowest error); solid against dashed is the cue that needs no colour,
- a label per estimate: object name (``models_info`` ``name``, else ``obj <id>``), score and the
  comparison that decided the colour (``0.07d < 0.1d``, ``0.10d >= 0.1d``; :func:`error_text`
  shows as many digits as it takes for the printed number to be on the side of 0.1 d that the
  error is), in white on a dark box with a coloured edge; a target GT without any estimate is
  labelled ``missed``,
- a legend strip below the image.

Small images are drawn at an integer upscale (at least :data:`MIN_WIDTH` px wide) so that the
contours and labels stay readable. :func:`draw_label` is shared with the GT-less overlays of
``sempose predict`` (:func:`sempose.predict.draw_overlay`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from sempose import atomic, metrics
from sempose.data.bop import BopDataset
from sempose.data.results import read_results
from sempose.evaluation.matching import PairTable, greedy_match

F64 = npt.NDArray[np.float64]

#: RGB colours of the overlays.
GT_COLOR = (255, 255, 255)
CORRECT_COLOR = (40, 210, 70)
WRONG_COLOR = (235, 45, 45)
LABEL_BG = (20, 20, 20)
#: Images narrower than this are drawn at an integer upscale.
MIN_WIDTH = 640
#: The correctness threshold of the colours (fraction of the object diameter).
CORRECT_FRACTION = 0.1

__all__ = [
    "CORRECT_FRACTION",
    "Estimate",
    "Model",
    "draw_evaluated",
    "draw_dashed_contours",
    "draw_label",
    "error_text",
    "is_right",
    "match_estimates",
    "object_name",
    "scored_estimates",
    "silhouette_contours",
    "upscale_factor",
    "write_evaluated_overlays",
]


@dataclass
class Model:
    """One object for drawing and scoring: ``vertices`` (P, 3) mm, ``faces`` (F, 3) or None
    (point-only model), ``diameter`` mm, ``symmetric`` (ADD-S instead of ADD), ``name``."""

    vertices: F64
    faces: npt.NDArray[np.int64] | None
    diameter: float
    symmetric: bool
    name: str


@dataclass
class Estimate:
    """A pose estimate of one image: ``obj_id``, ``score``, ``R`` (3, 3), ``t`` (3,) mm."""

    obj_id: int
    score: float
    R: F64
    t: F64


def object_name(obj_id: int, info: Mapping[str, Any] | None) -> str:
    """``info["name"]`` when present (the synthetic set writes it; BOP files have none), else
    ``obj <id>``."""
    name = (info or {}).get("name")
    return str(name) if isinstance(name, str) and name.strip() else f"obj {int(obj_id)}"


def silhouette_contours(
    model: Model, R: F64, t: F64, K: F64, shape: tuple[int, int]
) -> list[npt.NDArray[np.int32]]:
    """Outer contours (OpenCV format, px) of the model's projected silhouette in an image of
    ``shape`` (h, w): the projected triangles filled (sub-pixel), or for a point-only model the
    projected points dilated and closed. Empty when any point is behind the camera."""
    h, w = shape
    cam = model.vertices @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)
    if not np.all(cam[:, 2] > 1e-6):
        return []
    uv = (cam @ np.asarray(K, np.float64).T)[:, :2] / cam[:, 2:3]
    if not np.all(np.isfinite(uv)):
        return []
    # a margin around the image so that a silhouette cut by the border keeps its outline
    pad = 4
    mask: np.ndarray = np.zeros((h + 2 * pad, w + 2 * pad), np.uint8)
    uv = np.clip(uv + pad, -1e4, 1e4)
    if model.faces is not None and len(model.faces):
        shift = 3
        tri = np.round(uv[model.faces] * (1 << shift)).astype(np.int32)
        cv2.fillPoly(mask, list(tri), 255, lineType=cv2.LINE_8, shift=shift)
    else:
        p = np.round(uv).astype(np.int64)
        ok = (p[:, 0] >= 0) & (p[:, 0] < mask.shape[1]) & (p[:, 1] >= 0) & (p[:, 1] < mask.shape[0])
        mask[p[ok, 1], p[ok, 0]] = 255
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        mask = cv2.morphologyEx(cv2.dilate(mask, k), cv2.MORPH_CLOSE, k)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [(c - pad).astype(np.int32) for c in contours]


def draw_label(
    image: np.ndarray,
    text: str,
    anchor: tuple[int, int],
    edge: tuple[int, int, int],
    scale: float | None = None,
    avoid: list[tuple[int, int, int, int]] | None = None,
) -> tuple[int, int, int, int]:
    """Draws ``text`` in white on a dark box with a coloured left edge, its bottom-left at
    ``anchor`` (x, y) px, moved inside the image and, when ``avoid`` (boxes ``x1, y1, x2, y2`` of
    earlier labels) is given, down past the labels it would cover (the new box is appended).
    ``scale``: OpenCV font scale (default from the image height: readable at any size). In place;
    ``image`` is RGB uint8. Returns the label's box."""
    h, w = image.shape[:2]
    if scale is None:
        scale = max(0.45, min(1.0, h / 800.0))
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = 1 if scale < 0.7 else 2
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    padx, pady, bar = max(3, int(4 * scale)), max(2, int(4 * scale)), max(3, int(6 * scale))
    bw, bh = tw + 2 * padx + bar, th + base + 2 * pady
    x = int(min(max(anchor[0], 0), max(w - bw, 0)))
    y = int(min(max(anchor[1], bh), h))
    if avoid is not None:
        for _ in range(len(avoid) + 1):
            hit = [b for b in avoid if x < b[2] and b[0] < x + bw and y - bh < b[3] and b[1] < y]
            if not hit:
                break
            y = max(b[3] for b in hit) + bh + 1
            if y > h:  # no room below: back up above the first label hit
                y = max(bh, min(b[1] for b in hit) - 1)
                break
    x2, y1 = min(x + bw, w), max(y - bh, 0)
    roi = image[y1:y, x:x2]
    if roi.size:
        image[y1:y, x:x2] = (0.25 * roi + 0.75 * np.array(LABEL_BG)).astype(np.uint8)
    cv2.rectangle(image, (x, y1), (x + bar - 1, y - 1), edge, -1)
    cv2.putText(
        image, text, (x + bar + padx, y - pady - base), font, scale, (255, 255, 255), thick, cv2.LINE_AA
    )
    if avoid is not None:
        avoid.append((x, y1, x2, y))
    return (x, y1, x2, y)


def scored_estimates(estimates: Sequence[Estimate], inst_count: Mapping[int, int]) -> list[Estimate]:
    """The estimates the evaluator scores: for each target object (``inst_count`` obj_id → count)
    its top ``inst_count`` by score (ties: input order); other objects' estimates are dropped."""
    out: list[Estimate] = []
    for oid, n in inst_count.items():
        mine = [e for e in estimates if e.obj_id == oid]
        order = sorted(range(len(mine)), key=lambda i: (-mine[i].score, i))
        out += [mine[i] for i in order[: int(n)]]
    return out


def _pose_error(model: Model, e: Estimate, R_gt: F64, t_gt: F64) -> float:
    pts = np.ascontiguousarray(model.vertices)
    fn = metrics.add_s if model.symmetric else metrics.add
    return float(
        fn(pts, e.R[None].astype(np.float64), e.t[None].astype(np.float64), R_gt[None], t_gt[None])[0]
    )


def match_estimates(
    estimates: Sequence[Estimate],
    gts: Sequence[Mapping[str, Any]],
    models: Mapping[int, Model],
) -> list[tuple[int, float]]:
    """Per estimate ``(gt index or -1, ADD(-S) error mm or inf)``: per object, estimates in
    descending score order (ties: input order) each take the unmatched GT (``{"obj_id", "R",
    "t"}``) of their object with the lowest finite ADD(-S) error; this is the evaluator's
    threshold-free matching, :func:`sempose.evaluation.matching.greedy_match`."""
    out: list[tuple[int, float]] = [(-1, math.inf)] * len(estimates)
    order = sorted(range(len(estimates)), key=lambda i: (estimates[i].obj_id, -estimates[i].score, i))
    group: list[int] = []
    est: list[int] = []
    gt: list[int] = []
    errors: list[float] = []
    for i in order:  # pairs sorted by group (object), estimate rank, GT: PairTable's order
        e = estimates[i]
        m = models.get(e.obj_id)
        if m is None:
            continue
        for j, g in enumerate(gts):
            if int(g["obj_id"]) == e.obj_id:
                group.append(e.obj_id)
                est.append(i)
                gt.append(j)
                errors.append(
                    _pose_error(m, e, np.asarray(g["R"], np.float64), np.asarray(g["t"], np.float64))
                )
    if not est:
        return out
    pairs = PairTable(np.asarray(group), np.asarray(est), np.asarray(gt))
    err = np.asarray(errors, np.float64)
    for p in greedy_match(pairs, err).tolist():
        out[int(pairs.est[p])] = (int(pairs.gt[p]), float(err[p]))
    return out


def is_right(error: float, diameter: float, fraction: float = CORRECT_FRACTION) -> bool:
    """The overlays' "right": ``error / diameter < fraction`` (ADD(-S) error and diameter in mm)."""
    return diameter > 0 and error / diameter < fraction


def error_text(error: float, diameter: float, fraction: float = CORRECT_FRACTION) -> str:
    """``"<error/diameter>d < 0.1d"`` when :func:`is_right` (the overlays' green),
    else ``"... >= 0.1d"``, with the fewest digits (at least 2) that keep the printed number on
    the side of the threshold the error is on: ``0.09996d < 0.1d``, never ``0.10d < 0.1d``."""
    if not math.isfinite(error) or diameter <= 0:
        return "no GT"
    ratio = error / diameter
    ok = ratio < fraction  # the colour's rule (is_right)
    for digits in range(2, 21):  # 20 decimals reproduce any ratio near 0.1 exactly
        text = f"{ratio:.{digits}f}"
        if (float(text) < fraction) == ok:
            break
    return f"{text}d {'<' if ok else '>='} {fraction:g}d"


def draw_dashed_contours(
    image: np.ndarray,
    contours: Sequence[npt.NDArray[np.int32]],
    color: tuple[int, int, int],
    thickness: int,
    dash: int | None = None,
    gap: int | None = None,
) -> None:
    """Draws closed ``contours`` (OpenCV format) as dashes of ``dash`` px every ``dash + gap`` px
    of arc length (in place); default 3 and 3.5 line widths (the round caps of a thick line
    take half a width off each gap)."""
    dash = dash if dash is not None else 3 * thickness
    gap = gap if gap is not None else max(3, round(3.5 * thickness))
    period = dash + gap
    for c in contours:
        pts = np.asarray(c, np.float64).reshape(-1, 2)
        if len(pts) < 2:
            continue
        pts = np.concatenate([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        total = float(seg.sum())
        if total <= 0:
            continue
        cum = np.r_[0.0, np.cumsum(seg)]
        for start in np.arange(0.0, total, period):
            ts = np.linspace(start, min(start + dash, total), max(2, int(dash / 2) + 1))
            xy = np.stack([np.interp(ts, cum, pts[:, 0]), np.interp(ts, cum, pts[:, 1])], axis=1)
            cv2.polylines(image, [np.round(xy).astype(np.int32)], False, color, thickness, cv2.LINE_AA)


def upscale_factor(w: int) -> int:
    """The integer upscale at which an image ``w`` px wide is drawn (at least :data:`MIN_WIDTH`)."""
    return max(1, math.ceil(MIN_WIDTH / max(w, 1)))


def _legend(width: int, scale: float) -> np.ndarray:
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = 1 if scale < 0.7 else 2
    items = [
        (GT_COLOR, "ground truth", False),
        (CORRECT_COLOR, f"right (solid): ADD(-S) < {CORRECT_FRACTION:g} d", False),
        (WRONG_COLOR, f"wrong (dashed): >= {CORRECT_FRACTION:g} d", True),
    ]
    def total() -> int:
        return sum(36 + cv2.getTextSize(t, font, scale, thick)[0][0] + 22 for _, t, _ in items)

    while total() > width - 8 and scale > 0.3:  # fit the strip (the line samples do not shrink)
        scale *= 0.92
        thick = 1
    (_, th), base = cv2.getTextSize("Ag", font, scale, thick)
    hh = th + base + 14
    strip = np.full((hh, width, 3), 235, np.uint8)
    x = 8
    for color, text, dashed in items:
        y = hh // 2
        for a, b in [(0, 8), (13, 21), (26, 28)] if dashed else [(0, 28)]:
            cv2.line(strip, (x + a, y), (x + b, y), (60, 60, 60), 5, cv2.LINE_AA)
            cv2.line(strip, (x + a, y), (x + b, y), color, 3, cv2.LINE_AA)
        (tw, _), _ = cv2.getTextSize(text, font, scale, thick)
        cv2.putText(strip, text, (x + 36, y + th // 2), font, scale, (20, 20, 20), thick, cv2.LINE_AA)
        x += 36 + tw + 22
    return strip


def draw_evaluated(
    image: np.ndarray,
    K: F64,
    gts: Sequence[Mapping[str, Any]],
    estimates: Sequence[Estimate],
    models: Mapping[int, Model],
    legend: bool = True,
) -> np.ndarray:
    """The overlay (RGB uint8, upscaled to at least :data:`MIN_WIDTH` px wide, legend strip below)
    of ``image`` (H, W, 3) RGB with intrinsics ``K`` (3, 3): ``gts`` (the target GT instances,
    ``{"obj_id", "R", "t"}`` mm) and ``estimates`` (the ones to draw, e.g. from
    :func:`scored_estimates`), coloured by correctness (see the module docstring)."""
    h, w = image.shape[:2]
    s = upscale_factor(w)
    img = cv2.resize(np.ascontiguousarray(image), (w * s, h * s), interpolation=cv2.INTER_CUBIC)
    Ks = np.asarray(K, np.float64).copy()
    Ks[:2] *= s
    Ks[0, 2] += (s - 1) / 2.0
    Ks[1, 2] += (s - 1) / 2.0
    shape = (h * s, w * s)
    lw = max(2, round(1.5 * s))
    scale = max(0.55, min(1.0, shape[0] / 700.0))
    matches = match_estimates(estimates, gts, models)
    matched_gt = {j for j, _ in matches if j >= 0}
    for g in gts:
        m = models.get(int(g["obj_id"]))
        if m is None:
            continue
        cs = silhouette_contours(m, np.asarray(g["R"]), np.asarray(g["t"]), Ks, shape)
        cv2.drawContours(img, cs, -1, (0, 0, 0), lw + 2, cv2.LINE_AA)
        cv2.drawContours(img, cs, -1, GT_COLOR, max(1, lw - 1), cv2.LINE_AA)
    labels: list[tuple[str, tuple[int, int], tuple[int, int, int]]] = []
    for e, (j, err) in zip(estimates, matches, strict=True):
        m = models.get(e.obj_id)
        if m is None:
            continue
        ok = j >= 0 and is_right(err, m.diameter)
        color = CORRECT_COLOR if ok else WRONG_COLOR
        cs = silhouette_contours(m, e.R, e.t, Ks, shape)
        if ok:
            cv2.drawContours(img, cs, -1, (0, 0, 0), lw + 2, cv2.LINE_AA)  # dark rim: not the scene's colours
            cv2.drawContours(img, cs, -1, color, lw, cv2.LINE_AA)
        else:  # dashed: right and wrong differ without colour
            draw_dashed_contours(img, cs, (0, 0, 0), lw + 2)
            draw_dashed_contours(img, cs, color, lw)
        frac = error_text(err, m.diameter) if j >= 0 else "no GT"
        if cs:
            pts = np.concatenate(cs).reshape(-1, 2)
            anchor = (int(pts[:, 0].min()), int(pts[:, 1].min()) - 2)
        else:
            anchor = (4, 4)
        labels.append((f"{m.name} {e.score:.2f} {frac}", anchor, color))
    for j, g in enumerate(gts):
        m = models.get(int(g["obj_id"]))
        if j in matched_gt or m is None:
            continue
        cs = silhouette_contours(m, np.asarray(g["R"]), np.asarray(g["t"]), Ks, shape)
        if cs:
            pts = np.concatenate(cs).reshape(-1, 2)
            labels.append(
                (f"{m.name}: missed", (int(pts[:, 0].min()), int(pts[:, 1].max()) + 2), WRONG_COLOR)
            )
    placed: list[tuple[int, int, int, int]] = []
    for text, anchor, color in labels:  # labels last: never under a contour
        draw_label(img, text, anchor, color, scale, avoid=placed)
    if legend:
        img = np.concatenate([img, _legend(img.shape[1], scale)], axis=0)
    return img


def load_models(dataset: Any, obj_ids: Sequence[int], symmetric: Sequence[int]) -> dict[int, Model]:
    """:class:`Model` per obj_id of a :class:`sempose.data.bop.BopDataset` (mesh faces when the
    PLY has them; name from models_info)."""
    out = {}
    for oid in obj_ids:
        mesh = dataset.model(oid)
        faces = getattr(mesh, "faces", None)
        info = dataset.models_info[oid]
        out[int(oid)] = Model(
            np.ascontiguousarray(np.asarray(mesh.vertices, np.float64)),
            None if faces is None or len(faces) == 0 else np.asarray(faces, np.int64),
            float(info["diameter"]),
            int(oid) in set(symmetric),
            object_name(oid, info),
        )
    return out


def write_evaluated_overlays(
    dataset_root: str | os.PathLike[str],
    split: str,
    results: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    max_images: int = 8,
    image_ids: Sequence[tuple[int, int]] | None = None,
    symmetric_ids: Sequence[int] | None = None,
    all_estimates: bool = False,
    visib_gt_min: float = 0.1,
) -> list[Path]:
    """Writes ``out_dir/<scene>_<im>.png`` overlays (:func:`draw_evaluated`) for ``image_ids``
    (default: ``max_images`` target images spread evenly over the split) of the results CSV
    ``results``; targets from ``test_targets_bop19.json`` when present, else every GT with
    ``visib_fract >= visib_gt_min``. ``symmetric_ids`` default: objects with symmetries in
    models_info (the BOP protocol). Returns the paths written."""
    ds = BopDataset(dataset_root)
    sp = ds.split(split)
    res = read_results(results, split=sp)
    info = ds.models_info
    if symmetric_ids is None:
        symmetric_ids = [
            o for o, v in info.items() if v.get("symmetries_discrete") or v.get("symmetries_continuous")
        ]
    counts: dict[tuple[int, int], dict[int, int]] = {}
    if ds.targets_path.is_file():
        for tg in ds.targets():
            key = (int(tg["scene_id"]), int(tg["im_id"]))
            counts.setdefault(key, {})[int(tg["obj_id"])] = int(tg["inst_count"])
    else:
        for key in sp.image_ids:
            for g in sp.gts(*key):
                if float(g.get("visib_fract", 1.0)) >= visib_gt_min:
                    counts.setdefault(key, {}).setdefault(int(g["obj_id"]), 0)
                    counts[key][int(g["obj_id"])] += 1
    keys = [k for k in sp.image_ids if k in counts] if image_ids is None else list(image_ids)
    if image_ids is None and len(keys) > max_images:
        keys = [keys[round(i * (len(keys) - 1) / max(max_images - 1, 1))] for i in range(max_images)]
    models = load_models(ds, sorted(info), symmetric_ids)
    out = Path(out_dir)
    paths = []
    for key in keys:
        rows = np.flatnonzero((res.scene_id == key[0]) & (res.im_id == key[1]))
        ests = [Estimate(int(res.obj_id[i]), float(res.score[i]), res.R[i], res.t[i]) for i in rows]
        cnt = counts.get(key, {})
        ests = [e for e in ests if e.obj_id in cnt] if all_estimates else scored_estimates(ests, cnt)
        gts = [
            g for g in sp.gts(*key)
            if int(g["obj_id"]) in cnt and float(g.get("visib_fract", 1.0)) >= visib_gt_min
        ]  # fmt: skip
        img = draw_evaluated(sp.rgb(*key), sp.camera(*key)["K"], gts, ests, models)
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if not ok:  # pragma: no cover - OpenCV always encodes uint8 RGB
            continue
        p = out / f"{key[0]:06d}_{key[1]:06d}.png"
        atomic.write(p, buf.tobytes(), fsync=False)
        paths.append(p)
    return paths
