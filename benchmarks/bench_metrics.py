"""Pose metrics: SEMPose (Rust core) against the bop_toolkit methods reproduced with numpy/scipy,
measured in the same run.

1. **ADD-S, batched** (target >= 30x at 20,000 points on a 2-core machine, values
   exact): ``metrics.ModelSet([pts]).add_s(...)`` over all pose pairs, model preparation
   included, against bop_toolkit's ``adi`` per pair (a scipy cKDTree built on the estimate-posed
   points, queried with the GT-posed points, 1 worker). Two pose distributions:
   ``realistic`` (80 % of the estimates within a few mm / degrees of the truth: 2 deg and 8 mm
   per axis; 20 % gross errors: a uniformly random rotation and 80 mm per axis) and
   ``all gross`` (every estimate a gross error: the worst case). ``cores used``: our CPU
   time over our wall time (2.0: both cores were ours; near 1.0: another job held one, and
   the ratio against the single-threaded baseline is then about half what it would be).
2. **One call, one pose pair** (target: at least as fast as bop_toolkit's function for every
   metric at 20,000 points, so that a single unprepared call never costs more than the
   reference): the module functions ``metrics.add/add_s/mssd/mspd/reprojection_error`` on one
   pair, against bop_toolkit's ``add``/``adi``/``mssd``/``mspd``/``proj`` (numpy, as written
   there). ``cold``: a point array the binding has not seen
   (everything prepared in the call); ``repeat``: the same array again (the binding keeps the
   prepared models of its last calls).

Models: random points on the surface of a 120x80x50 mm ellipsoid (like mesh vertices). The
errors of both sides agree to ``max rel diff`` (printed; the sums run in another order). The
last stdout line is the JSON summary of benchmarks/run_all.py. The machine is shared: wall
times are noisy, the ratios come from the same run.

    python benchmarks/bench_metrics.py [--pairs 100] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sempose import metrics


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def model_points(n: int, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.ascontiguousarray(d * np.array([60.0, 40.0, 25.0]))


def pose_pairs(b: int, rng: np.random.Generator, gross_frac: float):
    """``b`` pairs; a share ``gross_frac`` of the estimates are gross errors (random rotation,
    80 mm per axis), the others within 2 deg and 8 mm per axis of the truth."""
    R_gt = Rotation.random(b, random_state=rng.integers(1 << 31)).as_matrix()
    t_gt = np.column_stack([rng.uniform(-150, 150, (b, 2)), rng.uniform(600, 1200, b)])
    dR = Rotation.from_rotvec(rng.normal(size=(b, 3)) * np.deg2rad(2.0)).as_matrix()
    R_est = dR @ R_gt
    t_est = t_gt + rng.normal(scale=8.0, size=(b, 3))
    gross = rng.random(b) < gross_frac
    k = int(gross.sum())
    if k:
        R_est[gross] = Rotation.random(k, random_state=rng.integers(1 << 31)).as_matrix()
        t_est[gross] = t_gt[gross] + rng.normal(scale=80.0, size=(k, 3))
    c = np.ascontiguousarray
    return c(R_est), c(t_est), c(R_gt), c(t_gt)


# --- bop_toolkit's pose_error functions, as written there (numpy / scipy) --------------------


def _tf(pts, R, t):
    return pts @ R.T + t.reshape(1, 3)


def bop_add(pts, R_e, t_e, R_g, t_g):
    return np.linalg.norm(_tf(pts, R_e, t_e) - _tf(pts, R_g, t_g), axis=1).mean()


def bop_adi(pts, R_e, t_e, R_g, t_g):
    d, _ = cKDTree(_tf(pts, R_e, t_e)).query(_tf(pts, R_g, t_g), k=1, workers=1)
    return d.mean()


def bop_mssd(pts, R_e, t_e, R_g, t_g, syms):
    pe = _tf(pts, R_e, t_e)
    es = []
    for s in syms:
        R_gs, t_gs = R_g @ s[:3, :3], R_g @ s[:3, 3] + t_g
        es.append(np.linalg.norm(pe - _tf(pts, R_gs, t_gs), axis=1).max())
    return min(es)


def _proj(pts, K):
    p = pts @ K.T
    return p[:, :2] / p[:, 2:3]


def bop_mspd(pts, R_e, t_e, R_g, t_g, K, syms):
    pe = _proj(_tf(pts, R_e, t_e), K)
    es = []
    for s in syms:
        R_gs, t_gs = R_g @ s[:3, :3], R_g @ s[:3, 3] + t_g
        es.append(np.linalg.norm(pe - _proj(_tf(pts, R_gs, t_gs), K), axis=1).max())
    return min(es)


def bop_proj(pts, R_e, t_e, R_g, t_g, K):
    return np.linalg.norm(_proj(_tf(pts, R_e, t_e), K) - _proj(_tf(pts, R_g, t_g), K), axis=1).mean()


def adi_bop(pts, R_est, t_est, R_gt, t_gt) -> np.ndarray:
    return np.array([bop_adi(pts, R_est[i], t_est[i], R_gt[i], t_gt[i]) for i in range(len(R_est))])


def best_time(fn, repeats: int) -> tuple[float, np.ndarray]:
    """Best wall time and the result."""
    best, _, result = best_time_cpu(fn, repeats)
    return best, result


def best_time_cpu(fn, repeats: int) -> tuple[float, float, np.ndarray]:
    """Best wall time, the process CPU time of that run (all threads) and the result."""
    best, cpu, result = float("inf"), 0.0, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        dt = time.perf_counter() - t0
        if dt < best:
            best, cpu = dt, time.process_time() - c0
    return best, cpu, np.asarray(result)


def rel_diff(a, b) -> float:
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def batched(args, rng, figures) -> None:
    print(f"\n1. ADD-S over {args.pairs} pose pairs, model preparation included (best of {args.repeats})")
    print(f"{'points':>7} | {'poses':>10} | {'scipy/pair ms':>13} | {'scipy s':>8} | {'ours s':>8} | "
          f"{'speed-up':>8} | {'cores used':>10} | {'max rel diff':>12}")  # fmt: skip
    sizes = (20000,) if args.quick else (2000, 20000)
    for n in sizes:
        pts = model_points(n, rng)
        for name, gross in (("realistic", 0.2), ("all gross", 1.0)):
            poses = pose_pairs(args.pairs, rng, gross)
            idx = np.zeros(args.pairs, np.int64)
            t_bop, e_bop = best_time(lambda pts=pts, poses=poses: adi_bop(pts, *poses), args.repeats)
            t_ours, cpu_ours, e_ours = best_time_cpu(
                lambda pts=pts, poses=poses, idx=idx: metrics.ModelSet([pts]).add_s(idx, *poses),
                max(args.repeats, 3),
            )
            cores = cpu_ours / t_ours
            rel = rel_diff(e_ours, e_bop)
            speedup = t_bop / t_ours
            print(f"{n:>7} | {name:>10} | {1000 * t_bop / args.pairs:>13.2f} | {t_bop:>8.3f} | "
                  f"{t_ours:>8.4f} | {speedup:>7.1f}x | {cores:>10.2f} | {rel:>12.2e}")  # fmt: skip
            figures.append({
                "name": f"ADD-S {n} pts x {args.pairs} pairs, {name}", "value": t_ours, "unit": "s",
                "baseline": t_bop, "baseline_name": "scipy cKDTree per pair (bop_toolkit adi, 1 worker)",
                "ratio": t_ours / t_bop,
                "target": "<= 1/30 at 20,000 points" if n == 20000 else "< 1",
                "pass": bool((speedup >= 30 if n == 20000 else speedup > 1) and rel <= 1e-9),
                "speedup": speedup, "max_rel_diff": rel, "cores_used": cores,
                "load_average": os.getloadavg()[0],
            })  # fmt: skip


def one_call(args, rng, figures) -> None:
    n = 20000
    pts = model_points(n, rng)
    R_e, t_e, R_g, t_g = pose_pairs(1, rng, 0.0)
    K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
    flip = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]  # 180 deg about z
    syms = metrics.symmetry_transforms({"symmetries_discrete": [flip]})
    one = (R_e[0], t_e[0], R_g[0], t_g[0])
    cases = {
        "add": (lambda p: metrics.add(p, R_e, t_e, R_g, t_g), lambda: bop_add(pts, *one)),
        "add_s": (lambda p: metrics.add_s(p, R_e, t_e, R_g, t_g), lambda: bop_adi(pts, *one)),
        "mssd": (lambda p: metrics.mssd(p, R_e, t_e, R_g, t_g, syms), lambda: bop_mssd(pts, *one, syms)),
        "mspd": (lambda p: metrics.mspd(p, R_e, t_e, R_g, t_g, K, syms),
                 lambda: bop_mspd(pts, *one, K, syms)),
        "reprojection_error": (lambda p: metrics.reprojection_error(p, R_e, t_e, R_g, t_g, K),
                               lambda: bop_proj(pts, *one, K)),
    }  # fmt: skip
    reps = max(args.repeats, 5)
    print(f"\n2. one call, one pose pair, {n} points (best of {reps}; mssd/mspd with 2 symmetries)")
    print(f"{'metric':>18} | {'bop ms':>8} | {'ours cold ms':>12} | {'ours repeat ms':>14} | "
          f"{'cold speed-up':>13} | {'max rel diff':>12}")  # fmt: skip
    for name, (ours, bop) in cases.items():
        t_bop, e_bop = best_time(bop, reps)
        # cold: a fresh array each call (a new value in the last bits: not in the binding's cache)
        fresh = [pts * (1.0 + 1e-15 * (i + 1)) for i in range(reps)]
        it = iter(fresh)
        t_cold, e_cold = best_time(lambda ours=ours, it=it: ours(next(it)), reps)
        ours(pts)
        t_rep, e_rep = best_time(lambda ours=ours: ours(pts), reps)
        rel = max(rel_diff(e_rep, e_bop), rel_diff(e_cold, e_bop))
        print(f"{name:>18} | {1000 * t_bop:>8.3f} | {1000 * t_cold:>12.3f} | {1000 * t_rep:>14.3f} | "
              f"{t_bop / t_cold:>12.1f}x | {rel:>12.2e}")  # fmt: skip
        figures.append({
            "name": f"{name}, one call, 1 pair, {n} pts (cold)", "value": 1000 * t_cold, "unit": "ms",
            "baseline": 1000 * t_bop, "baseline_name": "bop_toolkit pose_error (numpy/scipy)",
            "ratio": t_cold / t_bop, "target": "<= 1",
            "pass": bool(t_cold <= t_bop and rel <= 1e-6),
            "repeat_ms": 1000 * t_rep, "max_rel_diff": rel,
        })  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="20,000 points only")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    figures: list[dict] = []
    print(f"machine: {cpu_model()}, {os.cpu_count()} logical CPUs, load average {os.getloadavg()[0]:.1f} "
          "(shared with other jobs: wall times are noisy, ratios come from the same run)")  # fmt: skip
    batched(args, rng, figures)
    one_call(args, rng, figures)
    print(json.dumps({"benchmark": "metrics", "figures": figures}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
