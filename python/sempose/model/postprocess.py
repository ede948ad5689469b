"""Inference post-processing (docs/design.md, Network), vectorised and of fixed size.

Per image and level: the ``topk_candidates`` best (point, class) sigmoid scores (torch.topk on
the flattened ``(P_l·C)`` scores, batched over images); over all levels the ``pre_nms_topk``
best; decoding of box, rotation and translation at those points only; class-wise NMS
(:func:`torchvision.ops.batched_nms`); scores above ``score_thresh``; at most
``max_detections``. The number of candidates never depends on the image content, so run time
does not grow with the number of objects. Thresholding after NMS is equivalent to thresholding
before it (a box is only suppressed by a higher-scoring one).

Predictions made on a resized/cropped input come back in the original camera: t is invariant
under a consistent change of K (it is metric), R is unchanged, and boxes are mapped through
``orig_K`` (``u_orig = (u − c_x)/f_x · f_x' + c_x'``, the inverse of
:func:`sempose.geometry.scale_intrinsics` / :func:`~sempose.geometry.crop_intrinsics`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor
from torchvision.ops import batched_nms

from sempose.model.coder import PoseCoder
from sempose.model.config import PostprocessConfig


def map_boxes_to_camera(boxes: Tensor, K_from: Tensor, K_to: Tensor) -> Tensor:
    """Boxes ``(N, 4)`` px in the image of ``K_from (3, 3)`` → the image of ``K_to (3, 3)``
    (same camera centre and axes: resize, crop or pad).

    Boxes are in pixel-*edge* coordinates (``x1 = 0`` is the left edge of the image, as in BOP
    ``bbox_obj`` and :func:`sempose.data.augment.resize`, which scales them by ``s``), while K's
    principal point is in pixel-*centre* coordinates (:func:`sempose.geometry.scale_intrinsics`):
    an edge ``e`` is the centre coordinate ``e - 0.5``. A 2x upscale therefore maps ``e → 2e``
    (mapping edges as if they were centres adds ``(s - 1) / 2`` px)."""
    sx = K_to[0, 0] / K_from[0, 0]
    sy = K_to[1, 1] / K_from[1, 1]
    x = (boxes[:, 0::2] - 0.5 - K_from[0, 2]) * sx + K_to[0, 2] + 0.5
    y = (boxes[:, 1::2] - 0.5 - K_from[1, 2]) * sy + K_to[1, 2] + 0.5
    return torch.stack((x[:, 0], y[:, 0], x[:, 1], y[:, 1]), dim=1)


def postprocess_detections(
    outputs: Mapping[str, Tensor],
    coder: PoseCoder,
    cfg: PostprocessConfig,
    K: Tensor,
    objects: Sequence[int],
    orig_K: Tensor | None = None,
    orig_sizes: Sequence[tuple[int, int]] | None = None,
) -> list[dict[str, Tensor]]:
    """Detections per image.

    Args:
        outputs: :meth:`SEMPoseNet.forward` outputs (``cls_logits (B,P,C)``, ``bbox_regression``,
            ``rotation``, ``translation``, ``anchors (P,2)``, ``strides (P,)``,
            ``level_sizes (L,2)``, ``image_size (2,)`` = (H, W) of the input).
        K: ``(B, 3, 3)`` or ``(3, 3)`` intrinsics of the network input.
        objects: obj_id of each class index.
        orig_K: optional ``(B, 3, 3)``/``(3, 3)`` intrinsics of the original images; boxes are
            mapped there (t and R need no change).
        orig_sizes: optional ``(H, W)`` per image of the original images (box clipping).

    Returns:
        per image ``{"obj_ids" (N,) int64, "labels" (N,) int64 class index, "scores" (N,),
        "boxes" (N, 4) x1y1x2y2 px, "R" (N, 3, 3), "t" (N, 3) mm}``, by descending score.
    """
    cls_logits = outputs["cls_logits"]
    bsz, _, num_classes = cls_logits.shape
    device = cls_logits.device
    K = K.to(device=device, dtype=torch.float32)
    K = K.expand(bsz, 3, 3) if K.shape == (3, 3) else K
    if orig_K is not None:
        orig_K = orig_K.to(device=device, dtype=torch.float32)
        orig_K = orig_K.expand(bsz, 3, 3) if orig_K.shape == (3, 3) else orig_K
    anchors, strides = outputs["anchors"], outputs["strides"].to(torch.float32)
    sizes = [int(h) * int(w) for h, w in outputs["level_sizes"].tolist()]
    height, width = (int(v) for v in outputs["image_size"].tolist())
    obj_lut = torch.as_tensor(list(objects), dtype=torch.int64, device=device)

    # 1. per-level top-k (batched over images)
    scores_all, points_all, classes_all = [], [], []
    start = 0
    for n in sizes:
        s = torch.sigmoid(cls_logits[:, start : start + n]).flatten(1)  # (B, n*C)
        k = min(cfg.topk_candidates, s.shape[1])
        val, idx = s.topk(k, dim=1)
        scores_all.append(val)
        points_all.append(start + torch.div(idx, num_classes, rounding_mode="floor"))
        classes_all.append(idx % num_classes)
        start += n
    scores = torch.cat(scores_all, 1)
    points = torch.cat(points_all, 1)
    classes = torch.cat(classes_all, 1)
    # 2. best candidates over all levels
    k = min(cfg.pre_nms_topk, scores.shape[1])
    scores, order = scores.topk(k, dim=1)
    points = points.gather(1, order)
    classes = classes.gather(1, order)

    # 3. decode at the candidates only
    def take(x: Tensor) -> Tensor:
        return x.gather(1, points[..., None].expand(-1, -1, x.shape[-1]))

    a = anchors[points]  # (B, k, 2)
    s = strides[points]
    boxes, R, t = coder.decode(
        take(outputs["bbox_regression"]),
        take(outputs["rotation"]),
        take(outputs["translation"]),
        a,
        s,
        K[:, None],
    )
    boxes = torch.stack(
        (
            boxes[..., 0].clamp(0, width),
            boxes[..., 1].clamp(0, height),
            boxes[..., 2].clamp(0, width),
            boxes[..., 3].clamp(0, height),
        ),
        dim=-1,
    )

    # 4. class-wise NMS, threshold, top detections (per image; fixed-size inputs)
    results: list[dict[str, Tensor]] = []
    for b in range(bsz):
        keep = batched_nms(boxes[b], scores[b], classes[b], cfg.nms_thresh)
        keep = keep[scores[b][keep] > cfg.score_thresh][: cfg.max_detections]
        bx = boxes[b][keep]
        if orig_K is not None:
            bx = map_boxes_to_camera(bx, K[b], orig_K[b])
            if orig_sizes is not None:
                h0, w0 = orig_sizes[b]
                bx = torch.stack(
                    (
                        bx[:, 0].clamp(0, w0),
                        bx[:, 1].clamp(0, h0),
                        bx[:, 2].clamp(0, w0),
                        bx[:, 3].clamp(0, h0),
                    ),
                    dim=1,
                )
        cls_b = classes[b][keep]
        results.append(
            {
                "obj_ids": obj_lut[cls_b],
                "labels": cls_b,
                "scores": scores[b][keep],
                "boxes": bx,
                "R": R[b][keep],
                "t": t[b][keep],
            }
        )
    return results


__all__ = ["map_boxes_to_camera", "postprocess_detections"]
