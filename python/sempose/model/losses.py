"""SEMPose losses (paper Sec. 3.2; docs/design.md, Network), separate from the network (as FCOS).

Inputs: the head outputs of :meth:`sempose.model.SEMPoseNet.forward` and, per image, the label
assigner's targets (:func:`sempose.labels.assign_targets`) over all ``P`` points of P3..P7:

- ``labels (P,) int64``: class index ``0..C−1``, ``−1`` = negative;
- ``gt_index (P,) int64``: index of the assigned GT (``−1`` negative);
- ``box_targets (P, 4)``: ``(l, t, r, b) / stride`` from the anchor point to the box sides;
- ``rot6d (P, 6)``: GT 6D rotation (first two columns of R);
- ``trans (P, 3)``: GT translation code ``(Δx/s, Δy/s, ln(t_z/1000·f_ref/f))``;
- ``anchors (P, 2)`` px and ``strides (P,)`` (checked against the model's when given);
- optional ``ignore_labels (P,) int64``: class of an ignored (hidden) GT near the point, −1 none
  (:func:`sempose.labels.assign.ignore_points`): that (point, class) pair is left out of the
  classification loss unless the point is a positive of that class;
- optional ``sym_R (G, S, 3, 3)``: rotations of each GT's symmetries (identity included; pad by
  repeating it), used only with ``symmetric_rotation``;

plus the intrinsics ``K (B, 3, 3)`` of the network input. GT R and t per positive come from
``rot6d``/``trans`` through the :class:`~sempose.model.coder.PoseCoder`.

Terms and units (weights in :class:`~sempose.model.config.LossConfig`):

- ``loss_cls``: sigmoid focal loss (α 0.25, γ 2), summed over (point, class) pairs except the
  ignored ones, ÷ number of positives;
- ``loss_box``: GIoU loss over positives (mean);
- ``loss_rot``: geodesic angle in radians (6D) or ``2·acos(|<q_gt, q̂>|)`` (C0) (mean); with
  ``rotation_loss: chordal`` (6D), ``‖R̂ − R‖_F/√2`` instead (:func:`chordal_loss`); with
  ``coder.rotation_frame: allocentric`` the GT is ``R_ray(t_gt)ᵀ R`` (the code's frame);
- ``loss_trans_xy`` + ``loss_trans_z``: ``‖(t_x,t_y)−gt‖₂`` and ``|t_z−gt|`` in **metres** (mean),
  with t decoded from the predicted code (C1: predicted directly); C2 (``joint``):
  ``loss_trans = ‖t−gt‖₂``. The default weights 10 put 1 cm on a par with 0.1 rad.

``loss`` is the weighted sum. Normalisation is over the positives of the whole batch; with
``reduce_positives=True`` (the trainer under DDP) over the mean number of positives per process,
all-reduced as FCOS's ``reduce_mean``, so that DDP's gradient average equals the gradient of the
loss of the joined global batch, however unevenly the positives fall on the ranks.

Host synchronisations: one per call (the positives' indices, whose count sizes the pose terms).
Value checks that would need the values on the host (class indices in range, ``gt_index``
within ``sym_R``) run where the tensors are host tensors; device tensors are checked by the
caller before they are moved (:func:`sempose.train.batch.check_targets`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor
from torchvision.ops import sigmoid_focal_loss

from sempose import geometry_torch as tgeo
from sempose.errors import InvalidInputError
from sempose.model.coder import PoseCoder, matrix_to_quaternion
from sempose.model.config import LossConfig

_TARGET_SHAPES = {"labels": (), "gt_index": (), "box_targets": (4,), "rot6d": (6,), "trans": (3,)}


def _as_tensor(x: Any, dtype: torch.dtype, device: torch.device, name: str) -> Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, Tensor):
        raise InvalidInputError(f"{name}: expected a numpy array or tensor, got {type(x).__name__}")
    return x.to(device=device, dtype=dtype)


def stack_targets(
    targets: Sequence[Mapping[str, Any]], num_points: int, device: torch.device
) -> dict[str, Tensor]:
    """Checks and stacks per-image targets into ``(B, P, ...)`` tensors."""
    out: dict[str, list[Tensor]] = {k: [] for k in _TARGET_SHAPES}
    for b, tgt in enumerate(targets):
        for key, tail in _TARGET_SHAPES.items():
            if key not in tgt:
                raise InvalidInputError(f"targets[{b}]: missing key {key!r}")
            dtype = torch.int64 if key in ("labels", "gt_index") else torch.float32
            x = _as_tensor(tgt[key], dtype, device, f"targets[{b}][{key!r}]")
            if tuple(x.shape) != (num_points, *tail):
                raise InvalidInputError(
                    f"targets[{b}][{key!r}]: expected shape {(num_points, *tail)}, got {tuple(x.shape)}"
                )
            out[key].append(x)
    return {k: torch.stack(v) for k, v in out.items()}


def _host_max(x: Tensor) -> int | None:
    """Largest value of a host tensor (numpy: no tensor call); None for device tensors, whose
    values are not read here (reading them would stall the device)."""
    if x.device.type != "cpu" or x.numel() == 0:
        return None
    return int(x.detach().numpy().max())


def check_anchors(targets: Sequence[Mapping[str, Any]], anchors: Tensor, strides: Tensor) -> None:
    """Raises when a target's ``anchors``/``strides`` differ from the model's points. Each
    comparison reads one flag on the host: the trainer's step calls it once per input shape."""
    for b, tgt in enumerate(targets):
        for key, ref in (("anchors", anchors), ("strides", strides)):
            if key in tgt:
                x = _as_tensor(tgt[key], torch.float32, ref.device, f"targets[{b}][{key!r}]")
                if x.shape != ref.shape or not torch.allclose(x, ref.float(), atol=1e-3):
                    raise InvalidInputError(
                        f"targets[{b}][{key!r}]: does not match the model's points "
                        f"(shape {tuple(x.shape)} vs {tuple(ref.shape)}); was the target made for "
                        "another image size?"
                    )


def ignore_mask(targets: Sequence[Mapping[str, Any]], labels: Tensor, num_classes: int) -> Tensor | None:
    """``(B, P, C) bool``, true for the (point, class) pairs of ignored GT (``ignore_labels``)
    that are not positives of that class; None when no target has ``ignore_labels``. Built
    without reading values on the host (a comparison with the class range, no boolean indexing)."""
    if not any("ignore_labels" in t for t in targets):
        return None
    bsz, num_points = labels.shape
    rows = []
    for b, tgt in enumerate(targets):
        if "ignore_labels" not in tgt:
            rows.append(torch.full((num_points,), -1, dtype=torch.int64, device=labels.device))
            continue
        x = _as_tensor(tgt["ignore_labels"], torch.int64, labels.device, f"targets[{b}]['ignore_labels']")
        if tuple(x.shape) != (num_points,):
            raise InvalidInputError(
                f"targets[{b}]['ignore_labels']: expected shape {(num_points,)}, got {tuple(x.shape)}"
            )
        top = _host_max(x)
        if top is not None and top >= num_classes:
            raise InvalidInputError(
                f"targets[{b}]['ignore_labels']: class {top} >= number of classes {num_classes}"
            )
        rows.append(x)
    ign = torch.stack(rows)
    classes = torch.arange(num_classes, device=labels.device)
    return (ign[..., None] == classes) & (ign != labels)[..., None]


def giou_loss(boxes1: Tensor, boxes2: Tensor, eps: float = 1e-7) -> Tensor:
    """Per-box GIoU loss of ``(x1, y1, x2, y2)`` boxes: torchvision's
    ``generalized_box_iou_loss(reduction="none")`` (same eps, values and gradients) without its
    boolean-mask indexing, each of which is a host synchronisation on a GPU."""
    x1, y1, x2, y2 = boxes1.unbind(-1)
    x1g, y1g, x2g, y2g = boxes2.unbind(-1)
    w = (torch.minimum(x2, x2g) - torch.maximum(x1, x1g)).clamp(min=0)
    h = (torch.minimum(y2, y2g) - torch.maximum(y1, y1g)).clamp(min=0)
    inter = w * h
    union = (x2 - x1) * (y2 - y1) + (x2g - x1g) * (y2g - y1g) - inter
    iou = inter / (union + eps)
    hull = (torch.maximum(x2, x2g) - torch.minimum(x1, x1g)) * (
        torch.maximum(y2, y2g) - torch.minimum(y1, y1g)
    )
    return 1 - (iou - (hull - union) / (hull + eps))


def reduce_mean(x: Tensor) -> Tensor:
    """Mean of ``x`` over the processes of the default group (itself outside DDP): FCOS's
    ``reduce_mean``. An all-reduce on the device, no host synchronisation."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return x
    x = x.clone()
    dist.all_reduce(x, op=dist.ReduceOp.SUM)
    return x / dist.get_world_size()


def geodesic_loss(R_pred: Tensor, R_gt: Tensor, sym: Tensor | None = None) -> Tensor:
    """Per-sample geodesic angle (rad). With ``sym (N, S, 3, 3)``: min over ``R_gt·S_k``."""
    if sym is None:
        return tgeo.geodesic_distance(R_gt, R_pred)
    cands = R_gt[:, None] @ sym
    return tgeo.geodesic_distance(cands, R_pred[:, None]).amin(dim=1)


def chordal_loss(R_pred: Tensor, R_gt: Tensor, sym: Tensor | None = None, eps: float = 1e-12) -> Tensor:
    """Per-sample ``‖R̂ − R_gt‖_F / √2`` (= 2 sin(θ/2), ≈ θ rad for small angles θ). Its gradient
    ``(R̂ − R_gt)/‖·‖`` is well defined for every error, including near 180° where the geodesic
    angle's is not, so a from-scratch regressor leaves the random-rotation plateau quickly.
    With ``sym (N, S, 3, 3)``: min over ``R_gt·S_k``."""
    if sym is None:
        d = (R_pred - R_gt).square().sum(dim=(-2, -1))
    else:
        d = (R_pred[:, None] - R_gt[:, None] @ sym).square().sum(dim=(-2, -1)).amin(dim=1)
    return torch.sqrt(0.5 * d + eps)


def quaternion_loss(q_pred: Tensor, R_gt: Tensor, sym: Tensor | None = None, eps: float = 1e-6) -> Tensor:
    """Per-sample ``2·acos(|<q_gt, q̂>|)`` (rad), q̂ the normalised prediction; with ``sym``:
    min over the symmetric GTs."""
    q = torch.nn.functional.normalize(q_pred, dim=-1, eps=1e-8)
    if sym is None:
        dot = (matrix_to_quaternion(R_gt) * q).sum(-1).abs()
    else:
        dot = (matrix_to_quaternion(R_gt[:, None] @ sym) * q[:, None]).sum(-1).abs().amax(dim=1)
    return 2.0 * torch.acos(dot.clamp(max=1.0 - eps))


def _l2(x: Tensor, eps: float = 1e-9) -> Tensor:
    return torch.sqrt((x * x).sum(-1) + eps)


class SEMPoseLoss:
    """Callable ``(outputs, targets, K) -> dict`` of weighted losses plus their sum ``loss``."""

    def __init__(self, cfg: LossConfig, coder: PoseCoder, num_classes: int) -> None:
        self.cfg = cfg
        self.coder = coder
        self.num_classes = num_classes

    def _symmetries(self, targets: Sequence[Mapping[str, Any]], img: Tensor, gt: Tensor) -> Tensor | None:
        """``(N, S, 3, 3)``: the symmetries of the GT of each positive (image ``img``, GT ``gt``),
        padded to the largest ``S`` by repeating the first (identity) rotation."""
        if not self.cfg.symmetric_rotation:
            return None
        syms = []
        for b, tgt in enumerate(targets):
            if "sym_R" not in tgt:
                raise InvalidInputError(f"targets[{b}]: symmetric_rotation needs 'sym_R' (G, S, 3, 3)")
            s = _as_tensor(tgt["sym_R"], torch.float32, gt.device, f"targets[{b}]['sym_R']")
            if s.ndim != 4 or s.shape[-2:] != (3, 3):
                raise InvalidInputError(f"targets[{b}]['sym_R']: expected (G, S, 3, 3), got {tuple(s.shape)}")
            gi = tgt["gt_index"]
            top = _host_max(gi) if isinstance(gi, Tensor) else (int(np.max(gi)) if np.size(gi) else None)
            if top is not None and top >= s.shape[0]:
                raise InvalidInputError(
                    f"targets[{b}]['sym_R']: {s.shape[0]} GTs, but gt_index reaches {top}"
                )
            syms.append(s)
        g_max = max(1, max(s.shape[0] for s in syms))
        s_max = max(1, max(s.shape[1] for s in syms))
        eye = torch.eye(3, device=gt.device)
        padded = eye.expand(len(syms), g_max, s_max, 3, 3).clone()
        for b, s in enumerate(syms):
            if s.shape[0] and s.shape[1]:
                padded[b, : s.shape[0], : s.shape[1]] = s
                padded[b, : s.shape[0], s.shape[1] :] = s[:, :1]
        return padded[img, gt.clamp(min=0)]

    def __call__(
        self,
        outputs: Mapping[str, Tensor],
        targets: Sequence[Mapping[str, Any]],
        K: Tensor,
        reduce_positives: bool = False,
    ) -> dict[str, Tensor]:
        cls_logits = outputs["cls_logits"]
        bsz, num_points, num_classes = cls_logits.shape
        device = cls_logits.device
        if len(targets) != bsz:
            raise InvalidInputError(f"targets: expected {bsz} per-image dicts, got {len(targets)}")
        K = _as_tensor(K, torch.float32, device, "K")
        if K.shape == (3, 3):
            K = K.expand(bsz, 3, 3)
        if tuple(K.shape) != (bsz, 3, 3):
            raise InvalidInputError(f"K: expected (B, 3, 3) = {(bsz, 3, 3)}, got {tuple(K.shape)}")
        anchors, strides = outputs["anchors"], outputs["strides"]
        check_anchors(targets, anchors, strides)
        for tgt in targets:  # host tensors: checked here; device ones by the caller
            if "labels" in tgt and isinstance(tgt["labels"], np.ndarray | Tensor):
                lab = tgt["labels"]
                top = _host_max(torch.as_tensor(lab)) if isinstance(lab, np.ndarray) else _host_max(lab)
                if top is not None and top >= num_classes:
                    raise InvalidInputError(f"targets: label {top} >= number of classes {num_classes}")
        tg = stack_targets(targets, num_points, device)
        labels = tg["labels"]
        pos = labels >= 0
        # the one host synchronisation: the positives' (image, point) indices
        idx = pos.nonzero()
        img, pt = idx[:, 0], idx[:, 1]
        num_pos = int(idx.shape[0])
        count = pos.sum().to(torch.float32)
        norm = (reduce_mean(count) if reduce_positives else count).clamp(min=1.0)

        onehot = (labels[..., None] == torch.arange(num_classes, device=device)).to(cls_logits.dtype)
        focal = sigmoid_focal_loss(
            cls_logits, onehot, self.cfg.focal_alpha, self.cfg.focal_gamma, reduction="none"
        )
        ignore = ignore_mask(targets, labels, num_classes)
        if ignore is not None:
            focal = focal.masked_fill(ignore, 0.0)
        loss_cls = focal.sum() / norm
        losses: dict[str, Tensor] = {"loss_cls": self.cfg.cls * loss_cls}
        trans_keys = ("loss_trans",) if self.cfg.translation == "joint" else ("loss_trans_xy", "loss_trans_z")
        if num_pos == 0:
            zero = (
                torch.stack([outputs[k].sum() for k in ("bbox_regression", "rotation", "translation")]).sum()
                * 0.0
            )
            for key in ("loss_box", "loss_rot", *trans_keys):
                losses[key] = zero
            losses["loss"] = sum(losses.values())  # type: ignore[assignment]
            return losses

        def mean(x: Tensor) -> Tensor:  # over the positives (of all ranks with reduce_positives)
            return x.sum() / norm

        # Boxes relative to the anchor in stride units: GIoU is translation/scale invariant.
        zero2 = torch.zeros(num_pos, 2, device=device)
        one = torch.ones(num_pos, device=device)
        box_pred = self.coder.decode_boxes(outputs["bbox_regression"][img, pt], zero2, one)
        box_gt = self.coder.decode_boxes(tg["box_targets"][img, pt], zero2, one)
        losses["loss_box"] = self.cfg.box * mean(giou_loss(box_pred, box_gt))

        a = anchors[pt]
        s = strides[pt].to(a.dtype)
        k = K[img]
        t_gt = self.coder.decode_target_translation(tg["trans"][img, pt], a, s, k) / 1000.0

        # the code's frame (allocentric: relative to the GT viewing ray; symmetries act on the
        # model side, R·S_k, so they commute with the change of frame)
        R_gt = self.coder.rotation_target(tgeo.rot6d_to_matrix(tg["rot6d"][img, pt]), t_gt)
        sym = self._symmetries(targets, img, tg["gt_index"][img, pt])
        rot = outputs["rotation"][img, pt]
        if self.coder.rotation == "6d":
            rot_fn = chordal_loss if self.cfg.rotation_loss == "chordal" else geodesic_loss
            loss_rot = rot_fn(self.coder.decode_rotation(rot), R_gt, sym)
        else:
            loss_rot = quaternion_loss(rot, R_gt, sym)
        losses["loss_rot"] = self.cfg.rot * mean(loss_rot)

        t_pred = self.coder.decode_translation(outputs["translation"][img, pt], a, s, k) / 1000.0
        diff = t_pred - t_gt
        if self.cfg.translation == "joint":
            losses["loss_trans"] = self.cfg.trans_xy * mean(_l2(diff))
        else:
            losses["loss_trans_xy"] = self.cfg.trans_xy * mean(_l2(diff[:, :2]))
            losses["loss_trans_z"] = self.cfg.trans_z * mean(diff[:, 2].abs())
        losses["loss"] = sum(losses.values())  # type: ignore[assignment]
        return losses


__all__ = [
    "SEMPoseLoss",
    "check_anchors",
    "chordal_loss",
    "geodesic_loss",
    "giou_loss",
    "ignore_mask",
    "quaternion_loss",
    "reduce_mean",
    "stack_targets",
]
