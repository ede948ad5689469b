"""A toy model and dataset for the trainer tests: the loop, resume, checkpoints, DDP and AMP are
exercised without the SEMPose network (which :mod:`support.tiny` provides)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from sempose.data.dataset import ResumableSampler
from sempose.train.config import TrainConfig, config_from_dict


class ToyData(Dataset):
    """Image = noise from the sample seed; target = mean brightness (learnable)."""

    def __init__(self, n: int = 24, size: int = 8) -> None:
        self.n, self.size = n, size

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, key: Any) -> dict[str, torch.Tensor]:
        idx, seed = key
        rng = np.random.default_rng(idx)  # content depends on the index ...
        img = rng.integers(0, 256, (3, self.size, self.size), dtype=np.uint8)
        jitter = np.random.default_rng(seed).integers(0, 16)  # ... augmentation on the seed
        img = np.clip(img.astype(np.int64) + jitter, 0, 255).astype(np.uint8)
        return {"image": torch.from_numpy(img), "y": torch.tensor([img.mean() / 255.0], dtype=torch.float32)}


def toy_collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


class ToyNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3, padding=1)
        self.fc = nn.Linear(4, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.relu(self.conv(x)).mean((2, 3)))


def toy_step(
    model: nn.Module, batch: dict[str, torch.Tensor], device: torch.device
) -> dict[str, torch.Tensor]:
    x = batch["image"].to(device).float() / 255.0
    pred = model(x)
    loss = ((pred - batch["y"].to(device)) ** 2).mean()
    return {"loss": loss, "loss_mse": loss.detach()}


def toy_config(**schedule: Any) -> TrainConfig:
    sched = {"batch_size": 4, "epochs": 2, "log_every": 1, "val_every": 0, "ckpt_every": 0, "seed": 3}
    sched.update(schedule)
    return config_from_dict(
        {"data": {"num_workers": 0}, "optim": {"lr": 1e-2, "warmup_frac": 0.1}, "schedule": sched}
    )


def toy_trainer(cfg: TrainConfig, out: Any, rank: int = 0, world: int = 1, data: ToyData | None = None):
    from sempose.train.trainer import Trainer

    torch.manual_seed(cfg.schedule.seed)
    data = data or ToyData()
    sampler = ResumableSampler([len(data)], seed=cfg.schedule.seed, rank=rank, world_size=world)
    return Trainer(
        cfg,
        ToyNet(),
        data,
        sampler,
        toy_collate,
        toy_step,
        out,
        model_config={"name": "toy", "width": 4},
        progress=False,
    )


def ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    """One rank of the 2-process gloo test: train the toy model, dump the final parameters."""
    import os

    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    import torch.distributed as dist

    from sempose.device import init_distributed

    info = init_distributed("cpu")
    assert info.world_size == world and dist.get_backend() == "gloo"
    cfg = toy_config(batch_size=2, device="cpu")
    tr = toy_trainer(cfg, out, rank=rank, world=world)
    res = tr.fit()
    order = list(tr.sampler)  # this rank's share of the last epoch
    torch.save(
        {
            "params": [p.detach().clone() for p in tr.model.parameters()],
            "status": res.status,
            "steps": res.step,
            "order": [int(i) for i, _ in order],
        },
        f"{out}/rank{rank}.pt",
    )
    dist.destroy_process_group()


class HangingData(ToyData):
    """A dataset whose samples never come: a loader timeout must end the run. Importable, so a
    spawned DataLoader worker can unpickle it (a class defined in ``python -c`` cannot be)."""

    def __getitem__(self, key):  # type: ignore[override]
        import time

        time.sleep(3600)
