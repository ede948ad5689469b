"""Benchmark: ``sempose eval`` (the real command, in a subprocess) on 50,000 estimates over 21
objects of ~2,600 model points (YCB-V-like symmetries), against a budget of 60 s (an evaluation
should take about a minute, not the hours of a per-pair loop).

The dataset (21 models, 2,500 images x 21 GT in 25 scenes, targets) and the results CSV are
generated in a temporary folder first (not timed). Also reported: the command's peak RSS
(2 GiB budget), its CPU time (informative when the machine is shared; budget 60 s x cores)
and the time to open a 100,000-image split (10 s budget: "opens in seconds").
Last stdout line: the JSON object of the ``benchmarks/run_all.py`` contract.

``--ycbv-scale``: the YCB-V PoseCNN protocol at its real size instead — the
whole 20,738-image test split indexed (12 scenes, 4-7 GT per image), 2,949 keyframe images with
their targets (about 13k), 21 objects with 2,562-10,242 model points (icospheres standing in
for models_eval), YCB-V-like symmetries, and a results CSV with one estimate per GT of *every*
test image (about 100k rows, as `sempose predict` on the whole split writes). Times
``sempose eval --protocol ycbv-posecnn --targets ...`` against a 30 s budget.

``--bop19``: the BOP Challenge's evaluation at YCB-V's size, VSD included (900 images with
depth, 4,123 targets, 20,000 estimates, models_eval/): ``sempose eval --protocol bop19``
against a 2-minute budget on 2 cores; prints the CPU (lscpu) and the load average around it.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from sempose.data.bop import BopWriter
from sempose.data.results import Results, write_results

N_OBJECTS = 21
N_SCENES = 25
IMAGES_PER_SCENE = 100
N_ESTIMATES = 50_000
BUDGET_S = 60.0
MEMORY_BUDGET_MIB = 2048.0
CPU_CORES = os.cpu_count() or 1
OPEN_BUDGET_S = 10.0
# YCB-V-like symmetries: continuous about z for 1, 13, 18 (1 also a flip), discrete for the rest.
CONTINUOUS = {1, 13, 18}
DISCRETE = {1: 1, 14: 1, 16: 3, 19: 1, 20: 1, 21: 3}


def build(root: Path, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    w = BopWriter(root)
    K = np.array([[1066.8, 0.0, 312.99], [0.0, 1067.5, 241.31], [0.0, 0.0, 1.0]])
    w.write_camera(K, 640, 480, depth_scale=0.1)
    meshes, infos = {}, {}
    for oid in range(1, N_OBJECTS + 1):
        m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)  # 2,562 vertices
        m.apply_scale(rng.uniform(20, 110, 3))
        meshes[oid] = m
        info: dict = {}
        if oid in CONTINUOUS:
            info["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
        if oid in DISCRETE:
            n = DISCRETE[oid] + 1
            syms = []
            for k in range(1, n):
                S = np.eye(4)
                S[:3, :3] = Rotation.from_euler(
                    "x" if n == 2 else "z", 360.0 * k / n, degrees=True
                ).as_matrix()
                syms.append(S)
            info["symmetries_discrete"] = syms
        infos[oid] = info
    w.write_models(meshes, infos)
    targets, rows = [], []
    im_global = 0
    for sid in range(1, N_SCENES + 1):
        cams, gts, gt_info = {}, {}, {}
        for im in range(IMAGES_PER_SCENE):
            cams[im] = {"K": K, "depth_scale": 0.1}
            Rs = Rotation.random(N_OBJECTS, random_state=rng).as_matrix()
            ts = np.c_[rng.uniform(-150, 150, (N_OBJECTS, 2)), rng.uniform(600, 1400, N_OBJECTS)]
            gts[im] = [{"obj_id": o + 1, "R": Rs[o], "t": ts[o]} for o in range(N_OBJECTS)]
            gt_info[im] = [
                {
                    "bbox_obj": [0, 0, 50, 50],
                    "bbox_visib": [0, 0, 40, 40],
                    "px_count_all": 2500,
                    "px_count_valid": 2500,
                    "px_count_visib": 1600,
                    "visib_fract": 0.64,
                }
                for _ in range(N_OBJECTS)
            ]
            for o in range(N_OBJECTS):
                targets.append({"scene_id": sid, "im_id": im, "obj_id": o + 1, "inst_count": 1})
                rows.append((sid, im, o + 1, Rs[o], ts[o], im_global))
            im_global += 1
        w.write_scene_json("test", sid, cams, gts, gt_info)
    w.write_targets(targets)
    # 50,000 estimates: drop random targets, perturb the rest by 0-30 deg and 0-60 mm.
    keep = rng.choice(len(rows), N_ESTIMATES, replace=False)
    keep.sort()
    n = len(keep)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, 30, (n, 1)))).as_matrix()
    R_gt = np.stack([rows[i][3] for i in keep])
    t_gt = np.stack([rows[i][4] for i in keep])
    off = rng.normal(size=(n, 3)) * rng.uniform(0, 35, (n, 1))
    img_time = rng.uniform(0.02, 0.05, im_global)
    res = Results(
        scene_id=np.array([rows[i][0] for i in keep]),
        im_id=np.array([rows[i][1] for i in keep]),
        obj_id=np.array([rows[i][2] for i in keep]),
        score=rng.uniform(0.2, 1.0, n),
        R=dR @ R_gt,
        t=t_gt + off,
        time=img_time[[rows[i][5] for i in keep]],
    )
    return write_results(root / "sempose_bench-test.csv", res)


def open_large_split(root: Path, n_scenes: int = 100, per_scene: int = 1000) -> float:
    """Seconds to open a 100,000-image split (index from scene_camera.json only)."""
    from sempose.data.bop import BopDataset

    w = BopWriter(root)
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    cams = {im: {"K": K, "depth_scale": 0.1} for im in range(per_scene)}
    for sid in range(n_scenes):
        w.write_scene_json("train_pbr", sid, cams)
    t0 = time.perf_counter()
    sp = BopDataset(root).split("train_pbr")
    elapsed = time.perf_counter() - t0
    assert len(sp) == n_scenes * per_scene
    return elapsed


YCBV_SCENES = tuple(range(48, 60))
YCBV_TEST_IMAGES = 20_738
YCBV_KEYFRAMES = 2_949
YCBV_BUDGET_S = 30.0


def build_ycbv_scale(root: Path, seed: int = 0) -> tuple[Path, Path]:
    """Writes the YCB-V-scale dataset; returns (results CSV, keyframe targets JSON)."""
    rng = np.random.default_rng(seed)
    w = BopWriter(root)
    K = np.array([[1066.8, 0.0, 312.99], [0.0, 1067.5, 241.31], [0.0, 0.0, 1.0]])
    w.write_camera(K, 640, 480, depth_scale=0.1)
    meshes, infos = {}, {}
    for oid in range(1, N_OBJECTS + 1):
        m = trimesh.creation.icosphere(subdivisions=4 if oid % 3 else 5, radius=1.0)  # 2,562 / 10,242
        m.apply_scale(rng.uniform(20, 110, 3))
        meshes[oid] = m
        info: dict = {}
        if oid in CONTINUOUS:
            info["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
        if oid in DISCRETE:
            S = np.eye(4)
            S[:3, :3] = Rotation.from_euler("x", 180.0, degrees=True).as_matrix()
            info["symmetries_discrete"] = [S]
        infos[oid] = info
    w.write_models(meshes, infos)
    w.write_models(meshes, infos, subdir="models_eval")
    per_scene = np.full(len(YCBV_SCENES), YCBV_TEST_IMAGES // len(YCBV_SCENES))
    per_scene[: YCBV_TEST_IMAGES % len(YCBV_SCENES)] += 1
    images = [(s, im) for s, n in zip(YCBV_SCENES, per_scene, strict=True) for im in range(1, n + 1)]
    kf = set(rng.choice(len(images), YCBV_KEYFRAMES, replace=False).tolist())
    targets, rows = [], []
    k = 0
    for s, n in zip(YCBV_SCENES, per_scene, strict=True):
        objs = rng.choice(np.arange(1, N_OBJECTS + 1), int(rng.integers(4, 8)), replace=False)
        cams, gts, gt_info = {}, {}, {}
        for im in range(1, n + 1):
            cams[im] = {"K": K, "depth_scale": 0.1}
            Rs = Rotation.random(len(objs), random_state=rng).as_matrix()
            ts = np.c_[rng.uniform(-150, 150, (len(objs), 2)), rng.uniform(600, 1400, len(objs))]
            gts[im] = [{"obj_id": int(o), "R": Rs[j], "t": ts[j]} for j, o in enumerate(objs)]
            gt_info[im] = [
                {
                    "bbox_obj": [0, 0, 50, 50],
                    "bbox_visib": [0, 0, 40, 40],
                    "px_count_all": 2500,
                    "px_count_valid": 2500,
                    "px_count_visib": 1600,
                    "visib_fract": 0.64,
                }  # fmt: skip
                for _ in objs
            ]
            for j, o in enumerate(objs):
                if k in kf:
                    targets.append({"scene_id": s, "im_id": im, "obj_id": int(o), "inst_count": 1})
                rows.append((s, im, int(o), Rs[j], ts[j]))
            k += 1
        w.write_scene_json("test", s, cams, gts, gt_info)
    tpath = root / "test_targets_keyframe.json"
    tpath.write_text(json.dumps(targets))
    n = len(rows)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, 30, (n, 1)))).as_matrix()
    res = Results(
        scene_id=np.array([r[0] for r in rows]),
        im_id=np.array([r[1] for r in rows]),
        obj_id=np.array([r[2] for r in rows]),
        score=rng.uniform(0.2, 1.0, n),
        R=dR @ np.stack([r[3] for r in rows]),
        t=np.stack([r[4] for r in rows]) + rng.normal(size=(n, 3)) * rng.uniform(0, 35, (n, 1)),
        time=np.full(n, 0.03),
    )
    return write_results(root / "sempose_ycbv-test.csv", res), tpath


def main_ycbv_scale() -> int:
    with tempfile.TemporaryDirectory(prefix="sempose_bench_eval_ycbv_") as tmp:
        root = Path(tmp) / "ycbv"
        t0 = time.perf_counter()
        csv, targets = build_ycbv_scale(root)
        print(f"generated YCB-V-scale dataset + results in {time.perf_counter() - t0:.1f} s", flush=True)
        cmd = [
            sys.executable, "-m", "sempose.cli", "eval", "--dataset-root", str(root), "--split", "test",
            "--results", str(csv), "--protocol", "ycbv-posecnn", "--targets", str(targets),
            "--out", str(Path(tmp) / "out"), "--no-progress", "--no-plots",
        ]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_s = usage.ru_utime + usage.ru_stime
        ok = proc.returncode == 0
        if not ok:
            print(proc.stderr[-3000:], file=sys.stderr)
        else:
            m = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
            c = m["counts"]
            print(
                f"rows in file {c['estimates_in_file']}, targets {c['targets']} in "
                f"{YCBV_KEYFRAMES} keyframes of {YCBV_TEST_IMAGES} test images, evaluated "
                f"{c['estimates_evaluated']}; AUC ADD-S {m['overall']['auc_adds_vocap']:.2f}"
            )
            print("step timing (s):", json.dumps(m["timing_s"]))
    print(
        f"sempose eval --protocol ycbv-posecnn at YCB-V scale: {elapsed:.2f} s wall (budget "
        f"{YCBV_BUDGET_S:.0f} s, exit {proc.returncode}), CPU {cpu_s:.1f} s, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    summary = {
        "benchmark": "eval-ycbv-scale",
        "figures": [
            {
                "name": "sempose eval ycbv-posecnn, 2,949 keyframes / 20,738 images, 21 objects",
                "value": round(elapsed, 3),
                "unit": "s",
                "baseline": YCBV_BUDGET_S,
                "baseline_name": "target budget (30 s at YCB-V scale)",
                "ratio": round(elapsed / YCBV_BUDGET_S, 4),
                "target": "<= 1.0",
                "pass": bool(ok and elapsed < YCBV_BUDGET_S),
            }
        ],
    }
    print(json.dumps(summary))
    return 0 if ok else 1


BOP19_IMAGES = 900
BOP19_TARGETS = 4_123
BOP19_ESTIMATES = 20_000
BOP19_BUDGET_S = 120.0


def build_bop19(root: Path, seed: int = 0) -> Path:
    """A YCB-V-sized BOP19 test set: 900 images (640x480, depth rendered from the GT), 21
    objects (icospheres of 2,562 / 10,242 vertices in models/ and models_eval/), 4,123 targets
    (4-5 objects per image, inst_count 1, a few more GT instances below 0.1 visibility that are
    no target), and 20,000 estimates: per target its estimate (0-25 deg, 0-30 mm off) and
    lower-scored ones (beyond inst_count), plus estimates of objects that are no target."""
    from sempose.render import Renderer

    rng = np.random.default_rng(seed)
    w = BopWriter(root)
    K = np.array([[1066.8, 0.0, 312.99], [0.0, 1067.5, 241.31], [0.0, 0.0, 1.0]])
    w.write_camera(K, 640, 480, depth_scale=0.1)
    meshes, infos = {}, {}
    for oid in range(1, N_OBJECTS + 1):
        m = trimesh.creation.icosphere(subdivisions=4 if oid % 3 else 5, radius=1.0)
        m.apply_scale(rng.uniform(20, 90, 3))
        meshes[oid] = m
        info: dict = {}
        if oid in DISCRETE:
            S = np.eye(4)
            S[:3, :3] = Rotation.from_euler("x", 180.0, degrees=True).as_matrix()
            info["symmetries_discrete"] = [S]
        infos[oid] = info
    w.write_models(meshes, infos)
    w.write_models(meshes, infos, subdir="models_eval")
    ren = Renderer([meshes[o] for o in range(1, N_OBJECTS + 1)])
    n_tg = np.full(BOP19_IMAGES, BOP19_TARGETS // BOP19_IMAGES)
    n_tg[: BOP19_TARGETS % BOP19_IMAGES] += 1
    targets, good, other = [], [], []
    per_scene = BOP19_IMAGES // 12
    for k in range(BOP19_IMAGES):
        s, im = 48 + k // per_scene, k % per_scene + 1
        n_hidden = int(rng.random() < 0.3)
        objs = rng.choice(np.arange(1, N_OBJECTS + 1), int(n_tg[k]) + n_hidden, replace=False)
        Rs = Rotation.random(len(objs), random_state=rng).as_matrix()
        ts = np.c_[rng.uniform(-150, 150, (len(objs), 2)), rng.uniform(600, 1200, len(objs))]
        vis = np.r_[rng.uniform(0.15, 1.0, int(n_tg[k])), rng.uniform(0.0, 0.09, n_hidden)]
        depth = ren.render(K, 640, 480, objs - 1, Rs, ts).depth
        w.write_image("test", s, im, np.zeros((480, 640, 3), np.uint8), depth=depth, depth_scale=0.1)
        gts = [{"obj_id": int(o), "R": Rs[j], "t": ts[j]} for j, o in enumerate(objs)]
        gi = [{"bbox_obj": [0, 0, 50, 50], "bbox_visib": [0, 0, 40, 40], "px_count_all": 2500,
               "px_count_valid": 2500, "px_count_visib": int(2500 * v), "visib_fract": float(v)}
              for v in vis]  # fmt: skip
        for j in range(int(n_tg[k])):
            targets.append({"scene_id": s, "im_id": im, "obj_id": int(objs[j]), "inst_count": 1})
            good.append((s, im, int(objs[j]), Rs[j], ts[j]))
        other.append((s, im, objs, Rs, ts, gts, gi))
    # scene files: one write per scene
    for s in sorted({o[0] for o in other}):
        mine = [o for o in other if o[0] == s]
        w.write_scene_json(
            "test", s, {o[1]: {"K": K, "depth_scale": 0.1} for o in mine}, {o[1]: o[5] for o in mine},
            {o[1]: o[6] for o in mine},
        )  # fmt: skip
    w.write_targets(targets)
    n_extra = BOP19_ESTIMATES - len(good)
    rows = [(g, 1.0) for g in good]
    # the rest: lower-scored duplicates of targets (beyond inst_count) and non-target objects
    dup = rng.choice(len(good), n_extra - n_extra // 10, replace=True)
    rows += [(good[i], 0.5) for i in dup]
    for _ in range(n_extra // 10):
        s, im = good[int(rng.integers(len(good)))][:2]
        R = Rotation.random(random_state=rng).as_matrix()
        rows.append(((s, im, int(rng.integers(1, N_OBJECTS + 1)), R, np.array([0.0, 0.0, 900.0])), 0.4))
    n = len(rows)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, 25, (n, 1)))).as_matrix()
    res = Results(
        scene_id=np.array([r[0][0] for r in rows]),
        im_id=np.array([r[0][1] for r in rows]),
        obj_id=np.array([r[0][2] for r in rows]),
        score=np.array([r[1] for r in rows]) * rng.uniform(0.5, 1.0, n),
        R=dR @ np.stack([r[0][3] for r in rows]),
        t=np.stack([r[0][4] for r in rows]) + rng.normal(size=(n, 3)) * rng.uniform(0, 17, (n, 1)),
        time=np.full(n, 0.05),
    )
    return write_results(root / "sempose_ycbv-test.csv", res)


def _cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    except OSError:
        return "unknown CPU"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def main_bop19() -> int:
    """``sempose eval --protocol bop19`` with VSD at the BOP Challenge's YCB-V size (900 images,
    4,123 targets, 20,000 estimates) against a 2-minute budget."""
    with tempfile.TemporaryDirectory(prefix="sempose_bench_eval_bop19_") as tmp:
        root = Path(tmp) / "ycbv"
        t0 = time.perf_counter()
        csv = build_bop19(root)
        print(f"generated the BOP19 YCB-V-size set in {time.perf_counter() - t0:.1f} s", flush=True)
        cmd = [
            sys.executable, "-m", "sempose.cli", "eval", "--dataset-root", str(root), "--split", "test",
            "--results", str(csv), "--protocol", "bop19", "--out", str(Path(tmp) / "out"),
            "--no-progress", "--no-plots",
        ]  # fmt: skip
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_s = usage.ru_utime + usage.ru_stime
        ok = proc.returncode == 0
        if not ok:
            print(proc.stderr[-3000:], file=sys.stderr)
        else:
            print("\n".join(proc.stdout.splitlines()[-14:]))
            m = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
            c = m["counts"]
            print(
                f"images {BOP19_IMAGES}, targets {c['targets']}, estimates in file {c['estimates_in_file']}, "
                f"evaluated {c['estimates_evaluated']}"
            )
            print("step timing (s):", json.dumps(m["timing_s"]))
    print(
        f"sempose eval --protocol bop19 (VSD on) at YCB-V size: {elapsed:.2f} s wall (budget "
        f"{BOP19_BUDGET_S:.0f} s, exit {proc.returncode}), CPU {cpu_s:.1f} s, {os.cpu_count()} cores "
        f"({_cpu_name()}), load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f}"
    )
    summary = {
        "benchmark": "eval-bop19",
        "figures": [
            {
                "name": "sempose eval bop19 incl. VSD, 900 images / 4,123 targets / 20,000 estimates",
                "value": round(elapsed, 3),
                "unit": "s",
                "baseline": BOP19_BUDGET_S,
                "baseline_name": "target budget: 2 minutes on 2 cores",
                "ratio": round(elapsed / BOP19_BUDGET_S, 4),
                "target": "<= 1.0",
                "pass": bool(ok and elapsed < BOP19_BUDGET_S),
            }
        ],
    }
    print(json.dumps(summary))
    return 0 if ok else 1


def main() -> int:
    if "--ycbv-scale" in sys.argv[1:]:
        return main_ycbv_scale()
    if "--bop19" in sys.argv[1:]:
        return main_bop19()
    with tempfile.TemporaryDirectory(prefix="sempose_bench_eval_") as tmp:
        root = Path(tmp) / "bench"
        t0 = time.perf_counter()
        csv = build(root)
        print(f"generated dataset + {N_ESTIMATES} estimates in {time.perf_counter() - t0:.1f} s", flush=True)
        cmd = [
            sys.executable,
            "-m",
            "sempose.cli",
            "eval",
            "--dataset-root",
            str(root),
            "--split",
            "test",
            "--results",
            str(csv),
            "--out",
            str(Path(tmp) / "out"),
            "--no-progress",
        ]
        env = dict(os.environ)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        elapsed = time.perf_counter() - t0
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        peak_mib = usage.ru_maxrss / 1024.0
        cpu_s = usage.ru_utime + usage.ru_stime
        print(proc.stdout[-3000:])
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
        ok = proc.returncode == 0 and (Path(tmp) / "out" / "metrics.json").is_file()
        if ok:
            m = json.loads((Path(tmp) / "out" / "metrics.json").read_text())
            print(
                f"estimates evaluated: {m['counts']['estimates_evaluated']}, "
                f"AUC ADD-S (VOCap) {m['overall']['auc_adds_vocap']:.2f}"
            )
            print("step timing (s):", json.dumps(m["timing_s"]))
        open_s = open_large_split(Path(tmp) / "large")
    print(
        f"sempose eval wall time: {elapsed:.2f} s (budget {BUDGET_S:.0f} s, exit {proc.returncode}), "
        f"CPU {cpu_s:.1f} s (user+sys, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}), "
        f"peak RSS {peak_mib:.0f} MiB; opening a 100k-image split: {open_s:.2f} s"
    )
    summary = {
        "benchmark": "eval",
        "figures": [
            {
                "name": f"sempose eval {N_ESTIMATES // 1000}k estimates, {N_OBJECTS} objects x 2562 pts",
                "value": round(elapsed, 3),
                "unit": "s",
                "baseline": BUDGET_S,
                "baseline_name": "target budget (60 s)",
                "ratio": round(elapsed / BUDGET_S, 4),
                "target": "<= 1.0",
                "pass": bool(ok and elapsed < BUDGET_S),
            },
            {
                "name": "sempose eval CPU time (user+sys, all threads)",
                "value": round(cpu_s, 3),
                "unit": "s",
                "baseline": BUDGET_S * CPU_CORES,
                "baseline_name": f"60 s budget x {CPU_CORES} cores of this machine",
                "ratio": round(cpu_s / (BUDGET_S * CPU_CORES), 4),
                "target": "<= 1.0",
                "pass": bool(ok and cpu_s < BUDGET_S * CPU_CORES),
            },
            {
                "name": "sempose eval peak memory (RSS)",
                "value": round(peak_mib, 1),
                "unit": "MiB",
                "baseline": MEMORY_BUDGET_MIB,
                "baseline_name": "memory budget (bounded)",
                "ratio": round(peak_mib / MEMORY_BUDGET_MIB, 4),
                "target": "<= 1.0",
                "pass": bool(peak_mib < MEMORY_BUDGET_MIB),
            },
            {
                "name": "open a 100,000-image split (BopSplit index)",
                "value": round(open_s, 3),
                "unit": "s",
                "baseline": OPEN_BUDGET_S,
                "baseline_name": "'opens in seconds' budget (10 s)",
                "ratio": round(open_s / OPEN_BUDGET_S, 4),
                "target": "<= 1.0",
                "pass": bool(open_s < OPEN_BUDGET_S),
            },
        ],
    }
    print(json.dumps(summary))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
