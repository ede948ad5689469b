"""VSD (BOP19) with the Rust CPU renderer against an independent numpy VSD written here from
Hodaň et al.'s definition on renders of the same renderer; and AR_VSD of ``protocol="bop19"``
against a per-threshold reference."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from sempose.data.bop import BopDataset
from sempose.data.results import Results, write_results
from sempose.evaluation import evaluate
from sempose.evaluation.vsd import VsdRenderer
from sempose.render import Renderer
from support.bop_data import make_dataset


def ref_vsd(depth_test, depth_est, depth_gt, K, delta, taus, diameter):
    """Per pixel: back-project to 3D and take the ray length; visibility as BOP19; step cost."""
    h, w = depth_test.shape
    Kinv = np.linalg.inv(K)
    pix = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 2)
    rays = (Kinv @ np.c_[pix, np.ones(len(pix))].T).T  # z = 1

    def dist(d):
        return (np.linalg.norm(rays, axis=1) * d.reshape(-1)).reshape(h, w)

    dt, de, dg = dist(depth_test), dist(depth_est), dist(depth_gt)
    errs = []
    for tau in taus:
        n_union = n_inter_bad = n_inter = 0
        for y in range(h):
            for x in range(w):
                vg = dg[y, x] > 0 and (dg[y, x] - dt[y, x] <= delta or depth_test[y, x] == 0)
                ve = de[y, x] > 0 and (de[y, x] - dt[y, x] <= delta or depth_test[y, x] == 0)
                ve = ve or (vg and de[y, x] > 0)
                if vg or ve:
                    n_union += 1
                if vg and ve:
                    n_inter += 1
                    n_inter_bad += abs(dg[y, x] - de[y, x]) / diameter >= tau
        errs.append(1.0 if n_union == 0 else (n_inter_bad + n_union - n_inter) / n_union)
    return np.array(errs)


def test_vsd_equals_independent_numpy_vsd():
    w, h = 48, 36
    K = np.array([[60.0, 0, 23.5], [0, 60.0, 17.5], [0, 0, 1]])
    box = trimesh.creation.box(extents=(80.0, 60.0, 40.0))
    occluder = trimesh.creation.box(extents=(30.0, 30.0, 30.0))
    ren = Renderer([box, occluder])
    Rg = Rotation.from_euler("xyz", [0.3, -0.2, 0.5]).as_matrix()
    tg = np.array([5.0, -3.0, 600.0])
    # test depth: the object at GT plus an occluder in front, a hole of unknown depth, noise
    scene = ren.render(K, w, h, np.array([0, 1]), np.stack([Rg, np.eye(3)]), np.array([tg, [20, 5, 520.0]]))
    D = scene.depth.astype(np.float64)
    D[D == 0] = 900.0
    D[10:14, 5:12] = 0.0
    D += np.random.default_rng(0).normal(0, 2, D.shape) * (D > 0)
    vr = VsdRenderer([box, occluder])
    taus = [0.05 * k for k in range(1, 11)]
    for ang, off in ((0.0, 0.0), (4.0, 6.0), (15.0, 25.0), (40.0, 80.0)):
        Re = Rotation.from_rotvec(np.radians(ang) * np.array([0.6, 0.8, 0.0])).as_matrix() @ Rg
        te = tg + off * np.array([0.3, -0.5, 0.8])
        got = vr.errors(D, K, 0, Re, te, Rg, tg, 108.0, 15.0, taus)
        de = ren.render(K, w, h, np.array([0]), Re[None], te[None]).depth.astype(np.float64)
        dg = ren.render(K, w, h, np.array([0]), Rg[None], tg[None]).depth.astype(np.float64)
        ref = ref_vsd(D, de, dg, K, 15.0, taus, 108.0)
        np.testing.assert_allclose(got, ref, atol=1e-12)
    assert got[-1] > 0.5  # a far estimate is wrong


def test_bop19_ar_vsd_equals_reference(tmp_path):
    tiny = make_dataset(tmp_path / "ds", n_objects=2, n_scenes=1, n_images=2, write_images=True)
    rng = np.random.default_rng(2)
    recs = []
    for (s, im), gts in sorted(tiny.gt.items()):
        for g in gts:
            dR = Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix()
            recs.append(
                {"scene_id": s, "im_id": im, "obj_id": g["obj_id"], "score": float(rng.uniform()),
                 "R": dR @ g["R"], "t": g["t"] + rng.normal(0, 4, 3)}  # fmt: skip
            )
    path = write_results(tmp_path / "m_tiny-test.csv", Results.from_records(recs))
    res = evaluate(tiny.root, path, protocol="bop19")
    summ = res.metrics["protocol_summary"]
    # reference: every target's estimates x valid GTs, per (tau, theta) greedy by score
    ds = BopDataset(tiny.root)
    sp = ds.split("test")
    ren = Renderer([trimesh.load(ds.model_path(o), force="mesh", process=False) for o in (1, 2)])
    taus = list(np.arange(0.05, 0.51, 0.05))  # bop_toolkit's
    hits = np.zeros((10, 10))
    n_t = 0
    for t in tiny.targets:
        s, im, o, n = t["scene_id"], t["im_id"], t["obj_id"], t["inst_count"]
        n_t += n
        K = sp.camera(s, im)["K"]
        D = sp.depth(s, im).astype(np.float64)
        h, w = D.shape
        gts = [g for g in sp.gts(s, im) if g["obj_id"] == o and g["visib_fract"] >= 0.1]
        cand = sorted(
            [(i, r) for i, r in enumerate(recs) if (r["scene_id"], r["im_id"], r["obj_id"]) == (s, im, o)],
            key=lambda x: (-x[1]["score"], x[0]),
        )[:n]
        diam = ds.models_info[o]["diameter"]

        def depth(R, tt, o=o, K=K, w=w, h=h):
            return ren.render(K, w, h, np.array([o - 1]), R[None], tt[None]).depth.astype(np.float64)

        E = np.array(
            [[ref_vsd(D, depth(r["R"], r["t"]), depth(g["R"], g["t"]), K, 15.0, taus, diam) for g in gts]
             for _, r in cand]  # fmt: skip
        )  # (est, gt, tau)
        for ti in range(10):
            for hi, th in enumerate(taus):
                taken = set()
                for row in E[:, :, ti]:
                    best = [j for j in np.argsort(row, kind="stable") if j not in taken and row[j] < th]
                    if best:
                        taken.add(best[0])
                hits[ti, hi] += len(taken)
    assert summ["ar_vsd"] == pytest.approx(100 * hits.mean() / n_t, abs=1e-9)
    assert summ["ar"] == pytest.approx((summ["ar_vsd"] + summ["ar_mssd"] + summ["ar_mspd"]) / 3)
    assert res.metrics["thresholds"]["vsd"]["delta_mm"] == 15.0
