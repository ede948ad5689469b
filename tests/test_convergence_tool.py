"""benchmarks/convergence.py's per-object errors (the numbers of the convergence and overfit
study): matching, the symmetry-reduced rotation error and the relative depth error, against an
independent computation with scipy."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def conv():
    spec = importlib.util.spec_from_file_location("convergence", ROOT / "benchmarks" / "convergence.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rec(s, i, o, score, R, t):
    return {"scene_id": s, "im_id": i, "obj_id": o, "score": score, "R": R, "t": np.asarray(t, float)}


def test_per_object_medians_match_scipy(conv):
    rng = np.random.default_rng(3)
    gts, recs, want_re, want_dz = {}, [], [], []
    for i in range(9):
        R = Rotation.random(random_state=rng).as_matrix()
        t = np.array([rng.uniform(-100, 100), rng.uniform(-100, 100), rng.uniform(400, 900)])
        gts[(0, i)] = [{"obj_id": 6, "R": R, "t": t}]
        dR = Rotation.from_rotvec(rng.normal(size=3) * 0.1)
        Re = (dR * Rotation.from_matrix(R)).as_matrix()
        te = t + rng.normal(size=3) * 5
        recs.append(_rec(0, i, 6, 0.9, Re, te))
        recs.append(_rec(0, i, 6, 0.1, np.eye(3), t + 500))  # lower score: beyond inst_count 1
        want_re.append(np.degrees(dR.magnitude()))
        want_dz.append(abs(te[2] - t[2]) / t[2])
    out = conv.per_object_errors(recs, gts, [6], {6: np.eye(3)[None]})["6"]
    assert out["gt"] == 9 and out["matched"] == 9
    assert out["median_re_deg"] == pytest.approx(np.median(want_re), abs=1e-6)
    assert out["median_dz_rel"] == pytest.approx(np.median(want_dz), rel=1e-9)


def test_symmetric_rotation_error_is_the_minimum_over_the_symmetries(conv):
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    flip = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    off = Rotation.from_euler("x", 3, degrees=True).as_matrix()
    est = R @ flip @ off  # 3 degrees from the flipped pose
    gts = {(0, 0): [{"obj_id": 2, "R": R, "t": np.array([0.0, 0.0, 500.0])}]}
    recs = [_rec(0, 0, 2, 1.0, est, [0.0, 0.0, 505.0])]
    plain = conv.per_object_errors(recs, gts, [2], {2: np.eye(3)[None]})["2"]
    sym = conv.per_object_errors(recs, gts, [2], {2: np.stack([np.eye(3), flip])})["2"]
    assert plain["median_re_deg"] == pytest.approx(np.degrees(Rotation.from_matrix(flip @ off).magnitude()))
    assert sym["median_re_deg"] == pytest.approx(3.0, abs=1e-6)
    assert sym["median_dz_rel"] == pytest.approx(0.01)


def test_two_instances_are_matched_by_translation(conv):
    a, b = np.array([0.0, 0.0, 500.0]), np.array([200.0, 0.0, 800.0])
    gts = {(0, 0): [{"obj_id": 7, "R": np.eye(3), "t": a}, {"obj_id": 7, "R": np.eye(3), "t": b}]}
    # the better-scored estimate sits on b: matched to b, not to the first GT
    recs = [_rec(0, 0, 7, 0.9, np.eye(3), b + [0, 0, 8.0]), _rec(0, 0, 7, 0.8, np.eye(3), a + [0, 0, 5.0])]
    out = conv.per_object_errors(recs, gts, [7], {7: np.eye(3)[None]})["7"]
    assert out["matched"] == 2
    assert out["median_dz_rel"] == pytest.approx(np.median([8.0 / 800.0, 5.0 / 500.0]))
    assert out["median_te_mm"] == pytest.approx(6.5)


def test_missed_objects_count_as_gt_not_matched(conv):
    gts = {(0, 0): [{"obj_id": 8, "R": np.eye(3), "t": np.array([0.0, 0.0, 500.0])}]}
    out = conv.per_object_errors([], gts, [8], {8: np.eye(3)[None]})["8"]
    assert out == {"gt": 1, "matched": 0, "median_re_deg": None, "median_te_mm": None, "median_dz_rel": None}


def test_plateau_step_is_the_first_step_within_3_points_of_twice_its_steps(conv):
    steps = [100, 200, 300, 400, 600, 800, 1200, 1600]
    auc = [10.0, 30.0, 40.0, 45.0, 49.0, 50.0, 51.0, 51.5]
    val = [{"step": s, "auc_adds_vocap": a} for s, a in zip(steps, auc, strict=True)]
    # by hand: 100 -> 200: +20; 200 -> 400: +15; 300 -> 600: +9; 400 -> 800: +5; 600 -> 1200: +2
    assert conv.plateau_step(val) == 600
    assert conv.plateau_step(val, points=5.0) == 400
    # no validation at twice the steps of a close pair: not reached
    assert conv.plateau_step(val[:5]) is None
    # the first validation AT OR AFTER twice the steps counts (no 2 x 300 = 600 here: 800 is taken)
    val2 = [r for r in val if r["step"] != 600]
    assert conv.plateau_step(val2, points=10.0) == 300


def test_runs_table_reports_cpu_hours_plateau_and_test_figures(conv):
    val = [{"step": s, "auc_adds_vocap": a, "add_or_adds_recall_0.1d": a / 2}
           for s, a in ((500, 40.0), (1000, 50.0), (2000, 52.0))]  # fmt: skip
    test = {"add_or_adds_recall_0.1d": 33.3, "auc_adds_vocap": 66.6}
    for o in conv.ASYMMETRIC:
        test[f"re_med_{o}"], test[f"te_med_mm_{o}"] = 10.0 + o, 20.0 + o
    doc = {"name": "run-x", "step": 2000, "val": val, "test": test,
           "sessions": [{"cpu_s": 3600.0}, {"cpu_s": 1800.0}]}  # fmt: skip
    lines = conv.runs_table([doc]).splitlines()
    assert len(lines) == 3
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[:8] == ["run-x", "2000", "1.50", "26.0", "52.0", "1000", "33.3", "66.6"]
    assert cells[8] == f"{10.0 + conv.ASYMMETRIC[0]:.1f}° / {20.0 + conv.ASYMMETRIC[0]:.1f}"


def test_cpu_seconds_counts_finished_child_processes(conv):
    # the loader's workers are processes: a run's CPU budget must include them once reaped
    import subprocess
    import sys
    import time

    c0 = conv.cpu_seconds()
    t0 = time.process_time()
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.4: pass"
    subprocess.run([sys.executable, "-c", burn], check=True)
    own = time.process_time() - t0
    assert conv.cpu_seconds() - c0 - own >= 0.35


def test_planned_steps_fill_the_budget_at_the_steady_step_cost(conv):
    # 2 CPU-hours at 0.36 s per steady step on one thread: 20000 steps; two threads: half
    assert conv.planned_steps(2.0, 0.36, 1) == 20000
    assert conv.planned_steps(2.0, 0.36, 2) == 10000
    assert conv.planned_steps(0.5, 1.0, 1) == 1800
