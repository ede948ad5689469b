"""The module-level metric functions keep the models they prepared (so that one call per
estimate does not rebuild the model): the kept model must never be served for other points or symmetries, and
ADD-S stays the exact nearest-neighbour mean (scipy reference) for near and gross estimates."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sempose import metrics


def _poses(rng, b, gross):
    R_g = Rotation.random(b, random_state=rng.integers(1 << 31)).as_matrix()
    t_g = np.column_stack([rng.uniform(-100, 100, (b, 2)), rng.uniform(600, 1000, b)])
    if gross:
        R_e = Rotation.random(b, random_state=rng.integers(1 << 31)).as_matrix()
        t_e = t_g + rng.normal(scale=80.0, size=(b, 3))
    else:
        R_e = Rotation.from_rotvec(rng.normal(size=(b, 3)) * 0.03).as_matrix() @ R_g
        t_e = t_g + rng.normal(scale=5.0, size=(b, 3))
    return R_e, t_e, R_g, t_g


def _adi(pts, R_e, t_e, R_g, t_g):
    out = []
    for i in range(len(R_e)):
        d, _ = cKDTree(pts @ R_e[i].T + t_e[i]).query(pts @ R_g[i].T + t_g[i])
        out.append(d.mean())
    return np.array(out)


def test_add_s_exact_for_near_and_gross_estimates() -> None:
    rng = np.random.default_rng(3)
    d = rng.normal(size=(3000, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * [60.0, 40.0, 25.0]
    for gross in (False, True):
        poses = _poses(rng, 8, gross)
        want = _adi(pts, *poses)
        np.testing.assert_allclose(metrics.add_s(pts, *poses), want, rtol=1e-12)
        ms = metrics.ModelSet([pts])
        np.testing.assert_allclose(ms.add_s(np.zeros(8, np.int64), *poses), want, rtol=1e-12)


def test_kept_models_follow_the_inputs() -> None:
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(400, 3)) * 30.0
    R_e, t_e, R_g, t_g = _poses(rng, 3, False)
    first = metrics.add_s(pts, R_e, t_e, R_g, t_g)
    np.testing.assert_allclose(first, _adi(pts, R_e, t_e, R_g, t_g), rtol=1e-12)
    # the same array changed in place: a new model, not the kept one
    pts[:200] += 5.0
    np.testing.assert_allclose(metrics.add_s(pts, R_e, t_e, R_g, t_g), _adi(pts, R_e, t_e, R_g, t_g),
                               rtol=1e-12)  # fmt: skip
    # one bit of one coordinate differs
    other = pts.copy()
    other[7, 1] = np.nextafter(other[7, 1], np.inf) + 3.0
    np.testing.assert_allclose(metrics.add_s(other, R_e, t_e, R_g, t_g),
                               _adi(other, R_e, t_e, R_g, t_g), rtol=1e-12)  # fmt: skip
    # symmetries are part of the key: the same points with and without a symmetry
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])[None]
    syms = np.concatenate([np.eye(4)[None], flip])
    plain = metrics.mssd(pts, R_e, t_e, R_g, t_g)
    sym = metrics.mssd(pts, R_e, t_e, R_g, t_g, syms)
    pe = np.einsum("bij,pj->bpi", R_e, pts) + t_e[:, None]
    ref = []
    for s in syms:
        pg = np.einsum("bij,pj->bpi", R_g @ s[:3, :3], pts) + (R_g @ s[:3, 3] + t_g)[:, None]
        ref.append(np.linalg.norm(pe - pg, axis=2).max(axis=1))
    np.testing.assert_allclose(plain, ref[0], rtol=1e-12)
    np.testing.assert_allclose(sym, np.min(ref, axis=0), rtol=1e-12)
    assert np.all(metrics.mssd(pts, R_e, t_e, R_g, t_g) == plain)  # kept model, same values


def test_add_s_exact_on_degenerate_clouds_and_far_queries() -> None:
    """The leaf-by-leaf nearest-neighbour search against scipy on clouds that stress it: a single
    point, two, just past one leaf, all on a plane or a line, every point twice, and
    estimates metres away from the truth."""
    rng = np.random.default_rng(5)
    u = rng.uniform(-50, 50, size=(400, 3))
    clouds = {
        "one point": u[:1],
        "two points": u[:2],
        "33 points": u[:33],
        "plane": u * [1.0, 1.0, 0.0],
        "line": u[:, :1] * [1.0, -2.0, 0.5],
        "every point twice": np.concatenate([u[:150], u[:150]]),
    }
    for name, pts in clouds.items():
        pts = np.ascontiguousarray(pts)
        for gross in (False, True):
            R_e, t_e, R_g, t_g = _poses(rng, 4, gross)
            t_e = t_e.copy()
            t_e[0] += [4000.0, -2500.0, 30000.0]  # far away
            want = _adi(pts, R_e, t_e, R_g, t_g)
            got = metrics.ModelSet([pts]).add_s(np.zeros(4, np.int64), R_e, t_e, R_g, t_g)
            np.testing.assert_allclose(got, want, rtol=1e-12, err_msg=f"{name}, gross={gross}")
