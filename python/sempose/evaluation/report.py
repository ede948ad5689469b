"""Evaluation report: readable table, ``metrics.json`` and accuracy–threshold curves (PNG)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from sempose import atomic
from sempose.evaluation.aggregation import EvalResult
from sempose.evaluation.names import METRICS, label

__all__ = ["format_table", "headline_lines", "plot_curves", "write_bop_errors", "write_report"]

_COLUMN_KEYS = (
    ("targets", "d"),
    ("estimates", "d"),
    ("matched", "d"),
    ("missed", "d"),
    ("add_or_adds_recall_0.02d", ".1f"),
    ("add_or_adds_recall_0.05d", ".1f"),
    ("add_or_adds_recall_0.1d", ".1f"),
    ("auc_adds_vocap", ".1f"),
    ("auc_add_or_adds_vocap", ".1f"),
    ("auc_adds_mean_recall", ".1f"),
    ("auc_add_or_adds_mean_recall", ".1f"),
    ("mean_rotation_error_sym_deg", ".2f"),
    ("mean_translation_error_cm", ".2f"),
    ("ar_vsd", ".1f"),
    ("ar_mssd", ".1f"),
    ("ar_mspd", ".1f"),
)
_COLUMNS = tuple((k, label(k), f) for k, f in _COLUMN_KEYS)
"""The table's columns: ``(metrics.json key, display name of sempose.evaluation.names, format)``."""


def headline_lines(metrics: dict[str, Any]) -> list[str]:
    """The protocol's headline numbers (``protocol_summary``) as lines, display names first:
    ``AR 61.2  AR_VSD 55.0  AR_MSSD 63.1  AR_MSPD 65.5`` for bop19."""
    summ = metrics.get("protocol_summary") or {}
    keys = [k for k, v in summ.items() if k in METRICS or k.startswith(("mean_", "overall_"))]
    keys = [k for k in keys if isinstance(summ[k], int | float) or summ[k] is None]
    if not keys:
        return []
    cells = [f"{label(k)} {_cell(summ[k], '.2f')}" for k in keys]
    out = [f"{metrics['protocol']}: " + "  ".join(cells)]
    if summ.get("ar_note") and summ.get("ar") is None:
        out.append(f"  ({summ['ar_note']})")
    return out


def _cell(v: Any, fmt: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, fmt)


def format_table(result: EvalResult) -> str:
    """Per-object rows, then ALL (pooled over instances) and MEAN (over objects), with a legend."""
    m = result.metrics
    head = ["obj", "sym"] + [c[1] for c in _COLUMNS]
    rows = []
    for oid, p in m["per_object"].items():
        rows.append([oid, "S" if p["symmetric"] else ""] + [_cell(p.get(k), f) for k, _, f in _COLUMNS])
    rows.append(["ALL", ""] + [_cell(m["overall"].get(k), f) for k, _, f in _COLUMNS])
    rows.append(
        ["MEAN", ""]
        + [_cell(m["mean_over_objects"].get(k), f if f != "d" else ".1f") for k, _, f in _COLUMNS]
    )
    widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
    line = lambda r: "  ".join(s.rjust(w) for s, w in zip(r, widths, strict=True))  # noqa: E731
    sep = "  ".join("-" * w for w in widths)
    out = [
        f"sempose eval: {m['dataset_root']} split {m['split']}, protocol {m['protocol']}",
        f"results: {m['results_file']}",
        f"targets: {m['targets_source']}",
        f"symmetric objects ({m['symmetric_source']}): "
        + (", ".join(map(str, m["symmetric_obj_ids"])) or "none"),
        "",
        line(head),
        sep,
    ]
    out += [line(r) for r in rows[:-2]] + [sep] + [line(r) for r in rows[-2:]]
    head_lines = headline_lines(m)
    if head_lines:
        out += ["", *head_lines]
    c = m["counts"]
    out += [
        "",
        f"estimates: {c['estimates_in_file']} in file, {c['estimates_not_in_targets']} not for a target, "
        f"{c['estimates_beyond_inst_count']} beyond inst_count, {c['estimates_evaluated']} evaluated; "
        f"targets {c['targets']}, matched {c['matched']}, missed {c['missed']}",
        "recalls and AUCs in %; ALL = pooled over target instances, MEAN = mean over objects;",
        f"{label('auc_adds_vocap')} = PoseCNN/VOCap area under the accuracy curve up to 10 cm; "
        f"{label('auc_adds_mean_recall')} = GDR-Net mean of recalls at 1..10 cm;",
        f"{label('mean_rotation_error_sym_deg')} (reduced by the object's symmetries) and "
        f"{label('mean_translation_error_cm')}: over matched targets (ADD(-S) matching); "
        "AR_VSD/AR_MSSD/AR_MSPD = BOP average recalls "
        f"(MSPD errors x 640 / {m['thresholds']['image_width']} px).",
        "names: docs/metrics.md",
    ]
    out += [f"warning: {w}" for w in m.get("warnings", [])]
    return "\n".join(out)


def _curve(errors: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Recall in % at each threshold of ``grid`` (strictly below)."""
    if len(errors) == 0:
        return np.zeros_like(grid)
    e = np.sort(errors)
    return 100.0 * np.searchsorted(e, grid, side="left") / len(errors)


def plot_curves(result: EvalResult, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Writes ``curve_add.png`` (ADD-S and ADD(-S) accuracy vs threshold, 0–10 cm, pooled),
    ``curve_add_or_adds_per_object.png`` and ``curve_mssd_mspd.png``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    errs = result.errors
    objs = sorted(errs)
    grid = np.linspace(0.0, result.config.auc_max_mm, 201)
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        import io

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        p = out / name
        atomic.write_bytes(p, buf.getvalue(), fsync=False)
        paths.append(p)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for k, name in (("adds", "ADD-S"), ("add_or_adds", "ADD(-S)")):
        e = np.concatenate([errs[o][k] for o in objs]) if objs else np.zeros(0)
        ax.plot(grid / 10.0, _curve(e, grid), label=name)
    ax.set(
        xlabel="threshold (cm)",
        ylabel="accuracy (%)",
        ylim=(0, 100),
        xlim=(0, grid[-1] / 10.0),
        title="accuracy-threshold, all targets",
    )
    ax.grid(alpha=0.3)
    ax.legend()
    save(fig, "curve_add.png")

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    from sempose.data.names import object_names

    names = object_names(result.metrics)
    for o in objs:
        name = f"{o} {names[o]}" if o in names else str(o)
        ax.plot(grid / 10.0, _curve(errs[o]["add_or_adds"], grid), label=name, lw=1)
    ax.set(xlabel="threshold (cm)", ylabel="ADD(-S) accuracy (%)", ylim=(0, 100), title="ADD(-S) per object")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=3, title="obj_id", title_fontsize=7)
    save(fig, "curve_add_or_adds_per_object.png")

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    m = result.metrics["overall"]
    c = result.config
    axes[0].plot(c.mssd_thresholds, m["mssd_recalls"], marker="o")
    axes[0].set(
        xlabel="MSSD threshold (x diameter)",
        ylabel="recall (%)",
        ylim=(0, 100),
        title=f"MSSD ({label('ar_mssd')} {_cell(m['ar_mssd'], '.1f')})",
    )
    axes[1].plot(np.asarray(c.mspd_thresholds_px) * result.mspd_scale, m["mspd_recalls"], marker="o")
    axes[1].set(
        xlabel="MSPD threshold (px)",
        ylim=(0, 100),
        title=f"MSPD ({label('ar_mspd')} {_cell(m['ar_mspd'], '.1f')})",
    )
    for a in axes:
        a.grid(alpha=0.3)
    save(fig, "curve_mssd_mspd.png")
    return paths


def _json_safe(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.generic):
        return _json_safe(v.item())
    return v


def write_report(result: EvalResult, out_dir: str | os.PathLike[str], plots: bool = True) -> dict[str, Path]:
    """Writes ``metrics.json`` (atomic) and, with ``plots``, the curve PNGs into ``out_dir``;
    returns ``{"metrics": path, "<png name>": path, ...}``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    mpath = out / "metrics.json"
    text = json.dumps(_json_safe(result.metrics), indent=2, allow_nan=False) + "\n"
    atomic.write_text(mpath, text, fsync=False)
    paths["metrics"] = mpath
    if plots:
        for p in plot_curves(result, out):
            paths[p.name] = p
    return paths


def _error_signs(result: EvalResult) -> dict[str, str]:
    """Error type -> folder name, as bop_toolkit's ``misc.get_error_signature`` with n_top = -1
    (the top inst_count estimates per target); ``adi`` is bop_toolkit's name of ADD-S."""
    signs = {k: f"error={k}_ntop=-1" for k in ("mssd", "mspd", "add", "adi", "re", "te")}
    if result.pairs is not None and result.pairs.vsd is not None:
        signs["vsd"] = f"error=vsd_ntop=-1_delta={result.pairs.vsd_delta_mm:.3f}"
    return signs


def write_bop_errors(result: EvalResult, out_dir: str | os.PathLike[str]) -> list[Path]:
    """``--save-errors``: the error of every scored (estimate, GT) pair in bop_toolkit's errors-JSON
    layout (``eval_calc_errors.py``): ``<out_dir>/<error sign>/errors_{scene_id:06d}.json``, each a
    list of ``{"im_id", "obj_id", "est_id", "score", "errors": {gt_id: [error, ...]}}`` with
    ``est_id`` the estimate's index among the results rows of its image and object (file order)
    and ``gt_id`` its index in ``scene_gt.json``. Errors: ``vsd`` one value per τ (when VSD ran),
    ``mssd``, ``add``, ``adi`` (ADD-S), ``te`` in mm, ``mspd`` in px (not yet × 640 / width),
    ``re`` in degrees (plain angle). Only valid GT instances are paired (the others cannot be
    matched, so bop_toolkit's scores from these files are the same). Returns the files."""
    pe = result.pairs
    if pe is None:
        raise ValueError("result has no pair errors (not from Evaluator.evaluate)")
    r = pe.results
    # est_id: rank of each results row among the rows of its (scene, image, object), file order
    order = np.lexsort((np.arange(len(r)), r.obj_id, r.im_id, r.scene_id))
    key = np.stack([r.scene_id, r.im_id, r.obj_id], 1)[order]
    start = np.r_[True, (key[1:] != key[:-1]).any(1)] if len(r) else np.zeros(0, bool)
    run_start = np.maximum.accumulate(np.where(start, np.arange(len(r)), 0)) if len(r) else np.zeros(0, int)
    est_id = np.empty(len(r), np.int64)
    est_id[order] = np.arange(len(r)) - run_start
    values = {
        "mssd": pe.errors["mssd"],
        "mspd": pe.errors["mspd"],
        "add": pe.errors["add"],
        "adi": pe.errors["adds"],
        "re": pe.errors["re"],
        "te": pe.errors["te"],
    }
    out = Path(out_dir)
    paths: list[Path] = []
    for typ, sign in _error_signs(result).items():
        per_scene: dict[int, dict[int, dict[str, Any]]] = {}
        for i in range(len(pe.pair_row)):
            row = int(pe.pair_row[i])
            s, im, o = pe.group_keys[int(pe.pair_group[i])]
            entry = per_scene.setdefault(s, {}).get(row)
            if entry is None:
                entry = {
                    "im_id": im,
                    "obj_id": o,
                    "est_id": int(est_id[row]),
                    "score": float(r.score[row]),
                    "errors": {},
                }
                per_scene[s][row] = entry
            e = pe.vsd[i].tolist() if typ == "vsd" and pe.vsd is not None else [float(values[typ][i])]
            entry["errors"][str(int(pe.pair_gt[i]))] = e
        for s, entries in sorted(per_scene.items()):
            p = out / sign / f"errors_{s:06d}.json"
            text = json.dumps(_json_safe(list(entries.values())), allow_nan=False)
            atomic.write_text(p, text + "\n", fsync=False)
            paths.append(p)
    return paths
