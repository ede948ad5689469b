"""The faster training step computes what the reference step computes.

- the heads' fused branches (:func:`sempose.model.heads.fused_towers`,
  :func:`~sempose.model.heads.fused_iterative`) against each head's own per-branch forward:
  outputs, the loss and every parameter's gradient, fp32 and bf16 autocast, for the shipped
  structure and the head variants (D0 towers, no PItM hidden layer, several iterations);
- ``schedule.compile``: a :class:`~sempose.train.trainer.Trainer` with the compiled forward
  (the ``aot_eager`` backend: dynamo's graph capture and the autograd split without inductor's
  minutes of C++ compilation) reaches the same losses and weights as the eager trainer, and
  its checkpoints hold the eager module's keys; the config key and its ``auto``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from sempose import ConfigError
from sempose.data.dataset import ResumableSampler
from sempose.model import build_model
from sempose.model.heads import can_fuse_iterative, can_fuse_towers
from sempose.model.sempose import make_anchors
from sempose.train.batch import collate_packed
from sempose.train.config import config_from_dict, load_config
from sempose.train.trainer import Trainer, resolve_compile, sempose_step
from support.tiny import BASE_CONFIG, tiny_model

W, H = 64, 48
OBJECTS = [1, 2, 3]
CPU = torch.device("cpu")
#: The demo's loss (symmetric chordal rotation loss) on the tiny network.
DEMO_LOSS = {"loss": {"symmetric_rotation": True, "rotation_loss": "chordal"}}


def _sample(i: int, levels: int = 5) -> dict[str, Any]:
    """One image's targets at the 64x48 input: a few positives of 2 GTs with symmetries,
    an ignored region, random pose codes."""
    rng = np.random.default_rng(i)
    level_strides = (8, 16, 32, 64, 128)[:levels]
    sizes = [(-(-H // s), -(-W // s)) for s in level_strides]
    anchors, strides = make_anchors(sizes, level_strides)
    p = len(strides)
    labels = np.full(p, -1, np.int64)
    pos = rng.choice(p, 8 + i % 3, replace=False)
    labels[pos] = rng.integers(0, len(OBJECTS), len(pos))
    gt_index = np.where(labels >= 0, np.arange(p) % 2, -1)
    ignore = np.full(p, -1, np.int64)
    ignore[rng.choice(p, 4, replace=False)] = 1
    R = np.linalg.qr(rng.normal(size=(p, 3, 3)))[0]
    sym = np.linalg.qr(rng.normal(size=(2, 3, 3, 3)))[0]
    sym[:, 0] = np.eye(3)  # identity first
    targets = {
        "labels": labels,
        "gt_index": gt_index,
        "box_targets": rng.uniform(0.5, 3.0, (p, 4)).astype(np.float32),
        "rot6d": R[:, :, :2].transpose(0, 2, 1).reshape(p, 6).astype(np.float32),
        "trans": rng.normal(0, 0.3, (p, 3)).astype(np.float32),
        "anchors": anchors.numpy(),
        "strides": strides.numpy(),
        "ignore_labels": ignore,
        "sym_R": sym.astype(np.float32),
    }
    K = np.array([[60.0, 0, 32.0], [0, 60.0, 24.0], [0, 0, 1]], np.float32)
    return {
        "image": torch.from_numpy(rng.integers(0, 256, (3, H, W), dtype=np.uint8)),
        "K": torch.from_numpy(K),
        "targets": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in targets.items()},
        "meta": {},
    }


def _net(seed: int = 0, **changes: Any) -> torch.nn.Module:
    """The tiny network with every parameter moved off its initial value (zero-initialised
    output layers would make the branches' outputs agree trivially)."""
    torch.manual_seed(seed)
    net = build_model(BASE_CONFIG, **tiny_model(**{**DEMO_LOSS, **changes}))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return net


def _step(
    net: torch.nn.Module, amp: torch.dtype | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Outputs + losses of ``sempose_step`` on a fixed batch of 2, and every gradient."""
    net.zero_grad(set_to_none=True)
    batch = collate_packed([_sample(0), _sample(1)])
    with torch.autocast("cpu", dtype=amp or torch.bfloat16, enabled=amp is not None):
        losses = sempose_step(net, batch, CPU)
    losses["loss"].backward()
    grads = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}
    return {k: v.detach() for k, v in losses.items()}, grads


HEAD_VARIANTS = {
    "shipped": {},
    "D0 towers": {"ablations": ["D0"]},
    "no PItM hidden layer": {"head": {"gn_groups": 4, "num_convs": 1, "iter_convs": 0}},
    "2 iterations, 2 PItM layers, no tower convs": {
        "head": {"gn_groups": 4, "num_convs": 0, "iterations": 2, "iter_convs": 2}
    },
    "quaternion, first kernel 3": {
        "coder": {"rotation": "quat"},
        "head": {"gn_groups": 4, "first_kernel": 3},
    },
}


@pytest.mark.parametrize("variant", list(HEAD_VARIANTS))
def test_fused_heads_equal_the_per_branch_heads(variant: str) -> None:
    net = _net(**HEAD_VARIANTS[variant])
    towers, iterative = net._branches()
    assert can_fuse_towers(list(towers.values()))  # the fused path is the one under test
    assert not iterative or can_fuse_iterative(list(iterative.values()))
    x = torch.rand(2, 3, H, W, generator=torch.Generator().manual_seed(3))
    net.fused_heads = False
    ref = net(x)
    ref_losses, ref_grads = _step(net)
    net.fused_heads = True
    got = net(x)
    losses, grads = _step(net)
    for key in ("cls_logits", "bbox_regression", "rotation", "translation"):
        torch.testing.assert_close(got[key], ref[key], rtol=1e-5, atol=1e-5, msg=key)
    for key, value in ref_losses.items():
        torch.testing.assert_close(losses[key], value, rtol=1e-5, atol=1e-6, msg=key)
    assert grads.keys() == ref_grads.keys() and len(grads) == len(list(net.parameters()))
    for name, g in ref_grads.items():
        torch.testing.assert_close(grads[name], g, rtol=1e-4, atol=1e-6, msg=name)


def test_fused_heads_under_bf16_autocast() -> None:
    """bf16 on the CPU (emulated where the CPU has no native bf16: slow, but the same values)."""
    net = _net()
    net.fused_heads = False
    ref_losses, ref_grads = _step(net, torch.bfloat16)
    net.fused_heads = True
    losses, grads = _step(net, torch.bfloat16)
    for key, value in ref_losses.items():
        torch.testing.assert_close(losses[key], value, rtol=2e-2, atol=1e-3, msg=key)
    head = [n for n in ref_grads if "_head" in n]
    assert head
    for name in head:  # bf16 rounding: compared relative to the gradient's scale
        g, r = grads[name], ref_grads[name]
        assert (g - r).abs().max() <= 0.05 * r.abs().max() + 1e-6, name


class _Samples(Dataset):
    def __init__(self, n: int = 8, levels: int = 5) -> None:
        self.items = [_sample(i, levels) for i in range(n)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, key: Any) -> dict[str, Any]:
        return self.items[int(key[0])]


def _trainer(tmp_path: Any, levels: int = 5, **schedule: Any) -> Trainer:
    sched = {
        "iterations": 2,
        "batch_size": 2,
        "log_every": 1,
        "val_every": 0,
        "ckpt_every": 0,
        "device": "cpu",
    }
    cfg = config_from_dict({"data": {"num_workers": 0}, "schedule": {**sched, **schedule}})
    data = _Samples(levels=levels)
    return Trainer(
        cfg,
        _net(neck={"channels": 16, "levels": levels}),
        data,
        ResumableSampler([len(data)], seed=0),
        collate_packed,
        sempose_step,
        tmp_path,
        progress=False,
    )


def test_compiled_trainer_equals_the_eager_trainer(tmp_path, monkeypatch) -> None:
    from sempose import checkpoint as ckpt_io
    from sempose.train import trainer as tr

    monkeypatch.setattr(tr, "COMPILE_BACKEND", "eager")
    # 3 pyramid levels: dynamo traces each level's ops, and the test's time is that tracing
    eager = _trainer(tmp_path / "eager", levels=3, compile=False)
    compiled = _trainer(tmp_path / "compiled", levels=3, compile=True)
    assert not eager.compiled and compiled.compiled
    assert compiled.train_model is not compiled.model  # the torch.compile wrapper
    a, b = eager.fit(), compiled.fit()
    np.testing.assert_allclose(b.losses, a.losses, rtol=1e-5)
    for (name, p), q in zip(eager.model.named_parameters(), compiled.model.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-5, atol=1e-6, msg=name)
    saved = ckpt_io.load(tmp_path / "compiled" / "latest.pt")["model"]
    assert list(saved) == list(eager.model.state_dict())  # no "_orig_mod." keys


def test_compile_switch_and_its_auto() -> None:
    assert resolve_compile("auto", torch.device("cpu")) is False
    assert resolve_compile("auto", torch.device("cuda", 0)) is False
    assert resolve_compile(True, CPU) is True and resolve_compile(False, CPU) is False
    assert load_config(None, ["schedule.compile=true"]).schedule.compile is True
    assert load_config(None).schedule.compile == "auto"
    with pytest.raises(ConfigError, match="schedule.compile"):
        load_config(None, ["schedule.compile=fast"])


def test_backbone_early_channels_last_matches_contiguous() -> None:
    """The backbone's early stages on channels_last activations (the CPU default) compute the
    contiguous path's C3-C5 and parameter gradients: in fp32 to 1e-4 (relative L2); under bf16
    autocast no further from the contiguous bf16 path than that path is from fp32 (each
    convolution rounds its bf16 output differently in the two layouts). The outputs come back
    contiguous (the neck and heads were measured faster on those)."""
    from sempose.model.backbone import ResNetBackbone
    from sempose.model.config import BackboneConfig

    torch.manual_seed(0)
    net = ResNetBackbone(BackboneConfig(name="resnet18", width=0.25, norm="bn"))
    images = torch.rand(2, 3, 64, 80)

    def run(early: bool, amp: bool) -> list[torch.Tensor]:
        net.cpu_channels_last_early = early
        net.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            feats = net(images)
            weights = [torch.linspace(-1, 1, f.shape[1]).view(1, -1, 1, 1) for f in feats]
            loss = sum((f.float() * w).square().mean() for f, w in zip(feats, weights, strict=True))
        loss.backward()
        assert all(f.is_contiguous() for f in feats)
        return [f.detach().float() for f in feats] + [p.grad.detach().clone() for p in net.parameters()]

    def rel(a: list[torch.Tensor], b: list[torch.Tensor]) -> np.ndarray:
        return np.array(
            [float((x - y).norm() / y.norm().clamp_min(1e-12)) for x, y in zip(a, b, strict=True)]
        )

    fp32, fp32_cl = run(False, False), run(True, False)
    assert rel(fp32_cl, fp32).max() < 1e-4
    bf16, bf16_cl = run(False, True), run(True, True)
    bf16_err = rel(bf16, fp32)
    assert np.all(rel(bf16_cl, bf16) <= 2.0 * bf16_err + 1e-3), (rel(bf16_cl, bf16), bf16_err)
