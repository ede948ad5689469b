"""The one tiny network and the tiny training setup that the pipeline tests share.

The shipped ``sempose-r18-cpu`` at reduced widths trains, predicts and exports in well under a
second per step on a CPU; the structure (TS-FPN, iterative pose head, coder) stays the shipped
one, so what these tests assert holds for the real configuration. Tests that need something else
(another set of objects, input size, post-processing) pass ``changes`` rather than restating the
whole definition.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

#: The configuration every tiny network starts from.
BASE_CONFIG = "sempose-r18-cpu"

#: The width reductions alone: the shipped structure at 16 neck channels and 4 GroupNorm groups
#: (the heads' channels follow the neck's). For tests whose subject is the structure.
NARROW: dict[str, Any] = {"neck": {"channels": 16}, "head": {"gn_groups": 4}}

#: ``model_overrides`` of the tiny network: :data:`NARROW`, one conv per class/box tower, the 3
#: objects of the tiny datasets at 64x48 input. An untrained net scores about ``prior_prob``, so
#: post-processing keeps every candidate (score 0) and files written from it are not empty.
TINY_MODEL: dict[str, Any] = {
    "objects": [1, 2, 3],
    "input_size": [64, 48],
    "neck": {"channels": 16},
    "head": {"gn_groups": 4, "num_convs": 1},
    "postprocess": {"score_thresh": 0.0, "max_detections": 4},
}


def merged(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of ``base`` with ``changes`` merged in, nested dicts key by key."""
    out = copy.deepcopy(base)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def tiny_model(**changes: Any) -> dict[str, Any]:
    """:data:`TINY_MODEL` with ``changes`` merged in (``head={"prior_prob": 0.2}`` keeps the other
    head settings)."""
    return merged(TINY_MODEL, changes)


def narrow(**changes: Any) -> dict[str, Any]:
    """:data:`NARROW` with ``changes`` merged in."""
    return merged(NARROW, changes)


def set_args(overrides: dict[str, Any], prefix: str = "model_overrides") -> list[str]:
    """``overrides`` as the ``KEY=VALUE`` strings of ``--set`` (``model_overrides.neck.channels=16``)."""
    out: list[str] = []
    for key, value in overrides.items():
        if isinstance(value, dict):
            out += set_args(value, f"{prefix}.{key}")
        else:
            text = str(value).replace(" ", "") if isinstance(value, list) else str(value)
            out.append(f"{prefix}.{key}={text}")
    return out


def tiny_train_config(root: str | Path, **schedule: Any) -> dict[str, Any]:
    """A ``sempose train`` config (plain data) for the tiny network on the synthetic dataset at
    ``root`` (:func:`make_tiny_synth`): 2 steps of batch 2 on the CPU, no loader workers,
    validation on 3 test images at the end; ``schedule`` overrides the schedule's keys."""
    sched = {
        "iterations": 2,
        "batch_size": 2,
        "log_every": 1,
        "val_every": 0,
        "ckpt_every": 0,
        "device": "cpu",
    }
    sched.update(schedule)
    return {
        "model": BASE_CONFIG,
        "model_overrides": tiny_model(),
        "data": {
            "root": str(root),
            "train": [{"split": "train_pbr"}],
            "num_workers": 0,
            "val": {"split": "test", "max_images": 3, "batch_size": 2},
            "augment": {"scale": 0.1, "shift": 0.05},
        },
        "schedule": sched,
    }


def make_tiny_synth(root: Any, train_images: int = 4, test_images: int = 3, seed: int = 0) -> Path:
    """A tiny `sempose synth` dataset (3 objects, 160x120, train_pbr + test) in a second or two."""
    from sempose.synth import CameraSpec, SynthConfig, generate

    cam = CameraSpec(width=160, height=120, fx=266.7, fy=266.9, cx=78.2, cy=60.3)
    cfg = SynthConfig(
        train_images=train_images,
        test_images=test_images,
        seed=seed,
        num_objects=3,
        target_faces=500,
        workers=1,
        camera=cam,
    )
    return Path(generate(root, cfg, progress=False).root)
