"""Pose metrics against independent numpy/scipy references (bop_toolkit formulas re-derived)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sempose import InvalidInputError, metrics

RTOL = 1e-9
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def cloud(n, seed=0, scale=(60.0, 40.0, 25.0)):
    rng = np.random.default_rng(seed)
    return np.ascontiguousarray(rng.uniform(-1, 1, (n, 3)) * np.array(scale))


def poses(b, seed=1, rot_deg=8.0, trans_mm=15.0):
    rng = np.random.default_rng(seed)
    R_gt = Rotation.random(b, random_state=seed).as_matrix()
    t_gt = np.column_stack([rng.uniform(-100, 100, (b, 2)), rng.uniform(500, 1200, b)])
    dR = Rotation.from_rotvec(rng.normal(size=(b, 3)) * np.deg2rad(rot_deg)).as_matrix()
    R_est = np.ascontiguousarray(dR @ R_gt)
    t_est = np.ascontiguousarray(t_gt + rng.normal(scale=trans_mm, size=(b, 3)))
    return R_est, t_est, R_gt, np.ascontiguousarray(t_gt)


def transform(pts, R, t):
    return pts @ R.T + t


def project(pts, K, R, t):
    p = transform(pts, R, t) @ K.T
    return p[:, :2] / p[:, 2:]


# ---- independent references (bop_toolkit pose_error.py semantics) --------------------------


def ref_add(pts, Re, te, Rg, tg):
    return np.linalg.norm(transform(pts, Re, te) - transform(pts, Rg, tg), axis=1).mean()


def ref_adi(pts, Re, te, Rg, tg):
    d, _ = cKDTree(transform(pts, Re, te)).query(transform(pts, Rg, tg), k=1)
    return d.mean()


def ref_mssd(pts, Re, te, Rg, tg, syms):
    pe = transform(pts, Re, te)
    return min(
        np.linalg.norm(pe - transform(pts, Rg @ S[:3, :3], Rg @ S[:3, 3] + tg), axis=1).max() for S in syms
    )


def ref_mspd(pts, Re, te, Rg, tg, K, syms):
    pe = project(pts, K, Re, te)
    return min(
        np.linalg.norm(pe - project(pts, K, Rg @ S[:3, :3], Rg @ S[:3, 3] + tg), axis=1).max() for S in syms
    )


def ref_symmetries(info, step):
    """bop_toolkit get_symmetry_transformations, written from its description."""
    disc = [np.eye(4)] + [np.array(s, dtype=float).reshape(4, 4) for s in info.get("symmetries_discrete", [])]
    cont = []
    for s in info.get("symmetries_continuous", []):
        axis = np.array(s["axis"], float) / np.linalg.norm(s["axis"])
        off = np.array(s["offset"], float)
        n = int(np.ceil(np.pi / step))
        for i in range(n):
            T = np.eye(4)
            T[:3, :3] = Rotation.from_rotvec(axis * i * 2 * np.pi / n).as_matrix()
            T[:3, 3] = off - T[:3, :3] @ off
            cont.append(T)
    if not cont:
        return np.array(disc)
    return np.array([c @ d for d in disc for c in cont])


def box_info():
    """Box symmetric under the three half-turns (about x, y, z), t = 0."""
    syms = []
    for diag in ([1, -1, -1], [-1, 1, -1], [-1, -1, 1]):
        T = np.diag([*diag, 1.0])
        syms.append(T.ravel().tolist())
    return {"symmetries_discrete": syms}


CYL_INFO = {
    "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
    "symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]],
}


def cylinder(n, seed=3, r=30.0, h=80.0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    return np.ascontiguousarray(
        np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-h / 2, h / 2, n)])
    )


# ---- pose errors ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_add_and_add_s_match_references(seed):
    pts = cloud(700, seed)
    P = poses(12, seed + 10)
    add, adds = metrics.add(pts, *P), metrics.add_s(pts, *P)
    assert add.shape == adds.shape == (12,)
    for i in range(12):
        args = [a[i] for a in P]
        np.testing.assert_allclose(add[i], ref_add(pts, *args), rtol=RTOL)
        np.testing.assert_allclose(adds[i], ref_adi(pts, *args), rtol=RTOL)
    assert np.all(adds <= add + 1e-12)


def test_rotation_and_translation_errors_match_scipy():
    R_est, t_est, R_gt, t_gt = poses(30, 4, rot_deg=40.0)
    expected = np.rad2deg((Rotation.from_matrix(R_est) * Rotation.from_matrix(R_gt).inv()).magnitude())
    np.testing.assert_allclose(metrics.rotation_error(R_est, R_gt), expected, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(metrics.translation_error(t_est, t_gt), np.linalg.norm(t_est - t_gt, axis=1))
    # Half turn: the clip keeps acos defined.
    flip = np.diag([1.0, -1.0, -1.0])[None]
    np.testing.assert_allclose(metrics.rotation_error(flip, np.eye(3)[None]), [180.0])


def test_reprojection_error_matches_numpy():
    pts = cloud(300, 5)
    P = poses(8, 6)
    got = metrics.reprojection_error(pts, *P, K)
    for i in range(8):
        a = [x[i] for x in P]
        ref = np.linalg.norm(project(pts, K, *a[:2]) - project(pts, K, *a[2:]), axis=1).mean()
        np.testing.assert_allclose(got[i], ref, rtol=RTOL)
    # One K per pair gives the same result.
    np.testing.assert_allclose(metrics.reprojection_error(pts, *P, np.repeat(K[None], 8, 0)), got, rtol=1e-12)


@pytest.mark.parametrize("info", [{}, box_info(), CYL_INFO], ids=["none", "box", "cylinder"])
def test_mssd_mspd_match_explicit_loops(info):
    pts = cylinder(400) if "symmetries_continuous" in info else cloud(400, 7)
    syms = metrics.symmetry_transforms(info, 0.05)
    P = poses(6, 8, rot_deg=20.0)
    got_s = metrics.mssd(pts, *P, syms)
    got_p = metrics.mspd(pts, *P, K, syms)
    for i in range(6):
        a = [x[i] for x in P]
        np.testing.assert_allclose(got_s[i], ref_mssd(pts, *a, syms), rtol=RTOL)
        np.testing.assert_allclose(got_p[i], ref_mspd(pts, *a, K, syms), rtol=RTOL)
    if len(syms) == 1:  # no symmetry: MSSD = max distance; symmetries=None is the same
        np.testing.assert_allclose(metrics.mssd(pts, *P), got_s, rtol=1e-12)


def test_mssd_with_315_continuous_steps():
    pts = cylinder(500)
    syms = metrics.symmetry_transforms(CYL_INFO)
    assert syms.shape == (630, 4, 4)
    P = poses(3, 9, rot_deg=30.0)
    got = metrics.mssd(pts, *P, syms)
    for i in range(3):
        np.testing.assert_allclose(got[i], ref_mssd(pts, *[x[i] for x in P], syms), rtol=RTOL)


@pytest.mark.parametrize("seed", range(4))
def test_symmetric_estimate_leaves_add_s_and_mssd_unchanged(seed):
    """Moving the estimate by a model symmetry changes neither ADD-S nor MSSD."""
    half = cloud(300, seed)
    pts = np.ascontiguousarray(np.concatenate([half, half * [-1, -1, 1]]))  # symmetric under z half-turn
    syms = metrics.symmetry_transforms(box_info())[[0, 3]]  # identity and the z half-turn
    R_est, t_est, R_gt, t_gt = poses(5, seed)
    S = syms[1]
    R_sym = np.ascontiguousarray(R_est @ S[:3, :3])
    t_sym = np.ascontiguousarray(R_est @ S[:3, 3] + t_est)
    np.testing.assert_allclose(
        metrics.add_s(pts, R_sym, t_sym, R_gt, t_gt), metrics.add_s(pts, R_est, t_est, R_gt, t_gt), rtol=1e-9
    )
    np.testing.assert_allclose(
        metrics.mssd(pts, R_sym, t_sym, R_gt, t_gt, syms),
        metrics.mssd(pts, R_est, t_est, R_gt, t_gt, syms),
        rtol=1e-9,
    )
    # ADD does see the symmetric move.
    assert not np.allclose(
        metrics.add(pts, R_sym, t_sym, R_gt, t_gt), metrics.add(pts, R_est, t_est, R_gt, t_gt)
    )


def test_exact_pose_gives_zero_and_points_behind_camera_give_inf():
    pts = cloud(100)
    R = np.eye(3)[None]
    t = np.array([[0.0, 0.0, 600.0]])
    for f in (metrics.add, metrics.add_s, metrics.mssd):
        np.testing.assert_allclose(f(pts, R, t, R, t), [0.0], atol=1e-12)
    np.testing.assert_allclose(metrics.mspd(pts, R, t, R, t, K), [0.0], atol=1e-12)
    behind = np.array([[0.0, 0.0, -600.0]])
    assert metrics.mspd(pts, R, behind, R, t, K)[0] == np.inf
    assert metrics.reprojection_error(pts, R, behind, R, t, K)[0] == np.inf


# ---- symmetry transforms -------------------------------------------------------------------


@pytest.mark.parametrize("step", [0.01, 0.1, 0.7])
def test_symmetry_transforms_follow_bop_semantics(step):
    info = {
        "symmetries_discrete": box_info()["symmetries_discrete"][:2],
        "symmetries_continuous": [
            {"axis": [0, 0, 2.0], "offset": [1.0, 2.0, 0.0]},
            {"axis": [1.0, 1.0, 0.0], "offset": [0.0, 0.0, 0.0]},
        ],
    }
    got = metrics.symmetry_transforms(info, step)
    ref = ref_symmetries(info, step)
    assert got.shape == ref.shape == (3 * 2 * int(np.ceil(np.pi / step)), 4, 4)
    np.testing.assert_allclose(got, ref, atol=1e-12)
    np.testing.assert_array_equal(got[0], np.eye(4))


def test_symmetry_transforms_without_symmetries_is_identity():
    np.testing.assert_array_equal(metrics.symmetry_transforms({"diameter": 10.0}), np.eye(4)[None])
    assert metrics.symmetry_transforms(
        {"symmetries_continuous": [{"axis": [0, 1, 0], "offset": [0, 0, 0]}]}
    ).shape == (
        315,
        4,
        4,
    )


def test_symmetries_map_box_and_cylinder_onto_themselves():
    # Box surface samples, symmetric by construction under the half-turns.
    rng = np.random.default_rng(11)
    g = rng.uniform(-1, 1, (200, 3)) * [50, 30, 20]
    box = np.concatenate([g * s for s in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1])])
    tree = cKDTree(box)
    for S in metrics.symmetry_transforms(box_info()):
        d, _ = tree.query(box @ S[:3, :3].T + S[:3, 3])
        assert d.max() < 1e-9
    cyl = cylinder(200)
    for S in metrics.symmetry_transforms(CYL_INFO, 0.2):
        moved = cyl @ S[:3, :3].T + S[:3, 3]
        np.testing.assert_allclose(np.hypot(moved[:, 0], moved[:, 1]), 30.0, rtol=1e-12)
        np.testing.assert_allclose(np.sort(np.abs(moved[:, 2])), np.sort(np.abs(cyl[:, 2])), atol=1e-9)


@pytest.mark.parametrize(
    "info, match",
    [
        ({"symmetries_discrete": [[1, 2, 3]]}, r"symmetries_discrete'\]\[0\]: expected 16 numbers"),
        (
            {"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]},
            r"continuous_axes: degenerate",
        ),
        ({"symmetries_continuous": [{"offset": [0, 0, 0]}]}, r"expected a dict with 'axis'"),
        ({"symmetries_discrete": [[2.0] * 16]}, r"symmetries_discrete: degenerate input at row 0"),
    ],
)
def test_bad_models_info_raises(info, match):
    with pytest.raises(InvalidInputError, match=match):
        metrics.symmetry_transforms(info)


# ---- recall and AUC ------------------------------------------------------------------------


def test_recall_is_strictly_below_and_accepts_inf():
    e = np.array([10.0, 20.0, 30.0, np.inf])
    assert metrics.recall(e, 20.0) == 25.0  # percent, as every recall and AUC
    np.testing.assert_allclose(metrics.recall(e, [10.0, 20.0001, 1e9]), [0.0, 50.0, 75.0])
    with pytest.raises(InvalidInputError, match=r"errors: must be >= 0 or \+inf"):
        metrics.recall([1.0, np.nan], 1.0)
    with pytest.raises(InvalidInputError, match=r"errors: must be >= 0"):
        metrics.recall([-1.0], 1.0)


def test_auc_vocap_by_hand():
    # n = 5 errors (mm): 20, 40, 40, 150 (failure), inf (missed). Curve (VOCap):
    # mrec = [0, 20, 40, 40, 100], mpre = [0, .2, .4, .6, .6]; steps at 20, 40, 100:
    # 20*.2 + 20*.4 + 60*.6 = 48  ->  48 / 100 * 100 = 48.
    assert metrics.auc_vocap([40.0, 20.0, np.inf, 150.0, 40.0]) == pytest.approx(48.0, abs=1e-12)
    assert metrics.auc_vocap([np.inf, 200.0]) == 0.0
    assert metrics.auc_vocap([0.0, 0.0]) == pytest.approx(100.0)
    # In metres with max 0.1 it is the same number.
    assert metrics.auc_vocap([0.04, 0.02, np.inf, 0.15, 0.04], 0.1) == pytest.approx(48.0, abs=1e-9)


def test_auc_vocap_matches_posecnn_formula_on_random_errors():
    rng = np.random.default_rng(3)
    e = np.concatenate([rng.exponential(30.0, 500), [np.inf] * 20])
    d = np.sort(np.where(e > 100.0, np.inf, e))
    acc = np.arange(1, len(d) + 1) / len(d)
    ok = np.isfinite(d)
    mrec = np.concatenate([[0.0], d[ok], [100.0]])
    mpre = np.concatenate([[0.0], acc[ok], [acc[ok][-1]]])
    i = np.where(mrec[1:] != mrec[:-1])[0] + 1
    ref = np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / 100.0 * 100.0
    assert metrics.auc_vocap(e) == pytest.approx(ref, rel=1e-12)


def test_auc_mean_recall_by_hand():
    # Recalls at 10..100 mm of [5, 15, 95, inf]: .25, .5 x8, .75 -> mean 0.5.
    assert metrics.auc_mean_recall([5.0, 15.0, 95.0, np.inf]) == pytest.approx(50.0)
    assert metrics.auc_mean_recall([5.0], [1.0, 10.0]) == pytest.approx(50.0)


# ---- ModelSet ------------------------------------------------------------------------------


def test_model_set_matches_free_functions_over_mixed_models():
    models = [cloud(500, 1), cylinder(300), cloud(50, 2, scale=(5, 5, 5))]
    syms = [None, metrics.symmetry_transforms(CYL_INFO, 0.1), metrics.symmetry_transforms(box_info())]
    ms = metrics.ModelSet(models, syms)
    assert len(ms) == 3 and ms.num_points == [500, 300, 50] and ms.num_symmetries == [1, 64, 4]
    idx = np.array([0, 1, 2, 1, 0, 2, 2, 1])
    P = poses(8, 12, rot_deg=15.0)
    for name in ("add", "add_s", "mssd"):
        got = getattr(ms, name)(idx, *P)
        for i, m in enumerate(idx):
            a = [x[i : i + 1] for x in P]
            extra = (syms[m],) if name == "mssd" else ()
            np.testing.assert_allclose(got[i], getattr(metrics, name)(models[m], *a, *extra)[0], rtol=1e-12)
    got = ms.mspd(idx, *P, K)
    rep = ms.reprojection_error(idx, *P, K)
    for i, m in enumerate(idx):
        a = [x[i : i + 1] for x in P]
        np.testing.assert_allclose(got[i], metrics.mspd(models[m], *a, K, syms[m])[0], rtol=1e-12)
        np.testing.assert_allclose(rep[i], metrics.reprojection_error(models[m], *a, K)[0], rtol=1e-12)


def test_model_set_rejects_bad_indices_and_inputs():
    ms = metrics.ModelSet([cloud(10)])
    P = poses(2)
    with pytest.raises(InvalidInputError, match=r"model_index: value 1 at index 1 is out of range \[0, 1\)"):
        ms.add([0, 1], *P)
    with pytest.raises(InvalidInputError, match=r"model_index: expected integers"):
        ms.add([0.0, 0.0], *P)
    with pytest.raises(InvalidInputError, match=r"model_index: expected shape \(2,\)"):
        ms.add([0], *P)
    with pytest.raises(InvalidInputError, match=r"points: expected a list"):
        metrics.ModelSet(cloud(10))
    with pytest.raises(InvalidInputError, match=r"symmetries: expected a list of 1 entries"):
        metrics.ModelSet([cloud(10)], [None, None])


def test_python_api_converts_array_likes_and_names_bad_arguments():
    pts = cloud(20).tolist()
    R = [np.eye(3).tolist()]
    np.testing.assert_allclose(metrics.add(pts, R, [[1, 0, 600]], R, [[0, 0, 600]]), [1.0])
    with pytest.raises(InvalidInputError, match=r"R_est: degenerate input at row 0: not a rotation"):
        metrics.add(pts, [np.eye(3) * 2], [[0, 0, 1]], R, [[0, 0, 1]])
    with pytest.raises(InvalidInputError, match=r"t_gt: expected shape \(B, 3\), got \[1, 2\]"):
        metrics.add(pts, R, [[0, 0, 1]], R, [[0, 0]])
    with pytest.raises(InvalidInputError, match=r"pts: cannot convert"):
        metrics.add([["a", "b", "c"]], R, [[0, 0, 1]], R, [[0, 0, 1]])
