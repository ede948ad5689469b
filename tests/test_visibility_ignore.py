"""Positives only where the object is seen (docs/design.md, "Visibility and labels"): GT below
``min_visib_fract`` gets no positive and its candidate cells are ignored by the classification loss
for its class."""

from __future__ import annotations

import numpy as np
import torch
from torchvision.ops import sigmoid_focal_loss

from sempose.data.bop import BopDataset
from sempose.data.dataset import BopTrainDataset
from sempose.labels.assign import DEFAULT_REGRESS_RANGES, DEFAULT_STRIDES, ignore_points
from sempose.model.coder import PoseCoder
from sempose.model.config import LossConfig
from sempose.model.losses import SEMPoseLoss


def _candidates_reference(h: int, w: int, box, cls: int) -> np.ndarray:
    """Loops over every level and cell: strictly inside the box, max(l,t,r,b) in the range."""
    out = []
    for s, (lo, hi) in zip(DEFAULT_STRIDES, DEFAULT_REGRESS_RANGES, strict=True):
        for i in range(-(-h // s)):
            for j in range(-(-w // s)):
                x, y = (j + 0.5) * s, (i + 0.5) * s
                ltrb = (x - box[0], y - box[1], box[2] - x, box[3] - y)
                out.append(cls if min(ltrb) > 0 and lo <= max(ltrb) <= hi else -1)
    return np.array(out)


def test_hidden_gt_gets_no_positive_and_its_cells_are_ignored(tiny_bop) -> None:
    split = BopDataset(tiny_bop.root).split("test")
    objects = [1, 2, 3]
    ds = BopTrainDataset([(split, 1.0)], objects, input_size=(64, 48), strategy="center", min_visib_fract=0.1)
    key = (1, 0)  # its last GT (a second obj 1) has visib_fract 0.05: the occluded one
    gts = tiny_bop.gt[key]
    hidden = [i for i, g in enumerate(gts) if g["visib_fract"] < 0.1]
    assert hidden == [3]
    s = ds[(ds.keys.index((0, *key)), 5)]
    tg = {k: v.numpy() for k, v in s["targets"].items()}
    # the visible GTs (indices 0..2 of the 3 passed to the assigner) all have positives, the hidden one none
    assert set(np.unique(tg["gt_index"][tg["gt_index"] >= 0])) == {0, 1, 2}
    assert s["meta"]["num_gt"] == 3
    x, y, bw, bh = gts[3]["bbox_obj"]
    box = (max(x, 0), max(y, 0), min(x + bw, 64), min(y + bh, 48))
    ref = _candidates_reference(48, 64, box, objects.index(gts[3]["obj_id"]))
    assert (ref >= 0).sum() > 0
    np.testing.assert_array_equal(tg["ignore_labels"], ref)
    # with the threshold at 0 the same GT is trained on: it gets positives, nothing is ignored
    ds0 = BopTrainDataset(
        [(split, 1.0)], objects, input_size=(64, 48), strategy="center", min_visib_fract=0.0
    )
    t0 = ds0[(ds0.keys.index((0, *key)), 5)]["targets"]
    assert 3 in set(t0["gt_index"].tolist()) and (t0["ignore_labels"] < 0).all()


def test_ignore_points_smallest_box_wins_and_checks_inputs() -> None:
    anchors = np.array([[4.0, 4.0], [12.0, 4.0], [20.0, 4.0]])
    strides = np.full(3, 8.0)
    boxes = [[0, 0, 24, 8], [8, 0, 16, 8]]  # the second (smaller) covers the middle point
    out = ignore_points(anchors, strides, boxes, [0, 2], [8], [(-1.0, 64.0)])
    np.testing.assert_array_equal(out, [0, 2, 0])
    assert (ignore_points(anchors, strides, np.zeros((0, 4)), [], [8], [(-1.0, 64.0)]) == -1).all()


def _outputs(num_points: int, num_classes: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    side = int(np.sqrt(num_points))
    ys, xs = torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij")
    return {
        "cls_logits": torch.randn(1, num_points, num_classes, generator=g, requires_grad=True),
        "bbox_regression": torch.rand(1, num_points, 4, generator=g) + 0.5,
        "rotation": torch.randn(1, num_points, 6, generator=g),
        "translation": torch.randn(1, num_points, 3, generator=g) * 0.1,
        "anchors": torch.stack(((xs.flatten() + 0.5) * 8.0, (ys.flatten() + 0.5) * 8.0), 1),
        "strides": torch.full((num_points,), 8.0),
    }


def test_loss_leaves_ignored_pairs_out_of_the_focal_loss() -> None:
    P, C = 16, 3
    out = _outputs(P, C)
    labels = torch.full((P,), -1, dtype=torch.int64)
    labels[[1, 2]] = torch.tensor([0, 1])
    ign = torch.full((P,), -1, dtype=torch.int64)
    ign[[2, 5, 6]] = torch.tensor([1, 1, 2])  # point 2 is a positive of class 1 itself: stays positive
    rot6d = torch.tensor([[1.0, 0, 0, 0, 1, 0]]).repeat(P, 1)
    tgt = {
        "labels": labels,
        "gt_index": torch.where(labels >= 0, 0, -1),
        "box_targets": torch.ones(P, 4),
        "rot6d": rot6d,
        "trans": torch.zeros(P, 3),
        "ignore_labels": ign,
    }
    K = torch.tensor([[500.0, 0, 16], [0, 500.0, 16], [0, 0, 1]])
    loss_fn = SEMPoseLoss(LossConfig(), PoseCoder("6d", "offset_depth", 1000.0, "egocentric"), C)
    losses = loss_fn(out, [tgt], K[None])
    # reference: the per-pair focal loss summed over every pair but (5, 1) and (6, 2), / 2 positives
    onehot = torch.zeros(P, C)
    onehot[1, 0] = onehot[2, 1] = 1.0
    per = sigmoid_focal_loss(out["cls_logits"][0].detach(), onehot, 0.25, 2.0, reduction="none")
    keep = torch.ones(P, C, dtype=torch.bool)
    keep[5, 1] = keep[6, 2] = False
    torch.testing.assert_close(losses["loss_cls"].detach(), per[keep].sum() / 2.0)
    losses["loss_cls"].backward()
    grad = out["cls_logits"].grad[0]
    assert grad[5, 1] == 0 and grad[6, 2] == 0
    assert grad[5, 0] != 0 and grad[6, 1] != 0 and grad[2, 1] != 0
