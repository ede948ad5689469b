"""Model configuration: nested dataclasses loaded from YAML (``sempose/configs/model/*.yaml``).

Every ablation row of the paper's table is a field (and :data:`ABLATIONS` maps the row names to
the fields they change):

======  =====================================================  ================================
row     meaning                                                field(s)
======  =====================================================  ================================
B0      plain FPN (upsample + add) instead of TS-FPN           ``neck.type: fpn``
C0      quaternion rotation + ``2·acos(|<q_gt,q>|)`` loss      ``coder.rotation: quat``
C1      regress t directly (metres) instead of (Δx, Δy, t_z)   ``coder.translation: direct``
C2      one L2 on the full t instead of L2(xy) + L1(z)         ``loss.translation: joint``
D0      rotation/translation heads with the class-head shape   ``head.pose_head: simple``
E0      FCOS centre sampling instead of visible parts          ``assigner: center``
======  =====================================================  ================================

E0 is handled by the label assigner (:mod:`sempose.labels`); the model only carries the switch.
Configs are read by the package's one loader (:mod:`sempose.config_loader`, the same rules as the
training config): unknown keys and badly typed values raise :class:`sempose.errors.ConfigError`
naming the dotted key.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sempose.config_loader import build, deep_update, read_config_file, read_yaml
from sempose.errors import ConfigError

STRIDES: tuple[int, ...] = (8, 16, 32, 64, 128)
#: FCOS regress ranges of ``max(l, t, r, b)`` (px) of P3..P7: FCOS's own (docs/design.md, Network).
REGRESS_RANGES: tuple[tuple[float, float], ...] = (
    (-1.0, 64.0),
    (64.0, 128.0),
    (128.0, 256.0),
    (256.0, 512.0),
    (512.0, float("inf")),
)


@dataclass
class BackboneConfig:
    """torchvision ResNet; features C3, C4, C5.

    ``weights``: ``null`` (from scratch), a torchvision weight-enum name of the model
    (e.g. ``IMAGENET1K_V1``; used from the torch hub cache, downloaded only when online), or a
    path to a local ``.pth``/``.pt`` (loaded with ``weights_only=True``) or ``.safetensors``
    state dict. ``norm``: ``bn`` (trainable BatchNorm; use it from scratch), ``frozen_bn``
    (torchvision ``FrozenBatchNorm2d``; use it with pretrained weights) or ``auto`` (the
    default: ``frozen_bn`` when ``weights`` is set, else ``bn``). ``frozen_stages``:
    number of leading stages whose parameters are frozen: 0 none, 1 stem, 2 stem + layer1,
    3 + layer2, 4 + layer3, 5 everything; ``null`` (the default): 2 with weights, else 0.
    :meth:`ModelConfig.from_dict` resolves ``auto``/``null``, so a stored config names the
    network exactly. ``width``: multiplier of every stage's channels
    (1.0 = torchvision's network; e.g. 0.5 = ResNet-18 with 32…256 channels, a quarter of the
    convolution work, for training from scratch on a CPU; pretrained weights need 1.0)."""

    name: str = "resnet50"
    weights: str | None = None
    norm: str = "auto"
    frozen_stages: int | None = None
    width: float = 1.0


def resolved_norm(cfg: BackboneConfig) -> str:
    """``norm: auto`` → ``frozen_bn`` with pretrained weights (as every peer: ImageNet statistics
    are kept, batch-16 statistics of 640×480 pose images would replace them), ``bn`` from scratch."""
    if cfg.norm == "auto":
        return "frozen_bn" if cfg.weights else "bn"
    return cfg.norm


def resolved_frozen_stages(cfg: BackboneConfig) -> int:
    """``frozen_stages: null`` → 2 (stem + layer1, torchvision's and mmdetection's default) with
    pretrained weights, 0 from scratch."""
    if cfg.frozen_stages is None:
        return 2 if cfg.weights else 0
    return int(cfg.frozen_stages)


@dataclass
class NeckConfig:
    """``tsfpn`` (paper) or ``fpn`` (ablation B0); ``channels`` of every level P3..P7;
    ``attention_kernel``: kernel of the TSFM attention convs (7 in the paper). ``levels``: output
    levels, 5 = P3–P7 (the paper), 4 = P3–P6, 3 = P3–P5: at small inputs the upper levels are
    1–3 cells wide and receive no positive samples, while the heads' per-level work is the same;
    the top level keeps every object larger than the lower levels' regress ranges."""

    type: str = "tsfpn"
    channels: int = 256
    attention_kernel: int = 7
    levels: int = 5


@dataclass
class HeadConfig:
    """The four heads shared across levels.

    ``channels``: tower width (``null`` = neck channels). Class/box towers: ``num_convs`` ×
    (3×3 conv, GroupNorm(``gn_groups``), ReLU). ``pose_head``: ``iterative`` (paper: PInM/PItM
    with CoordConv, depthwise-separable convs, GroupNorm, Swish) or ``simple`` (ablation D0:
    the class-head structure). Iterative heads: ``pose_convs`` DS-convs after the first
    conv (3 in the paper), ``iter_convs`` DS-convs in PItM (2), ``iterations`` refinement
    steps (1 in the paper; weights shared across steps), ``first_kernel``: kernel of PInM's standard
    conv after the CoordConv concatenation (the paper does not give it; 1 by default, which keeps
    sempose-r50 within 1.3x FCOS's CPU latency, see benchmarks/bench_model.py; 3 also works)."""

    channels: int | None = None
    num_convs: int = 4
    gn_groups: int = 32
    prior_prob: float = 0.01
    pose_head: str = "iterative"
    pose_convs: int = 3
    iter_convs: int = 2
    iterations: int = 1
    first_kernel: int = 1


@dataclass
class CoderConfig:
    """``rotation``: ``6d`` (paper) or ``quat`` (C0). ``translation``: ``offset_depth``
    (paper: ``(Δx/s, Δy/s, ln(t_z/1000·f_ref/f))``, :mod:`sempose.geometry`) or ``direct``
    (C1: t in metres). ``focal_ref``: reference focal length (px) of the depth code.
    ``rotation_frame``: ``egocentric`` (paper: the code is the camera-frame R) or
    ``allocentric`` (the code is R relative to the object's viewing ray, decoded with the
    predicted t; :mod:`sempose.model.coder`)."""

    rotation: str = "6d"
    translation: str = "offset_depth"
    focal_ref: float = 1000.0
    rotation_frame: str = "egocentric"


@dataclass
class LossConfig:
    """Loss weights and options (see :mod:`sempose.model.losses` for the units).

    Classification: sigmoid focal (``focal_alpha``, ``focal_gamma``), summed and divided by the
    number of positives. Box: GIoU. Rotation: geodesic angle in radians (quaternion angle for
    C0). Translation in **metres**: ``translation: split`` = ‖(t_x,t_y)−gt‖₂ (weight
    ``trans_xy``) + |t_z−gt| (weight ``trans_z``); ``joint`` (C2) = ‖t−gt‖₂ (weight
    ``trans_xy``). The default weight 10 makes 1 cm of translation error cost as much as 0.1 rad
    (5.7°) of rotation error. ``symmetric_rotation``: take the minimum geodesic loss over the
    GT's symmetry rotations (needs ``sym_R`` in the targets); off by default as in the paper.
    ``rotation_loss`` (6D only): ``geodesic`` (the paper) or ``chordal`` = ‖R̂ − R‖_F / √2, which
    equals the angle to first order but has a well-defined, non-vanishing gradient for every
    error up to 180°, where the geodesic angle's gradient direction degenerates; from-scratch
    training from a random start learns rotation much faster with it (see :mod:`sempose.model.losses`)."""

    cls: float = 1.0
    box: float = 1.0
    rot: float = 1.0
    trans_xy: float = 10.0
    trans_z: float = 10.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    translation: str = "split"
    symmetric_rotation: bool = False
    rotation_loss: str = "geodesic"


@dataclass
class PostprocessConfig:
    """Inference: per level the ``topk_candidates`` best (point, class) scores, then the
    ``pre_nms_topk`` best over all levels, class-wise NMS at IoU ``nms_thresh``, scores above
    ``score_thresh``, at most ``max_detections``. The candidate count is fixed, so run time does
    not depend on the number of objects."""

    score_thresh: float = 0.05
    topk_candidates: int = 1000
    pre_nms_topk: int = 1000
    nms_thresh: float = 0.6
    max_detections: int = 100


@dataclass
class ModelConfig:
    """Whole model. ``objects``: BOP obj_ids in class-index order (class i ↔ ``objects[i]``).
    ``input_size``: ``[width, height]`` px the data pipeline resizes to. ``assigner``:
    positive-sample strategy of the label assigner (``visible_mbd`` | ``visible_mask`` |
    ``center``; E0 = ``center``). ``ablations``: row names applied on load (see
    :data:`ABLATIONS`)."""

    name: str = "sempose"
    objects: list[int] = field(default_factory=lambda: list(range(1, 22)))
    input_size: list[int] = field(default_factory=lambda: [640, 480])
    assigner: str = "visible_mbd"
    ablations: list[str] = field(default_factory=list)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    neck: NeckConfig = field(default_factory=NeckConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    coder: CoderConfig = field(default_factory=CoderConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)

    @property
    def num_classes(self) -> int:
        return len(self.objects)

    @property
    def strides(self) -> tuple[int, ...]:
        """Strides of the output levels (``neck.levels`` of P3..P7)."""
        return STRIDES[: self.neck.levels]

    @property
    def regress_ranges(self) -> tuple[tuple[float, float], ...]:
        """Regress ranges of the output levels; the top one is open-ended."""
        ranges = list(REGRESS_RANGES[: self.neck.levels])
        ranges[-1] = (ranges[-1][0], float("inf"))
        return tuple(ranges)

    def assign_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`sempose.labels.assign_targets` that depend on the model:
        its levels and the translation code's reference focal length."""
        return {
            "strides": list(self.strides),
            "regress_ranges": [list(r) for r in self.regress_ranges],
            "focal_ref": float(self.coder.focal_ref),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Builds and validates a config (:func:`sempose.config_loader.build`: unknown keys and
        badly typed values raise :class:`ConfigError` naming the dotted key)."""
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"a model config must be a mapping, got {type(data).__name__}")
        cfg = build(cls, data)
        for row in list(cfg.ablations):
            apply_ablation(cfg, row, record=False)
        validate(cfg)
        cfg.backbone.norm = resolved_norm(cfg.backbone)
        cfg.backbone.frozen_stages = resolved_frozen_stages(cfg.backbone)
        return cfg

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: Ablation row → {dotted field: value}.
ABLATIONS: dict[str, dict[str, Any]] = {
    "B0": {"neck.type": "fpn"},
    "C0": {"coder.rotation": "quat"},
    "C1": {"coder.translation": "direct"},
    "C2": {"loss.translation": "joint"},
    "D0": {"head.pose_head": "simple"},
    "E0": {"assigner": "center"},
}

_CHOICES: dict[str, tuple[str, ...]] = {
    "backbone.name": ("resnet18", "resnet34", "resnet50"),
    "backbone.norm": ("bn", "frozen_bn", "auto"),
    "neck.type": ("tsfpn", "fpn"),
    "head.pose_head": ("iterative", "simple"),
    "coder.rotation": ("6d", "quat"),
    "coder.translation": ("offset_depth", "direct"),
    "coder.rotation_frame": ("egocentric", "allocentric"),
    "loss.translation": ("split", "joint"),
    "loss.rotation_loss": ("geodesic", "chordal"),
    "assigner": ("visible_mbd", "visible_mask", "center"),
}


def _get(cfg: ModelConfig, dotted: str) -> Any:
    obj: Any = cfg
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _set(cfg: ModelConfig, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    obj: Any = cfg
    for part in parts[:-1]:
        obj = getattr(obj, part)
    setattr(obj, parts[-1], value)


def apply_ablation(cfg: ModelConfig, row: str, record: bool = True) -> ModelConfig:
    """Applies ablation ``row`` (``B0``, ``C0``, ``C1``, ``C2``, ``D0``, ``E0``) in place."""
    if row not in ABLATIONS:
        raise ConfigError(
            f"config key 'ablations': unknown ablation {row!r}; expected one of {sorted(ABLATIONS)}"
        )
    for key, value in ABLATIONS[row].items():
        _set(cfg, key, value)
    if record and row not in cfg.ablations:
        cfg.ablations.append(row)
    return cfg


#: Range of each side of ``input_size`` (px): below the smallest the P3 level has one or two cells,
#: above the largest one image's feature maps exceed any accelerator's memory.
MIN_INPUT_SIDE = 16
MAX_INPUT_SIDE = 8192


def validate(cfg: ModelConfig) -> None:
    """Checks choices and ranges; raises :class:`ConfigError` naming the key."""
    for key, choices in _CHOICES.items():
        if _get(cfg, key) not in choices:
            raise ConfigError(f"config key '{key}' must be one of {list(choices)}, got {_get(cfg, key)!r}")
    if not cfg.objects:
        raise ConfigError("config key 'objects' must list at least one object id")
    if len(set(cfg.objects)) != len(cfg.objects):
        raise ConfigError(f"config key 'objects' has duplicate ids: {cfg.objects}")
    if len(cfg.input_size) != 2 or min(cfg.input_size) < 1:
        raise ConfigError(f"config key 'input_size' must be [width, height] > 0, got {cfg.input_size}")
    w, h = cfg.input_size
    sides_ok = all(MIN_INPUT_SIDE <= x <= MAX_INPUT_SIDE and x % 2 == 0 for x in (w, h))
    if not sides_ok:
        raise ConfigError(
            f"config key 'input_size' must be even sides of {MIN_INPUT_SIDE}..{MAX_INPUT_SIDE} px (the first "
            f"stride-2 layers halve them), got {cfg.input_size}"
        )
    positive = {
        "neck.channels": cfg.neck.channels,
        "head.gn_groups": cfg.head.gn_groups,
        "head.iterations": cfg.head.iterations,
        "postprocess.max_detections": cfg.postprocess.max_detections,
        "postprocess.topk_candidates": cfg.postprocess.topk_candidates,
        "postprocess.pre_nms_topk": cfg.postprocess.pre_nms_topk,
    }
    for key, value in positive.items():
        if value < 1:
            raise ConfigError(f"config key '{key}' must be >= 1, got {value}")
    for key in ("head.num_convs", "head.pose_convs", "head.iter_convs"):
        if _get(cfg, key) < 0:
            raise ConfigError(f"config key '{key}' must be >= 0, got {_get(cfg, key)}")
    if not 0.0 < cfg.backbone.width <= 4.0 or int(64 * cfg.backbone.width) < 8:
        raise ConfigError(
            f"config key 'backbone.width' must be in (0, 4] with at least 8 stem channels, "
            f"got {cfg.backbone.width}"
        )
    if cfg.backbone.width != 1.0 and cfg.backbone.weights:
        raise ConfigError(
            f"config key 'backbone.width' must be 1.0 with pretrained weights ({cfg.backbone.weights}), "
            f"got {cfg.backbone.width}"
        )
    if not 3 <= cfg.neck.levels <= 5:
        raise ConfigError(
            f"config key 'neck.levels' must be 3, 4 or 5 (P3..P5, P6, P7), got {cfg.neck.levels}"
        )
    if cfg.backbone.frozen_stages is not None and not 0 <= cfg.backbone.frozen_stages <= 5:
        raise ConfigError(
            f"config key 'backbone.frozen_stages' must be in 0..5, got {cfg.backbone.frozen_stages}"
        )
    if cfg.head.first_kernel % 2 != 1 or cfg.neck.attention_kernel % 2 != 1:
        raise ConfigError("config keys 'head.first_kernel' and 'neck.attention_kernel' must be odd")
    width = cfg.head.channels or cfg.neck.channels
    if width % min(cfg.head.gn_groups, width) != 0:
        raise ConfigError(
            f"config key 'head.gn_groups' ({cfg.head.gn_groups}) must divide the head width {width}"
        )
    for key in ("postprocess.score_thresh", "postprocess.nms_thresh"):
        if not 0.0 <= _get(cfg, key) <= 1.0:
            raise ConfigError(f"config key '{key}' must be in [0, 1], got {_get(cfg, key)}")
    if not 0.0 < cfg.head.prior_prob < 1.0:
        raise ConfigError(f"config key 'head.prior_prob' must be in (0, 1), got {cfg.head.prior_prob}")


def available_configs() -> list[str]:
    """Names of the model configs shipped in ``sempose/configs/model``."""
    root = importlib.resources.files("sempose") / "configs" / "model"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def read_config_dict(name_or_path: str | Path) -> dict[str, Any]:
    """Raw mapping of a shipped config (by name) or a YAML file (by path)."""
    text: str
    where: str
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(f"config: file not found: {path}")
        return read_config_file(path, "a model config")
    else:
        res = importlib.resources.files("sempose") / "configs" / "model" / f"{name_or_path}.yaml"
        if not res.is_file():
            raise ConfigError(
                f"config: no shipped model config {str(name_or_path)!r}; available: {available_configs()}"
            )
        text, where = res.read_text(encoding="utf-8"), str(res)
    return read_yaml(text, where, "a model config")


def load_config(
    name_or_path: str | Path | Mapping[str, Any],
    overrides: Mapping[str, Any] | None = None,
    ablations: list[str] | tuple[str, ...] = (),
) -> ModelConfig:
    """Loads a model config by shipped name (``sempose-r50``, ``sempose-r18-cpu``), YAML path or
    mapping, deep-merges ``overrides`` and applies ``ablations`` (row names)."""
    data = dict(name_or_path) if isinstance(name_or_path, Mapping) else read_config_dict(name_or_path)
    if overrides:
        data = deep_update(data, overrides)
    if ablations:
        data["ablations"] = list(data.get("ablations", [])) + [a for a in ablations]
    return ModelConfig.from_dict(data)


__all__ = [
    "ABLATIONS",
    "REGRESS_RANGES",
    "STRIDES",
    "BackboneConfig",
    "CoderConfig",
    "HeadConfig",
    "LossConfig",
    "ModelConfig",
    "NeckConfig",
    "PostprocessConfig",
    "apply_ablation",
    "available_configs",
    "load_config",
    "read_config_dict",
    "resolved_frozen_stages",
    "resolved_norm",
    "validate",
]
