"""Assembles a SEMPose training run from a :class:`~sempose.train.config.TrainConfig`.

:func:`build_trainer` reads the model config (``cfg.model`` + ``cfg.model_overrides``), builds the
network, the mixed BOP training set (:class:`sempose.data.dataset.BopTrainDataset`), the resumable
sampler (sharded under DDP), the validator and the :class:`~sempose.train.trainer.Trainer`.

Validation (:class:`Validator`): a fixed subset of ``data.val.max_images`` images of the
validation split (evenly spaced over the split, so every scene is represented), predicted with
the training network in eval mode (:class:`sempose.predict.SEMPose`) and scored by
:class:`sempose.evaluation.Evaluator` against the GT objects with ``visib_fract >= 0.1`` of
those images. The logged metrics are the evaluator's ``overall`` numbers (recalls in percent), e.g.
``add_or_adds_recall_0.1d`` (ADD(-S) recall at 0.1·diameter, the default ``data.val.metric``),
plus ``mean_add_or_adds_recall_0.1d`` (mean over objects) and ``val_time_s``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sempose.device import current_dist
from sempose.errors import ConfigError
from sempose.train.config import TrainConfig, held_out_sources, is_test_split
from sempose.train.trainer import Trainer, sempose_step


def scenes_hint(split: Any) -> str:
    """What to set when ``data.val.scenes`` names scenes a split lacks: the scenes it has and a
    ``--set`` that holds out its last one (a small dataset has fewer scenes than a config expects)."""
    ids = list(split.scene_ids)
    if not ids:
        return " (it has no scenes)"
    shown = ", ".join(str(i) for i in ids[:10]) + (", ..." if len(ids) > 10 else "")
    return f" (it has scenes {shown}): hold out one of them, e.g. --set data.val.scenes=[{ids[-1]}]"


class Validator:
    """ADD(-S) & co. on a fixed validation subset (see the module docstring)."""

    def __init__(
        self,
        root: str | Path,
        split: str,
        objects: Sequence[int],
        max_images: int = 50,
        batch_size: int = 4,
        score_threshold: float | None = None,
        scenes: Sequence[int] | None = None,
    ) -> None:
        from sempose.data.bop import BopDataset
        from sempose.evaluation import Evaluator

        self.dataset = BopDataset(root)
        self.split = self.dataset.split(split)
        ids = self.split.image_ids
        if scenes is not None:
            missing = sorted(set(int(x) for x in scenes) - set(self.split.scene_ids))
            if missing:
                raise ConfigError(
                    f"data.val.scenes: scenes {missing} are not in {self.split.path}{scenes_hint(self.split)}"
                )
            keep = set(int(x) for x in scenes)
            ids = [(sc, im) for sc, im in ids if sc in keep]
        self.scenes = None if scenes is None else sorted(int(x) for x in scenes)
        if max_images > 0 and len(ids) > max_images:
            pick = np.unique(np.linspace(0, len(ids) - 1, max_images).round().astype(int))
            ids = [ids[i] for i in pick]
        self.image_ids = ids
        objs = set(int(o) for o in objects)
        counts: dict[tuple[int, int, int], int] = {}
        for s, i in ids:
            for g in self.split.gts(s, i):
                if g["obj_id"] in objs and float(g.get("visib_fract", 1.0)) >= 0.1:
                    key = (s, i, int(g["obj_id"]))
                    counts[key] = counts.get(key, 0) + 1
        targets = [
            {"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for (s, i, o), n in counts.items()
        ]
        if not targets:
            raise ConfigError(
                f"validation split {self.split.path} has no target of the model's objects {sorted(objs)}"
            )
        self.inst_count = counts
        self.evaluator = Evaluator(self.dataset, split, targets=targets)
        self.batch_size = batch_size
        self.score_threshold = score_threshold

    def __call__(self, model: nn.Module, step: int) -> dict[str, Any]:
        from sempose.data.results import Results
        from sempose.predict import SEMPose, predict_items, split_items
        from sempose.predict.final import choose_score_threshold

        t0 = time.time()
        device = next(model.parameters()).device
        net = SEMPose(model, device=device, score_threshold=self.score_threshold)
        records: list[dict[str, Any]] = []
        for it, _rgb, _K, dets, dt in predict_items(
            net, split_items(self.split, self.image_ids), self.batch_size, progress=False, raw=True
        ):
            records.extend(
                {
                    "scene_id": it.scene_id,
                    "im_id": it.im_id,
                    "obj_id": d.obj_id,
                    "score": d.score,
                    "R": d.R,
                    "t": d.t,
                    "time": dt,
                }
                for d in dets
            )
        res = self.evaluator.evaluate(Results.from_records(records), progress=False)
        overall = res.metrics["overall"]
        out: dict[str, Any] = {
            k: v for k, v in overall.items() if isinstance(v, int | float) and not isinstance(v, bool)
        }
        for k, v in out.items():
            if v is None:
                out[k] = float("nan")
        mean = res.metrics.get("mean_over_objects", {})
        if isinstance(mean.get("add_or_adds_recall_0.1d"), int | float):
            out["mean_add_or_adds_recall_0.1d"] = mean["add_or_adds_recall_0.1d"]
        if not is_test_split(self.split.name):  # never a threshold chosen on a test split
            thr = choose_score_threshold(records, self.inst_count)
            if thr is not None:  # stored in the checkpoints: the predictor's final threshold
                out["score_threshold"] = thr
        out["val_images"] = len(self.image_ids)
        out["val_detections"] = len(records)
        out["val_time_s"] = time.time() - t0
        return out


class SceneSubset:
    """A :class:`sempose.data.bop.BopSplit` without the scenes ``exclude`` (the held-out
    validation scenes): ``image_ids``/``scene_ids`` skip them, everything else is the split's."""

    def __init__(self, split: Any, exclude: Sequence[int]) -> None:
        self._split = split
        self._exclude = frozenset(int(x) for x in exclude)
        missing = sorted(self._exclude - set(split.scene_ids))
        if missing:
            raise ConfigError(
                f"data.val.scenes: scenes {missing} are not in {split.path}{scenes_hint(split)}"
            )
        if not self.image_ids:
            raise ConfigError(
                f"data.val.scenes: holding out {sorted(self._exclude)} leaves {split.path} empty"
            )

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):  # unpickling: the wrapped split is not there yet
            raise AttributeError(name)
        return getattr(self._split, name)

    @property
    def image_ids(self) -> list[tuple[int, int]]:
        return [(s, i) for s, i in self._split.image_ids if s not in self._exclude]

    @property
    def scene_ids(self) -> list[int]:
        return [s for s in self._split.scene_ids if s not in self._exclude]

    def __len__(self) -> int:
        return len(self.image_ids)


def load_model_config(cfg: TrainConfig) -> Any:
    from sempose.data.bop.files import load_json
    from sempose.model import load_config

    overrides, info = dict(cfg.model_overrides or {}), Path(cfg.data.root or "-", "models/models_info.json")
    if "objects" not in overrides and info.is_file():  # no class list given: the dataset's objects
        overrides["objects"] = sorted(int(k) for k in load_json(info))
    return load_config(cfg.model, overrides or None)


#: Step of the continuous-symmetry discretisation for the symmetry-aware rotation loss (rad):
#: 10° gives 18 rotations 20° apart per axis (metrics.symmetry_transforms' rule), so the loss's
#: minimum is within 10° of the exact one, and 17× cheaper than the evaluator's 315.
LOSS_SYM_STEP = np.radians(10.0)


def loss_symmetries(dataset: Any, objects: Sequence[int]) -> dict[int, np.ndarray]:
    """obj_id → symmetry rotations ``(S, 3, 3)`` (identity first) from the dataset's
    ``models_info.json`` (``symmetries_discrete`` and ``symmetries_continuous``)."""
    from sempose.metrics import symmetry_transforms

    info = dataset.models_info
    out = {}
    for o in objects:
        if o not in info:
            raise ConfigError(
                f"{dataset.models_info_path}: no entry for obj_id {o} (symmetric rotation loss)"
            )
        out[int(o)] = symmetry_transforms(info[o], LOSS_SYM_STEP)[:, :3, :3].copy()
    return out


def checkpoint_model_config(mcfg: Any) -> dict[str, Any]:
    """The model config stored in checkpoints: ``backbone.weights`` is dropped (the checkpoint
    holds the trained weights; rebuilding it for prediction or export must not need the ImageNet
    file), while the resolved ``norm``/``frozen_stages`` keep the architecture exact. The
    pretrained weights' name is stored beside it (``"pretrained"``)."""
    d = mcfg.to_dict()
    d["backbone"]["weights"] = None
    return d


def build_trainer(
    cfg: TrainConfig, out_dir: str | Path, assign_fn: Any = None, progress: bool = True
) -> Trainer:
    """Everything :func:`sempose.commands.train.run` needs, from the config (see module docstring)."""
    from sempose.data.bop import BopDataset
    from sempose.data.dataset import BopTrainDataset, ResumableSampler
    from sempose.model import build_model
    from sempose.train.batch import collate_packed

    d = cfg.data
    if not d.root and any(s.root is None for s in d.train):
        raise ConfigError("config key 'data.root' is required (e.g. --set data.root=/path/to/bop/dataset)")
    a = d.augment
    if a.enabled and a.background_prob > 0 and not a.background_dir:
        raise ConfigError(
            "config key 'data.augment.background_dir' is required with background_prob > 0: a folder of "
            "background images (e.g. VOCdevkit/VOC2012/JPEGImages), or --set data.augment.background_prob=0"
        )
    mcfg = load_model_config(cfg)
    info = current_dist()
    torch.manual_seed(cfg.schedule.seed)  # same initial weights on every rank and every run
    np.random.seed(cfg.schedule.seed)  # noqa: NPY002 - the global state is saved for resume
    model = build_model(mcfg)
    roots: dict[str, Any] = {}

    def dataset(root: str) -> Any:
        if root not in roots:
            roots[root] = BopDataset(root)
        return roots[root]

    sources = [(dataset(s.root or d.root or "").split(s.split), s.ratio) for s in d.train]
    for i in held_out_sources(cfg):  # validation scenes never reach training
        sources[i] = (SceneSubset(sources[i][0], exclude=d.val.scenes or ()), sources[i][1])
    symmetries = None
    if mcfg.loss.symmetric_rotation:
        symmetries = loss_symmetries(dataset(d.train[0].root or d.root or ""), mcfg.objects)
    train_set = BopTrainDataset(
        sources,
        objects=mcfg.objects,
        input_size=mcfg.input_size,
        augment=d.augment,
        strategy=mcfg.assigner,
        min_visib_fract=d.min_visib_fract,
        assign_fn=assign_fn,
        assign_kwargs=mcfg.assign_kwargs() if assign_fn is None else None,
        visibility_cache=d.visibility_cache,
        symmetries=symmetries,
    )
    sampler = ResumableSampler(
        train_set.source_sizes,
        ratios=[s.ratio for s in d.train] if len(d.train) > 1 else None,
        epoch_size=d.epoch_size,
        seed=cfg.schedule.seed,
        rank=info.rank,
        world_size=info.world_size,
    )
    validator = None
    if d.val.split:
        validator = (
            Validator(
                d.val.root or d.root or "",
                d.val.split,
                mcfg.objects,
                d.val.max_images,
                d.val.batch_size,
                d.val.score_threshold,
                d.val.scenes,
            )
            if info.is_main
            else _NoValidation()
        )
    return Trainer(
        cfg,
        model,
        train_set,
        sampler,
        collate_packed,  # targets in three pinned buffers: three copies per step
        sempose_step,
        out_dir,
        model_config=checkpoint_model_config(mcfg),
        validate_fn=validator,
        extra={"obj_ids": list(mcfg.objects), "pretrained": mcfg.backbone.weights},
        progress=progress,
    )


_STAGES = ("nothing", "stem", "stem + layer1", "stem + layer1-2", "stem + layer1-3", "everything")


def describe(cfg: TrainConfig, world_size: int | None = None) -> list[str]:
    """What ``sempose train --print-config`` summarises: weights, BN, frozen stages, the
    visibility threshold, the training and validation sets and the total steps (counted from the
    dataset when ``data.epoch_size`` is null and ``data.root`` is readable)."""
    import os

    from sempose.model.backbone import hub_weight_file
    from sempose.train.config import selects_best

    world = int(world_size or os.environ.get("WORLD_SIZE", "1") or 1)
    mcfg = load_model_config(cfg)
    b, d, sc = mcfg.backbone, cfg.data, cfg.schedule
    w, h = mcfg.input_size
    lines = [f"model: {cfg.model} ({b.name}, input {w}x{h}, {len(mcfg.objects)} objects)"]
    if not b.weights:
        lines.append("pretrained weights: none (from scratch)")
    elif Path(b.weights).suffix or Path(b.weights).exists():
        state = "present" if Path(b.weights).is_file() else "MISSING"
        lines.append(f"pretrained weights: {b.weights} (local file, {state})")
    else:
        try:
            url, cached = hub_weight_file(b.name, b.weights)
            state = "in the cache" if cached.is_file() else f"not cached: downloaded on first use from {url}"
            lines.append(f"pretrained weights: torchvision {b.name} {b.weights} -> {cached} ({state})")
        except ConfigError as exc:
            lines.append(f"pretrained weights: {exc}")
    norm = "FrozenBatchNorm2d (frozen BN)" if b.norm == "frozen_bn" else "BatchNorm2d (trainable)"
    if b.norm == "bn" and sc.sync_bn:
        norm += ", SyncBatchNorm under DDP on CUDA"
    lines.append(f"backbone norm: {norm}; frozen stages: {b.frozen_stages} ({_STAGES[b.frozen_stages]})")
    lines.append(
        f"visibility threshold: GT with visib_fract < {d.min_visib_fract:g} get no positives and are "
        "ignored by the classification loss"
    )
    held = set(held_out_sources(cfg))
    parts = []
    for i, s in enumerate(d.train):
        extra = f", without scenes {d.val.scenes}" if i in held else ""
        parts.append(f"{s.split} (ratio {s.ratio:g}{extra})")
    lines.append("training: " + ", ".join(parts))
    if d.val.split:
        where = f"{d.val.split}" + (f" scenes {d.val.scenes}" if d.val.scenes is not None else "")
        sel = (
            f"best.pt on {d.val.metric}"
            if selects_best(cfg)
            else "learning curve only, no best.pt (a test split never selects the model)"
        )
        kind = "held-out training scenes" if held else "not a training split"
        lines.append(f"validation: {where} ({kind}), up to {d.val.max_images} images; {sel}")
    else:
        lines.append("validation: none (no best.pt)")
    per_step = sc.batch_size * world
    if sc.iterations is not None:
        lines.append(
            f"total steps: {sc.iterations} (schedule.iterations), {sc.iterations * per_step:,} images"
        )
    else:
        counted: int | None = None
        count_error = ""
        try:
            counted = _count_training_images(cfg)
        except Exception as exc:  # no dataset here: say what is missing
            count_error = str(exc)
        epoch = d.epoch_size if d.epoch_size is not None else counted
        how = "data.epoch_size" if d.epoch_size is not None else "all training images"
        if epoch is None:
            lines.append(
                f"total steps: {sc.epochs} epochs x (all training images) / {per_step}; set "
                f"data.root (or data.epoch_size) to count them ({count_error})"
            )
        else:
            steps_per_epoch = -(-epoch // world) // sc.batch_size
            total = sc.epochs * steps_per_epoch
            lines.append(
                f"total steps: {total:,} = {sc.epochs} epochs x {steps_per_epoch:,} steps (epoch = {epoch:,} "
                f"images, {how}; batch {sc.batch_size} x {world} process(es)); {total * per_step:,} images"
            )
            if counted is not None:
                differs = "" if counted == epoch else " (data.epoch_size differs from that count)"
                lines.append(
                    f"passes: {total * per_step / counted:.1f} over the {counted:,} training images counted "
                    f"in the dataset{differs}"
                )
            else:
                lines.append(
                    f"passes: {total * per_step / epoch:.1f} over the training images if they number "
                    f"{epoch:,} (data.epoch_size; the dataset is not readable here to count them: "
                    f"{count_error})"
                )
    a = d.augment
    if a.enabled:
        bg = (
            f"background replacement p {a.background_prob:g} from "
            f"{a.background_dir or 'NOT SET (required: data.augment.background_dir)'}"
            if a.background_prob > 0
            else "no background replacement"
        )
        lines.append(
            f"augmentation: colour p {a.color_prob:g}, blur p {a.blur_prob:g}, noise p {a.noise_prob:g}, "
            f"cut-out p {a.dropout_prob:g}, {bg}"
        )
    else:
        lines.append("augmentation: off")
    lines.append(
        f"precision: amp {sc.amp}, channels_last {sc.channels_last} (CUDA), device {sc.device}; "
        "projected wall time: printed by `sempose train` after its first steps"
    )
    return lines


def _count_training_images(cfg: TrainConfig) -> int:
    from sempose.data.bop import BopDataset

    d = cfg.data
    if not d.root and any(s.root is None for s in d.train):
        raise ConfigError("data.root is not set")
    held = set(held_out_sources(cfg))
    n = 0
    for i, s in enumerate(d.train):
        split = BopDataset(s.root or d.root or "").split(s.split)
        n += len(SceneSubset(split, d.val.scenes or ()).image_ids) if i in held else len(split.image_ids)
    return n


class _NoValidation:
    """Placeholder on ranks > 0 (only rank 0 validates)."""

    def __call__(self, model: nn.Module, step: int) -> dict[str, Any]:
        return {}


__all__ = [
    "SceneSubset",
    "Validator",
    "build_trainer",
    "checkpoint_model_config",
    "describe",
    "load_model_config",
]
