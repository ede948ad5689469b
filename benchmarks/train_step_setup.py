"""The demo's training step outside the demo: its dataset (small), its config and its trainer.

Shared by ``benchmarks/profile_train_step.py`` (where a step's time goes) and
``benchmarks/bench_train_step.py`` (steps per CPU-second, compiled against eager). The recipe is
``sempose demo``'s (:data:`sempose.demo.config.TRAIN_CONFIG`: ``sempose-r18-cpu`` at 160x120,
batch 8, the demo's 5 objects, the symmetric chordal rotation loss, AdamW with clipping) on a
``sempose synth`` dataset generated with the demo's generator settings but few images; only the
precision, the thread count and ``schedule.compile`` are varied here, and validation is off.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any


def make_demo_data(root: Path, train_images: int = 48, test_images: int = 8, workers: int = 2) -> Path:
    """The demo's synthetic dataset (camera, objects, scene settings) with ``train_images``
    training images, and its ``visible_mbd`` cache (as ``sempose demo`` preprocesses it); an
    existing dataset with the same settings is reused."""
    from sempose.data.bop import BopDataset
    from sempose.demo.config import DemoConfig
    from sempose.demo.stages import make_data
    from sempose.labels.cache import preprocess_split

    cfg = DemoConfig(train_images=train_images, test_images=test_images, progress=False)
    make_data(cfg, root, workers)
    preprocess_split(BopDataset(root).split("train_pbr"), "visible_mbd", workers=workers, progress=False)
    return root


def demo_train_dict(
    root: Path, amp: str, threads: int, compile_mode: bool | str = False, num_workers: int = 0
) -> dict[str, Any]:
    """The demo's training config on ``root`` with ``schedule.amp`` = ``amp`` (``bf16`` |
    ``none``), ``threads`` torch threads, ``schedule.compile`` = ``compile_mode``, no validation,
    no checkpoints and ``num_workers`` loader workers (0: the loader runs in this process)."""
    from sempose.demo.config import DemoConfig, train_config_dict

    d = copy.deepcopy(train_config_dict(DemoConfig(progress=False), root))
    d["data"]["num_workers"] = num_workers
    d["data"]["val"]["split"] = None
    d["schedule"].update(
        amp=amp,
        threads=threads,
        compile=compile_mode,
        iterations=100_000,
        val_every=0,
        ckpt_every=0,
        log_every=10,
        device="cpu",
    )
    return d


def build_demo_trainer(d: dict[str, Any], out: Path) -> Any:
    """The :class:`sempose.train.trainer.Trainer` that ``sempose train`` builds from ``d``."""
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    return build_trainer(config_from_dict(d), out, progress=False)


def cpu_line() -> str:
    """The CPU's name, its logical CPUs and whether it computes bf16 natively."""
    import os

    from sempose.device import cpu_has_native_bf16, cpu_model

    bf16 = "native bf16" if cpu_has_native_bf16() else "no native bf16"
    return f"{cpu_model()}, {os.cpu_count()} logical CPUs, {bf16}"


def load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:  # not Linux
        return "n/a"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
