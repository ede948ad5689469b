"""Aggregation: from the errors of the candidate pairs to the numbers of ``metrics.json``
(recalls, AUCs, average recalls, mean / median errors) per object, pooled over all targets
(``overall``) and averaged over the objects (``mean_over_objects``). The keys are documented in
:mod:`sempose.evaluation`.

Every recall counts matches as bop_toolkit does, **per threshold** (:func:`count_at`); the AUCs
and the curves use each target's effective error (the threshold from which it is matched,
``+inf`` if never: :func:`effective_errors`); the mean rotation / translation errors are over
the ADD(-S) matches without threshold."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose.data.results import Results
from sempose.evaluation.matching import PairTable, count_at, effective_errors
from sempose.evaluation.protocols import MSPD_REFERENCE_WIDTH, EvalConfig, protocol_summary
from sempose.evaluation.scoring import Selection, TargetGt

__all__ = ["ERROR_TYPES", "EvalResult", "PairErrors", "aggregate"]

ERROR_TYPES = ("adds", "add_or_adds", "mssd", "mspd")
"""The errors with a recall (and an effective error per target)."""
MATCHED_ERRORS = ("re", "te", "re_sym")
"""The errors reported over the ADD(-S) matches: rotation (deg), translation (mm), rotation
reduced by the object's symmetries (deg)."""

_F64 = npt.NDArray[np.float64]


@dataclass
class PairErrors:
    """The errors of every scored (estimate, GT) pair, for ``--save-errors``
    (:func:`sempose.evaluation.report.write_bop_errors`): pair ``i`` is results row
    ``pair_row[i]`` against GT ``pair_gt[i]`` (index in ``scene_gt.json``) of target
    ``group_keys[pair_group[i]]``; ``errors[k]`` (M,) per error type (mm, px, deg); ``vsd`` (M, T)
    per τ of ``vsd_taus`` or ``None``."""

    group_keys: list[tuple[int, int, int]]
    pair_group: npt.NDArray[np.int64]
    pair_gt: npt.NDArray[np.int64]
    pair_row: npt.NDArray[np.int64]
    errors: dict[str, _F64]
    vsd: _F64 | None
    vsd_taus: tuple[float, ...]
    vsd_delta_mm: float
    results: Results


@dataclass
class EvalResult:
    """Outcome of an evaluation.

    ``metrics``: the JSON-ready dict written to ``metrics.json`` (keys documented in
    :mod:`sempose.evaluation`). ``errors``: per object id, per error type (``adds``,
    ``add_or_adds``, ``mssd``, ``mspd`` in mm or px, ``re`` deg, ``te`` mm, ``re_sym`` deg: ``re``
    reduced by the object's symmetries), the errors of its targets (missed targets = ``+inf``;
    ``re``/``te``/``re_sym`` only for matched ones). ``diameters``: mm.
    """

    metrics: dict[str, Any]
    errors: dict[int, dict[str, _F64]] = field(default_factory=dict)
    diameters: dict[int, float] = field(default_factory=dict)
    config: EvalConfig = field(default_factory=EvalConfig)
    mspd_scale: float = 1.0
    pairs: PairErrors | None = None


def _pct(num: float | int, den: float | int) -> float | None:
    return 100.0 * float(num) / float(den) if den else None


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if len(x) else None


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if len(x) else None


def _cm(mm: float | None) -> float | None:
    return None if mm is None else mm / 10.0


class _Counts:
    """Matches per object (``(n_obj,)`` int64 arrays, objects in ``gt.obj_ids`` order) at every
    threshold of every recall: ``add[k]``/``mm[k]`` for ``k`` in ``add_or_adds``/``adds`` at
    ``add_thresholds`` × diameter / ``auc_recall_mm``; ``mssd`` / diameter below
    ``mssd_thresholds``; ``mspd`` · 640 / ``image_width`` below ``mspd_thresholds_px``."""

    def __init__(
        self,
        gt: TargetGt,
        pairs: PairTable,
        errs: dict[str, _F64],
        c: EvalConfig,
        image_width: int,
        diameters: dict[int, float],
        obj_of_group: npt.NDArray[np.int64],
    ) -> None:
        n_groups, n_obj = len(gt.group_keys), len(gt.obj_ids)
        diam_of_group = np.array([diameters[o] for o in gt.group_obj.tolist()], np.float64)
        pair_diam = diam_of_group[pairs.group] if len(pairs) else np.zeros(0)

        def per_object(e: _F64, thresholds: npt.ArrayLike) -> npt.NDArray[np.int64]:
            cnt = count_at(pairs, e, thresholds, n_groups)
            return np.bincount(obj_of_group, weights=cnt, minlength=n_obj).astype(np.int64)

        add_keys = ("add_or_adds", "adds")
        self.add = {k: [per_object(errs[k], th * pair_diam) for th in c.add_thresholds] for k in add_keys}
        self.mm = {k: [per_object(errs[k], th) for th in c.auc_recall_mm] for k in add_keys}
        # BOP19 as bop_toolkit's eval_calc_scores writes the tests: MSSD divided by the diameter,
        # MSPD multiplied by 640 / image width, each compared with the bare threshold.
        mssd_n = errs["mssd"] / pair_diam
        mspd_n = (float(MSPD_REFERENCE_WIDTH) / float(image_width)) * errs["mspd"]
        self.mssd = [per_object(mssd_n, th) for th in c.mssd_thresholds]
        self.mspd = [per_object(mspd_n, th) for th in c.mspd_thresholds_px]


def _target_errors(
    gt: TargetGt,
    pairs: PairTable,
    errs: dict[str, _F64],
    matched: npt.NDArray[np.int64],
    obj_of_group: npt.NDArray[np.int64],
) -> dict[int, dict[str, _F64]]:
    """Per object: the sorted effective error of each target for :data:`ERROR_TYPES` (``+inf``
    for targets never matched), and :data:`MATCHED_ERRORS` of its ADD(-S) matches."""
    out: dict[int, dict[str, _F64]] = {o: {} for o in gt.obj_ids}
    for k in ERROR_TYPES:
        g, v = effective_errors(pairs, errs[k])
        pos = obj_of_group[g] if len(g) else np.zeros(0, np.int64)
        for i, o in enumerate(gt.obj_ids):
            e = np.sort(v[pos == i])
            out[o][k] = np.concatenate([e, np.full(gt.targets_of(o) - len(e), np.inf)])
    pair_obj = gt.group_obj[pairs.group] if len(pairs) else np.zeros(0, np.int64)
    for o in gt.obj_ids:
        mine = matched[pair_obj[matched] == o]
        for k in MATCHED_ERRORS:
            out[o][k] = errs[k][mine]
    return out


def _block(
    counts: _Counts,
    sel: npt.NDArray[np.bool_],
    errors: dict[str, _F64],
    n_targets: int,
    n_est: int,
    c: EvalConfig,
) -> dict[str, Any]:
    """The metrics of the objects selected by ``sel`` (bool ``(n_obj,)``): ``errors`` are their
    target errors (:func:`_target_errors`), ``n_targets`` / ``n_est`` their targets / estimates."""
    from sempose import metrics

    def recall(matches: npt.NDArray[np.int64]) -> float | None:
        return _pct(int(matches[sel].sum()), n_targets)

    def fractions(per_threshold: list[npt.NDArray[np.int64]]) -> list[float]:
        return [float(x[sel].sum()) / n_targets for x in per_threshold] if n_targets else []

    n_matched = len(errors["re"])
    out: dict[str, Any] = {
        "targets": n_targets,
        "estimates": n_est,
        "matched": n_matched,
        "missed": n_targets - n_matched,
    }
    for k in ("add_or_adds", "adds"):
        for th, matches in zip(c.add_thresholds, counts.add[k], strict=True):
            out[f"{k}_recall_{th:g}d"] = recall(matches)
        if n_targets:
            out[f"auc_{k}_vocap"] = float(metrics.auc_vocap(np.ascontiguousarray(errors[k]), c.auc_max_mm))
            out[f"auc_{k}_mean_recall"] = float(np.mean([recall(x) for x in counts.mm[k]]))
        else:
            out[f"auc_{k}_vocap"] = out[f"auc_{k}_mean_recall"] = None
    mssd, mspd = fractions(counts.mssd), fractions(counts.mspd)
    out["ar_mssd"] = 100.0 * float(np.mean(mssd)) if n_targets else None
    out["ar_mspd"] = 100.0 * float(np.mean(mspd)) if n_targets else None
    out["mssd_recalls"] = [100.0 * r for r in mssd]
    out["mspd_recalls"] = [100.0 * r for r in mspd]
    out["mean_rotation_error_deg"] = _mean(errors["re"])
    out["mean_translation_error_cm"] = _cm(_mean(errors["te"]))
    out["median_rotation_error_deg"] = _median(errors["re"])
    out["mean_rotation_error_sym_deg"] = _mean(errors["re_sym"])
    out["median_rotation_error_sym_deg"] = _median(errors["re_sym"])
    out["median_translation_error_cm"] = _cm(_median(errors["te"]))
    return out


def _mean_over_objects(per_object: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """The mean over the objects of every number a per-object block has (the keys whose first
    object's value is a float or undefined; counts, lists, flags and ``diameter_mm`` are not
    averaged); undefined values are left out, ``None`` where all are."""
    first = next(iter(per_object.values()))
    keys = [k for k, v in first.items() if (isinstance(v, float) or v is None) and k != "diameter_mm"]
    out: dict[str, float | None] = {}
    for k in keys:
        vals = [p[k] for p in per_object.values() if p[k] is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out


def _image_times(results: Results) -> _F64:
    """The known (``>= 0``) time of each image of ``results``."""
    if not len(results.time):
        return np.zeros(0)
    key = np.stack([results.scene_id, results.im_id], 1)
    _, first = np.unique(key, axis=0, return_index=True)
    t_img = results.time[first]
    return t_img[t_img >= 0]


def aggregate(
    gt: TargetGt,
    results: Results,
    selection: Selection,
    pairs: PairTable,
    errs: dict[str, _F64],
    matched: npt.NDArray[np.int64],
    config: EvalConfig,
    models_info: dict[int, dict[str, Any]],
    symmetric_ids: list[int],
    mspd_scale: float,
    header: dict[str, Any],
    timing: dict[str, float],
    vsd: dict[str, Any] | None,
) -> EvalResult:
    """The :class:`EvalResult` of one scored result set. ``matched``: the ADD(-S) matches
    without threshold (pair indices); ``header``: the ``metrics.json`` entries that describe the
    inputs (dataset, files, sources, thresholds); ``timing``: seconds per step; ``vsd``:
    :func:`~sempose.evaluation.scoring.vsd_scores` or ``None``."""
    c = config
    n_obj = len(gt.obj_ids)
    obj_pos = {o: i for i, o in enumerate(gt.obj_ids)}
    obj_of_group = np.array([obj_pos[o] for o in gt.group_obj.tolist()], np.int64)
    diam = {o: float(models_info[o]["diameter"]) for o in gt.obj_ids}
    counts = _Counts(gt, pairs, errs, c, int(header["thresholds"]["image_width"]), diam, obj_of_group)
    target_errs = _target_errors(gt, pairs, errs, matched, obj_of_group)

    n_eval = len(selection.est_group)
    objs, n = np.unique(gt.group_obj[selection.est_group], return_counts=True)
    est_per_obj = dict(zip(objs.tolist(), n.tolist(), strict=True))
    per_object: dict[str, dict[str, Any]] = {}
    for o in gt.obj_ids:
        only_o = np.arange(n_obj) == obj_pos[o]
        b = _block(counts, only_o, target_errs[o], gt.targets_of(o), est_per_obj.get(o, 0), c)
        b["symmetric"] = o in symmetric_ids
        b["diameter_mm"] = diam[o]
        per_object[str(o)] = b
    pooled = {
        k: np.concatenate([target_errs[o][k] for o in gt.obj_ids]) for k in ERROR_TYPES + MATCHED_ERRORS
    }
    overall = _block(counts, np.ones(n_obj, bool), pooled, gt.n_targets, n_eval, c)
    mean_over = _mean_over_objects(per_object)

    t_known = _image_times(results)
    m: dict[str, Any] = {
        **header,
        "counts": {
            "targets": gt.n_targets,
            "target_groups": len(gt.group_keys),
            "gt_below_visib_gt_min": gt.n_gt_invalid,
            "estimates_in_file": len(results),
            "estimates_not_in_targets": len(results) - selection.n_in_targets,
            "estimates_beyond_inst_count": selection.n_dropped,
            "estimates_evaluated": n_eval,
            "matched": overall["matched"],
            "missed": overall["missed"],
        },
        "time": {
            "images_with_time": int(len(t_known)),
            "mean_time_per_image_s": float(t_known.mean()) if len(t_known) else None,
        },
        "timing_s": {k: round(v, 4) for k, v in timing.items()},
        "overall": overall,
        "mean_over_objects": mean_over,
        "per_object": per_object,
    }
    if vsd is not None:
        overall.update(vsd["overall"])
        for o, v in vsd["per_object"].items():
            per_object[str(o)].update(v)
        vals = [v["ar_vsd"] for v in vsd["per_object"].values() if v["ar_vsd"] is not None]
        mean_over["ar_vsd"] = float(np.mean(vals)) if vals else None
        m["thresholds"]["vsd"] = vsd["settings"]
    m["protocol_summary"] = protocol_summary(c.protocol, m)
    return EvalResult(m, target_errs, diam, c, mspd_scale)
