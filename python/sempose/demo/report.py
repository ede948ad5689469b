"""Run reports: ``report.md`` and a self-contained ``report.html`` (``sempose demo``).

Inputs are the files the other steps already write:

- ``metrics`` — the evaluator's ``metrics.json`` dict (schema ``sempose.eval/1``, documented in
  :mod:`sempose.evaluation`; recalls and AUCs in percent, ``per_object`` keyed by obj_id strings);
- ``history`` — the trainer's ``metrics.jsonl`` records (``{"kind": "train", "step", "loss", ...}``
  and ``{"kind": "val", "step", <evaluator overall keys>, ...}``; a ``minutes`` entry, when present,
  is the training wall time of the record and gives the learning curve against minutes);
- ``figures`` — caption → PNG path (the evaluator's accuracy–threshold curves, ...);
- ``overlays`` — overlay PNGs of :func:`sempose.predict.run_prediction`, tiled into one grid.

``report.md`` links images by relative path (keep it beside them); ``report.html`` embeds every
image as a base64 ``data:`` URI, so it can be mailed or moved alone. Both files are written
atomically (temp file + ``os.replace``).

The results table has the paper's columns (Table 2/3: ADD(-S) recall at 0.1·diameter for LM-O;
AUC of ADD-S and of ADD(-S) up to 10 cm, mean translation error in cm and mean rotation error in
degrees for YCB-V), per object, pooled over all targets (ALL) and averaged over objects (MEAN).
AUC is the PoseCNN/VOCap variant; the GDR-Net variant (mean recall at 1..10 cm) is given beside it.
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sempose import atomic
from sempose.data.names import object_names
from sempose.device import cpu_has_native_bf16, cpu_model
from sempose.errors import InvalidInputError

#: (metrics key(s), column header, number format): the paper's columns first. A key may be a
#: tuple of alternatives (the first present wins: metrics.json files written before the
#: symmetry-aware rotation error have only the plain one).
PAPER_COLUMNS: tuple[tuple[str | tuple[str, ...], str, str], ...] = (
    ("targets", "targets", "d"),
    ("add_or_adds_recall_0.1d", "ADD(-S) 0.1d", ".1f"),
    ("auc_adds_vocap", "AUC ADD-S", ".1f"),
    ("auc_add_or_adds_vocap", "AUC ADD(-S)", ".1f"),
    ("ar_mssd", "AR_MSSD", ".1f"),
    ("ar_mspd", "AR_MSPD", ".1f"),
    ("mean_translation_error_cm", "te mean (cm)", ".2f"),
    ("median_translation_error_cm", "te median (cm)", ".2f"),
    (("mean_rotation_error_sym_deg", "mean_rotation_error_deg"), "re mean (°)", ".1f"),
    (("median_rotation_error_sym_deg", "median_rotation_error_deg"), "re median (°)", ".1f"),
    ("add_or_adds_recall_0.05d", "ADD(-S) 0.05d", ".1f"),
)

TABLE_LEGEND = (
    "Recalls and AUCs in %. ADD(-S) 0.1d: share of targets whose ADD (ADD-S for symmetric objects, "
    "marked sym) is below 10 % of the object diameter (0.05d: 5 %). AUC: PoseCNN/VOCap area under "
    "the accuracy–threshold curve up to 10 cm. AR_MSSD / AR_MSPD: the BOP average recalls of the "
    "maximum symmetry-aware surface (3D) and projection (2D) distances over 0.05–0.5 d and "
    "5–50 px (scaled to the image width). te / re: translation / rotation error over matched "
    "targets, mean and median; for a symmetric object re is the smallest angle over its "
    "symmetries (models_info), the plain angle being meaningless for it. ALL: pooled over target "
    "instances; MEAN: mean over objects."
)

#: The paper's headline numbers (its Tables 2 and 3): real data, ResNet-50, 640×480, GPU training.
PAPER_REFERENCE: tuple[dict[str, Any], ...] = (
    {"row": "paper, YCB-V (real test images, ResNet-50, 640×480)", "auc_adds_vocap": 92.2,
     "auc_add_or_adds_vocap": 85.2, "mean_translation_error_cm": 2.06, "mean_rotation_error_deg": 24.52},
    {"row": "paper, LM-O (mean ADD(-S) recall)", "add_or_adds_recall_0.1d": 60.2},
)  # fmt: skip

#: Reference runs of ``sempose demo`` (15-minute default) on the embedded synthetic set.
DEMO_REFERENCE: tuple[dict[str, Any], ...] = (
    {"row": "demo reference run (README): 2-core Intel Xeon with AMX, bf16, 2663 steps",
     "add_or_adds_recall_0.1d": 31.1, "auc_adds_vocap": 67.4, "auc_add_or_adds_vocap": 56.3,
     "mean_translation_error_cm": 5.66, "steps": 2663},
    {"row": "demo on a 2-core AMD EPYC (Zen 4) with AVX512-BF16, idle, bf16, 1993 steps",
     "add_or_adds_recall_0.1d": 26.4, "auc_adds_vocap": 62.2, "auc_add_or_adds_vocap": 50.9,
     "mean_translation_error_cm": 6.75, "steps": 1993},
    {"row": "demo on an AMD EPYC without bf16 (fp32), 539 steps",
     "add_or_adds_recall_0.1d": 17.6, "auc_adds_vocap": 47.2, "steps": 539},
)  # fmt: skip

#: Columns of the reference table: (key, header, format).
REFERENCE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("add_or_adds_recall_0.1d", "ADD(-S) 0.1d", ".1f"),
    ("auc_adds_vocap", "AUC ADD-S", ".1f"),
    ("auc_add_or_adds_vocap", "AUC ADD(-S)", ".1f"),
    ("mean_translation_error_cm", "te mean (cm)", ".2f"),
    ("steps", "steps", "d"),
)

REFERENCE_LEGEND = (
    "For orientation only. The demo rows are the same 15-minute recipe on other machines: the "
    "number of steps, and with it the accuracy, depends on the CPU (native bf16 through AMX or "
    "AVX512-BF16 roughly doubles the steps). The paper's numbers are on real YCB-V / LM-O images "
    "with a ResNet-50 at 640×480 trained for 150 epochs on GPUs; they are not comparable with a "
    "few minutes of CPU training on synthetic images."
)


@dataclass(frozen=True)
class Target:
    """A quality target: ``metrics["overall"][key] >= threshold``."""

    label: str
    key: str
    threshold: float


#: The demo's quality targets on its held-out test split.
DEMO_TARGETS: tuple[Target, ...] = (
    Target("ADD(-S) recall at 0.1 d (%)", "add_or_adds_recall_0.1d", 50.0),
    Target("AUC of ADD-S (VOCap)", "auc_adds_vocap", 70.0),
)


# ---------------------------------------------------------------------------------------------
# tables


def _cell(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if fmt == "d":
        return str(int(round(float(value))))
    return format(float(value), fmt)


def _get(d: Mapping[str, Any], key: str | tuple[str, ...]) -> Any:
    for k in (key,) if isinstance(key, str) else key:
        if d.get(k) is not None:
            return d[k]
    return None


def results_table(
    metrics: Mapping[str, Any],
    columns: Sequence[tuple[str | tuple[str, ...], str, str]] = PAPER_COLUMNS,
    names: Mapping[int, str] | None = None,
) -> tuple[list[str], list[list[str]]]:
    """Header and rows (per object, then ``ALL`` and ``MEAN``) of an evaluator ``metrics`` dict.

    ``names``: obj_id → name (default: :func:`object_names`); a row reads ``can (1, sym)``, or
    ``1 (sym)`` without a name. Raises InvalidInputError naming the missing key when ``metrics``
    is not in the evaluator's format."""
    for key in ("overall", "per_object", "mean_over_objects"):
        if not isinstance(metrics.get(key), Mapping):
            raise InvalidInputError(f"metrics: no '{key}' mapping (expected the evaluator's metrics.json)")
    if names is None:
        names = object_names(metrics)
    header = ["object"] + [c[1] for c in columns]
    rows: list[list[str]] = []
    for oid in sorted(metrics["per_object"], key=lambda o: int(o)):
        p = metrics["per_object"][oid]
        tag = ", sym" if p.get("symmetric") else ""
        name = names.get(int(oid))
        label = f"{name} ({int(oid)}{tag})" if name else f"{int(oid)}" + (" (sym)" if tag else "")
        rows.append([label] + [_cell(_get(p, k), f) for k, _, f in columns])
    rows.append(["ALL"] + [_cell(_get(metrics["overall"], k), f) for k, _, f in columns])
    rows.append(
        ["MEAN"]
        + [_cell(_get(metrics["mean_over_objects"], k), f if f != "d" else ".1f") for k, _, f in columns]
    )
    return header, rows


def reference_table(
    metrics: Mapping[str, Any] | None,
    references: Sequence[Mapping[str, Any]],
    this_run: str = "this run",
    steps: int | None = None,
) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the reference table: ``this_run`` (``metrics["overall"]``, ``steps``)
    first, then each reference (``{"row": label, <REFERENCE_COLUMNS key>: value, ...}``)."""
    header = [""] + [c[1] for c in REFERENCE_COLUMNS]
    rows: list[list[str]] = []
    if metrics is not None:
        o = dict(metrics.get("overall", {}))
        o["steps"] = steps
        rows.append([this_run] + [_cell(o.get(k), f) for k, _, f in REFERENCE_COLUMNS])
    for r in references:
        rows.append([str(r.get("row", "?"))] + [_cell(r.get(k), f) for k, _, f in REFERENCE_COLUMNS])
    return header, rows


def software_facts() -> dict[str, str]:
    """What made the report: ``sempose`` (version), ``git commit`` (``git describe --always
    --dirty`` of the checkout the package runs from; "not a git checkout" for an installed
    wheel), ``torch`` (version, CUDA build) and ``date`` (UTC)."""
    import datetime
    import subprocess

    import torch

    import sempose

    commit = "not a git checkout"
    try:
        r = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=Path(sempose.__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        if r.returncode == 0 and r.stdout.strip():
            commit = r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    cuda = torch.version.cuda
    return {
        "sempose": str(sempose.__version__),
        "git commit": commit,
        "torch": f"{torch.__version__}" + (f" (CUDA {cuda})" if cuda else " (CPU build)"),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
    }


def machine_facts(device: str | None = None) -> dict[str, str]:
    """What the run ran on: ``CPU`` (model name from /proc/cpuinfo or the platform), ``CPU
    threads`` (logical CPUs this process may use), ``native bf16``
    (AMX or AVX512-BF16, as the trainer probes it: the demo trains in bf16 there, else in fp32)
    and ``device`` (the CUDA device name when one is used, else ``CPU``), then
    :func:`software_facts`."""
    try:
        n_cpu = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n_cpu = os.cpu_count() or 1
    facts = {"CPU": cpu_model(), "CPU threads": f"{n_cpu} logical CPUs"}
    flags = ""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        pass
    which = [f for f in ("amx_bf16", "avx512_bf16") if f in flags]
    facts["native bf16"] = (
        f"yes ({', '.join(which) or 'torch.cpu probe'}): bf16 autocast"
        if cpu_has_native_bf16()
        else "no: fp32 (about half the steps of a CPU with AMX / AVX512-BF16)"
    )
    if device is None:
        import torch

        device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "CPU"
    facts["device"] = device or "CPU"
    facts.update(software_facts())
    return facts


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured markdown table (numbers right-aligned)."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def text_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A fixed-width text table for the terminal (the last two rows, ALL/MEAN, below a rule)."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(r: Sequence[str]) -> str:
        return "  ".join(
            str(s).ljust(w) if i == 0 else str(s).rjust(w)
            for i, (s, w) in enumerate(zip(r, widths, strict=True))
        )

    rule = "  ".join("-" * w for w in widths)
    body = [line(r) for r in rows]
    return "\n".join([line(header), rule, *body[:-2], rule, *body[-2:]])


def target_checks(
    metrics: Mapping[str, Any], targets: Sequence[Target] = DEMO_TARGETS
) -> list[tuple[Target, float | None, bool]]:
    """``(target, value, passed)`` for each target on ``metrics["overall"]``."""
    out = []
    for t in targets:
        v = metrics.get("overall", {}).get(t.key)
        value = float(v) if isinstance(v, int | float) and math.isfinite(v) else None
        out.append((t, value, value is not None and value >= t.threshold))
    return out


def learning_curve(history: Sequence[Mapping[str, Any]], keys: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Validation records as rows ``{"step", "minutes" (or None), key: value, ...}``."""
    keys = tuple(keys) or ("add_or_adds_recall_0.1d", "auc_adds_vocap")
    rows = []
    for r in history:
        if r.get("kind") != "val":
            continue
        row: dict[str, Any] = {"step": int(r.get("step", 0)), "minutes": r.get("minutes")}
        for k in keys:
            row[k] = r.get(k)
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------------
# figures


def _save_png(fig: Any, path: Path) -> Path:
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    atomic.write(path, buf.getvalue())
    return path


def plot_training(history: Sequence[Mapping[str, Any]], path: str | os.PathLike[str]) -> Path | None:
    """``path`` (PNG): training losses against steps (log scale; total and the parts) and the
    validation ADD(-S)/AUC against training minutes (or steps when no ``minutes`` are logged).
    Returns None when there is nothing to plot."""
    train = [r for r in history if r.get("kind") == "train" and isinstance(r.get("loss"), int | float)]
    val = learning_curve(history)
    if not train and not val:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    ax = axes[0]
    if train:
        steps = [r["step"] for r in train]
        parts = [k for k in train[-1] if k.startswith("loss_") and isinstance(train[-1][k], int | float)]
        mk = "o" if len(train) < 20 else None
        ax.plot(steps, [r["loss"] for r in train], color="k", lw=1.5, marker=mk, ms=3, label="total")
        for k in parts:
            ys = [r.get(k, float("nan")) for r in train]
            ax.plot(steps, ys, lw=1, marker=mk, ms=2, label=k.removeprefix("loss_"))
        if all(r["loss"] > 0 for r in train):
            ax.set_yscale("log")
        ax.legend(fontsize=7, ncol=2)
    ax.set(xlabel="step", ylabel="training loss", title="training loss")
    ax.grid(alpha=0.3)
    ax = axes[1]
    if val:
        use_min = all(isinstance(r["minutes"], int | float) for r in val)
        xs = [r["minutes"] if use_min else r["step"] for r in val]
        for k, label in (("add_or_adds_recall_0.1d", "ADD(-S) 0.1d"), ("auc_adds_vocap", "AUC ADD-S")):
            ys = [r[k] if isinstance(r[k], int | float) else float("nan") for r in val]
            ax.plot(xs, ys, "o-", lw=1.5, label=label)
        ax.set_xlabel("training time (min)" if use_min else "step")
        ax.legend(fontsize=8)
    ax.set(ylabel="% (validation subset)", ylim=(0, 100), title="validation")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save_png(fig, Path(path))


def overlay_grid(
    images: Sequence[str | os.PathLike[str]],
    path: str | os.PathLike[str],
    cols: int = 4,
    cell_width: int = 320,
    labels: Sequence[str] | None = None,
) -> Path | None:
    """Tiles image files into one PNG grid (``cols`` per row, each resized to ``cell_width``
    keeping its aspect; white gaps; optional caption per tile, in a band above the tile so that
    it covers nothing of it, e.g. the overlays' legend strip). None when ``images`` is empty."""
    import cv2

    if cols < 1 or cell_width < 8:
        raise InvalidInputError(
            f"overlay_grid: cols >= 1 and cell_width >= 8 needed, got {cols}, {cell_width}"
        )
    tiles = []
    for i, p in enumerate(images):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise InvalidInputError(f"overlay_grid: cannot read image {p}")
        h, w = img.shape[:2]
        img = cv2.resize(img, (cell_width, max(1, round(h * cell_width / w))), interpolation=cv2.INTER_AREA)
        if labels is not None:
            text, font = (str(labels[i]) if i < len(labels) else ""), cv2.FONT_HERSHEY_SIMPLEX
            (_, th), base = cv2.getTextSize("Ag", font, 0.45, 1)
            band = np.full((th + base + 8, cell_width, 3), 255, np.uint8)
            cv2.putText(band, text, (3, th + 4), font, 0.45, (20, 20, 20), 1, cv2.LINE_AA)
            img = np.concatenate([band, img], axis=0)
        tiles.append(img)
    if not tiles:
        return None
    cell_h = max(t.shape[0] for t in tiles)
    gap = 4
    n_rows = math.ceil(len(tiles) / cols)
    n_cols = min(cols, len(tiles))
    grid = np.full(
        (n_rows * cell_h + (n_rows - 1) * gap, n_cols * cell_width + (n_cols - 1) * gap, 3), 255, np.uint8
    )
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        y, x = r * (cell_h + gap), c * (cell_width + gap)
        grid[y : y + t.shape[0], x : x + cell_width] = t
    ok, buf = cv2.imencode(".png", grid)
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
        raise InvalidInputError(f"overlay_grid: cannot encode {path}")
    atomic.write(Path(path), buf.tobytes())
    return Path(path)


# ---------------------------------------------------------------------------------------------
# writers


def _fmt_info(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _sections(
    metrics: Mapping[str, Any],
    history: Sequence[Mapping[str, Any]],
    info: Mapping[str, Any],
    targets: Sequence[Target],
    facts: Mapping[str, Any],
    references: Sequence[Mapping[str, Any]],
) -> dict[str, Any]:
    header, rows = results_table(metrics)
    checks = target_checks(metrics, targets)
    curve = learning_curve(history)
    steps = facts.get("training steps")
    try:
        n_steps = int(str(steps).split()[0]) if steps is not None else None
    except ValueError:
        n_steps = None
    ref = reference_table(metrics, references, steps=n_steps) if references else None
    return {"header": header, "rows": rows, "checks": checks, "curve": curve, "info": dict(info),
            "facts": dict(facts), "ref": ref}  # fmt: skip


def _sym_note(metrics: Mapping[str, Any]) -> str:
    sym = metrics.get("symmetric_obj_ids")
    if sym is None:
        return ""
    names = object_names(metrics)
    sym_s = ", ".join(f"{names[o]} ({o})" if o in names else str(o) for o in sym) or "none"
    return (
        f"Split {metrics.get('split', '?')} of {metrics.get('dataset_root', '?')}; protocol "
        f"{metrics.get('protocol', '?')}; symmetric objects (ADD-S in ADD(-S)): {sym_s}; targets: "
        f"{metrics.get('targets_source', '?')}."
    )


OVERLAY_CAPTION = (
    "Held-out test images: ground truth (white contour of the projected model) and the scored "
    "estimates (the top inst_count per object, as evaluated), solid green when ADD(-S) < 0.1 d, "
    "dashed red otherwise; label: name, score and the ADD(-S) error in diameters against 0.1 d."
)


def render_markdown(
    title: str,
    metrics: Mapping[str, Any],
    history: Sequence[Mapping[str, Any]] = (),
    figures: Mapping[str, str] | None = None,
    info: Mapping[str, Any] | None = None,
    targets: Sequence[Target] = DEMO_TARGETS,
    intro: str = "",
    facts: Mapping[str, Any] | None = None,
    references: Sequence[Mapping[str, Any]] = (),
) -> str:
    """The markdown report; ``figures`` maps captions to image links (relative paths)."""
    s = _sections(metrics, history, info or {}, targets, facts or {}, references)
    out = [f"# {title}", ""]
    if intro:
        out += [intro, ""]
    if s["facts"]:
        out += ["## This run", "", "| | |", "|---|---|"]
        out += [f"| {k} | {_fmt_info(v)} |" for k, v in s["facts"].items()]
        out.append("")
    out += ["## Results", "", markdown_table(s["header"], s["rows"]), "", TABLE_LEGEND, ""]
    note = _sym_note(metrics)
    if note:
        out += [note, ""]
    if s["ref"] is not None:
        out += ["## For reference", "", markdown_table(*s["ref"]), "", REFERENCE_LEGEND, ""]
    if s["checks"]:
        out += [
            "## Quality targets of the demo",
            "",
            "| target | value | required | |",
            "|---|---:|---:|---|",
        ]
        for t, v, ok in s["checks"]:
            out.append(f"| {t.label} | {_cell(v, '.1f')} | ≥ {t.threshold:g} | {'PASS' if ok else 'FAIL'} |")
        out.append("")
    if s["curve"]:
        out += ["## Learning curve (validation subset)", "", "| minutes | step | ADD(-S) 0.1d | AUC ADD-S |",
                "|---:|---:|---:|---:|"]  # fmt: skip
        for r in s["curve"]:
            out.append(
                f"| {_cell(r['minutes'], '.1f')} | {r['step']} "
                f"| {_cell(r['add_or_adds_recall_0.1d'], '.1f')} | {_cell(r['auc_adds_vocap'], '.1f')} |"
            )
        out.append("")
    for caption, link in (figures or {}).items():
        out += [f"### {caption}", "", f"![{caption}]({link})", ""]
    if s["info"]:
        out += ["## Run details", "", "| | |", "|---|---|"]
        out += [f"| {k} | {_fmt_info(v)} |" for k, v in s["info"].items()]
        out.append("")
    return "\n".join(out)


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1250px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:.5em 0 1em}td,th{border:1px solid #ccc;padding:3px 8px}
th{background:#f0f0f0;font-weight:600}td:first-child{white-space:nowrap}
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tr.sum td{font-weight:600;background:#f4f4f4}tr.ref td{color:#555;font-style:italic}
.pass{color:#17700f;font-weight:600}.fail{color:#b00020;font-weight:600}img{max-width:100%}
figure{margin:1em 0}figcaption{color:#555;font-size:.9em}p.legend{color:#555;font-size:.9em;max-width:60em}
.tiles{display:grid;grid-template-columns:repeat(2,1fr);gap:8px}
.tiles img{width:100%;cursor:zoom-in;border:1px solid #ccc}
.tiles img.big{position:fixed;inset:2vh 2vw;width:96vw;height:96vh;object-fit:contain;background:#000d;
z-index:10;cursor:zoom-out}
"""

def _nobreak(text: str) -> str:
    return html.escape(text).replace("-", "&#8209;")


_TILE_JS = "this.classList.toggle('big')"


def _html_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], sum_from: int, row_cls: str = "sum"
) -> str:
    e = html.escape
    # headers wrap at spaces only: a non-breaking hyphen keeps "ADD(-S)" and "AR_MSSD" whole
    out = ["<table><tr>" + "".join(f"<th>{_nobreak(h)}</th>" for h in header) + "</tr>"]
    for i, r in enumerate(rows):
        cls = f" class='{row_cls}'" if i >= sum_from else ""
        out.append(
            f"<tr{cls}><td>{e(r[0])}</td>" + "".join(f"<td class='n'>{e(c)}</td>" for c in r[1:]) + "</tr>"
        )
    out.append("</table>")
    return "\n".join(out)


def render_html(
    title: str,
    metrics: Mapping[str, Any],
    history: Sequence[Mapping[str, Any]] = (),
    figures: Mapping[str, Path] | None = None,
    info: Mapping[str, Any] | None = None,
    targets: Sequence[Target] = DEMO_TARGETS,
    intro: str = "",
    facts: Mapping[str, Any] | None = None,
    references: Sequence[Mapping[str, Any]] = (),
    tiles: Sequence[Path] = (),
) -> str:
    """The self-contained HTML report; ``figures`` maps captions to PNG files and ``tiles`` are
    overlay PNGs shown two per row (click to enlarge); every image is embedded."""
    e = html.escape
    s = _sections(metrics, history, info or {}, targets, facts or {}, references)
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
           f"<style>{_CSS}</style></head><body>", f"<h1>{e(title)}</h1>"]  # fmt: skip
    if intro:
        out.append(f"<p>{e(intro)}</p>")
    if s["facts"]:
        out.append("<h2>This run</h2><table>")
        out += [f"<tr><th>{e(str(k))}</th><td>{e(_fmt_info(v))}</td></tr>" for k, v in s["facts"].items()]
        out.append("</table>")
    out.append("<h2>Results</h2>")
    out.append(_html_table(s["header"], s["rows"], len(s["rows"]) - 2))
    out.append(f"<p class='legend'>{e(TABLE_LEGEND)}</p>")
    note = _sym_note(metrics)
    if note:
        out.append(f"<p class='legend'>{e(note)}</p>")
    if s["ref"] is not None:
        header, rows = s["ref"]
        first_ref = 1 if rows and rows[0][0] == "this run" else 0
        out.append("<h2>For reference</h2>")
        out.append(_html_table(header, rows, first_ref, "ref"))
        out.append(f"<p class='legend'>{e(REFERENCE_LEGEND)}</p>")
    if s["checks"]:
        out.append(
            "<h2>Quality targets of the demo</h2><table><tr><th>target</th><th>value</th><th>required</th>"
            "<th></th></tr>"
        )
        for t, v, ok in s["checks"]:
            verdict = "<span class='pass'>PASS</span>" if ok else "<span class='fail'>FAIL</span>"
            out.append(
                f"<tr><td>{e(t.label)}</td><td class='n'>{_cell(v, '.1f')}</td>"
                f"<td class='n'>&ge; {t.threshold:g}</td><td>{verdict}</td></tr>"
            )
        out.append("</table>")
    if tiles:
        out.append(
            f"<h2>Predictions</h2><p class='legend'>{e(OVERLAY_CAPTION)} Click an image to enlarge it.</p>"
        )
        out.append("<div class='tiles'>")
        out += [f"<img alt='{e(Path(p).stem)}' title='{e(Path(p).stem)}' src='{_data_uri(Path(p))}' "
                f"onclick=\"{_TILE_JS}\">" for p in tiles]  # fmt: skip
        out.append("</div>")
    if s["curve"]:
        out.append("<h2>Learning curve (validation subset)</h2><table><tr><th>minutes</th><th>step</th>"
                   "<th>ADD(-S) 0.1d</th><th>AUC ADD-S</th></tr>")  # fmt: skip
        for r in s["curve"]:
            out.append(
                f"<tr><td class='n'>{_cell(r['minutes'], '.1f')}</td><td class='n'>{r['step']}</td>"
                f"<td class='n'>{_cell(r['add_or_adds_recall_0.1d'], '.1f')}</td>"
                f"<td class='n'>{_cell(r['auc_adds_vocap'], '.1f')}</td></tr>"
            )
        out.append("</table>")
    for caption, p in (figures or {}).items():
        out.append(f"<figure><img alt='{e(caption)}' src='{_data_uri(Path(p))}'><figcaption>{e(caption)}"
                   "</figcaption></figure>")  # fmt: skip
    if s["info"]:
        out.append("<h2>Run details</h2><table>")
        out += [f"<tr><th>{e(str(k))}</th><td>{e(_fmt_info(v))}</td></tr>" for k, v in s["info"].items()]
        out.append("</table>")
    out.append("</body></html>\n")
    return "\n".join(out)


def write_report(
    out_dir: str | os.PathLike[str],
    metrics: Mapping[str, Any],
    history: Sequence[Mapping[str, Any]] = (),
    figures: Mapping[str, str | os.PathLike[str]] | None = None,
    overlays: Sequence[str | os.PathLike[str]] = (),
    info: Mapping[str, Any] | None = None,
    title: str = "SEMPose report",
    targets: Sequence[Target] = DEMO_TARGETS,
    intro: str = "",
    overlay_labels: Sequence[str] | None = None,
    facts: Mapping[str, Any] | None = None,
    references: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Path]:
    """Writes ``report.md``, ``report.html`` and the figures it makes itself (``training.png``
    from ``history``, ``overlays.png`` from ``overlays``) into ``out_dir``.

    ``facts``: the "This run" table (e.g. :func:`machine_facts` plus steps and s/step; a
    ``"training steps"`` entry also fills the steps of the reference table's first row).
    ``references``: rows of the reference table (e.g. :data:`DEMO_REFERENCE` +
    :data:`PAPER_REFERENCE`), after the run's own ALL row. ``overlays``: PNGs, tiled two per row
    into ``overlays.png`` for the markdown and shown as separate click-to-enlarge tiles in the
    HTML. Returns ``{"md", "html", "training"?, "overlays"?}`` paths. Missing figure files raise
    InvalidInputError naming the file."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    figs: dict[str, Path] = {}
    for caption, p in (figures or {}).items():
        p = Path(p)
        if not p.is_file():
            raise InvalidInputError(f"report figure {caption!r}: file not found: {p}")
        figs[caption] = p
    for p in overlays:
        if not Path(p).is_file():
            raise InvalidInputError(f"report overlay: file not found: {p}")
    training = plot_training(history, out / "training.png") if history else None
    md_figs: dict[str, Path] = {}
    html_figs: dict[str, Path] = {}
    grid = (
        overlay_grid(overlays, out / "overlays.png", cols=2, cell_width=640, labels=overlay_labels)
        if overlays
        else None
    )
    if grid is not None:
        md_figs["Predictions. " + OVERLAY_CAPTION] = grid
        paths["overlays"] = grid
    if training is not None:
        md_figs["Training loss and validation accuracy"] = training
        html_figs["Training loss and validation accuracy"] = training
        paths["training"] = training
    md_figs.update(figs)
    html_figs.update(figs)
    links = {c: Path(os.path.relpath(p.resolve(), out.resolve())).as_posix() for c, p in md_figs.items()}
    paths["md"] = atomic.write(
        out / "report.md",
        render_markdown(title, metrics, history, links, info, targets, intro, facts, references) + "\n",
    )
    paths["html"] = atomic.write(
        out / "report.html",
        render_html(
            title, metrics, history, html_figs, info, targets, intro, facts, references,
            [Path(p) for p in overlays],
        ),
    )  # fmt: skip
    return paths


__all__ = [
    "DEMO_REFERENCE",
    "DEMO_TARGETS",
    "PAPER_REFERENCE",
    "REFERENCE_COLUMNS",
    "PAPER_COLUMNS",
    "TABLE_LEGEND",
    "Target",
    "learning_curve",
    "machine_facts",
    "markdown_table",
    "overlay_grid",
    "plot_training",
    "reference_table",
    "render_html",
    "render_markdown",
    "results_table",
    "software_facts",
    "target_checks",
    "text_table",
    "write_report",
]
