"""A small numpy reference label assigner (FCOS centre sampling) that produces the target format
of ``sempose.labels.assign_targets``; the model tests compare the network's anchors and losses
against it, and tests/test_model_reference.py checks it against the Rust assigner."""

from __future__ import annotations

import math

import numpy as np

from sempose import geometry as g

STRIDES = (8, 16, 32, 64, 128)
RANGES = ((-1.0, 64.0), (64.0, 128.0), (128.0, 256.0), (256.0, 512.0), (512.0, math.inf))


def level_sizes(height: int, width: int) -> list[tuple[int, int]]:
    return [(math.ceil(height / s), math.ceil(width / s)) for s in STRIDES]


def reference_assign(
    image_size: tuple[int, int],
    boxes: np.ndarray,
    labels: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    radius: float = 1.5,
    focal_ref: float = g.DEFAULT_FOCAL_REF,
) -> dict[str, np.ndarray]:
    """FCOS centre sampling over P3..P7 (level-major, row-major); smallest box wins; regress
    ranges inclusive on both ends (mmdet)."""
    height, width = image_size
    anchors = np.concatenate([g.anchor_points(height, width, s) for s in STRIDES])
    strides = np.concatenate(
        [np.full(math.ceil(height / s) * math.ceil(width / s), float(s)) for s in STRIDES]
    )
    lo = np.concatenate([np.full(h * w, RANGES[i][0]) for i, (h, w) in enumerate(level_sizes(height, width))])
    hi = np.concatenate([np.full(h * w, RANGES[i][1]) for i, (h, w) in enumerate(level_sizes(height, width))])
    P = len(anchors)
    gt_index = np.full(P, -1, dtype=np.int64)
    best_area = np.full(P, np.inf)
    for gi, (x1, y1, x2, y2) in enumerate(boxes):
        l, tt, r, b = anchors[:, 0] - x1, anchors[:, 1] - y1, x2 - anchors[:, 0], y2 - anchors[:, 1]
        ltrb = np.stack([l, tt, r, b], 1)
        inside = ltrb.min(1) > 0
        m = ltrb.max(1)
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        near = (np.abs(anchors[:, 0] - cx) < radius * strides) & (
            np.abs(anchors[:, 1] - cy) < radius * strides
        )
        cand = inside & near & (m >= lo) & (m <= hi)  # inclusive, as mmdet FCOS
        area = (x2 - x1) * (y2 - y1)
        take = cand & (area < best_area)
        gt_index[take] = gi
        best_area[take] = area
    pos = gt_index >= 0
    lab = np.where(pos, labels[np.maximum(gt_index, 0)], -1).astype(np.int64)
    gi = np.maximum(gt_index, 0)
    bx = boxes[gi]
    box_t = (
        np.stack(
            [
                anchors[:, 0] - bx[:, 0],
                anchors[:, 1] - bx[:, 1],
                bx[:, 2] - anchors[:, 0],
                bx[:, 3] - anchors[:, 1],
            ],
            1,
        )
        / strides[:, None]
    )
    rot6d = g.matrix_to_rot6d(g.as_f64(R[gi]))
    trans = g.encode_translation(g.as_f64(t[gi]), anchors, strides, g.as_f64(K), focal_ref)
    zero = ~pos
    box_t[zero] = 0
    rot6d[zero] = 0
    trans[zero] = 0
    return {
        "labels": lab,
        "gt_index": gt_index,
        "box_targets": box_t.astype(np.float32),
        "rot6d": rot6d.astype(np.float32),
        "trans": trans.astype(np.float32),
        "anchors": anchors.astype(np.float32),
        "strides": strides.astype(np.float32),
    }
