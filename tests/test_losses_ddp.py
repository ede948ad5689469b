"""The loss under DDP: normalised by the positives of the global batch, however unevenly they fall
on the ranks (FCOS's ``reduce_mean``); and the mask-free GIoU against torchvision's."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torchvision.ops import generalized_box_iou_loss

from sempose.model.coder import PoseCoder
from sempose.model.config import LossConfig
from sempose.model.losses import SEMPoseLoss, giou_loss

P, C = 40, 3
#: positives per image: rank 0 gets images 0, 1 (many), rank 1 images 2, 3 (few, none)
POSITIVES = (12, 9, 1, 0)
KEYS = ("loss", "loss_cls", "loss_box", "loss_rot", "loss_trans_xy", "loss_trans_z")


def _image(i: int) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray], np.ndarray]:
    """Head outputs ``(1, P, ...)`` (leaf tensors), the target and K of image ``i``."""
    rng = np.random.default_rng(100 + i)
    labels = np.full(P, -1, np.int64)
    labels[rng.choice(P, POSITIVES[i], replace=False)] = rng.integers(0, C, POSITIVES[i])
    R = np.linalg.qr(rng.normal(size=(P, 3, 3)))[0]
    target = {
        "labels": labels,
        "gt_index": np.where(labels >= 0, 0, -1),
        "box_targets": rng.uniform(0.5, 3.0, (P, 4)).astype(np.float32),
        "rot6d": R[:, :, :2].transpose(0, 2, 1).reshape(P, 6).astype(np.float32),
        "trans": rng.normal(0, 0.3, (P, 3)).astype(np.float32),
    }

    def leaf(*shape: int, scale: float = 1.0) -> torch.Tensor:
        return torch.tensor(rng.normal(0, scale, (1, P, *shape)), dtype=torch.float32, requires_grad=True)

    outputs = {
        "cls_logits": leaf(C, scale=2.0),
        "bbox_regression": torch.tensor(
            rng.uniform(0.5, 3.0, (1, P, 4)), dtype=torch.float32, requires_grad=True
        ),
        "rotation": leaf(6),
        "translation": leaf(3, scale=0.3),
    }
    K = np.array([[500.0, 0, 160.0], [0, 500.0, 120.0], [0, 0, 1]], np.float32)
    return outputs, target, K


def _loss(
    images: list[int], reduce_positives: bool = False
) -> tuple[dict[str, torch.Tensor], list[torch.Tensor]]:
    """Loss of the batch of ``images`` and the gradients of its head outputs (image-major)."""
    parts = [_image(i) for i in images]
    leaves = [o for o, _t, _k in parts]
    outputs = {k: torch.cat([o[k] for o in leaves]) for k in leaves[0]}
    rng = np.random.default_rng(0)
    outputs["anchors"] = torch.tensor(rng.uniform(0, 300, (P, 2)), dtype=torch.float32)
    outputs["strides"] = torch.tensor(rng.choice([8.0, 16.0, 32.0], P), dtype=torch.float32)
    K = torch.tensor(np.stack([k for _o, _t, k in parts]))
    fn = SEMPoseLoss(LossConfig(), PoseCoder(), C)
    losses = fn(outputs, [t for _o, t, _k in parts], K, reduce_positives=reduce_positives)
    losses["loss"].backward()
    grads = [torch.cat([o[k].grad.reshape(-1) for k in sorted(o)]) for o in leaves]
    return {k: v.detach() for k, v in losses.items()}, grads


def _rank(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        mine = [2 * rank, 2 * rank + 1]
        reduced, grads = _loss(mine, reduce_positives=True)
        local, _ = _loss(mine, reduce_positives=False)
        torch.save({"reduced": reduced, "local": local, "grads": grads}, Path(out) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_two_ranks_with_uneven_positives_give_the_joined_batch_loss(tmp_path) -> None:
    mp.spawn(_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    r = [torch.load(tmp_path / f"rank{i}.pt", weights_only=True) for i in range(2)]
    joined, joined_grads = _loss([0, 1, 2, 3])
    for key in KEYS:
        # DDP averages over the ranks: the mean of the ranks' losses is the loss of the joined batch
        mean = (r[0]["reduced"][key] + r[1]["reduced"][key]) / 2
        torch.testing.assert_close(mean, joined[key], rtol=1e-5, atol=1e-6, msg=key)
    # and so are the gradients DDP averages: rank r's outputs get half its own gradient
    for rank in range(2):
        for j in range(2):
            torch.testing.assert_close(
                r[rank]["grads"][j] / 2, joined_grads[2 * rank + j], rtol=1e-5, atol=1e-7
            )
    # the case matters: normalising by each rank's own positives gives another loss
    local_mean = (r[0]["local"]["loss_cls"] + r[1]["local"]["loss_cls"]) / 2
    assert abs(float(local_mean) - float(joined["loss_cls"])) > 0.05 * float(joined["loss_cls"])


def test_single_process_reduce_is_the_plain_loss() -> None:
    plain, g_plain = _loss([0, 2])
    reduced, g_red = _loss([0, 2], reduce_positives=True)  # no process group: nothing to reduce
    for key in KEYS:
        torch.testing.assert_close(plain[key], reduced[key], rtol=0, atol=0)
    for a, b in zip(g_plain, g_red, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_giou_loss_matches_torchvision_values_and_gradients() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 50, (200, 2))
    b = a + rng.uniform(-30, 30, (200, 2))
    boxes1 = np.concatenate([a, a + rng.uniform(1, 40, (200, 2))], 1)
    boxes2 = np.concatenate([b, b + rng.uniform(1, 40, (200, 2))], 1)  # disjoint and overlapping pairs
    x1 = torch.tensor(boxes1, requires_grad=True)
    x2 = torch.tensor(boxes1, requires_grad=True)
    g = torch.tensor(boxes2)
    ours, ref = giou_loss(x1, g), generalized_box_iou_loss(x2, g, reduction="none")
    torch.testing.assert_close(ours, ref, rtol=1e-12, atol=1e-12)
    (ours * torch.arange(200.0, dtype=torch.float64)).sum().backward()
    (ref * torch.arange(200.0, dtype=torch.float64)).sum().backward()
    torch.testing.assert_close(x1.grad, x2.grad, rtol=1e-10, atol=1e-12)
    assert bool((ref > 1.0).any()) and bool((ref < 1.0).any())  # both kinds of pairs occur
