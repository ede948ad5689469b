"""Final detections: what :meth:`sempose.predict.SEMPose.predict` returns by default.

The network's post-processing (:func:`sempose.model.postprocess.postprocess_detections`) keeps
its top-k candidates (up to ``max_detections`` per image, class-wise NMS at IoU 0.6, a low score
floor): the right input for BOP scoring, which keeps the top ``inst_count`` estimates per object
anyway, but not an answer to "what is in this image". The final detections are those candidates

- scored at least a **score threshold chosen on validation** (:func:`choose_score_threshold`,
  stored by ``sempose train`` in the checkpoint's ``metrics["score_threshold"]``; checkpoints
  without one use :data:`DEFAULT_SCORE_THRESHOLD`),
- per object at most :data:`DEFAULT_MAX_PER_OBJECT`, after a second class-wise suppression at
  box IoU :data:`FINAL_NMS_IOU` (candidates of one object that overlap this much are one
  instance).

``predict(..., raw=True)`` / ``sempose predict --raw-topk`` return the candidates themselves.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

#: Score threshold of checkpoints that have none chosen on validation (older checkpoints, or a
#: validation on a test split, where no threshold may be chosen).
DEFAULT_SCORE_THRESHOLD = 0.1
#: Instances of one object kept per image.
DEFAULT_MAX_PER_OBJECT = 3
#: Box IoU above which two candidates of one object are taken for one instance.
FINAL_NMS_IOU = 0.5


class _Det(Protocol):
    obj_id: int
    score: float
    box: Any


def box_iou(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """IoU of two ``x1, y1, x2, y2`` boxes (0 for empty boxes)."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def final_detections(
    detections: Iterable[_Det],
    score_threshold: float = DEFAULT_SCORE_THRESHOLD,
    max_per_object: int = DEFAULT_MAX_PER_OBJECT,
    iou: float = FINAL_NMS_IOU,
) -> list[Any]:
    """The final detections of one image (see the module docstring), by descending score
    (ties: input order)."""
    dets = [d for d in detections if d.score >= score_threshold]
    order = sorted(range(len(dets)), key=lambda i: (-dets[i].score, i))
    kept: dict[int, list[Any]] = {}
    out = []
    for i in order:
        d = dets[i]
        mine = kept.setdefault(int(d.obj_id), [])
        if len(mine) >= max_per_object:
            continue
        if any(box_iou(np.asarray(d.box), np.asarray(k.box)) > iou for k in mine):
            continue
        mine.append(d)
        out.append(d)
    return out


def choose_score_threshold(
    records: Iterable[Mapping[str, Any]], inst_count: Mapping[tuple[int, int, int], int]
) -> float | None:
    """The score threshold of best F1 on a validation set, or None without any right detection.

    ``records``: the candidates (``scene_id``, ``im_id``, ``obj_id``, ``score``); ``inst_count``:
    ``(scene_id, im_id, obj_id) -> number of target instances``. Per image and object, the top
    ``inst_count`` candidates by score count as right, every other one (an absent object, a
    duplicate) as wrong: the threshold keeps the objects that are there and drops the rest, as
    the final detections should. F1 at threshold ``s`` = 2·right(≥ s) / (kept(≥ s) + targets);
    the threshold is the lowest score of the best cut."""
    groups: dict[tuple[int, int, int], list[float]] = {}
    for r in records:
        key = (int(r["scene_id"]), int(r["im_id"]), int(r["obj_id"]))
        groups.setdefault(key, []).append(float(r["score"]))
    scores: list[float] = []
    right: list[bool] = []
    for key, s in groups.items():
        s.sort(reverse=True)
        n = int(inst_count.get(key, 0))
        scores += s
        right += [k < n for k in range(len(s))]
    n_targets = sum(int(v) for v in inst_count.values())
    if not scores or n_targets <= 0 or not any(right):
        return None
    sc = np.asarray(scores, np.float64)
    ok = np.asarray(right, bool)
    order = np.argsort(-sc, kind="stable")
    sc, ok = sc[order], ok[order]
    # cut only between distinct scores: a threshold keeps every candidate of its score
    last = np.r_[sc[1:] != sc[:-1], True]
    tp = np.cumsum(ok)[last]
    kept = (np.arange(1, len(sc) + 1))[last]
    f1 = 2.0 * tp / (kept + n_targets)
    return float(sc[last][int(np.argmax(f1))])


__all__ = [
    "DEFAULT_MAX_PER_OBJECT",
    "DEFAULT_SCORE_THRESHOLD",
    "FINAL_NMS_IOU",
    "box_iou",
    "choose_score_threshold",
    "final_detections",
]
