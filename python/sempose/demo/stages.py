"""The demo's stages: data (:func:`make_data`), training (:func:`train`), prediction
(:func:`predict`) and evaluation (:func:`evaluate`); each is skipped on a rerun when its outputs
are there and were made with the same settings (see :mod:`sempose.demo`)."""

from __future__ import annotations

import copy
import json
import math
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sempose import atomic
from sempose.demo.config import (
    DEMO_HEIGHT,
    DEMO_K,
    DEMO_WIDTH,
    DemoConfig,
    images_per_scene,
    object_ids,
    synth_settings,
    train_config_dict,
)
from sempose.demo.planning import WALL_CLOCK_SLACK, Pacer, plan_steps, probe_timing, wall_clock_scheduler
from sempose.errors import InvalidInputError


def _log(msg: str) -> None:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


class State:
    """``<out>/demo_state.json``: per stage ``{"seconds", ...}``; written atomically."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data: dict[str, Any] = {}
        if path.is_file():
            try:
                self.data = json.loads(path.read_text())
            except json.JSONDecodeError:
                self.data = {}

    def set(self, stage: str, **info: Any) -> None:
        self.data[stage] = info
        atomic.write(self.path, json.dumps(self.data, indent=2, default=str) + "\n")

    def get(self, stage: str) -> dict[str, Any]:
        return dict(self.data.get(stage, {}))


def make_data(cfg: DemoConfig, root: Path, workers: int) -> dict[str, Any]:
    """Generates the dataset unless ``<root>/demo_synth.json`` says it is already there."""
    from sempose.synth import CameraSpec, SceneConfig, SynthConfig, generate

    marker = root / "demo_synth.json"
    want = synth_settings(cfg)
    if marker.is_file() and (root / "train_pbr").is_dir() and (root / "test").is_dir():
        try:
            have = json.loads(marker.read_text())
        except json.JSONDecodeError:
            have = None
        if have == want:
            _log(f"data: reusing {root}")
            return {"reused": True}
    if root.exists() and any(root.iterdir()):
        if not marker.is_file():
            raise InvalidInputError(
                f"data root {root} exists, is not empty and was not written by sempose demo; "
                "pass another --dataset-root folder"
            )
        _log(f"data: settings changed, regenerating {root}")
        for name in ("train_pbr", "test", "cache"):
            shutil.rmtree(root / name, ignore_errors=True)
    lo, hi = cfg.objects_per_image
    synth = SynthConfig(
        train_images=cfg.train_images,
        test_images=cfg.test_images,
        seed=cfg.seed,
        object_ids=tuple(object_ids(cfg.objects)),
        images_per_scene=images_per_scene(cfg),
        workers=workers,
        camera=CameraSpec(DEMO_WIDTH, DEMO_HEIGHT, *DEMO_K),
        scene=SceneConfig(
            min_objects=lo,
            max_objects=hi,
            min_depth=cfg.depth_mm[0],
            max_depth=cfg.depth_mm[1],
            rotations=cfg.rotations,
            rest_poses=cfg.rest_poses,
            border_margin=cfg.border_margin,
        ),
    )
    _log(f"data: generating {cfg.train_images} training + {cfg.test_images} test images into {root}")
    s = generate(root, synth, progress=cfg.progress)
    atomic.write(marker, json.dumps(want, indent=2) + "\n")
    return {"reused": False, "images": dict(s.images), "gts": dict(s.gts), "targets": s.targets}


def train(
    cfg: DemoConfig, root: Path, out: Path, deadline: float, reserve_s: Callable[[float], float]
) -> dict[str, Any]:
    """Stage 3 (see the module docstring); returns the plan and the outcome. ``reserve_s``: the
    seconds stages 4-6 take after training, as a function of the seconds per image of a
    validation (prediction + evaluation of the same network, so the same machine speed)."""
    from sempose import checkpoint as ckpt_io
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    tdir = out / "train"
    plan_path = tdir / "plan.json"
    base = train_config_dict(cfg, root)
    latest = tdir / "latest.pt"
    plan: dict[str, Any] | None = None
    if plan_path.is_file() and latest.is_file() and not cfg.retrain:
        plan = json.loads(plan_path.read_text())
        # the dataset too: data regenerated with other settings under the same root must not be
        # trained on by resuming (or reusing) a model of the old data
        if plan.get("base") != base or plan.get("data") != synth_settings(cfg):
            _log("train: settings changed, training again")
            plan = None
        else:
            step = int(ckpt_io.load(latest).get("step", 0))
            if step >= int(plan["iterations"]) or plan.get("status") in ("finished", "time_limit"):
                _log(f"train: reusing {latest} (step {step}/{plan['iterations']})")
                return {**plan, "reused": True}
            _log(f"train: resuming {latest} at step {step}/{plan['iterations']}")
    resume = latest if plan is not None else None
    val_images = max(1, int(base["data"]["val"]["max_images"]))
    if plan is None:
        shutil.rmtree(tdir, ignore_errors=True)
        _log(f"train: timing run ({cfg.probe_steps} steps + 1 validation)")
        probe = probe_timing(base, out / "train_probe", cfg.probe_steps, cfg.progress)
        # ... and the validation the trainer runs when it stops
        left = deadline - time.time() - reserve_s(probe["val_s"] / val_images) - probe["val_s"]
        if left <= 0:
            raise InvalidInputError(
                f"minutes: the budget is spent before training ({left / 60:.1f} min left after the data, "
                "the timing probe and the time kept for prediction and evaluation); give more minutes"
            )
        sched = plan_steps(
            left, probe["step_s"], probe["val_s"], cfg.val_points, base["schedule"]["ckpt_every"]
        )
        if cfg.max_steps is not None and sched["iterations"] > cfg.max_steps:
            n = max(1, cfg.max_steps)
            sched = {"iterations": n, "val_every": max(1, math.ceil(n / cfg.val_points))}
        plan = {
            "base": base,
            "data": synth_settings(cfg),
            **sched,
            "budget_s": round(left, 1),
            "time_limit_min": round(max(left, 60.0) / 60.0, 3),
            "probe": probe,
            "validation": validation_source(base),
            "status": "planned",
        }
        threads = f", {probe['threads']} torch threads" if probe.get("threads") else ""
        _log(
            f"train: {probe['step_s']:.2f} s/step{threads}, {probe['val_s']:.1f} s/validation -> "
            f"{sched['iterations']} steps in {left / 60:.1f} min (re-planned as it runs)"
        )
        tdir.mkdir(parents=True, exist_ok=True)
        atomic.write(plan_path, json.dumps(plan, indent=2) + "\n")
    d = copy.deepcopy(base)
    offset = float(plan.get("minutes_done", 0.0)) if resume is not None else 0.0
    # the planned steps are an estimate: the run may take up to WALL_CLOCK_SLACK x as many steps;
    # the pacer ends it when the rest of the chain would not fit any more, the time limit is the
    # last resort (the whole budget left)
    max_iters = (
        plan["iterations"] if cfg.max_steps is not None else int(WALL_CLOCK_SLACK * plan["iterations"])
    )
    t_train = time.time()
    d["schedule"].update(
        iterations=max_iters,
        val_every=0,  # the pacer spaces the validations
        time_limit_min=round(max((deadline - t_train) / 60.0, 0.5), 3),
    )
    trainer = build_trainer(config_from_dict(d), tdir, progress=cfg.progress)
    probe = dict(plan.get("probe") or {})
    if trainer.thread_chooser is not None and probe.get("threads"):
        # the timing run chose: no second trial at the start (drift and rechecks still apply)
        trainer.thread_chooser.adopt(int(probe["threads"]))
    pacer = Pacer(
        deadline=deadline,
        t_start=t_train - 60.0 * offset,
        tail_s=lambda val_s, n: reserve_s(val_s / n),
        val_points=cfg.val_points,
        step_bound=max_iters,
        step_s=float(probe.get("step_s", 1.0)),
        val_s=float(probe.get("val_s", 0.0)),
        val_images=val_images,
    )
    trainer.step_hooks.append(pacer)
    trainer.scheduler = wall_clock_scheduler(
        trainer.optimizer, d["optim"], 60.0 * float(plan["time_limit_min"]), pacer.t_start, pacer.progress
    )
    inner = trainer.validate_fn
    if inner is not None:

        def timed(model: Any, step: int) -> dict[str, Any]:
            tv = time.time()
            m = dict(inner(model, step))
            pacer.validated(time.time() - tv)
            m["minutes"] = round(offset + (time.time() - t_train) / 60.0, 3)
            return m

        trainer.validate_fn = timed
    result = trainer.fit(resume=resume)
    chooser = trainer.thread_chooser
    plan.update(
        status=result.status,
        step=result.step,
        minutes_done=round(offset + (time.time() - t_train) / 60.0, 3),
        replans=list(plan.get("replans", [])) + pacer.replans,
        threads=chooser.current if chooser is not None else d["schedule"].get("threads"),
        thread_decisions=(chooser.decisions if chooser is not None else []),
    )
    atomic.write(plan_path, json.dumps(plan, indent=2) + "\n")
    if result.status == "interrupted":
        raise KeyboardInterrupt
    return {**plan, "reused": False}


def validation_source(base: dict[str, Any]) -> str:
    """What the demo's learning curve is measured on, in words (the report says it)."""
    v = base["data"]["val"]
    if v.get("split") == "test":
        return (
            f"the first test images ({v.get('max_images')} of the test split): the training split has a "
            "single scene, none can be held out"
        )
    scenes = ", ".join(str(x) for x in v.get("scenes") or [])
    return (
        f"held-out training scene {scenes} of {v.get('split')} ({v.get('max_images')} images at most, "
        "removed from training)"
    )


def predict(cfg: DemoConfig, root: Path, out: Path, checkpoint: Path) -> dict[str, Any]:
    """Stage 4: the checkpoint on the whole test split (skipped when the CSV is newer)."""
    from sempose.data.bop import BopDataset
    from sempose.overlay import load_models
    from sempose.predict import SEMPose, run_prediction, split_items

    pdir = out / "predict"
    csv = pdir / "sempose_demo-test.csv"
    if csv.is_file() and csv.stat().st_mtime >= checkpoint.stat().st_mtime:
        _log(f"predict: reusing {csv}")
        return {"csv": csv, "reused": True}
    ds = BopDataset(root)
    net = SEMPose.from_checkpoint(checkpoint)
    _log(f"predict: {checkpoint} on the {len(ds.split('test').image_ids)} test images")
    s = run_prediction(
        net,
        split_items(ds.split("test")),
        pdir,
        csv.name,
        batch_size=8,
        overlays=True,
        model_points=load_models(ds, [o for o in net.objects if ds.model_path(o).is_file()], []),
        models_info=ds.models_info,
        progress=cfg.progress,
        raw=True,  # the evaluated CSV keeps every candidate, as BOP results do
    )
    return {"csv": csv, "reused": False, "images": s["images"], "detections": s["detections"],
            "ms_per_image": round(1000 * s["mean_time_s"], 1)}  # fmt: skip


def evaluate(cfg: DemoConfig, root: Path, out: Path, csv: Path) -> dict[str, Any]:
    """Stage 5: BOP evaluation of the CSV on the test split (skipped when metrics.json is newer)."""
    from sempose.data.results import read_results
    from sempose.evaluation import Evaluator, write_report

    edir = out / "eval"
    mpath = edir / "metrics.json"
    if (
        mpath.is_file()
        and (edir / "curve_add.png").is_file()
        and mpath.stat().st_mtime >= csv.stat().st_mtime
    ):
        _log(f"eval: reusing {mpath}")
        return {"metrics": json.loads(mpath.read_text()), "reused": True}
    ev = Evaluator(root, "test", progress=cfg.progress)
    res = ev.evaluate(read_results(csv, split=ev.split), progress=cfg.progress)
    write_report(res, edir)
    return {"metrics": json.loads(mpath.read_text()), "reused": False}
