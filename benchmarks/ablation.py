"""The paper's ablation table (rows A0, B0, C0, C1, C2, D0, E0) on our own occlusion-heavy
synthetic data, under a protocol fixed before any result is seen (docs/ablation.md, "Method").

    python benchmarks/ablation.py --out runs/ablation --docs docs --readme README.md --rows central --commit

The protocol:

- **Reference A0 = the paper's model**: geodesic rotation loss, no symmetry-aware rotation loss
  (:data:`BASE_CONFIG`); every other row is A0 plus exactly one switch of
  :data:`sempose.model.config.ABLATIONS` (tests/test_ablation_bench.py diffs the resolved
  configs).
- **Equal steps** (``--steps``, batch 8, the trainer's own OneCycle schedule over those steps).
  CPU seconds per step and the FLOPs of one training step (forward + backward,
  ``torch.utils.flop_counter``) are reported per row beside the results.
- **Seeds fixed up front** (``--seeds``, default 0 1 2 3), the same for every row and paired:
  seed ``s`` gives every row the same data order (``schedule.seed``) and the same initial weights
  wherever a tensor has A0's name and shape (:func:`share_initialisation`).
- **Statistics**: per row and seed the paired difference to A0; its 95 % interval by a two-level
  bootstrap (seeds with replacement, then test images within each run, the same images for the
  row and A0 of a seed: :func:`bootstrap_draws`, :func:`paired_replicates`); one primary metric
  (:data:`PRIMARY`, AUC ADD(-S)) declared here, Holm's correction over the rows of the table
  (:func:`holm`), and one verdict per row (:func:`verdict`). Nothing is decided from the test
  split: the learning curves and the budget check use a held-out training scene.
- **Budget check** (``--convergence``, on by default): A0 is also trained for twice the steps on
  the first two seeds; the budget has left the fast-rising phase when A0's validation AUC ADD-S
  at ``--steps`` is within :data:`CONVERGENCE_POINTS` of its value at twice the steps.
- **Cost cap** (``--max-cpu-hours``, default 8): no run is started that the measured CPU time
  of the finished runs says would exceed it; runs go seed by seed (every row's seed 0 first), so
  a cut study stays paired. ``--rows central`` runs the paper's three central claims (B0, D0, E0)
  against A0.

Stages (each reused on a rerun when its settings are unchanged):

1. **data**: ``sempose synth`` into ``<out>/data`` (:data:`DATA`) and ``sempose preprocess``.
2. **runs**: one subprocess per (row, seed, steps), ``--parallel`` at a time, one torch thread
   each on a CPU. ``<out>/runs/<row>-s<seed>-n<steps>/result.json`` marks a finished run; the
   run's record (spec + result + every test target's errors, for the bootstrap) is also written
   to ``--records`` (and committed there with ``--commit``) as soon as it finishes.
3. **table**: ``<out>/ablation.json`` (protocol, summary with intervals and verdicts, every
   run), ``<out>/ablation.md`` (generated from the JSON alone: :func:`markdown`),
   ``<out>/ablation_curves.png``; copied into ``--docs`` and the table block of
   ``DOCS/ablation.md`` / the README's short table filled after every finished run.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

#: Rows of the paper's Table (Sec. 4.3) in its order: A0 the reference, every other row one
#: ``model_overrides.ablations`` entry (:data:`sempose.model.config.ABLATIONS`).
ROWS: dict[str, str] = {
    "A0": "full SEMPose (the paper's model)",
    "B0": "no texture-shape fusion (plain FPN)",
    "C0": "quaternion rotation (2 acos loss)",
    "C1": "direct translation",
    "C2": "joint translation loss",
    "D0": "simple pose heads",
    "E0": "centre sampling",
}

#: The paper's three central claims (TS-FPN, iterative heads, visible-part sampling): what runs
#: with ``--rows central`` when the CPU budget cannot give every row its seeds.
CENTRAL: tuple[str, ...] = ("A0", "B0", "D0", "E0")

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
PAPER_KEYS = (
    "auc_adds_vocap",
    "auc_add_or_adds_vocap",
    "mean_translation_error_cm",
    "mean_rotation_error_deg",
)

#: The primary metric of every row, declared before any run: AUC ADD(-S) (VOCap, 0-100), the
#: paper's stricter AUC (ADD for the asymmetric objects); the paper's claim for every row is a
#: lower value than A0's. Holm's correction runs over the rows' primary tests.
PRIMARY = "auc_add_or_adds_vocap"
#: Family-wise error rate of the primary tests (Holm) and level of the secondary intervals.
ALPHA = 0.05
#: Paired seeds a row needs before it gets a verdict other than "cannot decide".
MIN_SEEDS = 4
#: The budget check: A0's validation AUC ADD-S at ``--steps`` within this many points of its
#: value at twice the steps.
CONVERGENCE_POINTS = 3.0
#: Seeds of the budget check (the first ones of ``--seeds``).
CONVERGENCE_SEEDS = 2

#: The metrics with a bootstrap interval: those that are sums over test targets (AUC and recall),
#: so that a resample of the test images gives their exact value: key -> (kind, error field,
#: threshold as a fraction of the diameter for recalls).
BOOT_METRICS: dict[str, tuple[str, str, float]] = {
    "auc_add_or_adds_vocap": ("vocap", "add_or_adds_mm", 0.0),
    "auc_adds_vocap": ("vocap", "adds_mm", 0.0),
    "add_or_adds_recall_0.1d": ("recall", "add_or_adds_mm", 0.1),
}

#: Evaluator keys of the tables' columns: (key, header, format, higher is better).
COLUMNS: tuple[tuple[str, str, str, bool], ...] = (
    ("auc_add_or_adds_vocap", "AUC ADD(-S)", ".1f", True),
    ("auc_adds_vocap", "AUC ADD-S", ".1f", True),
    ("add_or_adds_recall_0.1d", "ADD(-S) 0.1d", ".1f", True),
    ("mean_translation_error_cm", "te (cm)", ".2f", False),
    ("mean_rotation_error_deg", "re (deg)", ".1f", False),
)

#: Default of ``--steps``: a placeholder until the budget check has run (docs/ablation.md,
#: "Budget"): the later session sets it from ``--convergence-only`` runs.
DEFAULT_STEPS = 3000

#: The study's dataset (``sempose synth`` arguments): occlusion-heavy (4-7 objects per image in a
#: tight cluster), the demo's objects (1 can, 2 crate symmetric; 6 bracket, 7 mug, 8 hammer
#: asymmetric), camera, distances and rest poses; 2000 training images in 4 scenes (the last one
#: held out for the validation curves), 500 test images from a disjoint random stream.
DATA: dict[str, Any] = {
    "train_images": 2000,
    "test_images": 500,
    "seed": 17,
    "object_ids": "1,2,6-8",
    "objects_per_image": "4-7",
    "spread": 0.10,
    "depth": "400-900",
    "rotations": "tabletop",
    "rest_poses": 1,
    "images_per_scene": 500,
    "width": 320,
    "height": 240,
    "K": [533.389, 533.7435, 156.49345, 120.65545],
}
OBJECTS = [1, 2, 6, 7, 8]
#: The smallest test split the protocol accepts (smaller ones are marked in the write-up).
MIN_TEST_IMAGES = 500

#: Training config of every run: the demo's recipe (``sempose.demo.TRAIN_CONFIG`` as of
#: 2026-12-15, copied so that a later change of the demo does not change this study) with the
#: paper's rotation loss. ``data.root``, the input size, the row, the seed, the steps, the device
#: and the amp mode are filled in per run (:func:`run_spec`).
BASE_CONFIG: dict[str, Any] = {
    "model": "sempose-r18-cpu",
    "model_overrides": {
        "objects": OBJECTS,
        "input_size": [320, 240],
        # the paper's A0: geodesic angle loss on the 6D rotation, no symmetry information
        "loss": {"symmetric_rotation": False, "rotation_loss": "geodesic"},
        "postprocess": {"score_thresh": 0.01},
        "ablations": [],
    },
    "data": {
        "root": None,
        "train": [{"split": "train_pbr", "ratio": 1.0}],
        # the last training scene, held out of training (filled in per run): never the test split
        "val": {
            "split": "train_pbr",
            "scenes": None,
            "max_images": 100,
            "batch_size": 8,
            "score_threshold": 0.01,
            "select_best": False,
        },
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
        "iterations": DEFAULT_STEPS,
    },
}


def _log(msg: str) -> None:
    print(f"[ablation {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def atomic_write(path: Path, text: str) -> None:
    """Writes ``text`` to ``path`` through a temporary file and a rename (never half a file)."""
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
    """The ``sempose synth`` command line of the study's dataset."""
    return [
        sys.executable, "-m", "sempose.cli", "synth", "--out", str(root),
        "--train-images", str(data["train_images"]), "--test-images", str(data["test_images"]),
        "--seed", str(data["seed"]), "--object-ids", str(data["object_ids"]),
        "--objects-per-image", str(data["objects_per_image"]), "--spread", str(data["spread"]),
        "--depth", str(data["depth"]), "--rotations", str(data["rotations"]),
        "--rest-poses", str(data["rest_poses"]), "--images-per-scene", str(data["images_per_scene"]),
        "--width", str(data["width"]), "--height", str(data["height"]), "--K", *[str(k) for k in data["K"]],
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
    """Images, objects per image and the share of GTs with visib_fract < 0.3, in [0.3, 0.7), >= 0.7."""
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
# stage 2: the runs


def parse_rows(text: str) -> list[str]:
    """``--rows``: ``all``, ``central`` (A0 B0 D0 E0) or a comma list; A0 (the reference) is
    always run, and the rows come in the paper's order."""
    t = text.strip()
    if t == "all":
        return list(ROWS)
    if t == "central":
        return list(CENTRAL)
    rows = [r.strip() for r in t.split(",") if r.strip()]
    bad = [r for r in rows if r not in ROWS]
    if bad:
        raise ValueError(f"--rows: unknown rows {bad}; expected 'all', 'central' or some of {list(ROWS)}")
    return [r for r in ROWS if r in rows or r == "A0"]


def run_key(row: str, seed: int, steps: int) -> str:
    """The folder / record name of a run."""
    return f"{row}-s{seed}-n{steps}"


def run_spec(
    row: str,
    seed: int,
    root: Path,
    steps: int,
    input_size: Sequence[int] = (320, 240),
    val_points: int = 4,
    val_images: int = 100,
    device: str = "cpu",
    loader_workers: int = 1,
    data: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """What defines a run (compared on reruns): ``config`` is the training config, the row's
    one switch being its ``model_overrides.ablations`` entry; ``data`` the dataset settings."""
    if row not in ROWS:
        raise ValueError(f"unknown row {row!r}; expected one of {list(ROWS)}")
    if steps < 1 or val_points < 1:
        raise ValueError(f"steps ({steps}) and val_points ({val_points}) must be >= 1")
    cfg = copy.deepcopy(BASE_CONFIG)
    cfg["data"]["root"] = str(root)
    mo = cfg["model_overrides"]
    mo["input_size"] = [int(input_size[0]), int(input_size[1])]
    mo["ablations"] = [] if row == "A0" else [row]
    sc = cfg["schedule"]
    sc.update(seed=int(seed), iterations=int(steps), val_every=max(1, int(steps) // int(val_points)))
    scenes = sorted(int(d.name) for d in (root / "train_pbr").glob("[0-9]*") if d.is_dir())
    if len(scenes) < 2:
        raise SystemExit(
            f"error: {root}/train_pbr has {len(scenes)} scene(s): the validation curves need a training "
            "scene held out of training (more --train-images, or fewer images per scene)"
        )
    cfg["data"]["val"].update(scenes=[scenes[-1]], max_images=int(val_images))
    cfg["data"]["num_workers"] = int(loader_workers)
    if device == "cuda":
        sc.update(device="cuda", threads=None, amp="auto")
    else:
        import torch

        from sempose.device import cpu_has_native_bf16

        # bf16 autocast where the CPU computes it natively (AMX / AVX512-BF16), as the demo
        native = not torch.cuda.is_available() and cpu_has_native_bf16()
        sc.update(device="cpu", threads=1, amp="bf16" if native else "none")
    return {"row": row, "seed": int(seed), "steps": int(steps), "data": dict(data or {}), "config": cfg}


def spec_identity(spec: Mapping[str, Any]) -> dict[str, Any]:
    """A spec without the data folder's path: records made elsewhere (another checkout, the GPU
    machine) with the same settings are the same run."""
    s = copy.deepcopy(dict(spec))
    s["config"]["data"]["root"] = None
    return s


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def resolved_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """The run's full configuration as flat dotted keys: ``train.*`` the resolved training config
    (without ``model_overrides``, which is resolved into) ``model.*``, the model config as
    the trainer builds it (the row's switch applied). ``model.ablations`` (the row's label) is
    left out: two rows' resolved configs differ exactly in the fields their switches set."""
    from sempose.train.config import config_from_dict, config_to_dict
    from sempose.train.run import load_model_config

    tcfg = config_from_dict(config)
    train = config_to_dict(tcfg)
    train.pop("model_overrides")
    model = load_model_config(tcfg).to_dict()
    model.pop("ablations")
    return {**_flatten(train, "train."), **_flatten(model, "model.")}


def config_diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    """Keys whose values differ between two flat configs (a key missing on one side: ``None``)."""
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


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


def share_initialisation(model: Any, config: Mapping[str, Any]) -> dict[str, int]:
    """Gives ``model`` (a row's network, freshly built by the trainer) A0's initial weights of the
    same seed wherever a tensor has A0's name and shape, so that paired runs start from the same
    point as far as the architectures allow (the backbone always; the neck and heads where the
    row does not change them). The global RNG states are kept. Returns the counts of elements
    copied and in total."""
    import random

    import torch

    from sempose.model import build_model
    from sempose.train.config import config_from_dict
    from sempose.train.run import load_model_config

    ref_cfg = copy.deepcopy(dict(config))
    ref_cfg["model_overrides"] = {**ref_cfg["model_overrides"], "ablations": []}
    tcfg = config_from_dict(ref_cfg)
    states = (torch.get_rng_state(), np.random.get_state(), random.getstate())  # noqa: NPY002
    try:
        torch.manual_seed(tcfg.schedule.seed)  # as build_trainer seeds before its build_model
        ref = build_model(load_model_config(tcfg)).state_dict()
    finally:
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])  # noqa: NPY002
        random.setstate(states[2])
    copied = total = 0
    with torch.no_grad():
        for name, t in model.state_dict().items():
            total += t.numel()
            r = ref.get(name)
            if r is not None and tuple(r.shape) == tuple(t.shape) and r.dtype == t.dtype:
                t.copy_(r.to(t.device))
                copied += t.numel()
    return {"copied": copied, "total": total}


def step_flops(trainer: Any) -> int:
    """FLOPs of one training step (forward and backward of one batch of the training set;
    ``torch.utils.flop_counter``, which counts 2 per multiply-add of convolutions and matrix
    products) on a copy of the network, so that the real one's BatchNorm statistics are untouched."""
    import random

    import torch
    from torch.utils.flop_counter import FlopCounterMode

    states = (torch.get_rng_state(), np.random.get_state(), random.getstate())  # noqa: NPY002
    try:
        model = copy.deepcopy(trainer.model).train()
        bs = int(trainer.cfg.schedule.batch_size)
        n = len(trainer.dataset)
        batch = trainer.collate_fn([trainer.dataset.load(i % n, seed=i) for i in range(bs)])
        with FlopCounterMode(display=False) as counter:
            out = trainer.step_fn(model, batch, trainer.device)
            out["loss"].backward()
        return int(counter.get_total_flops())
    finally:
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])  # noqa: NPY002
        random.setstate(states[2])


def target_errors(ev: Any, res: Any) -> dict[str, Any]:
    """Every test target's effective ADD-S and ADD(-S) error (mm; the threshold from which
    bop_toolkit's matching counts it, ``None`` if never matched) with its image, from an
    :class:`~sempose.evaluation.Evaluator` result: what the bootstrap over test images needs.
    ``images``: ``[scene_id, im_id]`` of every image with targets; ``image`` / ``obj_id``: per
    target; the errors of a (image, object) group are listed sorted per error type."""
    from sempose.evaluation.matching import PairTable, effective_errors

    gt, p = ev.gt, res.pairs
    sym = np.isin(gt.group_obj[p.pair_group], np.asarray(ev.symmetric_ids, np.int64))
    errs = {"adds_mm": p.errors["adds"], "add_or_adds_mm": np.where(sym, p.errors["adds"], p.errors["add"])}
    # the evaluator's pair table: result rows and GT indices stand in for its estimate and GT
    # indices (one-to-one within a group, in the same order), which is all the matching uses
    table = PairTable(p.pair_group, p.pair_row, p.pair_gt)
    per: dict[str, dict[int, list[float]]] = {}
    for k, e in errs.items():
        g, v = effective_errors(table, np.asarray(e, np.float64))
        per[k] = {}
        for gi, vi in zip(g.tolist(), v.tolist(), strict=True):
            per[k].setdefault(gi, []).append(vi)
    images = sorted({(s, i) for s, i, _ in gt.group_keys})
    index = {k: j for j, k in enumerate(images)}
    out: dict[str, Any] = {
        "images": [list(k) for k in images],
        "image": [],
        "obj_id": [],
        **{k: [] for k in errs},
    }
    for gi, (s, i, o) in enumerate(gt.group_keys):
        n = int(gt.n_valid[gi])
        out["image"] += [index[(s, i)]] * n
        out["obj_id"] += [int(o)] * n
        for k in errs:
            vals = sorted(per[k].get(gi, []))[:n]
            out[k] += [round(float(x), 4) for x in vals] + [None] * (n - len(vals))
    out["diameters_mm"] = {str(o): float(d) for o, d in sorted(res.diameters.items())}
    out["auc_max_mm"] = float(ev.config.auc_max_mm)
    return out


def worker(spec_path: Path) -> int:
    """Trains, predicts and evaluates one run; writes ``result.json`` next to ``spec.json``."""
    import torch

    atomic_write(spec_path.parent / "worker.pid", f"{os.getpid()}\n")
    from sempose.data.bop import BopDataset
    from sempose.data.results import Results
    from sempose.evaluation import Evaluator
    from sempose.predict import SEMPose, predict_items, split_items
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    spec = json.loads(spec_path.read_text())
    cfg = spec["config"]
    device = str(cfg["schedule"]["device"])
    if device == "cpu":
        torch.set_num_threads(1)
    rdir = spec_path.parent
    tdir = rdir / "train"
    shutil.rmtree(tdir, ignore_errors=True)
    trainer = build_trainer(config_from_dict(cfg), tdir, progress=False)
    shared = share_initialisation(trainer.model, cfg)
    flops = step_flops(trainer)
    curve: list[dict[str, Any]] = []
    inner = trainer.validate_fn
    assert inner is not None
    excluded = {"cpu": 0.0, "wall": 0.0}
    c_start, w_start = time.process_time(), time.time()

    def timed_validate(model: Any, step: int) -> dict[str, Any]:
        c0, w0 = time.process_time(), time.time()
        m = dict(inner(model, step))
        excluded["cpu"] += time.process_time() - c0
        excluded["wall"] += time.time() - w0
        curve.append(
            {
                "step": step,
                "cpu_s": round(time.process_time() - c_start - excluded["cpu"], 2),
                **{k: m.get(k) for k in (c[0] for c in COLUMNS)},
            }
        )
        return m

    trainer.validate_fn = timed_validate
    result = trainer.fit()
    if device == "cuda":
        torch.cuda.synchronize()
    cpu_train = time.process_time() - c_start - excluded["cpu"]
    wall_train = time.time() - w_start - excluded["wall"]

    # the final weights on the whole held-out test split (nothing is selected)
    t_eval = time.time()
    ds = BopDataset(cfg["data"]["root"])
    split = ds.split("test")
    net = SEMPose.from_checkpoint(tdir / "latest.pt", device=device, score_threshold=0.01)
    records = []
    for it, _rgb, _K, dets, dt in predict_items(
        net, split_items(split, split.image_ids), 8, progress=False, raw=True
    ):
        records += [
            {
                "scene_id": it.scene_id,
                "im_id": it.im_id,
                "obj_id": d.obj_id,
                "score": d.score,
                "R": d.R,
                "t": d.t,
                "time": dt,
            }
            for d in dets
        ]
    ev = Evaluator(ds, "test", progress=False)
    res = ev.evaluate(Results.from_records(records), progress=False)
    overall = {k: v for k, v in res.metrics["overall"].items() if isinstance(v, int | float)}
    targets = target_errors(ev, res)
    for key in ("auc_add_or_adds_vocap", "auc_adds_vocap"):  # the bootstrap's terms reproduce the evaluator
        mine = run_value(image_terms(targets, key), None)
        if overall.get(key) is not None and abs(mine - float(overall[key])) > 1e-3:
            raise RuntimeError(f"{key}: {mine} from the per-target errors, {overall[key]} from the evaluator")
    self_ru = resource.getrusage(resource.RUSAGE_SELF)
    child_ru = resource.getrusage(resource.RUSAGE_CHILDREN)  # the loader workers, ended by fit()
    out = {
        "row": spec["row"],
        "seed": spec["seed"],
        "status": result.status,
        "steps": result.step,
        "cpu_s_train": round(cpu_train, 2),
        "cpu_s_per_step": round(cpu_train / max(result.step, 1), 4),
        "wall_s_per_step": round(wall_train / max(result.step, 1), 4),
        "cpu_s_total": round(self_ru.ru_utime + self_ru.ru_stime + child_ru.ru_utime + child_ru.ru_stime, 1),
        "wall_s_eval": round(time.time() - t_eval, 1),
        "flops_per_step": flops,
        "shared_init": shared,
        "device": device,
        "overall": overall,
        "curve": curve,
        "targets": targets,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write(rdir / "result.json", json.dumps(out) + "\n")
    (tdir / "best.pt").unlink(missing_ok=True)  # keep latest.pt only (disk)
    return 0


# ---------------------------------------------------------------------------------------------
# stage 3: statistics (pure numpy: tested against independent computations)

F64 = npt.NDArray[np.float64]


def image_terms(targets: Mapping[str, Any], metric: str) -> dict[str, Any]:
    """Per test image the terms of ``metric`` (a key of :data:`BOOT_METRICS`) from a run's
    :func:`target_errors`, such that :func:`run_value` of any multiset of images is the metric of
    those images' targets exactly:

    - recall at ``f`` × diameter: ``num`` (I,) targets matched below the threshold, ``den`` (I,)
      targets;
    - VOCap AUC (``M`` = ``auc_max_mm``): ``num`` (I,) the sum of ``1 - e/M`` over the targets
      with ``e <= M``, ``den`` (I,) targets, ``top`` (I,) the image's largest ``e <= M`` (0 if
      none): the accuracy curve's area is ``(sum(num) + max(top) / M) / sum(den)`` (the PoseCNN
      curve takes each interval's precision at its right end, which adds the largest error)."""
    kind, field, frac = BOOT_METRICS[metric]
    n_img = len(targets["images"])
    img = np.asarray(targets["image"], np.int64)
    e = np.array([np.inf if x is None else float(x) for x in targets[field]], np.float64)
    den = np.bincount(img, minlength=n_img).astype(np.float64)
    if kind == "recall":
        diam = np.array([float(targets["diameters_mm"][str(o)]) for o in targets["obj_id"]], np.float64)
        hit = (e < frac * diam).astype(np.float64)
        return {"kind": kind, "num": np.bincount(img, weights=hit, minlength=n_img), "den": den}
    m = float(targets["auc_max_mm"])
    ok = e <= m
    num = np.bincount(img[ok], weights=1.0 - e[ok] / m, minlength=n_img)
    top = np.zeros(n_img)
    np.maximum.at(top, img[ok], e[ok])
    return {"kind": kind, "num": num, "den": den, "top": top, "max_mm": m}


def run_value(terms: Mapping[str, Any], weights: npt.ArrayLike | None) -> Any:
    """The metric (0-100) of the images weighted by ``weights`` (..., I) counts (``None``: every
    image once); a float for ``None``, else an array of the leading shape."""
    w = np.ones_like(terms["num"]) if weights is None else np.asarray(weights, np.float64)
    num = w @ terms["num"]
    den = w @ terms["den"]
    if terms["kind"] == "vocap":
        num = num + np.max(np.where(w > 0, terms["top"], 0.0), axis=-1) / terms["max_mm"]
    v = 100.0 * np.divide(num, den, out=np.zeros_like(np.asarray(num, np.float64)), where=np.asarray(den) > 0)
    return float(v) if weights is None else v


def bootstrap_draws(rng: np.random.Generator, n_boot: int, n_seeds: int, n_images: int) -> dict[str, Any]:
    """The resamples of the two-level bootstrap: ``seeds`` (B, S) seed indices drawn with
    replacement, ``images`` (B, S, I) image indices drawn with replacement for each drawn seed
    (the same images for the row and A0 of that seed: the pairing)."""
    return {
        "seeds": rng.integers(0, n_seeds, size=(n_boot, n_seeds)),
        "images": rng.integers(0, n_images, size=(n_boot, n_seeds, n_images)),
    }


def paired_replicates(
    row: Sequence[Mapping[str, Any]], ref: Sequence[Mapping[str, Any]], draws: Mapping[str, Any]
) -> F64:
    """(B,) bootstrap replicates of the mean over seeds of ``metric(row) - metric(A0)``:
    ``row[j]`` / ``ref[j]`` are the :func:`image_terms` of the row's and A0's runs of paired seed
    ``j`` (on the same test images)."""
    seeds, images = np.asarray(draws["seeds"]), np.asarray(draws["images"])
    n_boot, n_seeds, n_img = images.shape
    if len(row) != len(ref) or len(row) != n_seeds:
        raise ValueError(f"{len(row)} row runs, {len(ref)} A0 runs, draws for {n_seeds} seeds")
    flat = (images + n_img * np.arange(n_boot * n_seeds).reshape(n_boot, n_seeds, 1)).ravel()
    counts = np.bincount(flat, minlength=n_boot * n_seeds * n_img).reshape(n_boot, n_seeds, n_img)
    diff = np.zeros((n_boot, n_seeds))
    for j in range(n_seeds):
        if len(row[j]["num"]) != n_img or len(ref[j]["num"]) != n_img:
            raise ValueError(f"paired seed {j}: the runs have different test images")
        pick = seeds == j
        if np.any(pick):
            w = counts[pick]
            diff[pick] = run_value(row[j], w) - run_value(ref[j], w)
    return np.asarray(diff.mean(axis=1), np.float64)


def percentile_interval(replicates: npt.ArrayLike, level: float) -> tuple[float, float]:
    """The percentile interval of the replicates at confidence ``level`` (e.g. 0.95)."""
    r = np.asarray(replicates, np.float64)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(r, [a, 1.0 - a])
    return float(lo), float(hi)


def bootstrap_p(replicates: npt.ArrayLike) -> float:
    """Two-sided bootstrap p-value of "no difference": twice the smaller share of replicates on
    either side of 0 (each share with the +1 of a proper p-value), at most 1."""
    r = np.asarray(replicates, np.float64)
    n = len(r)
    below = (np.sum(r <= 0.0) + 1.0) / (n + 1.0)
    above = (np.sum(r >= 0.0) + 1.0) / (n + 1.0)
    return float(min(1.0, 2.0 * min(below, above)))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (same order as given): the ``k``-th smallest of ``m``
    is multiplied by ``m - k`` (k from 0), then made monotone, capped at 1."""
    p = np.asarray(pvalues, np.float64)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adj
    return [float(x) for x in out]


def holm_levels(pvalues: Sequence[float], alpha: float = ALPHA) -> list[float]:
    """The confidence level of each test's interval under Holm's procedure: ``1 - alpha/(m - k)``
    for the ``k``-th smallest p-value (k from 0)."""
    m = len(pvalues)
    order = np.argsort(np.asarray(pvalues, np.float64), kind="stable")
    levels = np.empty(m)
    levels[order] = 1.0 - alpha / (m - np.arange(m))
    return [float(x) for x in levels]


def verdict(
    interval: tuple[float, float] | None,
    adjusted_p: float | None,
    paper_sign: int,
    seeds: int,
    alpha: float = ALPHA,
    min_seeds: int = MIN_SEEDS,
) -> tuple[str, str]:
    """``(verdict, why)`` of one row's primary test: ``supports`` when the Holm-adjusted test
    rejects "no difference" (adjusted p < alpha and the interval at the Holm level excludes 0) in
    the paper's direction (``paper_sign``: -1 = the row is worse than A0, i.e. a negative
    difference), ``contradicts`` when it rejects in the opposite direction, else ``cannot decide``
    (also with fewer than ``min_seeds`` paired seeds)."""
    if seeds < min_seeds or interval is None or adjusted_p is None:
        return "cannot decide", f"{seeds} paired seed(s), the protocol needs {min_seeds}"
    lo, hi = interval
    if adjusted_p < alpha and (lo > 0.0 or hi < 0.0):
        sign = 1 if lo > 0.0 else -1
        word = "supports" if sign == paper_sign else "contradicts"
        way = "above" if sign > 0 else "below"
        return word, f"the Holm-adjusted interval lies {way} 0 (adjusted p {adjusted_p:.3g})"
    return "cannot decide", f"the Holm-adjusted interval contains 0 (adjusted p {adjusted_p:.3g})"


def _mean_sd(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return None, None
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None)


def convergence_check(results: Sequence[Mapping[str, Any]], steps: int) -> dict[str, Any] | None:
    """The budget check from the validation curves (a held-out training scene): A0's final
    validation AUC ADD-S at ``steps`` against at ``2 * steps``, per seed run at both; passes when
    the mean gain is at most :data:`CONVERGENCE_POINTS`. ``None`` without such pairs."""

    def final(r: Mapping[str, Any]) -> float | None:
        pts = [p for p in r.get("curve", []) if p.get("auc_adds_vocap") is not None]
        return float(pts[-1]["auc_adds_vocap"]) if pts else None

    a0 = {(int(r["seed"]), int(r["steps"])): final(r) for r in results if r["row"] == "A0"}
    seeds = sorted(s for s, n in a0 if n == steps and (s, 2 * steps) in a0)
    pairs = [(s, a0[(s, steps)], a0[(s, 2 * steps)]) for s in seeds]
    pairs = [(s, x, y) for s, x, y in pairs if x is not None and y is not None]
    if not pairs:
        return None
    at_n = float(np.mean([x for _, x, _ in pairs]))
    at_2n = float(np.mean([y for _, _, y in pairs]))
    gain = at_2n - at_n
    return {
        "steps": steps,
        "seeds": [s for s, _, _ in pairs],
        "val_auc_adds_at_steps": at_n,
        "val_auc_adds_at_2x": at_2n,
        "gain": gain,
        "points": CONVERGENCE_POINTS,
        "passes": bool(abs(gain) <= CONVERGENCE_POINTS),
        "per_seed": [{"seed": s, "at_steps": x, "at_2x": y} for s, x, y in pairs],
    }


def summarize(
    results: Sequence[Mapping[str, Any]], steps: int, n_boot: int = 4000, boot_seed: int = 0
) -> dict[str, Any]:
    """Per row (the runs at ``steps``): seeds, cost per step, per column mean and SD over seeds;
    for every row but A0 the paired differences to A0 per seed, and for :data:`BOOT_METRICS`
    their bootstrap intervals (``n_boot`` replicates, numpy generator ``boot_seed`` + row index:
    reproducible); the primary metric with Holm's correction over the rows and a verdict."""
    by_row: dict[str, dict[int, Mapping[str, Any]]] = {}
    for r in results:
        if int(r["steps"]) == steps and r["row"] in ROWS:
            by_row.setdefault(str(r["row"]), {})[int(r["seed"])] = r
    rows: dict[str, Any] = {}
    a0 = by_row.get("A0", {})
    for ri, row in enumerate(ROWS):
        runs = by_row.get(row)
        if not runs:
            continue
        seeds = sorted(runs)
        info: dict[str, Any] = {
            "seeds": seeds,
            "cpu_s_per_step": _mean_sd([runs[s]["cpu_s_per_step"] for s in seeds])[0],
            "wall_s_per_step": _mean_sd([runs[s].get("wall_s_per_step") for s in seeds])[0],
            "gflops_per_step": _mean_sd([runs[s]["flops_per_step"] / 1e9 for s in seeds])[0],
            "shared_init": runs[seeds[0]].get("shared_init"),
            "columns": {},
        }
        paired = [s for s in seeds if s in a0] if row != "A0" else []
        info["paired_seeds"] = paired
        for key, _hdr, _f, _hi in COLUMNS:
            mean, sd = _mean_sd([runs[s]["overall"].get(key) for s in seeds])
            c: dict[str, Any] = {
                "mean": mean,
                "sd": sd,
                "values": [runs[s]["overall"].get(key) for s in seeds],
            }
            if row != "A0" and paired:
                d = [
                    None
                    if runs[s]["overall"].get(key) is None or a0[s]["overall"].get(key) is None
                    else float(runs[s]["overall"][key]) - float(a0[s]["overall"][key])
                    for s in paired
                ]
                c["diffs"] = d
                c["diff_mean"], c["diff_sd"] = _mean_sd(d)
                c["paper_diff"] = (
                    PAPER[row][PAPER_KEYS.index(key)] - PAPER["A0"][PAPER_KEYS.index(key)]
                    if key in PAPER_KEYS
                    else None
                )
                if key in BOOT_METRICS:
                    rt = [image_terms(runs[s]["targets"], key) for s in paired]
                    at = [image_terms(a0[s]["targets"], key) for s in paired]
                    draws = bootstrap_draws(
                        np.random.default_rng(boot_seed + ri), n_boot, len(paired), len(rt[0]["num"])
                    )
                    rep = paired_replicates(rt, at, draws)
                    c["ci95"] = list(percentile_interval(rep, 1.0 - ALPHA))
                    c["p"] = bootstrap_p(rep)
                    if key == PRIMARY:
                        c["_replicates"] = rep
            info["columns"][key] = c
        rows[row] = info
    tested = [name for name in rows if name != "A0" and "p" in rows[name]["columns"][PRIMARY]]
    ps = [rows[name]["columns"][PRIMARY]["p"] for name in tested]
    for name, p_adj, level in zip(tested, holm(ps), holm_levels(ps), strict=True):
        c = rows[name]["columns"][PRIMARY]
        rep = c.pop("_replicates")
        c["p_holm"], c["holm_level"] = p_adj, level
        c["ci_holm"] = list(percentile_interval(rep, level))
    for name, info in rows.items():
        if name == "A0":
            continue
        c = info["columns"][PRIMARY]
        c.pop("_replicates", None)
        word, why = verdict(
            tuple(c["ci_holm"]) if "ci_holm" in c else None, c.get("p_holm"), -1, len(info["paired_seeds"])
        )
        info["verdict"], info["verdict_why"] = word, why
    return {
        "steps": steps,
        "primary": PRIMARY,
        "alpha": ALPHA,
        "min_seeds": MIN_SEEDS,
        "n_boot": n_boot,
        "boot_seed": boot_seed,
        "holm_rows": tested,
        "rows": rows,
        "convergence": convergence_check(results, steps),
    }


# ---------------------------------------------------------------------------------------------
# stage 4: the write-up, generated from ablation.json alone


def _fmt(x: Any, f: str) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, f)


def _pm(mean: Any, sd: Any, f: str) -> str:
    """``mean ± sd`` (``f`` may carry a sign for the mean; the SD never has one)."""
    return _fmt(mean, f) if sd is None else f"{_fmt(mean, f)} ± {_fmt(sd, f.lstrip('+'))}"


def _ci(ci: Sequence[float] | None, f: str) -> str:
    return "–" if not ci else f"[{format(ci[0], '+' + f)}, {format(ci[1], '+' + f)}]"


def _sentence(data: Mapping[str, Any]) -> str:
    p = data["protocol"]
    m = data["meta"]
    w, h = p["input_size"]
    return (
        f"Protocol: {p['steps']} steps of batch {p['batch_size']} per run (equal steps), input {w}x{h}, "
        f"seeds {', '.join(str(s) for s in p['seeds'])} for every row (paired: same data order and shared "
        f"initial weights), final weights on all {m['test_images']} test images (BOP protocol), "
        f"{m['device_desc']}. Data: {m['data_desc']}. Command: `{m['command']}`."
    )


def markdown(data: Mapping[str, Any]) -> str:
    """The full write-up of ``ablation.json`` (``data``): the primary table with intervals and
    verdicts, the secondary metrics, the cost per step, the budget check and every run. A pure
    function of ``data``: the same JSON gives the same bytes."""
    s = data["summary"]
    rows = s["rows"]
    prim = next(c for c in COLUMNS if c[0] == s["primary"])
    lines = ["# SEMPose ablation (paired seeds, equal steps)", "", _sentence(data), ""]
    if data["meta"]["test_images"] < MIN_TEST_IMAGES:
        lines += [
            f"**Not the protocol:** {data['meta']['test_images']} test images (the protocol needs "
            f"{MIN_TEST_IMAGES}).",
            "",
        ]
    conv = s.get("convergence")
    if conv is None:
        lines += [
            "**Budget check:** not run (A0 at twice the steps is missing): whether the budget has "
            "left the fast-rising phase is unknown.",
            "",
        ]
    else:
        state = "passes" if conv["passes"] else "FAILS (the budget is still in the fast-rising phase)"
        lines += [
            f"**Budget check** (validation on a held-out training scene, seeds "
            f"{', '.join(str(x) for x in conv['seeds'])}): A0's AUC ADD-S "
            f"{conv['val_auc_adds_at_steps']:.1f} "
            f"at {conv['steps']} steps, {conv['val_auc_adds_at_2x']:.1f} at {2 * conv['steps']}: "
            f"gain {conv['gain']:+.1f} points against the allowed {conv['points']:g}: {state}.",
            "",
        ]
    lines += [
        f"Primary metric, declared before the runs: {prim[1]} (VOCap). Δ: mean over the paired seeds of "
        f"row − A0 (the paper's claim: Δ < 0). Interval: two-level bootstrap ({s['n_boot']} resamples of the "
        f"seeds and of the test images within each run) at the Holm-adjusted level over the "
        f"{len(s['holm_rows'])} rows tested (family-wise {100 * s['alpha']:g} %). Verdict: supports / "
        "contradicts the paper's claim when that interval excludes 0 on its side / the other side, else "
        f"cannot decide; a row needs {s['min_seeds']} paired seeds.",
        "",
        f"| row | seeds | {prim[1]} | paper | Δ vs A0 ± SD | paper Δ | Holm interval (level) | adj. p "
        "| verdict |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    f = prim[2]
    for row, info in rows.items():
        c = info["columns"][prim[0]]
        paper = _fmt(PAPER[row][PAPER_KEYS.index(prim[0])], f)
        if row == "A0":
            lines.append(
                f"| A0 ({ROWS['A0']}) | {len(info['seeds'])} | {_pm(c['mean'], c['sd'], f)} | {paper} "
                "| | | | | reference |"
            )
            continue
        level = f" ({100 * c['holm_level']:.1f} %)" if "holm_level" in c else ""
        lines.append(
            f"| {row} ({ROWS[row]}) | {len(info['paired_seeds'])} | {_pm(c['mean'], c['sd'], f)} | {paper} | "
            f"{_pm(c.get('diff_mean'), c.get('diff_sd'), '+' + f)} | {_fmt(c.get('paper_diff'), '+' + f)} | "
            f"{_ci(c.get('ci_holm'), f)}{level} | {_fmt(c.get('p_holm'), '.3f')} | "
            f"**{info['verdict']}**: {info['verdict_why']} |"
        )
    lines += [
        "",
        "Secondary metrics (exploratory, no correction): mean ± SD over the seeds; Δ: paired "
        "difference to A0, mean ± SD over the seeds, with its unadjusted 95 % bootstrap interval "
        "where the metric is a sum over test targets.",
        "",
    ]
    sec = [c for c in COLUMNS if c[0] != prim[0]]
    lines += [
        "| row | " + " | ".join(f"{c[1]} | Δ {c[1]}" for c in sec) + " |",
        "|---|" + "---:|---:|" * len(sec),
    ]
    for row, info in rows.items():
        cells = [row]
        for key, _hdr, fk, _hi in sec:
            c = info["columns"][key]
            cells.append(_pm(c["mean"], c["sd"], fk))
            if row == "A0" or "diff_mean" not in c:
                cells.append("")
            else:
                d = _pm(c["diff_mean"], c["diff_sd"], "+" + fk)
                cells.append(d + (f" {_ci(c['ci95'], fk)}" if c.get("ci95") else ""))
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Cost per training step (batch of the protocol): CPU seconds of the training process "
        "(validation excluded), wall seconds, and GFLOPs of forward + backward "
        "(`torch.utils.flop_counter`, 2 per multiply-add); shared init: share of A0's initial "
        "weights the row starts from.",
        "",
        "| row | CPU s/step | wall s/step | GFLOP/step | shared init |",
        "|---|---:|---:|---:|---:|",
    ]
    for row, info in rows.items():
        sh = info.get("shared_init") or {}
        share = f"{100 * sh['copied'] / sh['total']:.0f} %" if sh.get("total") else "–"
        lines.append(
            f"| {row} | {_fmt(info['cpu_s_per_step'], '.3f')} | {_fmt(info['wall_s_per_step'], '.3f')} | "
            f"{_fmt(info['gflops_per_step'], '.2f')} | {share} |"
        )
    lines += [
        "",
        "![validation curves of the ablation runs](ablation_curves.png)",
        "",
        "## Every run",
        "",
        "| row | seed | steps | CPU s (train) | CPU s (all) | " + " | ".join(c[1] for c in COLUMNS) + " |",
        "|---|---:|---:|---:|---:|" + "---:|" * len(COLUMNS),
    ]
    for r in data["runs"]:
        lines.append(
            f"| {r['row']} | {r['seed']} | {r['steps']} | {_fmt(r['cpu_s_train'], '.0f')} | "
            f"{_fmt(r['cpu_s_total'], '.0f')} | "
            + " | ".join(_fmt(r["overall"].get(k), fk) for k, _h, fk, _ in COLUMNS)
            + " |"
        )
    lines.append("")
    return "\n".join(lines)


def short_table(data: Mapping[str, Any]) -> str:
    """The README's table: per row the paired seeds, Δ of the primary metric against A0 with its
    Holm-adjusted interval, the paper's Δ, and the verdict."""
    s = data["summary"]
    prim = next(c for c in COLUMNS if c[0] == s["primary"])
    lines = [
        f"| row | seeds | Δ {prim[1]} vs A0 [Holm interval] | paper Δ | verdict |",
        "|---|---:|---:|---:|---|",
    ]
    for row, info in s["rows"].items():
        if row == "A0":
            c = info["columns"][prim[0]]
            lines.append(
                f"| A0 | {len(info['seeds'])} | {prim[1]} {_pm(c['mean'], c['sd'], '.1f')} | "
                f"{PAPER['A0'][PAPER_KEYS.index(prim[0])]:.1f} | reference |"
            )
            continue
        c = info["columns"][prim[0]]
        lines.append(
            f"| {row} | {len(info['paired_seeds'])} | {_fmt(c.get('diff_mean'), '+.1f')} "
            f"{_ci(c.get('ci_holm'), '.1f')} | {_fmt(c.get('paper_diff'), '+.1f')} | {info['verdict']} |"
        )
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


def plot_curves(results: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Validation AUC ADD-S and ADD(-S) 0.1d (held-out training scene) against the step, one
    line per run (dashed: the budget check's runs at twice the steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    colors = {row: f"C{i}" for i, row in enumerate(ROWS)}
    steps = min(int(r["steps"]) for r in results)
    for r in results:
        pts = r.get("curve", [])
        for ax, key in zip(axes, ("auc_adds_vocap", "add_or_adds_recall_0.1d"), strict=True):
            y = [p.get(key) if p.get(key) is not None else float("nan") for p in pts]
            ax.plot(
                [p["step"] for p in pts],
                y,
                color=colors[r["row"]],
                marker="o",
                lw=1,
                ls="-" if int(r["steps"]) == steps else "--",
                label=r["row"]
                if r["seed"] == min(q["seed"] for q in results if q["row"] == r["row"])
                else None,
            )
    for ax, name in zip(axes, ("AUC ADD-S (VOCap), validation", "ADD(-S) 0.1d (%), validation"), strict=True):
        ax.set_xlabel("training step")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=2, fontsize=8)
    fig.suptitle("Ablation runs: validation on a held-out training scene (one line per run)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)


def machine(device: str) -> str:
    """The machine in words: the CPU model and cores, and the GPU on CUDA."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    text = f"{model}, {os.cpu_count()} cores"
    if device == "cuda":
        import torch

        text += f", {torch.cuda.get_device_name(0)}"
    return text


def build_json(
    results: Sequence[Mapping[str, Any]],
    protocol: Mapping[str, Any],
    meta: Mapping[str, Any],
    n_boot: int = 4000,
) -> dict[str, Any]:
    """``ablation.json``: the protocol, the summary (intervals, verdicts, budget check) and every
    run without its per-target errors (those stay in the run records)."""
    order = {r: i for i, r in enumerate(ROWS)}
    runs = sorted(results, key=lambda r: (int(r["steps"]), order[r["row"]], int(r["seed"])))
    keep = (
        "row",
        "seed",
        "steps",
        "status",
        "cpu_s_train",
        "cpu_s_per_step",
        "wall_s_per_step",
        "cpu_s_total",
        "flops_per_step",
        "shared_init",
        "device",
        "overall",
        "curve",
        "finished_at",
    )
    return {
        "protocol": dict(protocol),
        "meta": dict(meta),
        "paper": PAPER,
        "summary": summarize(results, int(protocol["steps"]), n_boot=n_boot),
        "runs": [{k: r.get(k) for k in keep} for r in runs],
    }


def write_outputs(
    out: Path,
    docs: Path | None,
    readme: Path | None,
    results: Sequence[Mapping[str, Any]],
    protocol: Mapping[str, Any],
    meta: Mapping[str, Any],
    n_boot: int = 4000,
) -> dict[str, Any]:
    """Writes ablation.json / .md / the curves into ``out`` (and ``docs``, with the table block of
    ``docs/ablation.md``), and the README's short table; returns the JSON data."""
    data = build_json(results, protocol, meta, n_boot)
    text = json.dumps(data, indent=1) + "\n"
    data = json.loads(text)  # the write-up is made from what the file holds
    md = markdown(data)
    atomic_write(out / "ablation.json", text)
    atomic_write(out / "ablation.md", md)
    plot_curves(results, out / "ablation_curves.png")
    if docs is not None:
        atomic_write(docs / "ablation.json", text)
        atomic_write(docs / "ablation_table.md", md)
        shutil.copyfile(out / "ablation_curves.png", docs / ".ablation_curves.tmp.png")
        os.replace(docs / ".ablation_curves.tmp.png", docs / "ablation_curves.png")
        fill_block(
            docs / "ablation.md", "TABLE", md.split("\n", 2)[2].replace("\n## Every run", "\n### Every run")
        )
    if readme is not None and not fill_block(readme, "ABLATION_SHORT", short_table(data)):
        _log(f"{readme}: no <!-- ABLATION_SHORT --> block, README not updated")
    return data


def regenerate(json_path: Path) -> str:
    """The write-up of an existing ablation.json (what ``--from-json`` prints)."""
    return markdown(json.loads(json_path.read_text()))


# ---------------------------------------------------------------------------------------------
# the driver


def commit_record(path: Path) -> None:
    """``git commit`` of one run record (only that path), so that a finished run survives the
    session that ran it; a failure is logged, never fatal."""
    try:
        top = subprocess.run(
            ["git", "-C", str(path.parent), "rev-parse", "--show-toplevel"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
        rel = os.path.relpath(path.resolve(), top)
        subprocess.run(["git", "-C", top, "add", "--", rel], check=True, capture_output=True)
        subprocess.run(
            ["git", "-C", top, "commit", "-q", "-m", f"ablation: run record {path.stem}", "--", rel],
            check=True,
            capture_output=True,
        )
    except (OSError, subprocess.CalledProcessError) as exc:
        _log(f"commit of {path} failed: {exc}")


def load_records(folder: Path, wanted: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """The finished runs among ``wanted`` (key -> spec) that ``folder`` holds a record of with the
    same spec (:func:`spec_identity`)."""
    out: dict[str, dict[str, Any]] = {}
    for key, spec in wanted.items():
        p = folder / f"{key}.json"
        if not p.is_file():
            continue
        try:
            rec = json.loads(p.read_text())
        except json.JSONDecodeError:
            continue
        if spec_identity(rec.get("spec", {})) == spec_identity(spec):
            out[key] = rec["result"]
    return out


def within_budget(
    finished: Sequence[Mapping[str, Any]], running_steps: Sequence[int], steps: int, max_cpu_hours: float
) -> bool:
    """Whether a run of ``steps`` may start: the CPU time of the ``finished`` runs (training,
    loader, validation, evaluation) plus the estimates of the running ones and of this one stays
    within ``max_cpu_hours``. Estimates: the finished runs' mean CPU seconds per step (overheads
    included, so they err on the long side) times the steps; none before a run has finished."""
    per = [float(r["cpu_s_total"]) / max(int(r["steps"]), 1) for r in finished]
    rate = float(np.mean(per)) if per else 0.0
    used = sum(float(r["cpu_s_total"]) for r in finished)
    return used + rate * (sum(running_steps) + steps) <= 3600.0 * max_cpu_hours


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", default="runs/ablation", help="output folder (default runs/ablation)")
    p.add_argument("--data", default=None, help="dataset folder (default <out>/data)")
    p.add_argument(
        "--docs",
        default=None,
        help="also write ablation.json / ablation_table.md / the curves "
        "here and fill the table block of DOCS/ablation.md",
    )
    p.add_argument(
        "--readme", default=None, help="also fill the <!-- ABLATION_SHORT --> table of this README"
    )
    p.add_argument(
        "--records",
        default=None,
        help="folder of the run records (default DOCS/ablation_runs with --docs, else <out>/records)",
    )
    p.add_argument("--commit", action="store_true", help="git-commit each run record as it finishes")
    p.add_argument(
        "--rows",
        default="all",
        help="'all' (default), 'central' (A0 B0 D0 E0) or a comma list; A0 always runs",
    )
    p.add_argument(
        "--seeds", type=int, nargs="+", default=[0, 1, 2, 3], help="seeds of every row (default 0 1 2 3)"
    )
    p.add_argument(
        "--steps",
        type=int,
        default=DEFAULT_STEPS,
        help=f"training steps of every run (default {DEFAULT_STEPS}: a placeholder until the budget "
        "check has run; docs/ablation.md)",
    )
    p.add_argument(
        "--input-size",
        type=int,
        nargs=2,
        default=[320, 240],
        metavar=("W", "H"),
        help="network input size (default 320 240, the images' own size)",
    )
    conv = p.add_mutually_exclusive_group()
    conv.add_argument(
        "--no-convergence", action="store_true", help="skip the budget check's runs (A0 at 2x steps)"
    )
    conv.add_argument(
        "--convergence-only",
        action="store_true",
        help="run only the budget check (A0 at --steps and 2x on the first two seeds) and stop",
    )
    p.add_argument(
        "--max-cpu-hours",
        type=float,
        default=8.0,
        help="start no run that would take the study beyond this many CPU-hours (default 8)",
    )
    p.add_argument("--parallel", type=int, default=2, help="runs at a time (default 2; 1 on a GPU)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="training and inference device")
    p.add_argument("--loader-workers", type=int, default=1, help="data loader workers per run (default 1)")
    p.add_argument("--val-points", type=int, default=4, help="validations per run (default 4)")
    p.add_argument("--val-images", type=int, default=100, help="images of the held-out scene per validation")
    p.add_argument("--bootstrap", type=int, default=4000, help="bootstrap resamples (default 4000)")
    p.add_argument("--train-images", type=int, default=DATA["train_images"])
    p.add_argument("--test-images", type=int, default=DATA["test_images"])
    p.add_argument("--images-per-scene", type=int, default=DATA["images_per_scene"])
    p.add_argument("--workers", type=int, default=2, help="processes for the data generation (default 2)")
    p.add_argument("--data-only", action="store_true", help="generate the dataset and stop")
    p.add_argument(
        "--report", action="store_true", help="train nothing: rewrite the outputs from the records"
    )
    p.add_argument(
        "--plan", action="store_true", help="print the runs and their estimated CPU-hours, train nothing"
    )
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(Path(args.worker))
    try:
        rows = parse_rows(args.rows)
    except ValueError as exc:
        p.error(str(exc))
    if args.steps < 1 or args.parallel < 1 or args.val_points < 1 or not args.max_cpu_hours > 0:
        p.error("--steps, --parallel, --val-points must be >= 1 and --max-cpu-hours > 0")
    if len(set(args.seeds)) != len(args.seeds):
        p.error(f"--seeds: duplicates in {args.seeds}")
    out = Path(args.out)
    root = Path(args.data) if args.data else out / "data"
    docs = Path(args.docs) if args.docs else None
    readme = Path(args.readme) if args.readme else None
    records = Path(args.records) if args.records else (docs / "ablation_runs" if docs else out / "records")
    data = {
        **DATA,
        "train_images": args.train_images,
        "test_images": args.test_images,
        "images_per_scene": args.images_per_scene,
    }
    info = ensure_data(root, data, args.workers)
    occl = occlusion_stats(root)
    _log(f"data: {occl}")
    if args.data_only:
        return 0

    def spec(row: str, seed: int, steps: int) -> dict[str, Any]:
        return run_spec(
            row,
            seed,
            root.resolve(),
            steps,
            args.input_size,
            args.val_points,
            args.val_images,
            args.device,
            args.loader_workers,
            data,
        )

    # the queue, fixed before any result: the budget check first, then seed by seed, every row
    conv_runs = (
        []
        if args.no_convergence
        else [
            (row, s, n)
            for s in args.seeds[:CONVERGENCE_SEEDS]
            for row, n in (("A0", args.steps), ("A0", 2 * args.steps))
        ]
    )
    study = [] if args.convergence_only else [(r, s, args.steps) for s in args.seeds for r in rows]
    queue = list(dict.fromkeys(conv_runs + study))
    specs = {run_key(*q): spec(*q) for q in queue}
    argv_list = list(argv if argv is not None else sys.argv[1:])
    protocol = {
        "steps": args.steps,
        "input_size": list(args.input_size),
        "seeds": list(args.seeds),
        "rows": rows,
        "batch_size": BASE_CONFIG["schedule"]["batch_size"],
        "primary": PRIMARY,
        "alpha": ALPHA,
        "min_seeds": MIN_SEEDS,
        "val_images": args.val_images,
        "val_points": args.val_points,
        "device": args.device,
        "max_cpu_hours": args.max_cpu_hours,
        "base_config": specs[run_key("A0", args.seeds[0], args.steps)]["config"] if study else None,
    }
    if protocol["base_config"] is not None:
        protocol["base_config"] = spec_identity({"config": protocol["base_config"]})["config"]
    meta = {
        "command": "python benchmarks/ablation.py "
        + " ".join(a for a in argv_list if a not in ("--report", "--plan")),
        "device_desc": f"{args.device} ({machine(args.device)})",
        "data": data,
        "data_stats": occl,
        "data_generation": info,
        "test_images": occl["images"],
        "data_desc": (
            f"`sempose synth` {data['train_images']} train_pbr images (last scene held out for validation) + "
            f"{data['test_images']} test images {data['width']}x{data['height']}, "
            f"objects {data['object_ids']}, "
            f"{data['objects_per_image']} per image, spread {data['spread']}; test split: "
            f"{occl['objects_per_image']} objects per image, visib_fract <0.3 / 0.3-0.7 / >=0.7: "
            f"{100 * occl['visib_below_0.3']:.0f} / {100 * occl['visib_0.3_0.7']:.0f} / "
            f"{100 * occl['visib_above_0.7']:.0f} %"
        ),
    }
    done = load_records(records, specs)
    if args.plan or args.report:
        per_step = [r["cpu_s_total"] / max(r["steps"], 1) for r in done.values()]
        if args.plan:
            est = float(np.mean(per_step)) if per_step else None
            steps_all = sum(n for _, _, n in queue)
            hours = "unknown (no finished run to measure)" if est is None else f"{est * steps_all / 3600:.2f}"
            print(
                json.dumps(
                    {
                        "runs": [run_key(*q) for q in queue],
                        "finished": sorted(done),
                        "steps_total": steps_all,
                        "cpu_s_per_step_measured": est,
                        "cpu_hours_estimate": hours,
                    },
                    indent=1,
                )
            )
            return 0
        if done:
            write_outputs(out, docs, readme, list(done.values()), protocol, meta, args.bootstrap)
        _log(f"report: {len(done)} finished runs of {len(queue)}")
        return 0 if done else 1

    results: dict[str, dict[str, Any]] = dict(done)
    for key in done:
        _log(f"{key}: reusing its record in {records}")
    running: list[tuple[str, Path, Any, Any]] = []
    failed: list[str] = []
    skipped: list[str] = []
    pending = [q for q in queue if run_key(*q) not in done]

    while pending or running:
        while pending and len(running) < args.parallel:
            row, seed, steps = pending.pop(0)
            key = run_key(row, seed, steps)
            rdir = out / "runs" / key
            live = _live_worker(rdir)
            if live is not None:  # a worker of an earlier driver is still training it: wait for it
                _log(f"{key}: adopting the running worker {live.pid}")
                running.append((key, rdir, live, None))
                continue
            ahead = [int(k.rsplit("-n", 1)[1]) for k, *_ in running]
            if not within_budget(list(results.values()), ahead, steps, args.max_cpu_hours):
                skipped.append(key)
                continue
            sp = rdir / "spec.json"
            if (rdir / "result.json").is_file() and sp.is_file() and json.loads(sp.read_text()) == specs[key]:
                rec = {"spec": specs[key], "result": json.loads((rdir / "result.json").read_text())}
            else:
                (rdir / "result.json").unlink(missing_ok=True)
                atomic_write(sp, json.dumps(specs[key], indent=2) + "\n")
                log = open(rdir / "log.txt", "wb")  # noqa: SIM115 - closed when the run ends
                cmd_w = [sys.executable, str(Path(__file__).resolve()), "--worker", str(sp)]
                _log(f"{key}: training {steps} steps -> {rdir}")
                running.append(
                    (
                        key,
                        rdir,
                        subprocess.Popen(cmd_w, stdout=log, stderr=subprocess.STDOUT, env=_env()),
                        log,
                    )
                )
                continue
            _log(f"{key}: reusing {rdir / 'result.json'}")
            atomic_write(records / f"{key}.json", json.dumps(rec) + "\n")
            results[key] = rec["result"]
        if running:
            time.sleep(2.0)
        for item in list(running):
            key, rdir, proc, log = item
            if proc.poll() is None:
                continue
            running.remove(item)
            if log is not None:
                log.close()
            if proc.returncode == 0 and (rdir / "result.json").is_file():
                res = json.loads((rdir / "result.json").read_text())
                rp = records / f"{key}.json"
                atomic_write(rp, json.dumps({"spec": specs[key], "result": res}) + "\n")
                if args.commit:
                    commit_record(rp)
                results[key] = res
                o = res["overall"]
                _log(
                    f"{key}: {res['steps']} steps, {res['cpu_s_total']:.0f} CPU-s, AUC ADD(-S) "
                    f"{o.get('auc_add_or_adds_vocap')}, AUC ADD-S {o.get('auc_adds_vocap')}"
                )
                write_outputs(out, docs, readme, list(results.values()), protocol, meta, args.bootstrap)
            else:
                failed.append(key)
                _log(f"{key}: FAILED (rc {proc.returncode}), see {rdir / 'log.txt'}")
    if results:
        write_outputs(out, docs, readme, list(results.values()), protocol, meta, args.bootstrap)
    if skipped:
        _log(f"not started (over --max-cpu-hours {args.max_cpu_hours:g}): {skipped}")
    if failed:
        _log(f"failed runs: {failed}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
