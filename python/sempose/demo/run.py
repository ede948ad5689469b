"""The demo's orchestration (:func:`run_demo`) and its report (:func:`write_demo_report`:
``report.md`` / ``report.html``)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sempose.demo.config import DEMO_HEIGHT, DEMO_WIDTH, DemoConfig, DemoResult, images_per_scene, object_ids
from sempose.demo.load import LoadMonitor, describe, process_started
from sempose.demo.planning import read_jsonl, step_counts
from sempose.demo.report import (
    DEMO_REFERENCE,
    DEMO_TARGETS,
    PAPER_REFERENCE,
    machine_facts,
    results_table,
    target_checks,
    text_table,
)
from sempose.demo.report import write_report as write_run_report
from sempose.demo.stages import State, evaluate, make_data, predict, train


def _fmt_s(s: float | None) -> str:
    return "-" if s is None else f"{s / 60:.1f} min" if s >= 90 else f"{s:.0f} s"


#: Seconds of stages 4-6 after training: ``TAIL_FIXED_S`` plus ``TAIL_PER_IMAGE`` x (seconds per
#: image of a validation) x test images (prediction with overlays, evaluation, report, and the
#: process's exit). Measured on a 2-core EPYC whose other jobs took 1.4-1.5 of its cores: a
#: validation of 24 images 2.5-3.3 s, prediction of the 100 test images 18.6-22.4 s, evaluation
#: 2.9-3.0 s, report 2.1 s, exit ~6 s (1.3-1.5 x the validation's time per image, plus ~11 s).
#: With 12 s here, the whole command took 15.16 min of 15.
TAIL_FIXED_S = 20.0
TAIL_PER_IMAGE = 1.5
#: A process younger than this when :func:`run_demo` starts is ``sempose demo``'s own: its start
#: (imports) counts against the budget.
STARTUP_S = 60.0


def run_demo(cfg: DemoConfig | None = None) -> DemoResult:
    """Runs (or resumes) the whole chain; see the module docstring."""
    cfg = cfg or DemoConfig()
    cfg.check()
    t0 = time.time()
    born = process_started()
    if born is not None and 0.0 <= t0 - born < STARTUP_S:
        t0 = born  # the command's start (importing torch: seconds) is part of the chain
    deadline = t0 + 60.0 * cfg.minutes
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(cfg.data_root) if cfg.data_root is not None else out / "data"
    workers = int(cfg.workers or os.cpu_count() or 1)
    state = State(out / "demo_state.json")
    seconds: dict[str, float] = {}
    monitor = LoadMonitor().start()

    def stage(name: str, fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        monitor.set_stage(name)
        ts = time.time()
        info = fn()
        seconds[name] = time.time() - ts
        prev = state.get(name)
        # a reused stage keeps the time it took when it was done
        keep = float(prev["seconds"]) if info.get("reused") and "seconds" in prev else round(seconds[name], 2)
        state.set(name, seconds=keep, **{k: v for k, v in info.items() if k not in ("metrics", "base")})
        seconds[name] = float(keep)
        return info

    try:
        stage("data", lambda: make_data(cfg, root, workers))

        def do_preprocess() -> dict[str, Any]:
            from sempose.data.bop import BopDataset
            from sempose.labels.cache import preprocess_split

            s = preprocess_split(
                BopDataset(root).split("train_pbr"), "visible_mbd", workers=workers, progress=cfg.progress
            )
            reused = s.get("scenes_done", 0) == 0
            return {"reused": reused, "images": s.get("images", 0), "cache_dir": str(s.get("cache_dir"))}

        stage("preprocess", do_preprocess)
        n_test = cfg.test_images

        def reserve(val_s_per_image: float) -> float:
            return TAIL_FIXED_S + TAIL_PER_IMAGE * val_s_per_image * n_test

        tinfo = stage("train", lambda: train(cfg, root, out, deadline, reserve))
        ckpt = out / "train" / "latest.pt"
        pinfo = stage("predict", lambda: predict(cfg, root, out, ckpt))
        einfo = stage("eval", lambda: evaluate(cfg, root, out, Path(pinfo["csv"])))
        metrics = einfo["metrics"]

        monitor.set_stage("report")
        ts = time.time()
        load = monitor.summary()
        paths = write_demo_report(
            cfg, out, root, metrics, tinfo, seconds, ckpt, Path(pinfo["csv"]), load=load, started=t0
        )
        seconds["report"] = time.time() - ts
    finally:
        monitor.stop()
    load = monitor.summary()
    state.set("chain", seconds=round(time.time() - t0, 2), budget_s=60.0 * cfg.minutes, load=load)
    header, rows = results_table(metrics)
    checks = [(t.label, v, t.threshold, ok) for t, v, ok in target_checks(metrics, DEMO_TARGETS)]
    return DemoResult(
        metrics=metrics,
        table=text_table(header, rows),
        checks=checks,
        paths={**paths, "metrics": out / "eval" / "metrics.json", "checkpoint": ckpt},
        seconds=seconds,
        train={k: v for k, v in tinfo.items() if k != "base"},
    )


def training_lines(
    tinfo: dict[str, Any], train_dir: Path, load: dict[str, Any] | None = None
) -> dict[str, str]:
    """The report's lines on the training: steps made and planned (:func:`step_counts`, the
    numbers ``sempose info`` prints), the machine load while it ran, the thread count and where
    the learning curve comes from."""
    counts = step_counts(train_dir) or {}
    made = counts.get("made", tinfo.get("step"))
    planned = counts.get("planned", tinfo.get("iterations"))
    expected = counts.get("expected")
    bs = tinfo["base"]["schedule"]["batch_size"]
    steps = f"{made} of batch {bs}, {planned} planned by the timing run"
    if expected is not None and expected != planned:
        steps += f" (re-planned to {expected} as the run measured its speed)"
    train_load = (load or {}).get("train")
    share = made / planned if isinstance(made, int) and isinstance(planned, int) and planned > 0 else None
    busy = bool(train_load and train_load.get("busy"))
    if share is not None and share < 0.8:
        steps += f"; the machine was busy: {share:.0%} of the planned steps were made"
    elif busy:
        steps += "; the machine was busy during training"
    decisions = [d for d in tinfo.get("thread_decisions") or [] if d.get("median_s")]
    threads = tinfo.get("threads") or tinfo["base"]["schedule"].get("threads") or _torch_threads()
    thread_text = str(threads)
    if decisions:
        last = decisions[-1]
        timed = ", ".join(f"{k}: {float(v):.2f} s" for k, v in last["median_s"].items())
        thread_text += f" (chosen by measurement, median s/step {timed}; {len(decisions)} trial(s))"
    elif tinfo.get("thread_decisions"):
        thread_text += " (chosen by the timing run)"
    return {
        "training steps": steps,
        "machine load (training)": describe(train_load),
        "torch threads (training)": thread_text,
        "learning curve": str(tinfo.get("validation") or "-"),
    }


def write_demo_report(
    cfg: DemoConfig,
    out: Path,
    root: Path,
    metrics: dict[str, Any],
    tinfo: dict[str, Any],
    seconds: dict[str, float],
    ckpt: Path,
    csv: Path,
    load: dict[str, Any] | None = None,
    started: float | None = None,
) -> dict[str, Path]:
    """``<out>/report.md`` and ``report.html`` of a finished chain: settings, per-stage times,
    the machine's load (``load``: :meth:`sempose.demo.load.LoadMonitor.summary`), learning
    curve, accuracy–threshold curves and a selection of overlays; returns their paths.
    ``started``: the chain's start (wall time) for the time used."""
    history = read_jsonl(out / "train" / "metrics.jsonl")
    from sempose.overlay import write_evaluated_overlays

    # GT and the scored estimates, coloured right / wrong (the predict overlays have no GT)
    picked = write_evaluated_overlays(
        root, "test", csv, out / "report_overlays", max_images=cfg.overlay_images
    )
    total = sum(seconds.values())
    probe = tinfo.get("probe", {})
    lines = training_lines(tinfo, out / "train", load)
    info = {
        "command": "sempose demo "
        + f"--minutes {cfg.minutes:g} --out {out}"
        + "".join(f" --set {o}" for o in cfg.overrides),
        "budget": f"{cfg.minutes:g} min",
        "dataset": f"{root} ({cfg.train_images} train_pbr + {cfg.test_images} test images, "
        f"objects {','.join(map(str, object_ids(cfg.objects)))}, "
        f"{cfg.objects_per_image[0]}-{cfg.objects_per_image[1]} per image at "
        f"{cfg.depth_mm[0]:g}-{cfg.depth_mm[1]:g} mm, {cfg.rotations} poses"
        + (
            f" ({cfg.rest_poses} rest pose{'s' if cfg.rest_poses > 1 else ''} per object)"
            if cfg.rotations == "tabletop" and cfg.rest_poses
            else ""
        )
        + f", {DEMO_WIDTH}x{DEMO_HEIGHT}, {images_per_scene(cfg)} images per scene, seed {cfg.seed})",
        "model": f"{tinfo['base']['model']} (input {tinfo['base']['model_overrides'].get('input_size')})",
        "training": f"{lines['training steps']}, in {tinfo.get('minutes_done', float('nan')):.1f} min, "
        f"wall-clock learning-rate schedule, status {tinfo.get('status')}",
        "learning curve (validation during training)": lines["learning curve"],
        "timing run": f"{probe.get('step_s', float('nan')):.2f} s/step, "
        f"{probe.get('val_s', float('nan')):.1f} s/validation",
        "evaluated checkpoint": str(ckpt),
        "time: data": _fmt_s(seconds.get("data")),
        "time: visibility cache": _fmt_s(seconds.get("preprocess")),
        "time: training (incl. timing run)": _fmt_s(seconds.get("train")),
        "time: predict": _fmt_s(seconds.get("predict")),
        "time: evaluate": _fmt_s(seconds.get("eval")),
        "time: total (stages)": _fmt_s(total),
        "torch threads (report)": _torch_threads(),
    }
    for name in ("data", "preprocess", "train", "predict", "eval"):
        if (load or {}).get(name):
            info[f"load: {name}"] = describe(load[name] if load else None)
    figures = {
        "Accuracy–threshold curves, all test targets (ADD-S and ADD(-S))": out / "eval" / "curve_add.png",
        "ADD(-S) accuracy–threshold per object": out / "eval" / "curve_add_or_adds_per_object.png",
    }
    if (out / "eval" / "curve_mssd_mspd.png").is_file():  # evaluations before the curve have none
        figures["BOP recall against the MSSD and MSPD thresholds"] = out / "eval" / "curve_mssd_mspd.png"
    intro = (
        "SEMPose trained from scratch on the embedded synthetic dataset and evaluated on its held-out "
        "test split (BOP protocol; the test images come from a random stream disjoint from training). "
        f"The learning curve is measured on {lines['learning curve']}."
    )
    steps = tinfo.get("step")
    train_min = float(tinfo.get("minutes_done") or float("nan"))
    amp = str(tinfo["base"]["schedule"].get("amp"))
    used = (
        f"{(time.time() - started) / 60:.1f} min until this report" if started is not None else _fmt_s(total)
    )
    facts = {
        **machine_facts(),
        "training steps": lines["training steps"],
        "training time": f"{train_min:.1f} min"
        + (f", {60 * train_min / steps:.2f} s/step" if isinstance(steps, int) and steps > 0 else ""),
        "machine load (training)": lines["machine load (training)"],
        "precision": {"bf16": "bf16 autocast", "none": "fp32"}.get(amp, amp),
        "torch threads (training)": lines["torch threads (training)"],
        "budget": f"{cfg.minutes:g} min for all stages ({used})",
    }
    paths = write_run_report(
        out, metrics, history, figures, picked, info, title="SEMPose demo report", intro=intro,
        overlay_labels=[p.stem for p in picked], facts=facts,
        references=DEMO_REFERENCE + PAPER_REFERENCE,
    )  # fmt: skip
    return paths


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())
