"""What the project knows per BOP dataset (:data:`DATASETS`) and per evaluation protocol
(:data:`PROTOCOLS`), one row each, and :class:`EvalConfig`, the settings a protocol presets.

Everything else reads these tables: the evaluator (symmetric sets, presets, headline numbers),
``sempose eval --help`` (:func:`help_text`) and the tests that check ``configs/*.yaml`` against
:data:`DATASETS`. A new dataset is a row of :data:`DATASETS`; a new published protocol a row of
:data:`PROTOCOLS` with its headline function (docs/design.md, "Metrics and protocols").
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from sempose.data.results import check_rot_tol
from sempose.errors import InvalidInputError
from sempose.metrics import EVAL_ROTATION_TOL

__all__ = [
    "BOP19_FRACTIONS",
    "DATASETS",
    "DEFAULT_PROTOCOL",
    "MSPD_REFERENCE_WIDTH",
    "TOP_INST_COUNT",
    "POSECNN_YCBV_SYMMETRIC",
    "PROTOCOLS",
    "PROTOCOL_ALIASES",
    "BopDatasetInfo",
    "EvalConfig",
    "Protocol",
    "help_text",
    "visib_gt_min_help",
    "check_visib_gt_min",
    "VALID_GT_RULE",
    "protocol_summary",
    "resolve_protocol",
]

MSPD_REFERENCE_WIDTH = 640
TOP_INST_COUNT = -1.0
"""``visib_gt_min`` value of bop_toolkit's BOP19 rule: no visibility threshold, the targets file
decides (per target, the ``inst_count`` GT instances of highest ``visib_fract`` are valid)."""
"""Image width (px) at which BOP states the MSPD thresholds; other widths scale them."""
BOP19_FRACTIONS: tuple[float, ...] = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
"""0.05, 0.10, ..., 0.50 exactly as bop_toolkit builds them (``np.arange(0.05, 0.51, 0.05)``):
MSSD thresholds (× diameter), VSD τ (× diameter) and VSD correctness thresholds."""


# ---- datasets ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BopDatasetInfo:
    """What the project knows about one BOP dataset.

    ``obj_ids``: its objects; ``image_size``: ``(width, height)`` px of its test images;
    ``symmetric_ids``: the objects with symmetries in its ``models_info.json`` (bop_toolkit's
    ``dataset_params``; the evaluator reads them from the file itself, this row is for help
    texts and checks); ``targets_file``: the BOP test targets in the dataset root;
    ``posecnn_symmetric_ids`` / ``posecnn_keyframes`` / ``keyframe_targets_file``: the PoseCNN
    protocol's symmetric set, its number of test keyframes and the targets file ``sempose
    targets`` makes from its ``keyframe.txt`` (YCB-V only)."""

    name: str
    title: str
    obj_ids: tuple[int, ...]
    image_size: tuple[int, int]
    symmetric_ids: tuple[int, ...]
    targets_file: str = "test_targets_bop19.json"
    posecnn_symmetric_ids: tuple[int, ...] = ()
    posecnn_keyframes: int = 0
    keyframe_targets_file: str | None = None


DATASETS: Mapping[str, BopDatasetInfo] = {
    d.name: d
    for d in (
        BopDatasetInfo(
            name="lmo",
            title="LM-O",
            obj_ids=(1, 5, 6, 8, 9, 10, 11, 12),
            image_size=(640, 480),
            symmetric_ids=(10, 11),  # eggbox, glue
        ),
        BopDatasetInfo(
            name="ycbv",
            title="YCB-V",
            obj_ids=tuple(range(1, 22)),
            image_size=(640, 480),
            symmetric_ids=(1, 13, 14, 16, 18, 19, 20, 21),
            posecnn_symmetric_ids=(13, 16, 19, 20, 21),
            posecnn_keyframes=2949,
            keyframe_targets_file="test_targets_keyframe.json",
        ),
    )
}
"""The BOP datasets with a config in ``configs/`` and a protocol row, by BOP short name."""

POSECNN_YCBV_SYMMETRIC: tuple[int, ...] = DATASETS["ycbv"].posecnn_symmetric_ids
"""Symmetric YCB-V objects of the PoseCNN protocol (ADD-S instead of ADD for these)."""


def _ids(ids: Collection[int], sep: str = ", ") -> str:
    return sep.join(str(i) for i in ids)


def _id_ranges(ids: Collection[int]) -> str:
    """``1, 5, 6, 8-12``: runs of three or more consecutive ids as ``a-b``."""
    runs: list[list[int]] = []
    for i in sorted(ids):
        if runs and i == runs[-1][-1] + 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 2 else _ids(r) for r in runs)


# ---- protocols -----------------------------------------------------------------------------------


def _bop19_headline(o: dict[str, Any], mean: dict[str, Any], per: dict[str, Any]) -> dict[str, Any]:
    parts = {"ar_vsd": o.get("ar_vsd"), "ar_mssd": o["ar_mssd"], "ar_mspd": o["ar_mspd"]}
    have = [v for v in parts.values() if v is not None]
    return {
        "ar": float(np.mean(have)) if len(have) == 3 else None,
        **parts,
        "ar_note": (
            "AR = mean(AR_VSD, AR_MSSD, AR_MSPD), the BOP19 score"
            if len(have) == 3
            else "AR needs AR_VSD (depth images and --vsd); see ar_mssd / ar_mspd"
        ),
    }


_POSECNN_KEYS = ("add_or_adds_recall_0.1d", "auc_adds_vocap", "auc_add_or_adds_vocap")


def _posecnn_headline(o: dict[str, Any], mean: dict[str, Any], per: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "per_object": {
            k: {
                "add_or_adds_recall_0.1d": v.get("add_or_adds_recall_0.1d"),
                "auc_adds_vocap": v["auc_adds_vocap"],
                "auc_add_or_adds_vocap": v["auc_add_or_adds_vocap"],
            }
            for k, v in per.items()
        }
    }
    for k in _POSECNN_KEYS:
        out[f"mean_{k}"] = mean.get(k)
        out[f"overall_{k}"] = o.get(k)
    out["mean_translation_error_cm"] = o["mean_translation_error_cm"]
    out["mean_rotation_error_sym_deg"] = o["mean_rotation_error_sym_deg"]
    out["mean_rotation_error_deg"] = o["mean_rotation_error_deg"]  # plain angle, as PoseCNN's table
    return out


def _lmo_headline(o: dict[str, Any], mean: dict[str, Any], per: dict[str, Any]) -> dict[str, Any]:
    return {
        "per_object": {k: v.get("add_or_adds_recall_0.1d") for k, v in per.items()},
        "mean_add_or_adds_recall_0.1d": mean.get("add_or_adds_recall_0.1d"),
    }


Headline = Callable[[dict[str, Any], dict[str, Any], dict[str, Any]], dict[str, Any]]


@dataclass(frozen=True)
class Protocol:
    """One evaluation protocol.

    ``symmetric_set``: whose objects ADD(-S) scores with ADD-S: ``"models_info"`` (those with
    ``symmetries_discrete``/``symmetries_continuous``) or ``"posecnn"``
    (:data:`POSECNN_YCBV_SYMMETRIC`). ``headline``: the numbers of the published table it
    reproduces (``metrics.json["protocol_summary"]``), from ``(overall, mean_over_objects,
    per_object)``; ``None`` = not a published protocol, only the symmetric set is chosen (no
    preset: ``visib_gt_min``, ``vsd`` and ``require_targets_file`` keep the defaults).
    ``visib_gt_min``: minimum ``visib_fract`` of a GT instance to count, or
    :data:`TOP_INST_COUNT` (``None``: the :class:`EvalConfig` default); ``require_targets_file``:
    the dataset's targets file must exist; ``vsd``: VSD / AR_VSD on by default. ``dataset``:
    the :data:`DATASETS` row it is published for (``None``: any BOP dataset). ``summary``: the
    description in ``metrics.json``; ``help``: the line in ``sempose eval --help``."""

    name: str
    summary: str
    help: str
    symmetric_set: str = "models_info"
    headline: Headline | None = None
    visib_gt_min: float | None = None
    require_targets_file: bool = False
    vsd: bool = False
    dataset: str | None = None

    @property
    def is_preset(self) -> bool:
        return self.headline is not None


_LMO, _YCBV = DATASETS["lmo"], DATASETS["ycbv"]

PROTOCOLS: Mapping[str, Protocol] = {
    p.name: p
    for p in (
        Protocol(
            name="bop19",
            summary="BOP19 challenge (bop_toolkit eval_bop19_pose, visib_gt_min = -1): targets from "
            "test_targets_bop19.json; per target the inst_count GT instances of highest visib_fract "
            "are valid and counted; AR = mean(AR_VSD, AR_MSSD, AR_MSPD)",
            help="BOP Challenge pose task, any BOP dataset: targets of test_targets_bop19.json, per "
            "target its inst_count most visible GT instances (bop_toolkit's visib_gt_min = -1), AR = "
            "mean of AR_VSD (where depth exists), AR_MSSD, AR_MSPD",
            headline=_bop19_headline,
            visib_gt_min=TOP_INST_COUNT,
            require_targets_file=True,
            vsd=True,
        ),
        Protocol(
            name="ycbv-posecnn",
            summary=f"PoseCNN {_YCBV.title} (Xiang et al. 2018; GDR-Net/SEMPose tables): the "
            f"{_YCBV.posecnn_keyframes:,} keyframes (targets from keyframe.txt via `sempose targets`), "
            f"every GT instance, PoseCNN symmetric set {{{_ids(_YCBV.posecnn_symmetric_ids, ',')}}}; "
            "ADD(-S) < 0.1 d, AUC of ADD-S and ADD(-S) up to 10 cm per object",
            help=f"{_YCBV.title}, PoseCNN protocol: the {_YCBV.posecnn_keyframes:,} keyframes "
            f"(--targets {_YCBV.keyframe_targets_file} from `sempose targets`), every GT instance, "
            f"ADD-S for {_ids(_YCBV.posecnn_symmetric_ids)}; ADD(-S) < 0.1 d and the AUCs up to 10 cm",
            symmetric_set="posecnn",
            headline=_posecnn_headline,
            visib_gt_min=0.0,
            dataset="ycbv",
        ),
        Protocol(
            name="lmo",
            summary=f"{_LMO.title} (PVNet/GDR-Net tables): ADD(-S) < 0.1 d per object over the chosen "
            f"targets (default {_LMO.targets_file}), symmetric set from models_info "
            f"({_ids(_LMO.symmetric_ids)}), visib_fract >= 0.1",
            help=f"{_LMO.title} ADD(-S) table: ADD(-S) < 0.1 d per object, targets of "
            f"{_LMO.targets_file} or --targets, ADD-S for the models_info symmetries "
            f"({_ids(_LMO.symmetric_ids)}), GT with visib_fract >= 0.1",
            headline=_lmo_headline,
            visib_gt_min=0.1,
            dataset="lmo",
        ),
        Protocol(
            name="bop-symmetries",
            summary="symmetric-object set only (no preset)",
            help="no preset: every metric, ADD-S for the objects with symmetries in models_info",
        ),
        Protocol(
            name="posecnn-symmetries",
            summary="symmetric-object set only (no preset)",
            help=f"no preset: every metric, ADD-S for PoseCNN's {_YCBV.title} set "
            f"{_ids(_YCBV.posecnn_symmetric_ids)}",
            symmetric_set="posecnn",
        ),
    )
}
"""Every protocol ``sempose eval --protocol`` / :class:`EvalConfig` accepts, by name."""

PROTOCOL_ALIASES: Mapping[str, str] = {"bop": "bop-symmetries", "posecnn": "posecnn-symmetries"}
"""Older names, still accepted (scripts and results written with them)."""

DEFAULT_PROTOCOL = "bop-symmetries"


def resolve_protocol(name: str) -> str:
    """The protocol name for ``name`` (an alias of :data:`PROTOCOL_ALIASES` becomes its new
    name); unknown names come back unchanged."""
    return PROTOCOL_ALIASES.get(name, name)


def protocol_summary(protocol: str, metrics: dict[str, Any]) -> dict[str, Any]:
    """``metrics.json["protocol_summary"]``: the protocol's description and headline numbers."""
    p = PROTOCOLS[protocol]
    out: dict[str, Any] = {"protocol": protocol, "description": p.summary}
    if p.headline is not None:
        out.update(p.headline(metrics["overall"], metrics["mean_over_objects"], metrics["per_object"]))
    return out


def help_text(width: int = 100) -> str:
    """The protocol and dataset tables as plain text for ``sempose eval --help``."""
    import textwrap

    def item(name: str, text: str, indent: int) -> list[str]:
        return textwrap.wrap(
            text, width, initial_indent=f"  {name:<{indent - 2}}", subsequent_indent=" " * indent
        )

    indent = max(map(len, PROTOCOLS)) + 4
    lines = ["Protocols (--protocol):"]
    for p in PROTOCOLS.values():
        lines += item(p.name, p.help + (" [default]" if p.name == DEFAULT_PROTOCOL else ""), indent)
    aliases = ", ".join(f"{old} = {new}" for old, new in PROTOCOL_ALIASES.items())
    lines += item("", f"{aliases}: the older names, still accepted", indent)
    lines += ["", "BOP datasets known to the protocols and configs/:"]
    indent = max(map(len, DATASETS)) + 4
    for d in DATASETS.values():
        parts = [f"{d.title}: objects {_id_ranges(d.obj_ids)}"]
        parts.append(f"symmetric in models_info {_ids(d.symmetric_ids)}")
        if d.posecnn_symmetric_ids:
            parts.append(f"PoseCNN symmetric set {_ids(d.posecnn_symmetric_ids)}")
        parts += [f"images {d.image_size[0]}x{d.image_size[1]} px", f"targets {d.targets_file}"]
        lines += item(d.name, "; ".join(parts), indent)
    return "\n".join(lines)


def visib_gt_min_help() -> str:
    """The ``visib_gt_min`` of the protocols that set one other than the default, as text."""
    default = EvalConfig.visib_gt_min
    other = [
        f"{p.name} {p.visib_gt_min:g}" for p in PROTOCOLS.values() if p.visib_gt_min not in (None, default)
    ]
    return f"{default:g}" + (f"; {', '.join(other)}" if other else "")


def check_visib_gt_min(v: Any, what: str = "visib_gt_min") -> float:
    """``v`` as a float when it is a visibility rule: a fraction in ``[0, 1]`` or
    :data:`TOP_INST_COUNT` (-1); else :class:`sempose.InvalidInputError` naming ``what``."""
    ok = isinstance(v, int | float) and not isinstance(v, bool) and (v == TOP_INST_COUNT or 0.0 <= v <= 1.0)
    if not ok:
        raise InvalidInputError(
            f"{what}: must be in [0, 1] or -1 (bop_toolkit's top-inst_count rule), got {v!r}"
        )
    return float(v)


VALID_GT_RULE = (
    "valid GT instances of a target (image, object): visib_gt_min = -1 (bop19, bop_toolkit's "
    "eval_calc_scores): its inst_count instances of highest visib_fract (ties: scene_gt order); "
    "visib_gt_min >= 0: its instances with visib_fract >= visib_gt_min, at most inst_count of them "
    "(the most visible; bop_toolkit counts all, which differs only where a targets file was built "
    "with a higher visibility than the evaluation's). Targets = valid GT instances (bop_toolkit "
    "score.py); an estimate can match only a valid instance"
)
"""The valid-GT rule in words (``metrics.json["valid_gt_rule"]``)."""


# ---- settings ------------------------------------------------------------------------------------


@dataclass
class EvalConfig:
    """Evaluation settings (defaults: BOP / PoseCNN conventions).

    - ``protocol``: a name of :data:`PROTOCOLS` (or an alias of :data:`PROTOCOL_ALIASES`, stored
      under its new name). It sets the symmetric-object set (``symmetric_ids`` overrides it) and,
      for the published protocols, the defaults :meth:`preset` applies.
    - ``visib_gt_min``: which GT instances of a target are valid (counted and matchable):
      :data:`TOP_INST_COUNT` (-1, bop19) = its ``inst_count`` most visible ones; a fraction =
      those with ``visib_fract`` at least this, at most ``inst_count`` (:data:`VALID_GT_RULE`).
    - ``add_thresholds``: ADD(-S)/ADD-S recall thresholds, fractions of the object diameter.
    - ``auc_max_mm``: upper limit of the VOCap AUC (100 mm = 10 cm);
      ``auc_recall_mm``: thresholds of the mean-recall AUC (10, 20, ..., 100 mm).
    - ``mssd_thresholds``: fractions of the diameter (0.05 ... 0.5);
      ``mspd_thresholds_px``: px at 640 px image width (5 ... 50), scaled by ``image_width / 640``
      as in BOP (``image_width`` defaults to camera.json's width).
    - ``max_sym_disc_step``: discretisation of continuous symmetries (rad; 0.01 → 315 steps).
    - ``models_dir``: model folder for the points; ``None`` = ``models_eval`` if present, else
      ``models``. ``chunk_size``: pose pairs per call into the Rust core (bounds memory).
    - ``rot_tol``: rotations (GT and estimates) orthonormal to this are scored **as given**
      (bop_toolkit semantics); anything further from SO(3), or with ``det <= 0``, is an error.
    - ``vsd``: also compute VSD / AR_VSD (needs depth images; :mod:`sempose.evaluation.vsd`),
      ``None`` = as the protocol says (on for ``bop19``).
      ``vsd_deltas_mm``, ``vsd_taus``, ``vsd_thresholds``: BOP19's δ 15 mm, τ 0.05..0.5 × diameter,
      correctness thresholds 0.05..0.5.
    """

    protocol: str = DEFAULT_PROTOCOL
    symmetric_ids: Collection[int] | None = None
    visib_gt_min: float = 0.1
    add_thresholds: tuple[float, ...] = (0.02, 0.05, 0.1)
    auc_max_mm: float = 100.0
    auc_recall_mm: tuple[float, ...] = tuple(float(x) for x in range(10, 101, 10))
    mssd_thresholds: tuple[float, ...] = BOP19_FRACTIONS
    mspd_thresholds_px: tuple[float, ...] = tuple(float(x) for x in range(5, 51, 5))
    image_width: int | None = None
    max_sym_disc_step: float = 0.01
    models_dir: str | None = None
    chunk_size: int = 8192
    rot_tol: float = EVAL_ROTATION_TOL
    vsd: bool | None = None
    vsd_delta_mm: float = 15.0
    vsd_taus: tuple[float, ...] = BOP19_FRACTIONS
    vsd_thresholds: tuple[float, ...] = BOP19_FRACTIONS

    def __post_init__(self) -> None:
        self.protocol = resolve_protocol(self.protocol)
        if self.protocol not in PROTOCOLS:
            names = (*PROTOCOL_ALIASES, *PROTOCOLS)
            raise InvalidInputError(
                f"protocol: expected one of {', '.join(names)}, got {self.protocol!r} ("
                + ", ".join(f"{old} is the older name of {new}" for old, new in PROTOCOL_ALIASES.items())
                + ")"
            )
        if self.chunk_size < 1:
            raise InvalidInputError(f"chunk_size: must be >= 1, got {self.chunk_size}")
        check_rot_tol(self.rot_tol)
        self.visib_gt_min = check_visib_gt_min(self.visib_gt_min)

    @classmethod
    def preset(cls, protocol: str, **overrides: Any) -> EvalConfig:
        """The configuration of a protocol of :data:`PROTOCOLS` (a published one sets
        ``visib_gt_min``); ``overrides`` that are not ``None`` set any field."""
        p = PROTOCOLS.get(resolve_protocol(protocol))
        fields: dict[str, Any] = {"protocol": protocol}
        if p is not None and p.visib_gt_min is not None:
            fields["visib_gt_min"] = p.visib_gt_min
        fields.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**fields)

    @property
    def protocol_row(self) -> Protocol:
        return PROTOCOLS[self.protocol]

    @property
    def vsd_enabled(self) -> bool:
        return self.protocol_row.vsd if self.vsd is None else self.vsd
