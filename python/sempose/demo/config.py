"""The demo's settings: camera, object set, training config (:data:`TRAIN_CONFIG`),
:class:`DemoConfig` and :class:`DemoResult`, and the settings derived from them."""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sempose.errors import InvalidInputError

#: The demo's synthetic camera: YCB-V's intrinsics at half resolution.
DEMO_WIDTH, DEMO_HEIGHT = 320, 240
DEMO_K = (1066.778 / 2, 1067.487 / 2, 312.9869 / 2, 241.3109 / 2)
#: The network input: the images at half resolution again. On 2 CPU cores a step at 160x120
#: costs about half of one at 320x240 (the heads' per-level work keeps it from a quarter), and
#: in the minutes of the demo twice the steps beat the finer image (measured: runs at 160x120,
#: 224x168 and 320x240 of equal wall time; see the README).
DEMO_INPUT = (160, 120)

#: Training config of the demo (a :class:`sempose.train.config.TrainConfig` mapping; the same
#: shape as ``configs/synth-cpu.yaml``). ``data.root``, ``data.val.scenes`` (the last training
#: scene, held out: :func:`train_config_dict`), ``schedule.iterations``, ``schedule.val_every``
#: and ``schedule.time_limit_min`` are filled in by the demo. The
#: augmentation is light (colour only, no dropout or geometry): the test split comes from the same
#: generator, and a schedule of a few hundred steps has no time to profit from harder samples.
#: The rotation loss takes the minimum over each object's symmetries (models_info), so that the
#: can and the crate are not pulled towards the mean of their equivalent poses, and is the chordal
#: distance ‖R̂ − R‖_F/√2 rather than the geodesic angle: its gradient vanishes smoothly where the
#: angle's is largest and least consistent (errors near 180°, where a network from scratch starts),
#: and in equal-time runs the rotation of the asymmetric objects only began to learn with it.
TRAIN_CONFIG: dict[str, Any] = {
    "model": "sempose-r18-cpu",
    # score threshold 0.01: BOP matching keeps the best-scored estimates per (image, object) anyway,
    # and an early, under-confident network must not lose its detections to the threshold
    "model_overrides": {
        "objects": [1, 2, 6, 7, 8],
        "input_size": list(DEMO_INPUT),
        "loss": {"symmetric_rotation": True, "rotation_loss": "chordal"},
        "postprocess": {"score_thresh": 0.01},
    },
    "data": {
        "root": None,
        "train": [{"split": "train_pbr", "ratio": 1.0}],
        # the learning curve: a held-out training scene, never the test split the demo reports on
        # (select_best off: the evaluated weights are the final ones)
        "val": {"split": "train_pbr", "scenes": None, "select_best": False, "max_images": 24,
                "batch_size": 8, "score_threshold": 0.01},  # fmt: skip
        "visibility_cache": "default",
        "num_workers": 1,
        "augment": {
            "enabled": True,
            "color_prob": 0.5,
            "brightness": 0.25,
            "contrast": 0.25,
            "saturation": 0.25,
            "hue": 0.02,
            "add": 15.0,
            "blur_prob": 0.05,
            "noise_prob": 0.1,
            "noise_std": 4.0,
            "dropout_prob": 0.0,
            "scale": 0.0,
            "shift": 0.0,
        },
    },
    # weight decay 0.05 (AdamW; the trainer default is 5e-4): a 15-min run with it gave 30.5 % /
    # AUC 68.3 against 27.7 % / 64.7 (README), the network still generalises worse than it fits
    "optim": {"lr": 1.0e-3, "weight_decay": 0.05, "warmup_frac": 0.03, "clip_grad_norm": 35.0},
    "schedule": {
        "batch_size": 8,
        "seed": 0,
        "device": "auto",
        "threads": None,
        "log_every": 10,
        "ckpt_every": 100,
    },
}


#: The demo's object set (``sempose synth`` ids): the two symmetric ones (1 can, 2 crate; ADD-S)
#: and the three whose shape is not symmetric (6 bracket, 7 mug, 8 hammer). The cone, pill and
#: ring are solids of revolution whose rotation shows only in their colour pattern: a network
#: trained from scratch needs far more than the demo's minutes to read it (the full set stays
#: available: ``--object-ids 1-8``).
DEMO_OBJECTS = (1, 2, 6, 7, 8)


def object_ids(objects: int | Sequence[int]) -> list[int]:
    """``N`` → ids ``1..N``; a sequence → its ids, sorted."""
    if isinstance(objects, int):
        return list(range(1, objects + 1))
    return sorted(int(o) for o in objects)


@dataclass
class DemoConfig:
    """Settings of :func:`run_demo` (defaults = ``sempose demo``).

    ``minutes``: wall-clock budget of the whole chain (data generation included on a first run).
    ``data_root``: dataset folder (default ``<out>/data``). ``train_images`` / ``test_images``,
    ``seed``, ``objects`` (obj_ids of the set, or ``N`` for ids 1..N; default
    :data:`DEMO_OBJECTS`), ``objects_per_image`` (min, max), ``depth_mm`` (range of the
    object distances), ``rotations`` (``"tabletop"`` or ``"uniform"``) and ``rest_poses``
    (tabletop: each object's most probable rest poses kept; ``None``: all) and ``border_margin``
    (projected centres at least this many projected bounding radii inside the image border):
    the synthetic dataset.
    ``images_per_scene``: images per ``train_pbr`` scene folder (default
    :func:`scene_size`); the last scene is held out of training for the learning curve.
    ``workers``: processes/threads for generation and preprocessing (default: all cores).
    ``val_points``: validations during training (learning-curve points). ``probe_steps``: steps
    of the timing run. ``max_steps``: an upper bound on the planned steps (quick checks, tests).
    ``overrides``: ``key=value`` strings applied to :data:`TRAIN_CONFIG`
    (as ``sempose train --set``). ``retrain``: train again even if a finished training is there.
    """

    out: str | os.PathLike[str] = "runs/demo"
    minutes: float = 15.0
    data_root: str | os.PathLike[str] | None = None
    # 4000, not 800: with 800 images the network fits the training scenes far better than the
    # test scenes within the budget (median rotation error 16-19 deg vs 27-73 deg on the
    # asymmetric objects); the extra images cost about a minute of generation (README)
    train_images: int = 4000
    test_images: int = 100
    seed: int = 0
    objects: int | Sequence[int] = DEMO_OBJECTS
    objects_per_image: tuple[int, int] = (2, 5)
    depth_mm: tuple[float, float] = (400.0, 900.0)
    rotations: str = "tabletop"
    rest_poses: int | None = 1
    border_margin: float = 0.0
    images_per_scene: int | None = None
    workers: int | None = None
    val_points: int = 10
    probe_steps: int = 12
    max_steps: int | None = None
    overrides: list[str] = field(default_factory=list)
    retrain: bool = False
    progress: bool = True
    overlay_images: int = 8

    def check(self) -> None:
        if not self.minutes > 0:
            raise InvalidInputError(f"minutes: must be > 0, got {self.minutes}")
        if self.train_images < 1 or self.test_images < 1:
            raise InvalidInputError(
                f"train_images/test_images: must be >= 1, got {self.train_images}, {self.test_images}"
            )
        if self.images_per_scene is not None and self.images_per_scene < 1:
            raise InvalidInputError(f"images_per_scene: must be >= 1, got {self.images_per_scene}")
        if self.val_points < 1 or self.probe_steps < 3:
            raise InvalidInputError(
                f"val_points >= 1 and probe_steps >= 3 needed, got {self.val_points}, {self.probe_steps}"
            )


@dataclass
class DemoResult:
    """What :func:`run_demo` produced: the evaluator metrics, the printed table, the target
    checks ``(label, value, threshold, passed)``, output paths and per-stage seconds."""

    metrics: dict[str, Any]
    table: str
    checks: list[tuple[str, float | None, float, bool]]
    paths: dict[str, Path]
    seconds: dict[str, float]
    train: dict[str, Any]

    @property
    def passed(self) -> bool:
        return all(c[3] for c in self.checks)


def synth_settings(cfg: DemoConfig) -> dict[str, Any]:
    """The generator settings of the demo dataset (compared on reruns)."""
    return {
        "train_images": cfg.train_images,
        "test_images": cfg.test_images,
        "seed": cfg.seed,
        "objects": object_ids(cfg.objects),
        "objects_per_image": list(cfg.objects_per_image),
        "depth_mm": list(cfg.depth_mm),
        "rotations": cfg.rotations,
        "rest_poses": cfg.rest_poses,
        "border_margin": cfg.border_margin,
        "images_per_scene": images_per_scene(cfg),
        "width": DEMO_WIDTH,
        "height": DEMO_HEIGHT,
        "K": list(DEMO_K),
    }


def scene_size(train_images: int) -> int:
    """Images per training scene: a tenth of the training images, at most 100 (4000 images: 40
    scenes of 100, the held-out one 2.5 % of them; 6 images: 6 scenes of 1)."""
    return max(1, min(100, int(train_images) // 10))


def images_per_scene(cfg: DemoConfig) -> int:
    return int(cfg.images_per_scene) if cfg.images_per_scene is not None else scene_size(cfg.train_images)


def held_out_scene(cfg: DemoConfig) -> int | None:
    """The ``train_pbr`` scene held out of training for the learning curve (the last one), or
    None when the split has a single scene: the curve is then drawn on the first test images
    (nothing to hold out without emptying training; the report says so)."""
    n = -(-int(cfg.train_images) // images_per_scene(cfg))
    return n - 1 if n >= 2 else None


def train_config_dict(cfg: DemoConfig, root: Path) -> dict[str, Any]:
    """:data:`TRAIN_CONFIG` with the data root, the held-out validation scene
    (:func:`held_out_scene`) and ``cfg.overrides`` applied (validated)."""
    import torch

    from sempose.config_loader import apply_overrides
    from sempose.device import cpu_has_native_bf16
    from sempose.train.config import config_from_dict, config_to_dict

    d = copy.deepcopy(TRAIN_CONFIG)
    d["data"]["root"] = str(root)
    d["model_overrides"]["objects"] = object_ids(cfg.objects)
    scene = held_out_scene(cfg)
    if scene is not None:
        d["data"]["val"]["scenes"] = [scene]
    else:
        d["data"]["val"].update(split="test", scenes=None)
    # On the CPU, bf16 autocast where the CPU computes bf16 natively (AMX / AVX512-BF16): the
    # backbone's step takes about half the time there; elsewhere fp32 (emulated bf16 is slower).
    if torch.cuda.is_available():
        d["schedule"]["amp"] = "auto"
    else:
        d["schedule"]["amp"] = "bf16" if cpu_has_native_bf16() else "none"
    apply_overrides(d, cfg.overrides)
    return config_to_dict(config_from_dict(d))
