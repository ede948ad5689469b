"""--resume refuses a run whose steps differ from the checkpoint's: another epoch size, batch,
number of processes, or a dataset whose counted size changed (the restored OneCycle schedule and
data position are in the checkpoint's steps)."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from torch import nn

from sempose import checkpoint as ckpt_io
from sempose.data.dataset import ResumableSampler
from sempose.errors import ConfigError
from sempose.train.config import config_from_dict
from sempose.train.trainer import Trainer


def _step(model: nn.Module, batch: Any, device: torch.device) -> dict[str, torch.Tensor]:
    return {"loss": model(batch.to(device)).square().mean()}


def _trainer(out: Any, n: int = 16, epoch_size: int | None = None, batch_size: int = 2) -> Trainer:
    cfg = config_from_dict(
        {
            "data": {"num_workers": 0, "epoch_size": epoch_size},
            "schedule": {
                "epochs": 2,
                "batch_size": batch_size,
                "device": "cpu",
                "ckpt_every": 3,
                "val_every": 0,
            },
        }
    )
    torch.manual_seed(0)
    data = [torch.randn(4) for _ in range(n)]
    return Trainer(
        cfg,
        nn.Linear(4, 1),
        _Data(data),
        ResumableSampler([n], epoch_size=epoch_size, seed=0),
        torch.stack,
        _step,
        out,
        progress=False,
    )


class _Data(torch.utils.data.Dataset):
    def __init__(self, items: list[torch.Tensor]) -> None:
        self.items = items

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, key: Any) -> torch.Tensor:
        return self.items[int(key[0])]


@pytest.fixture
def latest(tmp_path) -> Any:
    _trainer(tmp_path / "a", epoch_size=8).fit()  # 2 epochs x 4 steps
    return tmp_path / "a" / "latest.pt"


def test_same_run_resumes(latest, tmp_path) -> None:
    tr = _trainer(tmp_path / "b", epoch_size=8)
    tr.resume(latest)
    assert tr.step == 8 and tr.total_steps == 8


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"epoch_size": 16}, "data.epoch_size"),
        ({"epoch_size": 8, "batch_size": 4}, "schedule.batch_size"),
    ],
)
def test_changed_config_is_refused(latest, tmp_path, kwargs, words) -> None:
    with pytest.raises(ConfigError, match=words):
        _trainer(tmp_path / "b", **kwargs).resume(latest)


def test_changed_dataset_size_is_refused(tmp_path) -> None:
    _trainer(tmp_path / "a", n=16).fit()  # epoch = all 16 images: 8 steps/epoch, 16 steps
    with pytest.raises(ConfigError, match="16 steps, this run has 20"):
        _trainer(tmp_path / "b", n=20).resume(tmp_path / "a" / "latest.pt")


def test_changed_world_size_is_refused(latest, tmp_path) -> None:
    ck = ckpt_io.load(latest)
    ck["world_size"] = 2
    ckpt_io.save_atomic(ck, latest)
    with pytest.raises(ConfigError, match="2 process"):
        _trainer(tmp_path / "b", epoch_size=8).resume(latest)
