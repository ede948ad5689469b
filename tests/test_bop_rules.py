"""bop_toolkit's rules on real BOP files (docs/design.md, "BOP formats"):

- rotations orthonormal only to ~1e-2 (as real GT and result files are) are read and scored
  as given; clearly-not-rotations are errors naming file and line; the strict check stays on
  the user-facing metric calls;
- matching per threshold exactly as bop_toolkit's ``match_poses`` (two-instance 50 % case, a
  multi-instance fixture against an independent numpy implementation written here);
- CSV ids parsed strictly; eval errors name the file or object.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sempose import metrics
from sempose.data.bop import BopWriter
from sempose.data.results import Results, read_results, write_results
from sempose.errors import DatasetError, InvalidInputError
from sempose.evaluation import EvalConfig, PairTable, evaluate
from sempose.evaluation.matching import effective_errors, match_at
from support.bop_data import HEIGHT, K_DEFAULT, WIDTH, make_meshes

HEADER = "scene_id,im_id,obj_id,score,R,t,time\n"


def _near_rotation(rng: np.random.Generator, defect: float) -> np.ndarray:
    """A rotation perturbed so that max|RᵀR − I| is about ``defect`` (as 4-6 decimal GT files)."""
    R = Rotation.random(random_state=rng).as_matrix()
    return R + rng.uniform(-1, 1, (3, 3)) * defect / 2.5


def _defect(R: np.ndarray) -> float:
    return float(np.abs(R.T @ R - np.eye(3)).max())


def _row(R, t=(0.0, 0.0, 800.0), obj=1, score=0.9, scene=1, im=0) -> str:
    return (
        f"{scene},{im},{obj},{score},"
        + " ".join(repr(float(v)) for v in np.ravel(R))
        + ","
        + " ".join(map(str, t))
        + ",-1\n"
    )


# ---- reading near-rotations ---------------------------------------------------------------------


def test_reader_accepts_real_file_rotations_and_rejects_non_rotations(tmp_path):
    # Two rows of bop_toolkit's LM-O test file (gt-pbrreal-rgb-mmodel_lmo-test_lmo.csv, lines 2
    # and 9: ground-truth poses, 8 decimals, defect ~5e-3), which the reader used to reject.
    real = (
        "2,3,1,1.0,0.87547542 0.47867615 -0.06858282 0.3746311 -0.76110463 -0.52974822 -0.30574968 "
        "0.43803819 -0.84552592,161.68945982 -113.74032768 1112.83112737,1.0\n"
        "2,3,12,1.0,-0.470049 0.881505 -0.0454911 0.805976 0.407628 -0.429296 -0.359872 -0.238445 "
        "-0.902048,-59.3367 120.607 1000.97,1.0\n"
    )
    p = tmp_path / "gt-pbrreal_lmo-test.csv"
    p.write_text(HEADER + real)
    res = read_results(p)
    assert len(res) == 2 and _defect(res.R[0]) > 1e-4
    assert res.R[0, 0, 0] == 0.87547542  # as given, not projected
    rng = np.random.default_rng(0)
    near = _near_rotation(rng, 2e-2)
    assert 1e-2 < _defect(near) < 5e-2
    p.write_text(HEADER + _row(near))
    read_results(p)
    # clearly not a rotation: defect 0.2 -> file:line and the --rot-tol hint
    p.write_text(HEADER + _row(near) + _row(np.eye(3) * 1.2))
    with pytest.raises(DatasetError, match=r"lmo-test.csv:3: R is not a rotation .*--rot-tol"):
        read_results(p)
    # det <= 0: a reflection, whatever the tolerance
    p.write_text(HEADER + _row(np.diag([1.0, 1.0, -1.0])))
    with pytest.raises(DatasetError, match=r"lmo-test.csv:2: R is not a rotation: det R = -1"):
        read_results(p, rot_tol=0.5)
    # a strict tolerance still names the option
    p.write_text(HEADER + _row(near))
    with pytest.raises(DatasetError, match=r":2: R is not a rotation .*tolerance 0.0001.*--rot-tol"):
        read_results(p, rot_tol=1e-4)



def test_rust_metrics_strict_by_default_tolerant_on_the_evaluation_path():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-40, 40, (300, 3))
    Re = np.stack([_near_rotation(rng, 1e-2) for _ in range(3)])
    Rg = np.stack([_near_rotation(rng, 1e-2) for _ in range(3)])
    te = rng.uniform(-20, 20, (3, 3)) + [0, 0, 700]
    tg = te + rng.normal(0, 5, (3, 3))
    # user-facing calls stay strict
    with pytest.raises(InvalidInputError, match="R_est"):
        metrics.add_s(pts, Re, te, Rg, tg)
    ms = metrics.ModelSet([pts])
    with pytest.raises(InvalidInputError, match="R_est"):
        ms.add_s(np.zeros(3, np.int64), Re, te, Rg, tg)
    tol = metrics.EVAL_ROTATION_TOL
    idx = np.zeros(3, np.int64)
    K = K_DEFAULT
    got = {
        "add": ms.add(idx, Re, te, Rg, tg, rot_tol=tol),
        "adds": ms.add_s(idx, Re, te, Rg, tg, rot_tol=tol),
        "mssd": ms.mssd(idx, Re, te, Rg, tg, rot_tol=tol),
        "mspd": ms.mspd(idx, Re, te, Rg, tg, K, rot_tol=tol),
        "re": metrics.rotation_error(Re, Rg, rot_tol=tol),
    }
    for i in range(3):
        pe, pg = pts @ Re[i].T + te[i], pts @ Rg[i].T + tg[i]
        assert got["add"][i] == pytest.approx(np.linalg.norm(pe - pg, axis=1).mean(), rel=1e-12)
        assert got["adds"][i] == pytest.approx(cKDTree(pe).query(pg)[0].mean(), rel=1e-12)
        assert got["mssd"][i] == pytest.approx(np.linalg.norm(pe - pg, axis=1).max(), rel=1e-12)
        qe, qg = pe @ K.T, pg @ K.T
        d2 = np.linalg.norm(qe[:, :2] / qe[:, 2:] - qg[:, :2] / qg[:, 2:], axis=1).max()
        assert got["mspd"][i] == pytest.approx(d2, rel=1e-12)
        c = np.clip((np.trace(Re[i] @ np.linalg.inv(Rg[i])) - 1) / 2, -1, 1)
        assert got["re"][i] == pytest.approx(np.degrees(np.arccos(c)), rel=1e-12)
    bad = Re.copy()
    bad[1] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(InvalidInputError, match=r"R_est: degenerate input at row 1"):
        ms.add(idx, bad, te, Rg, tg, rot_tol=0.5)
    with pytest.raises(InvalidInputError, match="rot_tol"):
        ms.add(idx, Re, te, Rg, tg, rot_tol=float("nan"))


# ---- a tiny dataset written by hand ---------------------------------------------------------------


def _write(root, gts, infos=None, targets=None, meshes=None, cam_K=K_DEFAULT):
    """One scene (1), one image (0); ``gts`` = list of (obj_id, R, t)."""
    meshes = meshes or make_meshes(2, seed=3)
    w = BopWriter(root)
    w.write_camera(K_DEFAULT, WIDTH, HEIGHT, depth_scale=1.0)
    w.write_models(meshes)
    infos = infos or [
        {
            "bbox_obj": [1, 1, 20, 20],
            "bbox_visib": [1, 1, 20, 20],
            "px_count_all": 100,
            "px_count_valid": 100,
            "px_count_visib": 100,
            "visib_fract": 1.0,
        }
        for _ in gts
    ]
    w.write_scene_json(
        "test",
        1,
        {0: {"K": cam_K, "depth_scale": 1.0}},
        {0: [{"obj_id": o, "R": R, "t": t} for o, R, t in gts]},
        {0: infos},
    )
    if targets is not None:
        w.write_targets(targets)
    return meshes


def test_two_instances_higher_score_just_outside_gives_50_percent(tmp_path):
    """Two instances of one object; the higher-scored estimate is just outside 0.1 d of GT A and
    far from GT B, the second is close to A: bop_toolkit matches the second to A -> 50 %."""
    meshes = _write(
        tmp_path / "ds",
        [(1, np.eye(3), np.array([0.0, 0.0, 800.0])), (1, np.eye(3), np.array([300.0, 0.0, 800.0]))],
        targets=[{"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 2}],
    )
    d = json.loads((tmp_path / "ds/models/models_info.json").read_text())["1"]["diameter"]
    recs = [
        {"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 0.9, "R": np.eye(3), "t": [0.11 * d, 0, 800]},
        {"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 0.8, "R": np.eye(3), "t": [0.02 * d, 0, 800]},
    ]
    assert len(meshes) == 2
    res = evaluate(tmp_path / "ds", Results.from_records(recs), symmetric_ids=[])
    o = res.metrics["overall"]
    assert o["add_or_adds_recall_0.1d"] == pytest.approx(50.0)
    assert o["adds_recall_0.1d"] == pytest.approx(50.0)
    assert o["add_or_adds_recall_0.02d"] == 0.0  # 0.02 d is not strictly below 0.02 d
    assert o["add_or_adds_recall_0.05d"] == pytest.approx(50.0)
    # MSSD = translation offset here: at 0.1 d only the second matches, at 0.15 d both
    # estimates are within for A, B is 300 mm away -> still one match
    assert o["mssd_recalls"][1] == pytest.approx(50.0)  # 0.1 d
    assert "below the threshold" in res.metrics["matching"]


def ref_match_poses(err_rows, th):
    """Independent bop_toolkit rule: estimates (rows, in descending score) take the unmatched GT
    of lowest error strictly below th."""
    taken = []
    n = 0
    for row in err_rows:
        best, best_e = None, th
        for j, e in enumerate(row):
            if j not in taken and e < best_e:
                best, best_e = j, e
        if best is not None:
            taken.append(best)
            n += 1
    return n


def test_match_at_equals_reference_on_random_multi_instance_groups():
    rng = np.random.default_rng(5)
    group, est, gt, err = [], [], [], []
    mats = []
    e_id = g_id = 0
    for gi in range(300):
        n_e, n_g = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        M = rng.choice([0.5, 1.0, 2.0, 3.0, 5.0, np.inf], size=(n_e, n_g))
        mats.append(M)
        for i in range(n_e):
            for j in range(n_g):
                group.append(gi)
                est.append(e_id + i)
                gt.append(g_id + j)
                err.append(M[i, j])
        e_id += n_e
        g_id += n_g
    pairs = PairTable(np.array(group), np.array(est), np.array(gt))
    err = np.array(err)
    for t in (0.7, 1.5, 2.5, 4.0, np.inf):
        sel = match_at(pairs, err, t)
        got = np.bincount(pairs.group[sel], minlength=300)
        ref = [ref_match_poses(M, t) for M in mats]
        assert got.tolist() == ref, t
        assert np.all(err[sel] < t)
    # effective errors reproduce the per-threshold counts
    g, v = effective_errors(pairs, err)
    for t in (0.7, 1.5, 2.5, 4.0, 10.0):
        ref = [ref_match_poses(M, t) for M in mats]
        assert np.bincount(g[v < t], minlength=300).tolist() == ref


def test_multi_instance_fixture_equals_reference(tmp_path):
    """Three instances of object 1 and two of object 2 in an image, near-rotation GT (defects
    up to 1e-2); estimates with varied scores near several instances. Recall at every threshold,
    AR_MSSD/AR_MSPD and ADD-S against a direct numpy implementation of bop_toolkit's rules."""
    rng = np.random.default_rng(7)
    meshes = make_meshes(2, seed=4)
    gts = []
    for o, n in ((1, 3), (2, 2)):
        for k in range(n):
            gts.append((o, _near_rotation(rng, 1e-2), np.array([120.0 * k - 120, 40.0 * o, 900.0])))
    targets = [
        {"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 3},
        {"scene_id": 1, "im_id": 0, "obj_id": 2, "inst_count": 2},
    ]
    _write(tmp_path / "ds", gts, targets=targets, meshes=meshes)
    info = json.loads((tmp_path / "ds/models/models_info.json").read_text())
    recs = []
    for _ in range(12):
        o, R, t = gts[int(rng.integers(0, len(gts)))]
        d = info[str(o)]["diameter"]
        dR = Rotation.from_rotvec(rng.normal(size=3) * rng.choice([0.01, 0.05, 0.2])).as_matrix()
        recs.append(
            {
                "scene_id": 1,
                "im_id": 0,
                "obj_id": o,
                "score": float(rng.choice([0.3, 0.5, 0.7, 0.9])),  # ties on purpose
                "R": dR @ R,
                "t": t + rng.normal(size=3) * rng.choice([0.02, 0.06, 0.12]) * d,
            }
        )
    res = evaluate(tmp_path / "ds", Results.from_records(recs), symmetric_ids=[2])
    m = res.metrics
    # reference
    from sempose.data.bop import BopDataset

    ds = BopDataset(tmp_path / "ds")
    per = {}
    for o in (1, 2):
        pts = ds.model_points(o)
        d = info[str(o)]["diameter"]
        cand = sorted(
            [(i, r) for i, r in enumerate(recs) if r["obj_id"] == o], key=lambda x: (-x[1]["score"], x[0])
        )[: 3 if o == 1 else 2]
        G = [(R, t) for oo, R, t in gts if oo == o]
        E = {"add": [], "adds": [], "mssd": [], "mspd": []}
        for _, r in cand:
            pe = pts @ np.asarray(r["R"]).T + r["t"]
            rows = {k: [] for k in E}
            for R, t in G:
                pg = pts @ R.T + t
                rows["add"].append(np.linalg.norm(pe - pg, axis=1).mean())
                rows["adds"].append(cKDTree(pe).query(pg)[0].mean())
                rows["mssd"].append(np.linalg.norm(pe - pg, axis=1).max())  # no symmetries in info
                qe, qg = pe @ K_DEFAULT.T, pg @ K_DEFAULT.T
                rows["mspd"].append(
                    np.linalg.norm(qe[:, :2] / qe[:, 2:] - qg[:, :2] / qg[:, 2:], axis=1).max()
                )
            for k in E:
                E[k].append(rows[k])
        per[o] = (E, d)
    n_t = 5
    scale = WIDTH / 640.0
    for th in (0.02, 0.05, 0.1):
        ref_aoa = sum(ref_match_poses(per[o][0]["adds" if o == 2 else "add"], th * per[o][1]) for o in (1, 2))
        ref_s = sum(ref_match_poses(per[o][0]["adds"], th * per[o][1]) for o in (1, 2))
        assert m["overall"][f"add_or_adds_recall_{th:g}d"] == pytest.approx(100 * ref_aoa / n_t)
        assert m["overall"][f"adds_recall_{th:g}d"] == pytest.approx(100 * ref_s / n_t)
    ar_mssd = np.mean(
        [
            sum(ref_match_poses(per[o][0]["mssd"], 0.05 * k * per[o][1]) for o in (1, 2)) / n_t
            for k in range(1, 11)
        ]
    )
    ar_mspd = np.mean(
        [sum(ref_match_poses(per[o][0]["mspd"], th * scale) for o in (1, 2)) / n_t for th in range(5, 51, 5)]
    )
    assert m["overall"]["ar_mssd"] == pytest.approx(100 * ar_mssd)
    assert m["overall"]["ar_mspd"] == pytest.approx(100 * ar_mspd)
    per_obj_1 = 100 * ref_match_poses(per[1][0]["add"], 0.1 * per[1][1]) / 3
    assert m["per_object"]["1"]["add_or_adds_recall_0.1d"] == pytest.approx(per_obj_1)
    assert m["rotation_tolerance"] == pytest.approx(0.1)


def test_gt_beyond_tolerance_or_reflection_names_the_file(tmp_path):
    R = np.eye(3)
    R[2, 2] = -1.0  # det -1
    _write(tmp_path / "ds", [(1, R, np.array([0.0, 0.0, 800.0]))])
    rec = Results.from_records(
        [{"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 1, "R": np.eye(3), "t": [0, 0, 800]}]
    )
    with pytest.raises(
        DatasetError, match=r"000001/scene_gt.json: image 0 gt 0: cam_R_m2c is not a rotation.*det R = -1"
    ):
        evaluate(tmp_path / "ds", rec)
    with pytest.raises(InvalidInputError, match="rot_tol"):
        EvalConfig(rot_tol=-1)


# ---- strict ids, errors naming the file or object -----------------------------------------------------


@pytest.mark.parametrize(
    ("value", "why"),
    [("\u0661", "ASCII digits"), ("9223372036854775808", "out of range"), ("\u00b2", "ASCII digits")],
)
def test_csv_ids_parsed_strictly(tmp_path, value, why):
    p = tmp_path / "x_y-test.csv"
    p.write_text(HEADER + _row(np.eye(3)) + _row(np.eye(3)).replace("1,0,1,", f"1,0,{value},", 1))
    with pytest.raises(DatasetError, match=rf"x_y-test.csv:3: obj_id .*{why}"):
        read_results(p)


def test_eval_bad_intrinsics_names_the_file(tmp_path):
    bad_K = np.zeros((3, 3))
    _write(tmp_path / "ds", [(1, np.eye(3), np.array([0.0, 0.0, 800.0]))], cam_K=bad_K)
    p = write_results(
        tmp_path / "a_b-test.csv",
        Results.from_records(
            [{"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 1, "R": np.eye(3), "t": [0, 0, 800]}]
        ),
    )
    with pytest.raises(DatasetError, match=r"000001/scene_camera.json: image 0: cam_K"):
        evaluate(tmp_path / "ds", p)


def test_eval_too_many_symmetries_names_the_object(tmp_path):
    meshes = make_meshes(2, seed=3)
    _write(tmp_path / "ds", [(1, np.eye(3), np.array([0.0, 0.0, 800.0]))], meshes=meshes)
    info_p = tmp_path / "ds/models/models_info.json"
    info = json.loads(info_p.read_text())
    info["1"]["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    info_p.write_text(json.dumps(info))
    p = write_results(
        tmp_path / "a_b-test.csv",
        Results.from_records(
            [{"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 1, "R": np.eye(3), "t": [0, 0, 800]}]
        ),
    )
    with pytest.raises(DatasetError, match=r"models_info.json: obj_id 1: .*symmetr"):
        evaluate(tmp_path / "ds", p, max_sym_disc_step=1e-9)
