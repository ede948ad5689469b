"""Does the network learn its job? Long CPU runs of the demo recipe, with per-object curves.

Two experiments (records under ``docs/convergence/``; checkpoints stay in ``--out``):

``overfit``
    The demo recipe without augmentation on **50 training images**, validated on those same 50
    images: can the network fit them at all? Success: the asymmetric objects' median rotation
    error below 2° and median relative depth error below 1 % on those images.
``run --variant NAME``
    The demo's dataset (4000 training images; the last scene of 100 held out for validation,
    never trained on) trained for ``--cpu-hours`` of the trainer process's CPU time; the learning
    curve is measured on the held-out scene, and the final weights are scored once on the test
    split.

Every validation logs, besides the evaluator's pooled ADD(-S) 0.1d and AUC ADD-S, per object:
the median rotation error (reduced by the object's symmetries), the median translation error,
and the median relative depth error ``|ẑ − z| / z``, over the GT instances matched to an
estimate (per image and object the top ``inst_count`` estimates by score, each greedily to the
unmatched GT nearest in translation). Runs resume with ``--resume`` (the trainer's exact resume).

    python benchmarks/convergence.py overfit --out runs/overfit
    python benchmarks/convergence.py run --variant demo --out runs/conv-demo --cpu-hours 2
    python benchmarks/convergence.py summary            # docs/convergence/*.json -> table + curves
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import resource
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "docs" / "convergence"

#: The asymmetric objects of the demo set (bracket, mug, hammer): the ones whose rotation counts.
ASYMMETRIC = (6, 7, 8)

#: Variants of the demo recipe for the convergence study (``--set`` overrides of TRAIN_CONFIG).
VARIANTS: dict[str, list[str]] = {
    "demo": [],
    # twice the input resolution: four times the pixels per object for the rotation and depth
    # cues, with three FPN levels (the objects are large enough at 320x240 not to need P6/P7)
    "hires": ["model_overrides.input_size=[320,240]", "model_overrides.neck.levels=3"],
}


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and its finished children: the loader's worker
    processes are part of a training's cost (they count once reaped, at the end of a run or a
    probe)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def planned_steps(cpu_hours: float, step_s: float, threads: int) -> int:
    """Steps whose steady-state cost fills ``cpu_hours``: ``step_s`` is the timing run's median
    wall seconds per step after its first steps, at ``threads`` torch threads. Not the timing run's
    CPU over all its steps: that counts the model's construction, the loader's start and the first
    steps' warm-up, and planned 1.6x too few steps (a 2.2 CPU-hour plan ran 1.4 CPU-hours). The
    validations, checkpoints and the loader's worker add to the steady cost, so a run planned
    this way spends at least ``cpu_hours``."""
    return int(math.ceil(cpu_hours * 3600.0 / max(step_s * threads, 1e-3)))


def make_data(root: Path, train_images: int, images_per_scene: int, test_images: int, seed: int) -> None:
    """The demo's dataset settings (:func:`sempose.demo.config.synth_settings`) at another size,
    with its visibility cache."""
    from sempose.data.bop import BopDataset
    from sempose.demo.config import DEMO_HEIGHT, DEMO_K, DEMO_OBJECTS, DEMO_WIDTH
    from sempose.labels.cache import preprocess_split
    from sempose.synth import CameraSpec, SceneConfig, SynthConfig, generate

    marker = root / "convergence_data.json"
    want = {"train": train_images, "per_scene": images_per_scene, "test": test_images, "seed": seed}
    if marker.is_file() and json.loads(marker.read_text()) == want:
        return
    cfg = SynthConfig(
        train_images=train_images,
        test_images=test_images,
        seed=seed,
        object_ids=DEMO_OBJECTS,
        images_per_scene=images_per_scene,
        workers=os.cpu_count() or 1,
        camera=CameraSpec(DEMO_WIDTH, DEMO_HEIGHT, *DEMO_K),
        scene=SceneConfig(min_objects=2, max_objects=5, min_depth=400.0, max_depth=900.0,
                          rotations="tabletop", rest_poses=1),
    )  # fmt: skip
    generate(root, cfg, progress=True)
    preprocess_split(BopDataset(root).split("train_pbr"), "visible_mbd", workers=os.cpu_count() or 1)
    marker.write_text(json.dumps(want) + "\n")


def _rot_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def per_object_errors(
    records: Sequence[dict[str, Any]], gts: dict[tuple[int, int], list[dict[str, Any]]],
    objects: Sequence[int], syms: dict[int, np.ndarray],
) -> dict[str, Any]:  # fmt: skip
    """Per object: matched count, GT count, medians of re (min over ``syms[obj]`` (S, 3, 3)),
    te (mm) and |Δz|/z; matching as in the module docstring."""
    by_key: dict[tuple[int, int, int], list[dict[str, Any]]] = {}
    for r in records:
        by_key.setdefault((r["scene_id"], r["im_id"], r["obj_id"]), []).append(r)
    errs: dict[int, dict[str, list[float]]] = {o: {"re": [], "te": [], "dz": []} for o in objects}
    n_gt = {o: 0 for o in objects}
    for (s, i), gl in gts.items():
        for o in objects:
            g_o = [g for g in gl if g["obj_id"] == o]
            if not g_o:
                continue
            n_gt[o] += len(g_o)
            est = sorted(by_key.get((s, i, o), []), key=lambda r: -r["score"])[: len(g_o)]
            free = list(range(len(g_o)))
            for e in est:
                if not free:
                    break
                t_e = np.asarray(e["t"], float).reshape(3)
                d = [float(np.linalg.norm(t_e - g_o[j]["t"])) for j in free]
                j = free.pop(int(np.argmin(d)))
                g = g_o[j]
                R_e = np.asarray(e["R"], float).reshape(3, 3)
                re = min(_rot_angle_deg(R_e, g["R"] @ S) for S in syms.get(o, np.eye(3)[None]))
                errs[o]["re"].append(re)
                errs[o]["te"].append(float(np.linalg.norm(t_e - g["t"])))
                errs[o]["dz"].append(abs(float(t_e[2]) - float(g["t"][2])) / float(g["t"][2]))
    out: dict[str, Any] = {}
    for o in objects:
        e = errs[o]
        out[str(o)] = {
            "gt": n_gt[o],
            "matched": len(e["re"]),
            "median_re_deg": float(np.median(e["re"])) if e["re"] else None,
            "median_te_mm": float(np.median(e["te"])) if e["te"] else None,
            "median_dz_rel": float(np.median(e["dz"])) if e["dz"] else None,
        }
    return out


class CurveValidator:
    """The trainer's validation (:class:`sempose.train.run.Validator`'s metrics) plus the
    per-object medians of :func:`per_object_errors`, flattened into the ``metrics.jsonl`` record
    (``re_med_6``, ``te_med_mm_6``, ``dz_med_6``, ...)."""

    def __init__(self, root: Path, split: str, objects: Sequence[int], scenes: Sequence[int] | None,
                 max_images: int) -> None:  # fmt: skip
        from sempose.metrics import symmetry_transforms
        from sempose.train.run import Validator

        self.inner = Validator(root, split, objects, max_images, 8, 0.01, scenes)
        self.objects = list(objects)
        info = self.inner.dataset.models_info
        self.syms = {}
        for o in self.objects:
            self.syms[o] = np.asarray(symmetry_transforms(info[o]))[:, :3, :3]
        self.gts: dict[tuple[int, int], list[dict[str, Any]]] = {}
        for s, i in self.inner.image_ids:
            self.gts[(s, i)] = [
                {"obj_id": int(g["obj_id"]), "R": np.asarray(g["R"], float).reshape(3, 3),
                 "t": np.asarray(g["t"], float).reshape(3)}
                for g in self.inner.split.gts(s, i)
                if int(g["obj_id"]) in self.objects and float(g.get("visib_fract", 1.0)) >= 0.1
            ]  # fmt: skip

    def __call__(self, model: Any, step: int) -> dict[str, Any]:
        from sempose.data.results import Results
        from sempose.predict import SEMPose, predict_items, split_items

        t0 = time.time()
        device = next(model.parameters()).device
        net = SEMPose(model, device=device, score_threshold=0.01)
        records: list[dict[str, Any]] = []
        for it, _rgb, _K, dets, dt in predict_items(
            net, split_items(self.inner.split, self.inner.image_ids), 8, progress=False, raw=True
        ):
            records.extend(
                {"scene_id": it.scene_id, "im_id": it.im_id, "obj_id": d.obj_id, "score": d.score,
                 "R": d.R, "t": d.t, "time": dt}
                for d in dets
            )  # fmt: skip
        res = self.inner.evaluator.evaluate(Results.from_records(records), progress=False)
        ov = res.metrics["overall"]
        out: dict[str, Any] = {
            "add_or_adds_recall_0.1d": ov.get("add_or_adds_recall_0.1d"),
            "auc_adds_vocap": ov.get("auc_adds_vocap"),
            "auc_add_or_adds_vocap": ov.get("auc_add_or_adds_vocap"),
        }
        for o, e in per_object_errors(records, self.gts, self.objects, self.syms).items():
            out[f"re_med_{o}"] = e["median_re_deg"]
            out[f"te_med_mm_{o}"] = e["median_te_mm"]
            out[f"dz_med_{o}"] = e["median_dz_rel"]
            out[f"matched_{o}"] = e["matched"]
            out[f"gt_{o}"] = e["gt"]
        out["cpu_s"] = cpu_seconds()
        out["val_time_s"] = time.time() - t0
        return {k: (float("nan") if v is None else v) for k, v in out.items()}


def base_config(root: Path, overrides: Sequence[str], augment: bool) -> dict[str, Any]:
    """The demo's training config (TRAIN_CONFIG, fp32 or bf16 as the demo picks) on ``root``."""
    from sempose.config_loader import apply_overrides
    from sempose.demo.config import DemoConfig, train_config_dict

    d = train_config_dict(DemoConfig(), root)
    d = copy.deepcopy(d)
    d["data"]["augment"]["enabled"] = augment
    apply_overrides(d, list(overrides))
    return d


def train(d: dict[str, Any], out: Path, validator: CurveValidator, resume: bool, threads: int) -> Any:
    import torch

    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    torch.set_num_threads(threads)
    d["schedule"]["threads"] = threads
    trainer = build_trainer(config_from_dict(d), out, progress=sys.stderr.isatty())
    trainer.validate_fn = validator
    latest = out / "latest.pt"
    return trainer.fit(resume=latest if resume and latest.is_file() else None)


def cmd_overfit(a: argparse.Namespace) -> None:
    root = Path(a.data)
    make_data(root, train_images=50, images_per_scene=50, test_images=1, seed=a.seed)
    fit_split = root / "train_fit"  # the training images again, under a split name that is not trained on
    if not fit_split.exists():
        fit_split.symlink_to("train_pbr")
    d = base_config(root, a.set, augment=False)
    d["data"]["val"] = {"split": "train_fit", "max_images": 50, "batch_size": 8, "score_threshold": 0.01}
    d["schedule"].update(iterations=a.steps, val_every=a.val_every, ckpt_every=a.val_every,
                         time_limit_min=None, log_every=50)  # fmt: skip
    d["optim"]["warmup_frac"] = 0.01
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    from sempose.demo.config import DEMO_OBJECTS

    val = CurveValidator(root, "train_fit", DEMO_OBJECTS, None, 50)
    t0, c0 = time.time(), cpu_seconds()
    res = train(d, out, val, a.resume, a.threads)
    record(out, "overfit", d, res, time.time() - t0, cpu_seconds() - c0, a)


def cmd_run(a: argparse.Namespace) -> None:
    import torch

    root = Path(a.data)
    make_data(root, train_images=4000, images_per_scene=100, test_images=100, seed=a.seed)
    d = base_config(root, VARIANTS[a.variant] + list(a.set), augment=True)
    d["schedule"]["seed"] = a.seed_train
    last = max(int(p.name) for p in (root / "train_pbr").iterdir() if p.name.isdigit())
    d["data"]["val"] = {"split": "train_pbr", "scenes": [last], "max_images": 50, "batch_size": 8,
                        "score_threshold": 0.01}  # fmt: skip
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    plan = out / "convergence_plan.json"
    if plan.is_file():
        steps = int(json.loads(plan.read_text())["iterations"])
    else:  # steps that fill the CPU budget: a timing run of the same config
        from sempose.demo.planning import probe_timing

        torch.set_num_threads(a.threads)
        probe = dict(copy.deepcopy(d))
        probe["schedule"]["threads"] = a.threads
        probe["data"]["val"] = {"split": None}
        c0 = cpu_seconds()
        p = probe_timing(probe, out / "probe", 25, progress=False)
        cpu_probe = (cpu_seconds() - c0) / 25.0
        steps = planned_steps(a.cpu_hours, p["step_s"], a.threads)
        plan.write_text(json.dumps({"iterations": steps, "cpu_s_per_step_probe": cpu_probe,
                                    "wall_s_per_step_probe": p["step_s"]}) + "\n")  # fmt: skip
    d["schedule"].update(iterations=steps, val_every=max(1, steps // a.val_points), ckpt_every=250,
                         time_limit_min=None, log_every=50)  # fmt: skip
    from sempose.demo.config import DEMO_OBJECTS

    val = CurveValidator(root, "train_pbr", DEMO_OBJECTS, [last], 50)
    t0, c0 = time.time(), cpu_seconds()
    res = train(d, out, val, a.resume, a.threads)
    extra = {}
    if res.status == "finished":  # the final weights, scored once on the test split
        test = CurveValidator(root, "test", DEMO_OBJECTS, None, 100)
        from sempose import checkpoint as ckpt_io
        from sempose.model import build_model
        from sempose.train.config import config_from_dict
        from sempose.train.run import load_model_config

        model = build_model(load_model_config(config_from_dict(d)))
        ck = ckpt_io.load(out / "latest.pt")
        model.load_state_dict(ck["model"])
        model.eval()
        with torch.no_grad():
            extra["test"] = test(model, res.step)
    record(out, f"run-{a.variant}-s{a.seed_train}", d, res, time.time() - t0, cpu_seconds() - c0, a, extra)


def record(out: Path, name: str, d: dict[str, Any], res: Any, wall: float, cpu: float,
           a: argparse.Namespace, extra: dict[str, Any] | None = None) -> None:  # fmt: skip
    """``docs/convergence/<name>.json``: the config, the outcome and every log record."""
    import torch

    from sempose.device import device_name

    recs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]
    prev = RECORDS / f"{name}.json"
    sessions = json.loads(prev.read_text()).get("sessions", []) if prev.is_file() else []
    sessions.append({"wall_s": wall, "cpu_s": cpu, "status": res.status, "step": res.step,
                     "cpu": device_name(torch.device("cpu")), "threads": a.threads,
                     "date": time.strftime("%Y-%m-%d %H:%M")})  # fmt: skip
    RECORDS.mkdir(parents=True, exist_ok=True)
    doc = {"name": name, "command": " ".join(sys.argv), "config": d, "status": res.status,
           "step": res.step, "total_steps": res.total_steps, "sessions": sessions,
           "val": [r for r in recs if r.get("kind") == "val"],
           "train": [r for r in recs if r.get("kind") == "train"], **(extra or {})}  # fmt: skip
    from sempose import atomic

    atomic.write_text(prev, json.dumps(doc, indent=1) + "\n")
    print(f"wrote {prev}", file=sys.stderr)


def curve_table(doc: dict[str, Any]) -> str:
    """Markdown table of a record's validation curve (per object: median re °, |Δz|/z %)."""
    objs = [int(k[len("re_med_") :]) for k in doc["val"][0] if k.startswith("re_med_")] if doc["val"] else []
    head = ["step", "CPU min", "ADD(-S) 0.1d", "AUC ADD-S"] + [f"re / dz obj {o}" for o in objs]
    rows = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in doc["val"]:
        cells = [str(r["step"]), f"{r['cpu_s'] / 60:.0f}", f"{r['add_or_adds_recall_0.1d']:.1f}",
                 f"{r['auc_adds_vocap']:.1f}"]  # fmt: skip
        for o in objs:
            re, dz = r.get(f"re_med_{o}"), r.get(f"dz_med_{o}")
            ok = isinstance(re, float) and math.isfinite(re) and isinstance(dz, float) and math.isfinite(dz)
            cells.append(f"{re:.2f}° / {100 * dz:.2f} %" if ok else "-")
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_curves(doc: dict[str, Any], path: Path) -> None:
    """Three panels over the steps: ADD(-S) 0.1d and AUC ADD-S; per-object median rotation
    error; per-object median relative depth error (log scales)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    val = doc["val"]
    steps = [r["step"] for r in val]
    objs = [int(k[len("re_med_") :]) for k in val[0] if k.startswith("re_med_")]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(steps, [r["add_or_adds_recall_0.1d"] for r in val], "o-", label="ADD(-S) 0.1d (%)")
    ax[0].plot(steps, [r["auc_adds_vocap"] for r in val], "s-", label="AUC ADD-S")
    ax[0].set_ylim(0, 100)
    ax[0].legend()
    for o in objs:
        style = "--" if o not in ASYMMETRIC else "-"
        ax[1].semilogy(steps, [r[f"re_med_{o}"] for r in val], style, marker="o", label=f"obj {o}")
        ax[2].semilogy(steps, [100 * r[f"dz_med_{o}"] for r in val], style, marker="o", label=f"obj {o}")
    ax[1].set_title("median rotation error (deg)")
    ax[2].set_title("median |dz| / z (%)")
    for a in ax:
        a.set_xlabel("step")
        a.grid(alpha=0.3)
    ax[1].legend(fontsize=7)
    fig.suptitle(f"{doc['name']} ({doc['step']} steps)")
    fig.tight_layout()
    from sempose import atomic

    with atomic.open_atomic(path) as fh:
        fig.savefig(fh, format="png", dpi=90)
    plt.close(fig)


def plateau_step(
    val: Sequence[dict[str, Any]], key: str = "auc_adds_vocap", points: float = 3.0
) -> int | None:
    """The first validation step ``s`` whose ``key`` is within ``points`` of its value at twice
    the steps (the first validation at or after ``2 s``): where the curve has left its fast-rising
    phase. None when no validation ``s`` has a validation at ``2 s`` that close to it."""
    steps = [int(r["step"]) for r in val]
    for i, r in enumerate(val):
        later = [j for j in range(i + 1, len(val)) if steps[j] >= 2 * steps[i]]
        if later and float(val[later[0]][key]) - float(r[key]) <= points:
            return steps[i]
    return None


def runs_table(docs: Sequence[dict[str, Any]]) -> str:
    """Markdown table of the runs (not the overfit): steps, trainer CPU hours, the held-out
    scene's last validation and the plateau step, the test split's figures and the asymmetric
    objects' median rotation (°) and translation (mm) errors on it."""
    head = [
        "run",
        "steps",
        "CPU h",
        "val ADD(-S) 0.1d",
        "val AUC ADD-S",
        "plateau step (AUC ±3)",
        "test ADD(-S) 0.1d",
        "test AUC ADD-S",
    ]
    head += [f"test re / te obj {o}" for o in ASYMMETRIC]
    rows = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for doc in docs:
        val, test = doc["val"], doc.get("test", {})
        last = val[-1]
        cpu_h = sum(float(x["cpu_s"]) for x in doc["sessions"]) / 3600.0
        plat = plateau_step(val)

        def num(v: Any, f: str) -> str:
            return format(v, f) if isinstance(v, (int, float)) and math.isfinite(v) else "-"

        cells = [
            doc["name"],
            str(doc["step"]),
            f"{cpu_h:.2f}",
            num(last["add_or_adds_recall_0.1d"], ".1f"),
            num(last["auc_adds_vocap"], ".1f"),
            str(plat) if plat is not None else "not reached",
            num(test.get("add_or_adds_recall_0.1d"), ".1f"),
            num(test.get("auc_adds_vocap"), ".1f"),
        ]
        cells += [
            f"{num(test.get(f're_med_{o}'), '.1f')}° / {num(test.get(f'te_med_mm_{o}'), '.1f')}"
            for o in ASYMMETRIC
        ]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_compare(docs: Sequence[dict[str, Any]], path: Path) -> None:
    """The runs side by side over trainer CPU hours: AUC ADD-S and the asymmetric objects'
    median rotation and relative depth errors on the held-out scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    for k, doc in enumerate(docs):
        val = doc["val"]
        # the validations' cpu_s also count the process's data generation and timing run: the
        # x axis is the steps times the run's mean CPU seconds per step instead
        per_step = sum(float(x["cpu_s"]) for x in doc["sessions"]) / max(int(doc["step"]), 1)
        hours = [int(r["step"]) * per_step / 3600.0 for r in val]
        color = f"C{k}"
        ax[0].plot(
            hours, [r["auc_adds_vocap"] for r in val], "o-", color=color, label=f"{doc['name']} AUC ADD-S"
        )
        ax[0].plot(hours, [r["add_or_adds_recall_0.1d"] for r in val], "s--", color=color,
                   label=f"{doc['name']} ADD(-S) 0.1d")  # fmt: skip
        for j, o in enumerate(ASYMMETRIC):
            mk = "os^"[j]
            ax[1].semilogy(hours, [r[f"re_med_{o}"] for r in val], marker=mk, color=color,
                           label=f"{doc['name']} obj {o}")  # fmt: skip
            ax[2].semilogy(hours, [100 * r[f"dz_med_{o}"] for r in val], marker=mk, color=color)
    ax[0].set_ylim(0, 100)
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=6)
    ax[1].set_title("asymmetric objects: median rotation error (deg)")
    ax[2].set_title("asymmetric objects: median |dz| / z (%)")
    for a in ax:
        a.set_xlabel("trainer CPU hours (steps x mean CPU-s per step)")
        a.grid(alpha=0.3)
    fig.tight_layout()
    from sempose import atomic

    with atomic.open_atomic(path) as fh:
        fig.savefig(fh, format="png", dpi=90)
    plt.close(fig)


def cmd_summary(a: argparse.Namespace) -> None:
    runs = []
    for f in sorted(RECORDS.glob("*.json")):
        doc = json.loads(f.read_text())
        if not doc.get("val"):
            continue
        plot_curves(doc, f.with_suffix(".png"))
        print(f"## {doc['name']}\n\n{curve_table(doc)}\n")
        if doc["name"].startswith("run-"):
            runs.append(doc)
    if runs:
        plot_compare(runs, RECORDS / "runs.png")
        print(f"## runs\n\n{runs_table(runs)}\n")


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("overfit")
    o.add_argument("--out", default="runs/overfit")
    o.add_argument("--data", default="runs/overfit-data")
    o.add_argument("--steps", type=int, default=6000)
    o.add_argument("--val-every", type=int, default=500)
    r = sub.add_parser("run")
    r.add_argument("--variant", choices=sorted(VARIANTS), default="demo")
    r.add_argument("--out", required=True)
    r.add_argument("--data", default="runs/convergence-data")
    r.add_argument("--cpu-hours", type=float, default=2.0)
    r.add_argument("--val-points", type=int, default=16)
    r.add_argument("--seed-train", type=int, default=0)
    for q in (o, r):
        q.add_argument("--seed", type=int, default=0, help="dataset seed")
        q.add_argument("--threads", type=int, default=1)
        q.add_argument("--resume", action="store_true")
        q.add_argument("--set", action="append", default=[], help="key=value override of the config")
    sub.add_parser("summary")
    a = p.parse_args(argv)
    {"overfit": cmd_overfit, "run": cmd_run, "summary": cmd_summary}[a.cmd](a)


if __name__ == "__main__":
    main()
