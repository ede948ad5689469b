"""The training step reads the device on the host at most once (outside the logging interval).

On a GPU every value read on the host (``.item()``, ``bool(t)``, ``int(t)``, ``float(t)``,
``.tolist()``, ``.cpu()``) and every op whose output size depends on the values (``nonzero``,
boolean-mask indexing, ``masked_select``) waits for all queued work: a stall per call. The CPU has
no such stalls, so the test counts the calls themselves, with those methods patched, over whole
training runs of two lengths (same logging, checkpoint and first-step work): the difference per
extra step is the per-step count. ``.numpy()`` is not counted: on a device tensor it raises
instead of stalling, so only host tensors (the loader's) reach it.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from sempose.data.dataset import ResumableSampler
from sempose.model import build_model, load_config
from sempose.model.sempose import make_anchors
from sempose.train.batch import collate_packed
from sempose.train.config import config_from_dict
from sempose.train.trainer import Trainer, sempose_step

W, H = 64, 48
OBJECTS = [1, 2, 3]


def _sample(i: int) -> dict[str, Any]:
    """A plausible target of one image: anchors of the 64x48 input, a few positives, an
    ignored region and random pose codes."""
    rng = np.random.default_rng(i)
    sizes = [(-(-H // s), -(-W // s)) for s in (8, 16, 32, 64, 128)]
    anchors, strides = make_anchors(sizes, (8, 16, 32, 64, 128))
    p = len(strides)
    labels = np.full(p, -1, np.int64)
    pos = rng.choice(p, 6 + i % 3, replace=False)  # the positive count varies per image
    labels[pos] = rng.integers(0, len(OBJECTS), len(pos))
    gt_index = np.where(labels >= 0, np.arange(p) % 2, -1)
    ignore = np.full(p, -1, np.int64)
    ignore[rng.choice(p, 4, replace=False)] = 1
    q = rng.normal(size=(p, 3, 3))
    R = np.linalg.qr(q)[0]
    targets = {
        "labels": labels,
        "gt_index": gt_index,
        "box_targets": rng.uniform(0.5, 3.0, (p, 4)).astype(np.float32),
        "rot6d": R[:, :, :2].transpose(0, 2, 1).reshape(p, 6).astype(np.float32),
        "trans": rng.normal(0, 0.3, (p, 3)).astype(np.float32),
        "anchors": anchors.numpy(),
        "strides": strides.numpy(),
        "ignore_labels": ignore,
    }
    K = np.array([[60.0, 0, 32.0], [0, 60.0, 24.0], [0, 0, 1]], np.float32)
    img = rng.integers(0, 256, (3, H, W), dtype=np.uint8)
    return {
        "image": torch.from_numpy(img),
        "K": torch.from_numpy(K),
        "targets": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in targets.items()},
        "meta": {},
    }


class _Samples(Dataset):
    def __init__(self, n: int = 32) -> None:  # one epoch holds every run (no epoch change)
        self.items = [_sample(i) for i in range(n)]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, key: Any) -> dict[str, Any]:
        return self.items[int(key[0])]


def _trainer(tmp_path: Any, steps: int) -> Trainer:
    cfg = config_from_dict(
        {
            "data": {"num_workers": 0},
            "schedule": {
                "iterations": steps,
                "batch_size": 2,
                "device": "cpu",
                "log_every": 1000,  # the only log line is the last step's
                "val_every": 0,
                "ckpt_every": 0,
            },
        }
    )
    mcfg = load_config(
        "sempose-r18-cpu",
        {
            "objects": OBJECTS,
            "input_size": [W, H],
            "neck": {"channels": 16},
            "head": {"gn_groups": 4, "num_convs": 1},
        },
    )
    torch.manual_seed(0)
    data = _Samples()
    return Trainer(
        cfg,
        build_model(mcfg),
        data,
        ResumableSampler([len(data)], seed=0),
        collate_packed,
        sempose_step,
        tmp_path / f"run{steps}",
        progress=False,
    )


def _bool_index(idx: Any) -> bool:
    items = idx if isinstance(idx, tuple) else (idx,)
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in items)


def _count_host_reads(monkeypatch: pytest.MonkeyPatch, fn: Any) -> Counter:
    calls: Counter = Counter()
    T = torch.Tensor

    def counted(name: str, orig: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            calls[name] += 1
            return orig(*args, **kwargs)

        return wrapper

    for name in (
        "item",
        "__bool__",
        "__int__",
        "__float__",
        "__index__",
        "tolist",
        "cpu",
        "nonzero",
        "masked_select",
    ):
        monkeypatch.setattr(T, name, counted(name, getattr(T, name)))
    monkeypatch.setattr(torch, "nonzero", counted("torch.nonzero", torch.nonzero))
    monkeypatch.setattr(torch, "masked_select", counted("torch.masked_select", torch.masked_select))
    get, put = T.__getitem__, T.__setitem__

    def getitem(self: torch.Tensor, idx: Any) -> Any:
        if _bool_index(idx):
            calls["mask index"] += 1
        return get(self, idx)

    def setitem(self: torch.Tensor, idx: Any, value: Any) -> None:
        if _bool_index(idx):
            calls["mask index"] += 1
        put(self, idx, value)

    monkeypatch.setattr(T, "__getitem__", getitem)
    monkeypatch.setattr(T, "__setitem__", setitem)
    try:
        fn()
    finally:
        monkeypatch.undo()
    return calls


def test_training_step_reads_the_device_at_most_once(tmp_path, monkeypatch) -> None:
    short, long = _trainer(tmp_path, 3), _trainer(tmp_path, 7)
    c_short = _count_host_reads(monkeypatch, short.fit)
    c_long = _count_host_reads(monkeypatch, long.fit)
    extra_steps = 4
    per_step = {k: (c_long[k] - c_short[k]) / extra_steps for k in set(c_long) | set(c_short)}
    per_step = {k: v for k, v in per_step.items() if v}
    # the one allowed read: the positives' indices in the loss (their count sizes the pose terms)
    assert per_step == {"nonzero": 1.0}, per_step
    # the run trained and logged every step's loss (from one transfer at the end)
    assert long._history and long.step == 7
    assert all(np.isfinite(v) for v in long._history[-1].values() if isinstance(v, float))


def test_the_count_sees_a_planted_read(tmp_path, monkeypatch) -> None:
    """The counter is not blind: a step function that reads the loss every step adds one."""

    def reading_step(model: Any, batch: Any, device: torch.device) -> dict[str, torch.Tensor]:
        out = sempose_step(model, batch, device)
        float(out["loss"].detach())  # what a per-step log line would do
        return out

    runs = []
    for steps in (3, 5):
        tr = _trainer(tmp_path, steps)
        tr.step_fn = reading_step
        runs.append(_count_host_reads(monkeypatch, tr.fit))
    assert (runs[1]["__float__"] - runs[0]["__float__"]) / 2 == 1.0
