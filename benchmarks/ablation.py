"""The paper's ablation table (rows A0, B0, C0, C1, C2, D0, E0) on our own occlusion-heavy synthetic
data: every row trained under the same **CPU-time** budget with several seeds, evaluated on the
held-out test split (docs/ablation.md explains the data, the budget and the results).

    python benchmarks/ablation.py --out runs/ablation --docs docs

Stages (every one is reused on a rerun when its settings are unchanged):

1. **data**: ``sempose synth`` into ``<out>/data`` (:data:`DATA`: 5 objects, two symmetric and
   three asymmetric, 4-7 per image clustered tightly around one centre, so that most objects are
   partly occluded) and ``sempose preprocess`` (the visibility cache of the training split).
   ``<out>/data/ablation_synth.json`` records the settings.
2. **runs**: one subprocess per (row, seed), ``--parallel`` (default 2) at a time, each with one
   torch thread and one loader worker (:data:`BASE_CONFIG`: the demo's recipe, sempose-r18-cpu at
   160x120, plus the row's ``model_overrides.ablations``). A run trains until the trainer process
   has used ``--cpu-minutes`` of CPU time (``time.process_time``, validation excluded); the
   learning rate follows the OneCycle shape as a function of that CPU time. It then predicts the
   whole test split and evaluates it (BOP protocol, :class:`sempose.evaluation.Evaluator`).
   ``<out>/runs/<row>-s<seed>/result.json`` marks a finished run; a run whose spec changed, or
   that was interrupted, is trained again from scratch.
3. **table**: ``<out>/ablation.json`` (every run: config, seed, steps, CPU/wall time, metrics,
   learning curve) and ``<out>/ablation.md`` (per row: mean ± spread over seeds of AUC ADD-S,
   AUC ADD(-S), mean te (cm), mean re (deg) and ADD(-S) 0.1d, the paper's numbers, the change
   against A0 and whether it exceeds the seed spread), ``<out>/ablation_curves.png``; copied into
   ``--docs`` when given, after every finished run.

Why CPU time and not the usual equal wall-clock time: the 2-core machine is shared
with other jobs whose load changes by the minute, so equal wall time would give the rows unequal
compute (a row trained while the machine is busy would get half the steps of one trained while it
is quiet). The CPU time of the training process measures the compute a row received no matter how
busy the machine is; it keeps what the wall-clock rule is for (a cheaper design, e.g. the plain FPN
of B0 or the simple heads of D0, gets more steps in the same budget), and on an idle machine with
one thread per training the two are the same.

``--extra-seeds N`` adds seeds (up to N per row) for the rows whose change against A0 is within
the seed spread of the first seeds: a third seed tells a small effect from noise where two cannot.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

#: Rows of the paper's Table (Sec. 4.3) in its order; each is a ``model_overrides.ablations`` entry
#: (:data:`sempose.model.config.ABLATIONS`), A0 being the full model.
ROWS: dict[str, str] = {
    "A0": "full SEMPose",
    "B0": "no texture-shape fusion (plain FPN)",
    "C0": "quaternion rotation (2 acos loss)",
    "C1": "direct translation",
    "C2": "joint translation loss",
    "D0": "simple pose heads",
    "E0": "centre sampling",
}

#: Control runs (not rows of the paper's table; run with ``--rows A0g``): A0 with the paper's
#: geodesic rotation loss instead of this study's chordal loss, the loss that C0's quaternion
#: angle loss resembles, to separate C0's representation from its loss.
CONTROLS: dict[str, tuple[str, dict[str, Any]]] = {
    "A0g": ("full SEMPose, geodesic rotation loss", {"loss": {"rotation_loss": "geodesic"}}),
}

#: Every runnable row, the paper's first (the order of tables and plots).
ALL_ROWS: list[str] = [*ROWS, *CONTROLS]

#: The order in which rows get their extra seeds: first the rows with the paper's largest effects
#: against A0, then the rest.
EXTRA_SEED_ORDER = ("D0", "C1", "E0", "B0", "C0", "C2", "A0")

#: The paper's numbers on YCB-V: AUC ADD-S, AUC ADD(-S), mean t error (cm), mean R error (deg).
PAPER: dict[str, tuple[float, float, float, float]] = {
    "A0": (92.2, 85.2, 2.06, 24.52),
    "B0": (85.7, 73.2, 2.67, 52.48),
    "C0": (87.7, 75.3, 2.69, 50.45),
    "C1": (83.3, 67.7, 3.51, 64.91),
    "C2": (91.7, 82.7, 2.15, 27.58),
    "D0": (74.1, 56.7, 5.16, 72.37),
    "E0": (84.2, 70.2, 3.12, 52.64),
}

#: Evaluator keys of the table's columns: (key, header, higher is better).
COLUMNS: tuple[tuple[str, str, bool], ...] = (
    ("auc_adds_vocap", "AUC ADD-S", True),
    ("auc_add_or_adds_vocap", "AUC ADD(-S)", True),
    ("mean_translation_error_cm", "te (cm)", False),
    ("mean_rotation_error_deg", "re (deg)", False),
    ("add_or_adds_recall_0.1d", "ADD(-S) 0.1d", True),
)

#: The study's dataset (``sempose synth`` arguments). Chosen so that occlusion matters (measured on
#: 40 test images of this recipe: ~5 objects per image, 24 % of them with visib_fract < 0.3, 38 %
#: in 0.3-0.7, 38 % above; the demo's 2-5 objects with spread 0.14: 7 % / 29 % / 64 %) while
#: every row can still learn something in a few CPU minutes: the demo's objects, camera, distances
#: and rest poses (the three asymmetric objects carry the rotation rows).
DATA: dict[str, Any] = {
    "train_images": 2000,
    "test_images": 80,
    "seed": 17,
    "object_ids": "1,2,6-8",
    "objects_per_image": "4-7",
    "spread": 0.10,
    "depth": "400-900",
    "rotations": "tabletop",
    "rest_poses": 1,
    "width": 320,
    "height": 240,
    "K": [533.389, 533.7435, 156.49345, 120.65545],
}
OBJECTS = [1, 2, 6, 7, 8]

#: Training config of every run (the demo's recipe, ``sempose.demo.TRAIN_CONFIG`` as of
#: 2026-12-15, copied so that a later change of the demo does not change this study), with one
#: torch thread. ``data.root``, the ablation row, the seed and the amp mode are filled in per run.
BASE_CONFIG: dict[str, Any] = {
    "model": "sempose-r18-cpu",
    "model_overrides": {
        "objects": OBJECTS,
        "input_size": [160, 120],
        "loss": {"symmetric_rotation": True, "rotation_loss": "chordal"},
        "postprocess": {"score_thresh": 0.01},
        "ablations": [],
    },
    "data": {
        "root": None,
        "train": [{"split": "train_pbr", "ratio": 1.0}],
        "val": {"split": "test", "max_images": 24, "batch_size": 8, "score_threshold": 0.01},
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
    "optim": {"lr": 1.0e-3, "weight_decay": 0.05, "warmup_frac": 0.03, "clip_grad_norm": 35.0},
    "schedule": {
        "batch_size": 8,
        "seed": 0,
        "device": "cpu",
        "threads": 1,
        "log_every": 10,
        "val_every": 0,
        "ckpt_every": 0,
        "iterations": 1_000_000,  # the CPU-time budget ends the run
    },
}


def _log(msg: str) -> None:
    print(f"[ablation {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _env() -> dict[str, str]:
    """The environment of the subprocesses: this sempose package first on the path."""
    import sempose

    pkg_parent = str(Path(sempose.__file__).resolve().parent.parent)
    env = dict(os.environ)
    env["PYTHONPATH"] = pkg_parent + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["OMP_NUM_THREADS"] = "1"
    env["MKL_NUM_THREADS"] = "1"
    return env


# ---------------------------------------------------------------------------------------------
# stage 1: data


def synth_command(root: Path, data: Mapping[str, Any], workers: int) -> list[str]:
    return [
        sys.executable, "-m", "sempose.cli", "synth", "--out", str(root),
        "--train-images", str(data["train_images"]), "--test-images", str(data["test_images"]),
        "--seed", str(data["seed"]), "--object-ids", str(data["object_ids"]),
        "--objects-per-image", str(data["objects_per_image"]), "--spread", str(data["spread"]),
        "--depth", str(data["depth"]), "--rotations", str(data["rotations"]),
        "--rest-poses", str(data["rest_poses"]), "--width", str(data["width"]),
        "--height", str(data["height"]), "--K", *[str(k) for k in data["K"]],
        "--workers", str(workers), "--no-progress",
    ]  # fmt: skip


def ensure_data(root: Path, data: Mapping[str, Any], workers: int) -> dict[str, Any]:
    """Generates (``sempose synth``) and preprocesses the dataset unless its marker matches."""
    marker = root / "ablation_synth.json"
    want = dict(data)
    if marker.is_file():
        try:
            have = json.loads(marker.read_text())
        except json.JSONDecodeError:
            have = None
        if have == want:
            _log(f"data: reusing {root}")
            return {"reused": True}
    if root.exists() and any(root.iterdir()):
        if not marker.is_file():
            raise SystemExit(f"error: --data {root} exists, is not empty and was not written by this script")
        _log(f"data: settings changed, regenerating {root}")
        shutil.rmtree(root)
    t0 = time.time()
    cmd = synth_command(root, data, workers)
    _log("data: " + " ".join(cmd[2:]))
    subprocess.run(cmd, check=True, env=_env())
    pre = [sys.executable, "-m", "sempose.cli", "preprocess", "--dataset-root", str(root),
           "--split", "train_pbr", "--workers", str(workers), "--no-progress"]  # fmt: skip
    subprocess.run(pre, check=True, env=_env())
    atomic_write(marker, json.dumps(want, indent=2) + "\n")
    return {"reused": False, "seconds": round(time.time() - t0, 1)}


def occlusion_stats(root: Path, split: str = "test") -> dict[str, float]:
    """Objects per image and the share of GTs with visib_fract < 0.3, in [0.3, 0.7), >= 0.7."""
    v: list[float] = []
    images = 0
    for f in sorted((root / split).glob("*/scene_gt_info.json")):
        for gts in json.loads(f.read_text()).values():
            images += 1
            v += [float(g["visib_fract"]) for g in gts]
    n = max(len(v), 1)
    return {
        "images": images,
        "objects_per_image": round(len(v) / max(images, 1), 2),
        "visib_below_0.3": round(sum(x < 0.3 for x in v) / n, 3),
        "visib_0.3_0.7": round(sum(0.3 <= x < 0.7 for x in v) / n, 3),
        "visib_above_0.7": round(sum(x >= 0.7 for x in v) / n, 3),
    }


# ---------------------------------------------------------------------------------------------
# stage 2: one run (a subprocess: python benchmarks/ablation.py --worker SPEC)


def run_spec(
    row: str, seed: int, root: Path, cpu_minutes: float, val_points: int, max_steps: int | None
) -> dict[str, Any]:
    """What defines a run (compared on reruns)."""
    import torch

    from sempose.device import cpu_has_native_bf16

    cfg = copy.deepcopy(BASE_CONFIG)
    cfg["data"]["root"] = str(root)
    cfg["model_overrides"]["ablations"] = [] if row in ("A0", *CONTROLS) else [row]
    if row in CONTROLS:
        for key, val in CONTROLS[row][1].items():
            cfg["model_overrides"][key] = {**cfg["model_overrides"].get(key, {}), **val}
    cfg["schedule"]["seed"] = int(seed)
    # learning curves on the last training scene, held out of training (never on the test split:
    # docs/design.md, Network, training recipe); data too small for two scenes (the smoke test)
    # draws them from the test split (curves only: the final weights are evaluated, nothing is
    # selected)
    scenes = sorted(int(d.name) for d in (root / "train_pbr").glob("[0-9]*") if d.is_dir())
    if len(scenes) >= 2:
        cfg["data"]["val"].update(split="train_pbr", scenes=[scenes[-1]])
    # bf16 autocast where the CPU computes it natively (AMX / AVX512-BF16), as the demo
    cfg["schedule"]["amp"] = "bf16" if (not torch.cuda.is_available() and cpu_has_native_bf16()) else "none"
    return {
        "row": row,
        "seed": int(seed),
        "cpu_minutes": float(cpu_minutes),
        "val_points": int(val_points),
        "max_steps": max_steps,
        "config": cfg,
    }


class CpuClock:
    """CPU seconds of this process since :meth:`start`, minus the time spent in validation."""

    def __init__(self) -> None:
        self.t0: float | None = None
        self.excluded = 0.0

    def start(self) -> None:
        if self.t0 is None:
            self.t0 = time.process_time()

    def used(self) -> float:
        return 0.0 if self.t0 is None else time.process_time() - self.t0 - self.excluded


class _Adopted:
    """A worker started by an earlier driver (``worker.pid``), polled like a ``Popen``."""

    def __init__(self, pid: int, rdir: Path) -> None:
        self.pid = pid
        self.rdir = rdir
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if _pid_runs(self.pid, self.rdir):
            return None
        self.returncode = 0 if (self.rdir / "result.json").is_file() else 1
        return self.returncode

    def close(self) -> None:
        pass


def _pid_runs(pid: int, rdir: Path) -> bool:
    """Whether ``pid`` is alive and is the worker of ``rdir``."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return False
    return "--worker" in cmdline and rdir.name in cmdline


def _live_worker(rdir: Path) -> _Adopted | None:
    pid_file = rdir / "worker.pid"
    if (rdir / "result.json").is_file() or not pid_file.is_file():
        return None
    try:
        pid = int(pid_file.read_text().strip())
    except ValueError:
        return None
    return _Adopted(pid, rdir) if _pid_runs(pid, rdir) else None


def worker(spec_path: Path) -> int:
    """Trains, predicts and evaluates one run; writes ``result.json`` next to ``spec.json``."""
    import torch

    atomic_write(spec_path.parent / "worker.pid", f"{os.getpid()}\n")

    torch.set_num_threads(1)
    from sempose.data.bop import BopDataset
    from sempose.data.results import Results
    from sempose.evaluation import Evaluator
    from sempose.predict import SEMPose, predict_items, split_items
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    spec = json.loads(spec_path.read_text())
    rdir = spec_path.parent
    tdir = rdir / "train"
    shutil.rmtree(tdir, ignore_errors=True)
    wall0 = time.time()
    budget = 60.0 * float(spec["cpu_minutes"])
    trainer = build_trainer(config_from_dict(spec["config"]), tdir, progress=False)
    clock = CpuClock()
    optim = spec["config"]["optim"]
    peak = float(optim["lr"])
    lo = 1.0 / float(optim.get("div_factor", 25.0))
    end = lo / float(optim.get("final_div_factor", 1.0e4))
    warm = float(optim.get("warmup_frac", 0.0))
    for group in trainer.optimizer.param_groups:
        group["initial_lr"] = peak
        group["lr"] = peak * lo

    def factor(_step: int) -> float:
        # the trainer's OneCycle shape over the CPU-time budget instead of the step count
        f = min(1.0, max(0.0, clock.used() / budget))
        if f < warm:
            return lo + (1.0 - lo) * f / warm
        return 1.0 - (1.0 - end) * (f - warm) / max(1.0 - warm, 1e-9)

    trainer.scheduler = torch.optim.lr_scheduler.LambdaLR(trainer.optimizer, factor)
    curve: list[dict[str, Any]] = []
    inner = trainer.validate_fn
    assert inner is not None

    def timed_validate(model: Any, step: int) -> dict[str, Any]:
        c0 = time.process_time()
        m = dict(inner(model, step))
        clock.excluded += time.process_time() - c0
        m["cpu_min"] = round(clock.used() / 60.0, 3)
        m["wall_min"] = round((time.time() - wall0) / 60.0, 3)
        curve.append(
            {"step": step, **{k: m.get(k) for k in ("cpu_min", "wall_min", *(c[0] for c in COLUMNS))}}
        )
        return m

    trainer.validate_fn = timed_validate
    inner_step = trainer.step_fn
    next_val = [budget / max(1, spec["val_points"])]
    max_steps = spec.get("max_steps")

    def step_fn(model: Any, batch: Any, device: torch.device) -> Any:
        clock.start()
        used = clock.used()
        if used >= budget or (max_steps is not None and trainer.step + 1 >= max_steps):
            trainer.total_steps = trainer.step + 1  # this is the last step (final validation + save)
        elif used >= next_val[0]:
            next_val[0] += budget / max(1, spec["val_points"])
            with torch.autocast(device_type=device.type, enabled=False):
                trainer.validate()
        return inner_step(model, batch, device)

    trainer.step_fn = step_fn
    result = trainer.fit()
    cpu_train = clock.used()
    wall_train = time.time() - wall0

    # evaluation of the final weights on the held-out test split
    t_eval = time.time()
    ds = BopDataset(spec["config"]["data"]["root"])
    split = ds.split("test")
    ids = split.image_ids
    net = SEMPose.from_checkpoint(tdir / "latest.pt", device="cpu", score_threshold=0.01)
    records = []
    for it, _rgb, _K, dets, dt in predict_items(net, split_items(split, ids), 8, progress=False, raw=True):
        records += [
            {"scene_id": it.scene_id, "im_id": it.im_id, "obj_id": d.obj_id, "score": d.score,
             "R": d.R, "t": d.t, "time": dt}
            for d in dets
        ]  # fmt: skip
    ev = Evaluator(ds, "test", progress=False)
    res = ev.evaluate(Results.from_records(records), progress=False)
    metrics = res.metrics
    out = {
        "row": spec["row"],
        "seed": spec["seed"],
        "status": result.status,
        "steps": result.step,
        "cpu_min": round(cpu_train / 60.0, 3),
        "wall_min_train": round(wall_train / 60.0, 3),
        "wall_min_eval": round((time.time() - t_eval) / 60.0, 3),
        "s_per_step_cpu": round(cpu_train / max(result.step, 1), 4),
        "cpu_min_process": round(time.process_time() / 60.0, 3),  # all of this process (eval included)
        "overall": {k: v for k, v in metrics["overall"].items() if isinstance(v, int | float)},
        "per_object": {
            str(o): {c[0]: p.get(c[0]) for c in COLUMNS} for o, p in metrics.get("per_object", {}).items()
        },
        "curve": curve,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write(rdir / "result.json", json.dumps(out, indent=2) + "\n")
    for name in ("best.pt",):  # keep latest.pt only (disk)
        (tdir / name).unlink(missing_ok=True)
    return 0


# ---------------------------------------------------------------------------------------------
# stage 3: aggregation


def _stats(values: Sequence[float]) -> tuple[float, float]:
    """Mean and spread (half the range: the seeds lie within mean ± spread)."""
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return float("nan"), float("nan")
    return sum(vals) / len(vals), (max(vals) - min(vals)) / 2.0


def summarize(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per row and column: mean, spread, seeds, the change against A0 and whether it exceeds the
    spread: the row's and A0's seed ranges ``[min, max]`` do not overlap (with 2 seeds each:
    ``|Δ| > spread_row + spread_A0``); ``None`` with fewer than 2 seeds on either side."""
    by_row: dict[str, list[Mapping[str, Any]]] = {}
    for r in results:
        by_row.setdefault(str(r["row"]), []).append(r)
    out: dict[str, Any] = {}
    for row in ROWS:
        rs = by_row.get(row, [])
        if not rs:
            continue
        cols: dict[str, Any] = {}
        for key, _hdr, _hi in COLUMNS:
            m, s = _stats([r["overall"].get(key) for r in rs])
            cols[key] = {"mean": m, "spread": s, "values": [r["overall"].get(key) for r in rs]}
        out[row] = {
            "seeds": sorted(int(r["seed"]) for r in rs),
            "steps": _stats([r["steps"] for r in rs])[0],
            "cpu_min": _stats([r["cpu_min"] for r in rs])[0],
            "columns": cols,
        }
    base = out.get("A0")
    for row, info in out.items():
        for key, _hdr, hi in COLUMNS:
            c = info["columns"][key]
            if base is None or row == "A0":
                c["delta"], c["exceeds"] = None, None
                continue
            b = base["columns"][key]
            d = c["mean"] - b["mean"]
            c["delta"] = d
            mine = [float(v) for v in c["values"] if v is not None]
            ref = [float(v) for v in b["values"] if v is not None]
            disjoint = bool(mine and ref and (max(mine) < min(ref) or min(mine) > max(ref)))
            c["exceeds"] = disjoint if len(mine) > 1 and len(ref) > 1 else None
            # the paper's direction: every row is worse than A0 (lower AUC, higher errors)
            c["paper_way"] = (d < 0) if hi else (d > 0)
    return out


def _fmt(x: Any, f: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, f)


PAPER_KEYS = (
    "auc_adds_vocap",
    "auc_add_or_adds_vocap",
    "mean_translation_error_cm",
    "mean_rotation_error_deg",
)


def markdown(
    summary: Mapping[str, Any], results: Sequence[Mapping[str, Any]], meta: Mapping[str, Any]
) -> str:
    fmts = {"auc_adds_vocap": ".1f", "auc_add_or_adds_vocap": ".1f", "mean_translation_error_cm": ".2f",
            "mean_rotation_error_deg": ".1f", "add_or_adds_recall_0.1d": ".1f"}  # fmt: skip
    lines = [
        "# SEMPose ablation on the occlusion-heavy synthetic set",
        "",
        f"Command: `{meta['command']}`. Budget: {meta['cpu_minutes']:g} CPU-minutes of the training "
        f"process per run (one torch thread; validation excluded), {meta['machine']}. "
        f"Data: {meta['data_desc']}. Evaluated: final weights on all {meta['test_images']} test images "
        "(BOP protocol, targets with visib_fract >= 0.1).",
        "",
        "Each cell: mean ± spread over the seeds (spread = half the range). Paper: the paper's YCB-V "
        "numbers. Δ A0: change of the row's mean against A0's; **bold** when it exceeds the seed "
        "spread (the two rows' seed ranges do not overlap); ✓ / ✗: in / against the paper's "
        "direction (every row of the paper is worse than A0).",
        "",
    ]
    hdr = ["row", "seeds", "steps"]
    for key, name, _ in COLUMNS:
        hdr += [name] + (["paper"] if key in PAPER_KEYS else []) + ["Δ A0"]
    lines += ["| " + " | ".join(hdr) + " |", "|" + "|".join(["---"] + ["---:"] * (len(hdr) - 1)) + "|"]
    for row, info in summary.items():
        cells = [f"{row} ({ROWS[row]})", str(len(info["seeds"])), f"{info['steps']:.0f}"]
        for key, _name, _ in COLUMNS:
            c = info["columns"][key]
            f = fmts[key]
            cells.append(f"{_fmt(c['mean'], f)} ± {_fmt(c['spread'], f)}")
            if key in PAPER_KEYS:
                cells.append(_fmt(PAPER[row][PAPER_KEYS.index(key)], f))
            if c.get("delta") is None:
                cells.append("")
            else:
                d = f"{c['delta']:+{f}}"
                mark = "✓" if c["paper_way"] else "✗"
                cells.append((f"**{d}**" if c["exceeds"] else d) + " " + mark)
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Every run", "", "| row | seed | steps | CPU min | wall min (train) | s/step (CPU) | "
              + " | ".join(c[1] for c in COLUMNS) + " |", "|---|---:|---:|---:|---:|---:|"
              + "---:|" * len(COLUMNS)]  # fmt: skip
    for r in sorted(results, key=lambda r: (ALL_ROWS.index(r["row"]), r["seed"])):
        lines.append(
            f"| {r['row']} | {r['seed']} | {r['steps']} | {r['cpu_min']:.2f} | {r['wall_min_train']:.1f} | "
            f"{r['s_per_step_cpu']:.3f} | "
            + " | ".join(_fmt(r["overall"].get(k), fmts[k]) for k, _, _ in COLUMNS)
            + " |"
        )
    lines.append("")
    return "\n".join(lines)


def short_table(summary: Mapping[str, Any]) -> str:
    """The README's table: per row seeds, steps, the four paper columns as mean ± spread (paper),
    and the change of AUC ADD-S against A0 with whether it exceeds the seed spread."""
    fmts = (".1f", ".1f", ".2f", ".1f")
    lines = [
        "| row | seeds | steps | AUC ADD-S (paper) | AUC ADD(-S) (paper) | te (cm) (paper) | re (°) (paper) "
        "| Δ AUC ADD-S vs A0 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row, info in summary.items():
        cells = [row, str(len(info["seeds"])), f"{info['steps']:.0f}"]
        for key, f in zip(PAPER_KEYS, fmts, strict=True):
            c = info["columns"][key]
            paper = PAPER[row][PAPER_KEYS.index(key)]
            cells.append(f"{_fmt(c['mean'], f)} ± {_fmt(c['spread'], f)} ({_fmt(paper, f)})")
        c = info["columns"]["auc_adds_vocap"]
        if row == "A0" or c.get("delta") is None:
            cells.append("—")
        elif c["exceeds"] is None:
            cells.append(f"{c['delta']:+.1f} (1 seed)")
        elif c["exceeds"]:
            way = "the paper's way" if c["paper_way"] else "against the paper"
            cells.append(f"**{c['delta']:+.1f}** (beyond the spread, {way})")
        else:
            cells.append(f"{c['delta']:+.1f} (within the spread)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fill_block(path: Path, name: str, text: str) -> bool:
    """Replace what lies between ``<!-- NAME -->`` and ``<!-- /NAME -->`` in ``path`` (a docs page
    or the README) by ``text``; False (and nothing written) when the markers are missing."""
    if not path.is_file():
        return False
    doc = path.read_text()
    start, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    i, j = doc.find(start), doc.find(end)
    if i < 0 or j < i:
        return False
    atomic_write(path, doc[: i + len(start)] + "\n" + text.strip("\n") + "\n" + doc[j:])
    return True


def train_losses(run_dir: Path) -> list[tuple[int, float]]:
    """``(step, loss)`` of the training log of a run (every ``log_every`` steps)."""
    path = run_dir / "train" / "metrics.jsonl"
    out: list[tuple[int, float]] = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if r.get("kind") == "train" and isinstance(r.get("loss"), int | float):
                out.append((int(r["step"]), float(r["loss"])))
    return out


def plot_curves(results: Sequence[Mapping[str, Any]], path: Path, runs_dir: Path | None = None) -> None:
    """Training loss, and AUC ADD-S / ADD(-S) 0.1d on the validation subset, against training CPU
    minutes, one line per run (steps are mapped to CPU minutes by the run's mean CPU s/step)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    colors = {row: f"C{i}" for i, row in enumerate(ALL_ROWS)}
    for r in sorted(results, key=lambda r: (ALL_ROWS.index(r["row"]), r["seed"])):
        first = r["seed"] == min(q["seed"] for q in results if q["row"] == r["row"])
        label = r["row"] if first else None
        if runs_dir is not None:
            losses = train_losses(runs_dir / f"{r['row']}-s{r['seed']}")
            if losses:
                per = float(r["s_per_step_cpu"]) / 60.0
                axes[0].plot([s * per for s, _ in losses], [v for _, v in losses], color=colors[r["row"]],
                             lw=1, alpha=0.8, label=label)  # fmt: skip
        pts = [p for p in r.get("curve", []) if p.get("cpu_min") is not None]
        x = [p["cpu_min"] for p in pts]
        for ax, key in zip(axes[1:], ("auc_adds_vocap", "add_or_adds_recall_0.1d"), strict=True):
            y = [p.get(key) if p.get(key) is not None else float("nan") for p in pts]
            ax.plot(x, y, color=colors[r["row"]], marker="o", lw=1, label=label)
    names = ("training loss", "AUC ADD-S (VOCap), validation", "ADD(-S) 0.1d (%), validation")
    for ax, name in zip(axes, names, strict=True):
        ax.set_xlabel("training CPU minutes")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[1].legend(ncol=2, fontsize=8)
    fig.suptitle("Ablation runs (one line per seed; validation during training on 24 images of a held-out "
                 "training scene)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def write_outputs(
    out: Path,
    docs: Path | None,
    results: list[dict[str, Any]],
    meta: dict[str, Any],
    readme: Path | None = None,
) -> None:
    summary = summarize(results)
    specs = {}
    for r in results:
        sp = out / "runs" / f"{r['row']}-s{r['seed']}" / "spec.json"
        specs[f"{r['row']}-s{r['seed']}"] = json.loads(sp.read_text())["config"] if sp.is_file() else None
    data = {"meta": meta, "paper": PAPER, "summary": summary,
            "runs": [{**r, "config": specs.get(f"{r['row']}-s{r['seed']}")} for r in results]}  # fmt: skip
    text = json.dumps(data, indent=1, default=str) + "\n"
    md = markdown(summary, results, meta)
    atomic_write(out / "ablation.json", text)
    atomic_write(out / "ablation.md", md)
    plot_curves(results, out / "ablation_curves.png", out / "runs")
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        atomic_write(docs / "ablation.json", text)
        atomic_write(docs / "ablation_table.md", md)
        shutil.copyfile(out / "ablation_curves.png", docs / ".ablation_curves.tmp.png")
        os.replace(docs / ".ablation_curves.tmp.png", docs / "ablation_curves.png")
        # the full table inside docs/ablation.md (everything after its title line)
        table = md.split("\n", 2)[2].replace("\n## Every run", "\n### Every run")
        fill_block(docs / "ablation.md", "TABLE", table)
    if readme is not None and not fill_block(readme, "ABLATION_SHORT", short_table(summary)):
        _log(f"{readme}: no <!-- ABLATION_SHORT --> block, README not updated")


# ---------------------------------------------------------------------------------------------
# the driver


def _parse_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", default="runs/ablation", help="output folder (default runs/ablation)")
    p.add_argument("--data", default=None, help="dataset folder (default <out>/data)")
    p.add_argument(
        "--docs", default=None,
        help="also copy ablation.json / ablation_table.md / the curves here, and fill the table of "
        "DOCS/ablation.md",
    )  # fmt: skip
    p.add_argument(
        "--readme", default=None, help="also fill the <!-- ABLATION_SHORT --> table of this README"
    )
    p.add_argument("--rows", default=",".join(ROWS), help="rows to run (default all: " + ",".join(ROWS) + ")")
    p.add_argument("--seeds", type=int, default=2, help="seeds per row (default 2: seeds 0, 1)")
    p.add_argument("--extra-seeds", type=int, default=3, metavar="N",
                   help="then up to N seeds for the rows whose AUC ADD-S change against A0 is within "
                   "the spread (default 3; 0: none)")  # fmt: skip
    p.add_argument(
        "--cpu-minutes", type=float, default=7.0, help="training budget per run, CPU minutes (default 7)"
    )
    p.add_argument("--parallel", type=int, default=2, help="runs at a time (default 2)")
    p.add_argument(
        "--val-points", type=int, default=4, help="validations per run (learning curve; default 4)"
    )
    p.add_argument(
        "--max-steps", type=int, default=None, help="stop each run after this many steps (smoke tests)"
    )
    p.add_argument("--train-images", type=int, default=DATA["train_images"])
    p.add_argument("--test-images", type=int, default=DATA["test_images"])
    p.add_argument("--workers", type=int, default=2, help="processes for the data generation (default 2)")
    p.add_argument("--data-only", action="store_true", help="generate the dataset and stop")
    p.add_argument(
        "--report", action="store_true",
        help="train nothing: rewrite the outputs from the finished runs of these settings",
    )  # fmt: skip
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(Path(args.worker))
    rows = _parse_list(args.rows)
    bad = [r for r in rows if r not in ROWS and r not in CONTROLS]
    if bad:
        p.error(f"--rows: unknown rows {bad}; expected some of {list(ROWS)}")
    if args.seeds < 1 or args.parallel < 1 or not args.cpu_minutes > 0 or args.val_points < 1:
        p.error("--seeds, --parallel, --val-points must be >= 1 and --cpu-minutes > 0")
    out = Path(args.out)
    root = Path(args.data) if args.data else out / "data"
    data = {**DATA, "train_images": args.train_images, "test_images": args.test_images}
    info = ensure_data(root, data, args.workers)
    occl = occlusion_stats(root)
    _log(f"data: {occl}")
    if args.data_only:
        return 0
    docs = Path(args.docs) if args.docs else None
    readme = Path(args.readme) if args.readme else None
    cmd = "python benchmarks/ablation.py " + " ".join(
        a for a in (argv if argv is not None else sys.argv[1:]) if a != "--report"
    )
    meta = {
        "command": cmd.strip(),
        "cpu_minutes": args.cpu_minutes,
        "machine": machine(),
        "data": data,
        "data_stats": occl,
        "data_generation": info,
        "test_images": data["test_images"],
        "data_desc": (
            f"`sempose synth` {data['train_images']} train_pbr + {data['test_images']} test images "
            f"{data['width']}x{data['height']}, objects {data['object_ids']}, "
            f"{data['objects_per_image']} per image, "
            f"spread {data['spread']}, depth {data['depth']} mm, tabletop rest poses; test split: "
            f"{occl['objects_per_image']} objects per image, visib_fract <0.3 / 0.3-0.7 / >=0.7: "
            f"{100 * occl['visib_below_0.3']:.0f} / {100 * occl['visib_0.3_0.7']:.0f} / "
            f"{100 * occl['visib_above_0.7']:.0f} %"
        ),
    }
    results: list[dict[str, Any]] = []
    queue: list[tuple[str, int]] = [(r, s) for s in range(args.seeds) for r in rows]

    def prepared(row: str, seed: int) -> tuple[Path, bool]:
        """Writes the spec; True when a finished result with the same spec is there."""
        rdir = out / "runs" / f"{row}-s{seed}"
        spec = run_spec(row, seed, root.resolve(), args.cpu_minutes, args.val_points, args.max_steps)
        sp = rdir / "spec.json"
        if sp.is_file() and (rdir / "result.json").is_file():
            try:
                if json.loads(sp.read_text()) == spec:
                    return rdir, True
            except json.JSONDecodeError:
                pass
        (rdir / "result.json").unlink(missing_ok=True)
        atomic_write(sp, json.dumps(spec, indent=2) + "\n")
        return rdir, False

    running: list[tuple[str, int, Path, subprocess.Popen[bytes], Any]] = []
    failed: list[str] = []
    extra_done = args.extra_seeds <= args.seeds
    if args.report:
        queue += [(r, s) for s in range(args.seeds, max(args.seeds, args.extra_seeds)) for r in rows]
        for row, seed in queue:
            rdir = out / "runs" / f"{row}-s{seed}"
            spec = run_spec(row, seed, root.resolve(), args.cpu_minutes, args.val_points, args.max_steps)
            sp, rp = rdir / "spec.json", rdir / "result.json"
            if sp.is_file() and rp.is_file() and json.loads(sp.read_text()) == spec:
                results.append(json.loads(rp.read_text()))
        if results:
            write_outputs(out, docs, results, meta, readme)
        _log(f"report: {len(results)} finished runs")
        return 0 if results else 1
    while queue or running:
        while queue and len(running) < args.parallel:
            row, seed = queue.pop(0)
            live = _live_worker(out / "runs" / f"{row}-s{seed}")
            if live is not None:  # a worker of an earlier driver is still training it: wait for it
                _log(f"{row} seed {seed}: adopting the running worker {live.pid}")
                running.append((row, seed, out / "runs" / f"{row}-s{seed}", live, live))  # type: ignore[arg-type]
                continue
            rdir, done = prepared(row, seed)
            if done:
                _log(f"{row} seed {seed}: reusing {rdir / 'result.json'}")
                results.append(json.loads((rdir / "result.json").read_text()))
                continue
            log = open(rdir / "log.txt", "wb")  # noqa: SIM115 - closed when the run ends
            cmd_w = [sys.executable, str(Path(__file__).resolve()), "--worker", str(rdir / "spec.json")]
            _log(f"{row} seed {seed}: training ({args.cpu_minutes:g} CPU-min) -> {rdir}")
            proc = subprocess.Popen(cmd_w, stdout=log, stderr=subprocess.STDOUT, env=_env())
            running.append((row, seed, rdir, proc, log))
        if results and not running:
            write_outputs(out, docs, results, meta, readme)
        if running:
            time.sleep(2.0)
        for item in list(running):
            row, seed, rdir, proc, log = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log.close()
            if proc.returncode == 0 and (rdir / "result.json").is_file():
                r = json.loads((rdir / "result.json").read_text())
                results.append(r)
                o = r["overall"]
                _log(f"{row} seed {seed}: {r['steps']} steps, AUC ADD-S {o.get('auc_adds_vocap')}, "
                     f"ADD(-S) {o.get('add_or_adds_recall_0.1d')}")  # fmt: skip
                write_outputs(out, docs, results, meta, readme)
            else:
                failed.append(f"{row}-s{seed}")
                _log(f"{row} seed {seed}: FAILED (rc {proc.returncode}), see {rdir / 'log.txt'}")
        if not queue and not running and not extra_done:
            extra_done = True
            summary = summarize(results)
            for row in sorted(rows, key=EXTRA_SEED_ORDER.index):
                c = summary.get(row, {}).get("columns", {}).get("auc_adds_vocap", {})
                if row != "A0" and c.get("exceeds") is False:
                    queue += [(row, s) for s in range(args.seeds, args.extra_seeds)]
            if queue:
                _log(f"extra seeds for {sorted({r for r, _ in queue})}")
    if results:
        write_outputs(out, docs, results, meta, readme)
    if failed:
        _log(f"failed runs: {failed}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
