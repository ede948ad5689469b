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

__all__ = ["format_table", "write_report", "plot_curves"]

_COLUMNS = (
    ("targets", "targets", "d"),
    ("estimates", "est", "d"),
    ("matched", "matched", "d"),
    ("missed", "missed", "d"),
    ("add_or_adds_recall_0.02d", "ADD(-S)<.02d", ".1f"),
    ("add_or_adds_recall_0.05d", "ADD(-S)<.05d", ".1f"),
    ("add_or_adds_recall_0.1d", "ADD(-S)<.1d", ".1f"),
    ("auc_adds_vocap", "AUC ADD-S[V]", ".1f"),
    ("auc_add_or_adds_vocap", "AUC ADD(-S)[V]", ".1f"),
    ("auc_adds_mean_recall", "AUC ADD-S[R]", ".1f"),
    ("auc_add_or_adds_mean_recall", "AUC ADD(-S)[R]", ".1f"),
    ("mean_rotation_error_deg", "re deg", ".2f"),
    ("mean_translation_error_cm", "te cm", ".2f"),
    ("ar_mssd", "AR MSSD", ".1f"),
    ("ar_mspd", "AR MSPD", ".1f"),
)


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
    c = m["counts"]
    out += [
        "",
        f"estimates: {c['estimates_in_file']} in file, {c['estimates_not_in_targets']} not for a target, "
        f"{c['estimates_beyond_inst_count']} beyond inst_count, {c['estimates_evaluated']} evaluated; "
        f"targets {c['targets']}, matched {c['matched']}, missed {c['missed']}",
        "recalls and AUCs in %; ALL = pooled over target instances, MEAN = mean over objects;",
        "AUC [V] = PoseCNN/VOCap area under the accuracy curve up to 10 cm; "
        "[R] = GDR-Net mean of recalls at 1..10 cm;",
        "re/te = mean over matched targets (ADD(-S) matching); AR MSSD/MSPD = BOP average recall "
        f"(MSPD thresholds x {m['thresholds']['mspd_scale']:.3g} "
        f"for width {m['thresholds']['image_width']}).",
    ]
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
    for k, label in (("adds", "ADD-S"), ("add_or_adds", "ADD(-S)")):
        e = np.concatenate([errs[o][k] for o in objs]) if objs else np.zeros(0)
        ax.plot(grid / 10.0, _curve(e, grid), label=label)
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
        label = f"{o} {names[o]}" if o in names else str(o)
        ax.plot(grid / 10.0, _curve(errs[o]["add_or_adds"], grid), label=label, lw=1)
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
        title=f"MSSD (AR {m['ar_mssd']:.1f})",
    )
    axes[1].plot(np.asarray(c.mspd_thresholds_px) * result.mspd_scale, m["mspd_recalls"], marker="o")
    axes[1].set(xlabel="MSPD threshold (px)", ylim=(0, 100), title=f"MSPD (AR {m['ar_mspd']:.1f})")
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
