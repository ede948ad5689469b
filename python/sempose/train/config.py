"""Training configuration: nested dataclasses loaded from YAML, with ``--set key=value`` overrides.

A config file mirrors :class:`TrainConfig`::

    model: sempose-r18-cpu          # a model config name (sempose/configs/model) or a YAML path
    model_overrides: {}             # deep-merged into the model config (objects, input_size, ...)
    data:
      root: /data/ycbv              # BOP dataset root (usually given with --set data.root=...)
      train: [{split: train_real, ratio: 0.5}, {split: train_pbr, ratio: 0.5}]
      val: {split: test, max_images: 100}
      ...
    optim: {lr: 4.0e-4, ...}
    schedule: {epochs: 150, batch_size: 16, ...}

The network input size, the class list (``objects``) and the positive-sample strategy
(``assigner``) belong to the model config (:mod:`sempose.model.config`), so they are set once,
e.g. ``--set model_overrides.objects=[1,5,6]``.

Every key is checked by the package's one loader (:mod:`sempose.config_loader`, the same rules as
the model config): an unknown key raises :class:`sempose.errors.ConfigError` naming its dotted
path (``data.augment.colr``), a badly typed value names the key and the expected type.
:func:`config_to_dict` gives the JSON-serialisable dict stored in checkpoints, and
:func:`config_from_dict` reads it back (with the same checks).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sempose.config_loader import apply_overrides, build, read_config_file
from sempose.errors import ConfigError


@dataclass
class SplitSpec:
    """One training source: a split of a BOP dataset and its sampling ratio in the mix.

    ``root`` defaults to ``data.root``; ``ratio`` is the fraction of each epoch's samples drawn from
    this source (ratios are normalised over the sources)."""

    split: str = "train_pbr"
    ratio: float = 1.0
    root: str | None = None


@dataclass
class ValSpec:
    """Validation set for model selection (``best.pt``) and the learning curve.

    ``split`` (+ ``root``, default ``data.root``): the BOP split; ``scenes``: its scene ids used
    (null: all). When ``split`` is also a training split, ``scenes`` is required and those scenes
    are **held out**: removed from training, so validation never sees a training image. A split
    whose name starts with ``test`` is never used for model selection: ``select_best`` (null =
    auto) is then false, the validations only draw the learning curve and no ``best.pt`` is
    written (``select_best: true`` there is an error); report the paper's numbers from
    ``latest.pt`` (or from ``best.pt`` selected on held-out training scenes).
    Of the chosen images ``max_images`` are used, evenly spaced (a fixed choice)."""

    split: str | None = None
    root: str | None = None
    scenes: list[int] | None = None
    select_best: bool | None = None
    max_images: int = 50
    batch_size: int = 4
    score_threshold: float = 0.05
    metric: str = "add_or_adds_recall_0.1d"  # evaluator "overall" key that picks best.pt (higher = better)


@dataclass
class AugmentConfig:
    """Augmentations (see :mod:`sempose.data.augment`). Probabilities are per image."""

    enabled: bool = True
    color_prob: float = 0.8  # apply the colour chain at all
    brightness: float = 0.3  # multiply by U(1-b, 1+b)
    contrast: float = 0.3  # linear contrast around the mean, factor U(1-c, 1+c)
    saturation: float = 0.3  # HSV saturation factor U(1-s, 1+s)
    hue: float = 0.03  # HSV hue shift, fraction of the full circle
    add: float = 20.0  # add U(-a, a) per channel (8-bit levels)
    blur_prob: float = 0.2  # Gaussian blur, sigma U(0.3, blur_sigma)
    blur_sigma: float = 1.5
    noise_prob: float = 0.2  # Gaussian noise, std U(0, noise_std) levels
    noise_std: float = 8.0
    dropout_prob: float = 0.2  # coarse dropout: up to dropout_holes rectangles
    dropout_holes: int = 4
    dropout_size: float = 0.1  # rectangle side, fraction of the image short edge
    invert_prob: float = 0.0  # GDR-Net's "invert" (off by default: it destroys colour cues)
    background_dir: str | None = None  # folder of images for background replacement
    background_prob: float = 0.0
    scale: float = 0.0  # geometric: zoom U(1-scale, 1+scale) (updates K, boxes, masks)
    shift: float = 0.0  # geometric: shift U(-shift, shift) · image size
    # [width, height]: train on a random window of this size of the image at the network input
    # size (after scale/shift): the network sees objects at the input's resolution for the cost
    # of a crop-sized step; inference and validation run on whole images. null: off
    crop: list[int] | None = None


@dataclass
class DataConfig:
    root: str | None = None  # BOP dataset root (required for training)
    train: list[SplitSpec] = field(default_factory=lambda: [SplitSpec()])
    val: ValSpec = field(default_factory=ValSpec)
    # GT below this visible fraction (BOP visib_fract) get no positives and are ignored by the
    # classification loss near them (neither positive nor negative for their class; 0.1 as RADet
    # and as the BOP targets): see sempose.labels.assign.ignore_points. 0: train on every GT
    min_visib_fract: float = 0.1
    # visible_mbd maps: null = on the fly in the workers; "default" = <root>/cache/visibility/<split>/
    # visible_mbd as written by `sempose preprocess`; or that cache folder's path
    visibility_cache: str | None = None
    num_workers: int = 2
    # seconds a loader worker may take for one batch before the run stops with an error (a hung
    # or dead worker); generous, as the first batch includes the workers' start. 0: no limit
    loader_timeout_s: float = 300.0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    epoch_size: int | None = None  # samples per epoch when mixing sources (default: total size)


@dataclass
class OptimConfig:
    """AdamW + OneCycle (see :mod:`sempose.train.trainer` for the schedule)."""

    lr: float = 4.0e-4  # OneCycle peak
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    weight_decay: float = 5.0e-4
    eps: float = 1.0e-8
    warmup_frac: float = 0.005  # linear warm-up over this fraction of all steps
    div_factor: float = 25.0  # initial lr = lr / div_factor
    final_div_factor: float = 1.0e4  # final lr = initial lr / final_div_factor
    clip_grad_norm: float = 35.0  # L2 norm; <= 0 disables


@dataclass
class ScheduleConfig:
    epochs: int = 150
    iterations: int | None = None  # if set, overrides epochs (total optimizer steps)
    batch_size: int = 16  # per process
    seed: int = 0
    # auto (CUDA: bf16 when supported, else fp16; CPU: none) | bf16 (CPU too, if native) | fp16 | none
    amp: str = "auto"
    channels_last: bool = True  # on CUDA only
    device: str = "auto"  # auto | cpu | cuda
    log_every: int = 10  # steps between metrics.jsonl lines
    val_every: int = 1000  # steps between validations (and at the end); <= 0: only at the end
    ckpt_every: int = 500  # steps between latest.pt writes (and at the end)
    time_limit_min: float | None = None  # stop cleanly (checkpoint) after this wall time
    threads: int | None = None  # torch.set_num_threads on CPU
    ddp_find_unused: bool = False  # DistributedDataParallel(find_unused_parameters=...)
    sync_bn: bool = True  # under DDP on CUDA: trainable BatchNorm -> SyncBatchNorm (frozen BN stays)
    # torch.compile of the training forward (inductor): true | false | auto (= off; see
    # sempose.train.trainer.resolve_compile); validation, export and checkpoints use the eager module
    compile: bool | str = "auto"


@dataclass
class TrainConfig:
    model: str = "sempose-r18-cpu"
    model_overrides: dict[str, Any] = field(default_factory=dict)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)


# --------------------------------------------------------------------------------------------
# dict <-> dataclass: the package's one loader (sempose.config_loader)


def config_from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """Builds a :class:`TrainConfig` from a (YAML/JSON) mapping; unknown keys raise ConfigError."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"a training config must be a mapping, got {type(data).__name__}")
    cfg = build(TrainConfig, data)
    validate(cfg)
    return cfg


def config_to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """JSON-serialisable dict of ``cfg`` (what checkpoints store)."""
    d = dataclasses.asdict(cfg)
    json.dumps(d)  # raises TypeError early if something is not serialisable
    return d


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> TrainConfig:
    """Reads a YAML training config (or the defaults when ``path`` is None) and applies overrides.

    Raises ConfigError for a missing file, invalid YAML (with the line), an unknown key or a
    badly typed value."""
    data: dict[str, Any] = {}
    if path is not None:
        data = read_config_file(path, "a training config")
    else:
        data = config_to_dict(TrainConfig())
    apply_overrides(data, overrides)
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        if path is not None:
            raise ConfigError(f"{path}: {exc}") from exc
        raise


def validate(cfg: TrainConfig) -> None:
    """Value checks that types alone do not catch."""
    if cfg.schedule.amp not in ("auto", "bf16", "fp16", "none"):
        raise ConfigError(
            f"config key 'schedule.amp' must be auto, bf16, fp16 or none, got '{cfg.schedule.amp}'"
        )
    if cfg.schedule.device not in ("auto", "cpu", "cuda"):
        raise ConfigError(
            f"config key 'schedule.device' must be auto, cpu or cuda, got '{cfg.schedule.device}'"
        )
    if isinstance(cfg.schedule.compile, str) and cfg.schedule.compile != "auto":
        raise ConfigError(
            f"config key 'schedule.compile' must be true, false or auto, got '{cfg.schedule.compile}'"
        )
    if cfg.schedule.batch_size <= 0:
        raise ConfigError("config key 'schedule.batch_size' must be positive")
    if cfg.schedule.iterations is None and cfg.schedule.epochs <= 0:
        raise ConfigError("config key 'schedule.epochs' must be positive (or set schedule.iterations)")
    if cfg.schedule.iterations is not None and cfg.schedule.iterations <= 0:
        raise ConfigError("config key 'schedule.iterations' must be positive")
    if len(cfg.optim.betas) != 2:
        raise ConfigError(f"config key 'optim.betas' must have two values, got {cfg.optim.betas}")
    if not 0.0 <= cfg.optim.warmup_frac < 1.0:
        raise ConfigError("config key 'optim.warmup_frac' must be in [0, 1)")
    if not cfg.data.train:
        raise ConfigError("config key 'data.train' must list at least one split")
    if not cfg.data.loader_timeout_s >= 0:  # also NaN
        raise ConfigError(
            f"config key 'data.loader_timeout_s' must be >= 0 (0: no limit), got {cfg.data.loader_timeout_s}"
        )
    for i, s in enumerate(cfg.data.train):
        if s.ratio <= 0:
            raise ConfigError(f"config key 'data.train[{i}].ratio' must be positive")
    for key in ("lr", "eps", "div_factor", "final_div_factor"):
        value = getattr(cfg.optim, key)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"config key 'optim.{key}' must be a finite number > 0, got {value}")
    if not (math.isfinite(cfg.optim.weight_decay) and cfg.optim.weight_decay >= 0):
        raise ConfigError(
            f"config key 'optim.weight_decay' must be a finite number >= 0, got {cfg.optim.weight_decay}"
        )
    if not all(0.0 <= b < 1.0 for b in cfg.optim.betas):
        raise ConfigError(f"config key 'optim.betas' must be in [0, 1), got {cfg.optim.betas}")
    if math.isnan(cfg.optim.clip_grad_norm):
        raise ConfigError("config key 'optim.clip_grad_norm' must be a number, got nan")
    if cfg.data.val.metric not in val_metric_names():
        raise ConfigError(
            f"config key 'data.val.metric': unknown metric '{cfg.data.val.metric}' (best.pt would never "
            f"be written); one of {', '.join(val_metric_names())}"
        )

    v = cfg.data.val
    if v.split:
        if v.scenes is not None and not v.scenes:
            raise ConfigError("config key 'data.val.scenes' must list scene ids (or be null)")
        if is_test_split(v.split) and v.select_best:
            raise ConfigError(
                f"config key 'data.val.select_best' is true with the test split '{v.split}': selecting "
                "best.pt on the test split inflates the reported numbers; validate on held-out "
                "training scenes (data.val.split + data.val.scenes) or set select_best: false"
            )
        if held_out_sources(cfg) and v.scenes is None:
            raise ConfigError(
                f"config key 'data.val.scenes' is required: the validation split '{v.split}' is also a "
                "training split, so name the scenes to hold out from training (e.g. [49])"
            )
    validate_ranges(cfg)


#: Most loader worker processes (``data.num_workers``) and CPU threads (``schedule.threads``) a
#: config may ask for: beyond them a machine hangs or runs out of memory starting them.
MAX_WORKERS = 256
MAX_THREADS = 1024
#: Seeds are what numpy's global RNG takes: integers in [0, 2**32 - 1].
MAX_SEED = 2**32 - 1


def _check(ok: bool, key: str, rule: str, value: Any) -> None:
    if not ok:
        raise ConfigError(f"config key '{key}' must be {rule}, got {value!r}")


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def validate_ranges(cfg: TrainConfig) -> None:
    """Range checks of values whose type is right but whose value makes no sense (a fraction of 2,
    a negative count, a probability above 1): each raises ConfigError naming the key."""
    d, sc, a = cfg.data, cfg.schedule, cfg.data.augment
    _check(_finite(d.min_visib_fract) and 0.0 <= d.min_visib_fract <= 1.0,
           "data.min_visib_fract", "in [0, 1]", d.min_visib_fract)  # fmt: skip
    _check(0 <= d.num_workers <= MAX_WORKERS, "data.num_workers", f"in 0..{MAX_WORKERS}", d.num_workers)
    if sc.threads is not None:
        _check(
            1 <= sc.threads <= MAX_THREADS, "schedule.threads", f"in 1..{MAX_THREADS} (or null)", sc.threads
        )
    _check(0 <= sc.seed <= MAX_SEED, "schedule.seed", f"an integer in 0..{MAX_SEED}", sc.seed)
    _check(_finite(cfg.optim.clip_grad_norm) and cfg.optim.clip_grad_norm >= 0,
           "optim.clip_grad_norm", "a number >= 0 (0: no clipping)", cfg.optim.clip_grad_norm)  # fmt: skip
    if sc.time_limit_min is not None:
        _check(_finite(sc.time_limit_min) and sc.time_limit_min >= 0,
               "schedule.time_limit_min", "a number >= 0 (or null)", sc.time_limit_min)  # fmt: skip
    for name in ("color_prob", "blur_prob", "noise_prob", "dropout_prob", "invert_prob", "background_prob"):
        value = getattr(a, name)
        _check(
            _finite(value) and 0.0 <= value <= 1.0, f"data.augment.{name}", "a probability in [0, 1]", value
        )
    for name in ("brightness", "contrast", "saturation", "hue", "add", "blur_sigma", "noise_std",
                 "dropout_size", "scale", "shift"):  # fmt: skip
        value = getattr(a, name)
        _check(_finite(value) and value >= 0, f"data.augment.{name}", "a number >= 0", value)
    _check(a.dropout_holes >= 0, "data.augment.dropout_holes", "an integer >= 0", a.dropout_holes)
    _check(a.scale < 1, "data.augment.scale", "below 1 (a zoom factor U(1-scale, 1+scale))", a.scale)
    v = d.val
    _check(v.max_images >= 1, "data.val.max_images", "an integer >= 1", v.max_images)
    _check(v.batch_size >= 1, "data.val.batch_size", "an integer >= 1", v.batch_size)
    _check(_finite(v.score_threshold) and 0.0 <= v.score_threshold <= 1.0,
           "data.val.score_threshold", "in [0, 1]", v.score_threshold)  # fmt: skip
    if d.epoch_size is not None:
        _check(d.epoch_size >= sc.batch_size, "data.epoch_size",
               f"at least schedule.batch_size ({sc.batch_size}) samples (or null)", d.epoch_size)  # fmt: skip
    cache = d.visibility_cache
    if cache is not None and cache != "default" and not Path(cache).is_dir():
        raise ConfigError(
            f"config key 'data.visibility_cache': folder {cache} not found (run sempose preprocess, "
            "or use null to compute the maps on the fly)"
        )


def val_metric_names() -> tuple[str, ...]:
    """The metrics ``data.val.metric`` may name (higher = better): the validation's recalls (%),
    AUCs and BOP average recalls, as the evaluator's ``overall`` block names them."""
    from sempose.evaluation.evaluator import EvalConfig

    ths = EvalConfig().add_thresholds
    names = [f"{k}_recall_{th:g}d" for k in ("add_or_adds", "adds") for th in ths]
    names += [f"auc_{k}_{a}" for k in ("add_or_adds", "adds") for a in ("vocap", "mean_recall")]
    return (*names, "ar_mssd", "ar_mspd", "mean_add_or_adds_recall_0.1d")


def is_test_split(name: str) -> bool:
    """BOP test splits (``test``, ``test_primesense``, ...): never used for model selection."""
    return name.startswith("test")


def held_out_sources(cfg: TrainConfig) -> list[int]:
    """Indices of ``data.train`` sources that are the validation split (same split name and
    root): ``data.val.scenes`` is removed from them."""
    v = cfg.data
    if not v.val.split:
        return []
    vroot = v.val.root or v.root
    return [i for i, s in enumerate(v.train) if s.split == v.val.split and (s.root or v.root) == vroot]


def selects_best(cfg: TrainConfig) -> bool:
    """Whether validation picks ``best.pt`` (``data.val.select_best``, auto: not on a test split)."""
    v = cfg.data.val
    if not v.split:
        return False
    return bool(v.select_best) if v.select_best is not None else not is_test_split(v.split)


__all__ = [
    "AugmentConfig",
    "DataConfig",
    "OptimConfig",
    "ScheduleConfig",
    "SplitSpec",
    "TrainConfig",
    "ValSpec",
    "config_from_dict",
    "config_to_dict",
    "held_out_sources",
    "is_test_split",
    "load_config",
    "selects_best",
    "val_metric_names",
    "validate",
    "validate_ranges",
]
