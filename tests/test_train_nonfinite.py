"""A non-finite loss skips the update on the device (the fused AdamW kernel's found_inf), without
a host read, and the log counts the skipped step."""

from __future__ import annotations

import json
from typing import Any

import torch
from torch import nn

from sempose.data.dataset import ResumableSampler
from sempose.train.config import config_from_dict
from sempose.train.trainer import Trainer

SNAPSHOTS: list[list[torch.Tensor]] = []


class _Data(torch.utils.data.Dataset):
    def __len__(self) -> int:
        return 16

    def __getitem__(self, key: Any) -> torch.Tensor:
        return torch.full((4,), float(int(key[0]) + 1))


def test_nan_loss_leaves_the_weights_and_the_optimiser_step_alone(tmp_path) -> None:
    calls = {"n": 0}

    def step(model: nn.Module, batch: Any, device: torch.device) -> dict[str, torch.Tensor]:
        SNAPSHOTS.append([p.detach().clone() for p in model.parameters()])
        calls["n"] += 1
        loss = model(batch).square().mean()
        return {"loss": loss * float("nan") if calls["n"] == 2 else loss}

    cfg = config_from_dict(
        {
            "data": {"num_workers": 0},
            "schedule": {"iterations": 4, "batch_size": 2, "device": "cpu", "log_every": 4, "val_every": 0},
        }
    )
    torch.manual_seed(0)
    model = nn.Linear(4, 1)
    tr = Trainer(
        cfg, model, _Data(), ResumableSampler([16], seed=0), torch.stack, step, tmp_path, progress=False
    )
    res = tr.fit()
    moved = lambda a, b: max(float((x - y).abs().max()) for x, y in zip(a, b, strict=True))  # noqa: E731
    assert moved(SNAPSHOTS[0], SNAPSHOTS[1]) > 0  # step 1 updated
    assert moved(SNAPSHOTS[1], SNAPSHOTS[2]) == 0  # step 2 (NaN) did not
    assert moved(SNAPSHOTS[2], SNAPSHOTS[3]) > 0  # step 3 updated again
    state = tr.optimizer.state[next(iter(model.parameters()))]
    assert float(state["step"]) == 3  # AdamW's bias correction skipped the NaN step too
    rec = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()][-1]
    assert rec["skipped_steps"] == 1 and rec["finite"] is True
    assert len(res.losses) == 4 and res.losses[1] != res.losses[1]  # the NaN is reported
