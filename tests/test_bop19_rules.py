"""BOP19 as bop_toolkit scores it, against an independent numpy implementation of its rules
written here (``eval_calc_errors`` → ``eval_calc_scores`` → ``score.calc_localization_scores``):

- valid GT of a target = its ``inst_count`` instances of highest ``visib_fract``
  (``visib_gt_min = -1``); targets = valid GT instances; recall = matches / targets;
- MSSD / diameter and MSPD · 640 / width compared with the bare thresholds; VSD per (τ, θ);
- the cases where a threshold rule or an inst_count count differs: a targets file built at
  minimum visibility 0.05, an inst_count above the GT count, a target without GT, the exact
  estimate of a barely visible instance outscoring the visible one, models_eval/ differing from
  models/;

plus: the GT poses as results score 100 % under every protocol and every ``--visib-gt-min``
with the targets files ``sempose targets`` writes; unit checks at load; ``--save-errors`` and
``--check-only``; the console's headline numbers.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from sempose.cli import main
from sempose.data.bop import BopWriter
from sempose.data.results import Results, check_results, write_results
from sempose.errors import DatasetError
from sempose.evaluation import PROTOCOLS, EvalConfig, Evaluator, evaluate
from sempose.render import Renderer

W, H = 128, 96
K = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 47.5], [0.0, 0.0, 1.0]])
TH = np.arange(0.05, 0.51, 0.05)  # bop_toolkit's MSSD fractions, VSD τ and θ
MSPD_TH = np.arange(5, 51, 5)


def _meshes(scale_eval: float = 1.0) -> dict[int, trimesh.Trimesh]:
    out = {
        1: trimesh.creation.box(extents=(40.0, 30.0, 20.0)).subdivide(),
        2: trimesh.creation.icosphere(subdivisions=2, radius=1.0),
        3: trimesh.creation.box(extents=(25.0, 25.0, 50.0)).subdivide(),
    }
    out[2].apply_scale((15.0, 22.0, 12.0))
    if scale_eval != 1.0:
        out[1].apply_scale(scale_eval)
    return out


def _sym() -> dict[int, dict]:
    S = np.eye(4)
    S[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    return {1: {"symmetries_discrete": [S]}}


def build(
    root: Path, images: dict, targets: list | None, models_eval_scale: float | None = None, seed: int = 0
):
    """``images[(scene, im)] = [(obj_id, visib_fract), ...]`` in scene_gt order; poses random,
    depth = the z-buffer of every GT instance (background 0: unknown). Returns the GT poses."""
    rng = np.random.default_rng(seed)
    w = BopWriter(root)
    w.write_camera(K, W, H, depth_scale=0.1)
    meshes = _meshes()
    w.write_models(meshes, _sym())
    if models_eval_scale is not None:
        w.write_models(_meshes(models_eval_scale), _sym(), subdir="models_eval")
    ren = Renderer([meshes[o] for o in (1, 2, 3)])
    gt_out: dict = {}
    for sid in sorted({k[0] for k in images}):
        cams, gts, infos = {}, {}, {}
        for (s, im), insts in sorted(images.items()):
            if s != sid:
                continue
            recs = []
            for o, vf in insts:
                R = Rotation.random(random_state=rng).as_matrix()
                t = np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(450, 700)])
                recs.append({"obj_id": o, "R": R, "t": t, "visib_fract": vf})
            cams[im] = {"K": K, "depth_scale": 0.1}
            gts[im] = [{"obj_id": r["obj_id"], "R": r["R"], "t": r["t"]} for r in recs]
            infos[im] = [
                {
                    "bbox_obj": [0, 0, 9, 9],
                    "bbox_visib": [0, 0, 9, 9],
                    "px_count_all": 100,
                    "px_count_valid": 100,
                    "px_count_visib": int(100 * r["visib_fract"]),
                    "visib_fract": r["visib_fract"],
                }  # fmt: skip
                for r in recs
            ]
            depth = ren.render(
                K, W, H, np.array([r["obj_id"] - 1 for r in recs]), np.stack([r["R"] for r in recs]),
                np.stack([r["t"] for r in recs]),
            ).depth  # fmt: skip
            w.write_image("test", sid, im, np.zeros((H, W, 3), np.uint8), depth=depth, depth_scale=0.1)
            gt_out[(s, im)] = recs
        w.write_scene_json("test", sid, cams, gts, infos)
    if targets is not None:
        w.write_targets(targets)
    return gt_out


# ---- the independent reference ------------------------------------------------------------------


def _load(root: Path, name: str):
    return json.loads((root / name).read_text())


def ref_bop19(root: Path, ests: list[dict], models_dir: str | None = None, vsd: bool = True) -> dict:
    """bop_toolkit's BOP19 scores with ``visib_gt_min = -1``, from the files (json, trimesh)."""
    mdir = models_dir or ("models_eval" if (root / "models_eval").is_dir() else "models")
    info = {int(k): v for k, v in _load(root, f"{mdir}/models_info.json").items()}
    width = _load(root, "camera.json")["width"]
    targets = _load(root, "test_targets_bop19.json")
    meshes = {o: trimesh.load(root / mdir / f"obj_{o:06d}.ply", force="mesh", process=False) for o in info}
    ren = Renderer([meshes[o] for o in sorted(info)])
    ren_index = {o: i for i, o in enumerate(sorted(info))}

    def syms(o):
        out = [np.eye(4)]
        for s in info[o].get("symmetries_discrete", []):
            out.append(np.asarray(s, float).reshape(4, 4))
        return out

    def proj(p, Km):
        q = p @ Km.T
        return q[:, :2] / q[:, 2:]

    def dist_im(depth, Km):
        xs = (np.arange(depth.shape[1]) - Km[0, 2]) / Km[0, 0]
        ys = (np.arange(depth.shape[0]) - Km[1, 2]) / Km[1, 1]
        return depth * np.sqrt(xs[None] ** 2 + ys[:, None] ** 2 + 1)

    def vsd_err(D, Km, o, Re, te, Rg, tg):
        de = ren.render(Km, W, H, np.array([ren_index[o]]), Re[None], te[None]).depth.astype(float)
        dg = ren.render(Km, W, H, np.array([ren_index[o]]), Rg[None], tg[None]).depth.astype(float)
        dt, de, dg = dist_im(D, Km), dist_im(de, Km), dist_im(dg, Km)
        vg = (dg > 0) & ((dg - dt <= 15.0) | (D == 0))
        ve = ((de > 0) & ((de - dt <= 15.0) | (D == 0))) | (vg & (de > 0))
        union, inter = vg | ve, vg & ve
        if not union.any():
            return np.ones(len(TH))
        cost = np.abs(dg - de)[inter] / info[o]["diameter"]
        return np.array([((cost >= tau).sum() + union.sum() - inter.sum()) / union.sum() for tau in TH])

    # eval_calc_errors: per target the top inst_count estimates by score (stable), errors w.r.t.
    # every GT instance of the object in the image
    errs = []  # (scene, im, obj, score, {gt_id: {"mssd":, "mspd":, "vsd": [...]}})
    scene_gt, scene_info, scene_cam = {}, {}, {}
    for t in targets:
        s, im, o, n = t["scene_id"], t["im_id"], t["obj_id"], t["inst_count"]
        if s not in scene_gt:
            scene_gt[s] = {int(k): v for k, v in _load(root, f"test/{s:06d}/scene_gt.json").items()}
            scene_info[s] = {int(k): v for k, v in _load(root, f"test/{s:06d}/scene_gt_info.json").items()}
            scene_cam[s] = {int(k): v for k, v in _load(root, f"test/{s:06d}/scene_camera.json").items()}
        Km = np.asarray(scene_cam[s][im]["cam_K"], float).reshape(3, 3)
        D = None
        if vsd:
            import cv2

            D = cv2.imread(str(root / f"test/{s:06d}/depth/{im:06d}.png"), cv2.IMREAD_ANYDEPTH).astype(float)
            D *= scene_cam[s][im]["depth_scale"]
        mine = [e for e in ests if (e["scene_id"], e["im_id"], e["obj_id"]) == (s, im, o)]
        mine = sorted(mine, key=lambda e: e["score"], reverse=True)[:n]
        pts = np.asarray(meshes[o].vertices, float)
        for e in mine:
            pe = pts @ np.asarray(e["R"]).T + e["t"]
            by_gt = {}
            for gid, g in enumerate(scene_gt[s][im]):
                if g["obj_id"] != o:
                    continue
                Rg = np.asarray(g["cam_R_m2c"], float).reshape(3, 3)
                tg = np.asarray(g["cam_t_m2c"], float)
                mssd = mspd = np.inf
                for S in syms(o):
                    pg = pts @ (Rg @ S[:3, :3]).T + (Rg @ S[:3, 3] + tg)
                    mssd = min(mssd, np.linalg.norm(pe - pg, axis=1).max())
                    mspd = min(mspd, np.linalg.norm(proj(pe, Km) - proj(pg, Km), axis=1).max())
                by_gt[gid] = {"mssd": mssd, "mspd": mspd}
                if vsd:
                    by_gt[gid]["vsd"] = vsd_err(D, Km, o, np.asarray(e["R"]), np.asarray(e["t"]), Rg, tg)
            errs.append((s, im, o, e["score"], by_gt))

    # eval_calc_scores: valid GT, normalised errors, match_poses; score.py: tps / valid GT
    valid = {}
    for t in targets:
        s, im = t["scene_id"], t["im_id"]
        if (s, im) in valid:
            continue
        im_t = {x["obj_id"]: x["inst_count"] for x in targets if (x["scene_id"], x["im_id"]) == (s, im)}
        gts = scene_gt[s][im]
        vis = [scene_info[s][im][g]["visib_fract"] for g in range(len(gts))]
        mask = [False] * len(gts)
        for gid in sorted(range(len(gts)), key=lambda g: vis[g], reverse=True):
            o = gts[gid]["obj_id"]
            if im_t.get(o, 0) > 0:
                mask[gid] = True
                im_t[o] -= 1
        valid[(s, im)] = mask
    n_targets = sum(sum(m) for m in valid.values())

    def recall(key, th, norm):
        tps = 0
        for s, im, o in {(e[0], e[1], e[2]) for e in errs}:
            mine = sorted([e for e in errs if e[:3] == (s, im, o)], key=lambda e: e[3], reverse=True)
            taken = []
            for e in mine:
                best, best_err = -1, th
                for gid, v in e[4].items():
                    err = norm(v[key], o)
                    if valid[(s, im)][gid] and gid not in taken and err < best_err:
                        best, best_err = gid, err
                if best >= 0:
                    taken.append(best)
            tps += len(taken)
        return tps / n_targets if n_targets else 0.0

    out = {
        "targets": n_targets,
        "ar_mssd": 100 * np.mean([recall("mssd", th, lambda v, o: v / info[o]["diameter"]) for th in TH]),
        "ar_mspd": 100 * np.mean([recall("mspd", th, lambda v, o: 640.0 / width * v) for th in MSPD_TH]),
    }
    if vsd:
        out["ar_vsd"] = 100 * np.mean(
            [recall("vsd", th, lambda v, o, k=k: v[k]) for k in range(len(TH)) for th in TH]
        )
        out["ar"] = (out["ar_vsd"] + out["ar_mssd"] + out["ar_mspd"]) / 3
    return out


def _compare(root: Path, ests: list[dict], **kw) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = evaluate(root, Results.from_records(ests), protocol="bop19", **kw)
    got = res.metrics["protocol_summary"]
    ref = ref_bop19(root, ests)
    assert res.metrics["counts"]["targets"] == ref["targets"]
    for k in ("ar", "ar_vsd", "ar_mssd", "ar_mspd"):
        assert got[k] == pytest.approx(ref[k], abs=1e-9), k
    return res.metrics


def _perturbed(gt: dict, rng: np.random.Generator, keep=lambda s, im, j: True) -> list[dict]:
    """An estimate per GT instance: rotation 0-25°, offset 0-25 mm (a spread of errors over the
    BOP thresholds), random scores, one time per image."""
    out = []
    for (s, im), recs in sorted(gt.items()):
        for j, r in enumerate(recs):
            if not keep(s, im, j):
                continue
            ang, off = rng.choice([0.0, 2.0, 8.0, 25.0]), rng.choice([0.0, 3.0, 10.0, 25.0])
            ax = rng.normal(size=3)
            ax /= np.linalg.norm(ax)
            dR = Rotation.from_rotvec(ax * np.radians(ang)).as_matrix()
            t = r["t"] + rng.normal(size=3) / np.sqrt(3) * off
            score = float(rng.uniform(0.2, 1))
            out.append({"scene_id": s, "im_id": im, "obj_id": r["obj_id"], "score": score,
                        "R": dR @ r["R"], "t": t, "time": 0.1})  # fmt: skip
    return out


def _targets(images: dict, vmin: float) -> list[dict]:
    """A targets file as bop_toolkit's / `sempose targets` build it: per image and object, the GT
    instances with visib_fract >= vmin."""
    out = []
    for (s, im), insts in sorted(images.items()):
        for o in sorted({x[0] for x in insts}):
            n = sum(1 for x in insts if x[0] == o and x[1] >= vmin)
            if n:
                out.append({"scene_id": s, "im_id": im, "obj_id": o, "inst_count": n})
    return out


IMAGES = {
    (1, 0): [(1, 0.9), (1, 0.06), (1, 0.03), (2, 0.5)],
    (1, 1): [(1, 0.07), (2, 0.8), (3, 0.6), (3, 0.08)],
    (1, 2): [(2, 0.4), (2, 0.05), (3, 0.95), (1, 0.5)],
    (2, 0): [(3, 0.3), (1, 0.2), (2, 0.06), (2, 0.7)],
}


def test_targets_file_built_at_visibility_005(tmp_path):
    gt = build(tmp_path / "ds", IMAGES, _targets(IMAGES, 0.05))
    ests = _perturbed(gt, np.random.default_rng(1))
    m = _compare(tmp_path / "ds", ests)
    # the 0.05 <= visib < 0.1 instances are valid targets here (a 0.1 threshold drops them)
    assert m["counts"]["targets"] == sum(1 for v in IMAGES.values() for x in v if x[1] >= 0.05)
    assert 0 < m["protocol_summary"]["ar"] < 100


def test_inst_count_above_gt_count_and_target_without_gt(tmp_path):
    tg = _targets(IMAGES, 0.1)
    for t in tg:
        if (t["scene_id"], t["im_id"], t["obj_id"]) == (1, 0, 2):
            t["inst_count"] = 5  # one GT instance
    tg.append({"scene_id": 1, "im_id": 0, "obj_id": 3, "inst_count": 1})  # object not in the image
    gt = build(tmp_path / "ds", IMAGES, tg)
    ests = _perturbed(gt, np.random.default_rng(2))
    ests.append(
        {
            "scene_id": 1,
            "im_id": 0,
            "obj_id": 3,
            "score": 0.9,
            "R": np.eye(3),
            "t": [0, 0, 500.0],
            "time": 0.1,
        }
    )
    with pytest.warns(UserWarning, match=r"2 target\(s\) with fewer GT.*obj_id=2\) inst_count 5 but 1 GT"):
        Evaluator(tmp_path / "ds", config=EvalConfig.preset("bop19", vsd=False))
    m = _compare(tmp_path / "ds", ests)
    assert m["counts"]["targets_with_fewer_gt_than_inst_count"] == 2
    assert m["counts"]["targets"] == m["counts"]["inst_count_sum"] - 4 - 1  # 5 -> 1 GT, 1 -> 0 GT
    assert "obj_id=3) inst_count 1 but 0 GT" in m["warnings"][0]


def test_exact_estimate_of_a_barely_visible_instance_outscoring_the_visible_one(tmp_path):
    images = {(1, 0): [(1, 0.06), (1, 0.9), (2, 0.7)], (1, 1): [(2, 0.04), (2, 0.6), (1, 0.8)]}
    gt = build(tmp_path / "ds", images, _targets(images, 0.1))  # inst_count 1 for each target
    ests = []
    for (s, im), recs in gt.items():
        for r in recs:
            # the barely visible instance (listed first) gets the exact, higher-scored estimate
            score = 0.9 if r["visib_fract"] < 0.1 else 0.5
            ests.append({"scene_id": s, "im_id": im, "obj_id": r["obj_id"], "score": score,
                         "R": r["R"], "t": r["t"], "time": 0.1})  # fmt: skip
    m = _compare(tmp_path / "ds", ests)
    # the top estimate of each two-instance target is the hidden instance's: bop_toolkit matches it
    # to nothing (only the most visible instance is valid); the single-instance targets are found
    assert m["protocol_summary"]["ar_mssd"] == pytest.approx(50.0)
    for v in (0.0, 0.05):  # a lower threshold admits the hidden instance; inst_count still picks
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            low = evaluate(
                tmp_path / "ds", Results.from_records(ests), protocol="bop19", visib_gt_min=v, vsd=False
            )
        assert low.metrics["overall"]["ar_mssd"] == pytest.approx(50.0)


def test_models_eval_differing_from_models(tmp_path):
    images = {(1, k): [(1, 0.9), (2, 0.8), (1, 0.5)] for k in range(4)}
    gt = build(tmp_path / "ds", images, _targets(images, 0.1), models_eval_scale=1.05)
    ests = _perturbed(gt, np.random.default_rng(3))
    m = _compare(tmp_path / "ds", ests)
    assert m["models_dir"] == "models_eval" and m["thresholds"]["vsd"]["models_dir"] == "models_eval"
    wrong = ref_bop19(tmp_path / "ds", ests, models_dir="models")
    # the test can tell the two model sets apart
    assert wrong["ar_vsd"] != pytest.approx(m["protocol_summary"]["ar_vsd"], abs=1e-9)


def test_mspd_test_is_written_as_bop_toolkits(tmp_path):
    """MSPD's test is bop_toolkit's ``e · (640 / w) < τ``, not ``e < τ · (w / 640)``: they differ
    in the last bit, e.g. at w = 5472 px (a 20 MP sensor), τ = 25 px, e = 213.75 px exactly
    (640/5472 · 213.75 = 25.000000000000004, not below 25; 25 · 5472/640 = 213.75000000000003)."""
    images = {(1, 0): [(2, 0.9)]}
    gt = build(tmp_path / "ds", images, _targets(images, 0.1))
    r = gt[(1, 0)][0]
    ev = Evaluator(tmp_path / "ds", config=EvalConfig.preset("bop19", vsd=False))
    one = [{"scene_id": 1, "im_id": 0, "obj_id": 2, "score": 1, "R": r["R"], "t": r["t"]}]
    assert ev.evaluate(Results.from_records(one)).metrics["overall"]["ar_mspd"] == 100.0
    from sempose.evaluation.aggregation import _Counts
    from sempose.evaluation.matching import PairTable

    pairs = PairTable(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64))
    k25 = list(ev.config.mspd_thresholds_px).index(25.0)
    for e, want in ((213.75, 0), (213.7, 1)):
        zero = np.zeros(1)
        errs = {"mspd": np.array([e]), "mssd": zero, "adds": zero, "add_or_adds": zero}
        c = _Counts(ev.gt, pairs, errs, ev.config, 5472, {2: 50.0}, np.zeros(1, np.int64))
        assert int(c.mspd[k25][0]) == want, e


# ---- GT poses score 100 % -----------------------------------------------------------------------


def _gt_results(root: Path, gt: dict) -> Path:
    """The GT poses of the split as a results file; score = visib_fract, so the top inst_count
    estimates of a target are the poses of its most visible instances."""
    recs = [
        {"scene_id": s, "im_id": im, "obj_id": r["obj_id"], "score": r["visib_fract"],
         "R": r["R"], "t": r["t"], "time": 0.2}
        for (s, im), rs in sorted(gt.items())
        for r in rs
    ]  # fmt: skip
    return write_results(root / "gt_ds-test.csv", Results.from_records(recs))


RECALL_KEYS = (
    [f"{k}_recall_{t}d" for k in ("add_or_adds", "adds") for t in ("0.02", "0.05", "0.1")]
    + ["auc_adds_vocap", "auc_add_or_adds_vocap", "auc_adds_mean_recall", "auc_add_or_adds_mean_recall"]
    + ["ar_mssd", "ar_mspd"]
)


def test_gt_poses_score_100_under_every_protocol_and_visibility(tmp_path, capsys):
    root = tmp_path / "ds"
    gt = build(root, IMAGES, None)
    csv = _gt_results(tmp_path, gt)
    img_list = tmp_path / "images.txt"
    img_list.write_text("".join(f"{s} {im}\n" for s, im in sorted(IMAGES)))
    n_checked = 0
    for tv in (0.0, 0.05, 0.1, 0.5):
        tfile = tmp_path / f"targets_{tv:g}.json"
        assert main(["targets", "--dataset-root", str(root), "--images", str(img_list), "--out", str(tfile),
                     "--visib-gt-min", str(tv)]) == 0  # fmt: skip
        for proto in PROTOCOLS:
            for v in (None, -1.0, 0.0, 0.05, 0.1, 0.3, 0.95, 1.0):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    kw = {} if v is None else {"visib_gt_min": v}  # None: the protocol's
                    res = evaluate(root, csv, targets=tfile, protocol=proto, vsd=proto == "bop19", **kw)
                o, c = res.metrics["overall"], res.metrics["counts"]
                if c["targets"] == 0:
                    continue
                assert c["matched"] == c["targets"], (tv, proto, v)
                for k in RECALL_KEYS + (["ar_vsd"] if proto == "bop19" else []):
                    assert o[k] == pytest.approx(100.0), (tv, proto, v, k)
                n_checked += 1
    assert n_checked > 100


# ---- what the console prints, --save-errors, --check-only ---------------------------------------


def test_cli_prints_the_bop19_headline_and_saves_errors(tmp_path, capsys):
    gt = build(tmp_path / "ds", IMAGES, _targets(IMAGES, 0.05))
    ests = _perturbed(gt, np.random.default_rng(4))
    csv = write_results(tmp_path / "m_ds-test.csv", Results.from_records(ests))
    out = tmp_path / "out"
    assert main(["eval", "--dataset-root", str(tmp_path / "ds"), "--results", str(csv), "--protocol", "bop19",
                 "--out", str(out), "--no-plots", "--no-progress", "--save-errors"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    s = m["protocol_summary"]
    line = next(x for x in text.splitlines() if x.startswith("bop19: "))
    for name, k in (("AR", "ar"), ("AR_VSD", "ar_vsd"), ("AR_MSSD", "ar_mssd"), ("AR_MSPD", "ar_mspd")):
        assert f"{name} {s[k]:.2f}" in line
    assert "re mean (°)" in text and "re plain" not in text  # the symmetry-reduced angle
    # errors in bop_toolkit's layout, one file per scene and error type, every evaluated pair
    files = sorted(p.relative_to(out / "errors").as_posix() for p in (out / "errors").rglob("*.json"))
    assert (
        "error=mssd_ntop=-1/errors_000001.json" in files
        and "error=vsd_ntop=-1_delta=15.000/errors_000002.json" in files
    )
    mssd = json.loads((out / "errors/error=mssd_ntop=-1/errors_000001.json").read_text())
    vsd = json.loads((out / "errors/error=vsd_ntop=-1_delta=15.000/errors_000001.json").read_text())
    assert set(mssd[0]) == {"im_id", "obj_id", "est_id", "score", "errors"}
    assert all(len(v) == 1 for e in mssd for v in e["errors"].values())
    assert all(len(v) == 10 for e in vsd for v in e["errors"].values())
    # the saved MSSD errors give back AR_MSSD under bop_toolkit's matching (scene 1 and 2)
    ref = ref_bop19(tmp_path / "ds", ests, vsd=False)
    assert s["ar_mssd"] == pytest.approx(ref["ar_mssd"], abs=1e-9)
    e0 = mssd[0]
    row = [e for e in ests if (e["scene_id"], e["im_id"], e["obj_id"]) == (1, e0["im_id"], e0["obj_id"])][
        e0["est_id"]
    ]
    assert row["score"] == e0["score"]


def test_check_only(tmp_path, capsys):
    gt = build(tmp_path / "ds", IMAGES, _targets(IMAGES, 0.1))
    ests = _perturbed(gt, np.random.default_rng(5))
    csv = write_results(tmp_path / "m_ds-test.csv", Results.from_records(ests))
    assert main(["eval", "--results", str(csv), "--check-only"]) == 0
    assert "OK (" in capsys.readouterr().out
    assert main(["eval", "--dataset-root", str(tmp_path / "ds"), "--results", str(csv), "--check-only"]) == 0
    lines = csv.read_text().splitlines()
    dup = tmp_path / "dup_ds-test.csv"
    dup.write_text("\n".join(lines + [lines[3]]) + "\n")
    assert main(["eval", "--results", str(dup), "--check-only"]) == 1
    err = capsys.readouterr().err
    assert f"{dup}:{len(lines) + 1}: duplicate estimate" in err and "as line 4" in err
    bad_time = tmp_path / "t_ds-test.csv"
    first = lines[1].split(",")
    second = [x for x in lines[2:] if x.split(",")[:2] == first[:2]][0].split(",")
    second[-1] = "0.5"
    bad_time.write_text("\n".join([lines[0], lines[1], ",".join(second)]) + "\n")
    chk = check_results(bad_time)
    assert not chk.ok and "time is per image" in chk.messages[0]
    empty = tmp_path / "e_ds-test.csv"
    empty.write_text(lines[0] + "\n")
    assert not check_results(empty).ok
    assert not (tmp_path / "m_ds-test_eval").exists()  # nothing scored or written


# ---- units checked at load ----------------------------------------------------------------------


def _info_path(root: Path) -> Path:
    return root / "models" / "models_info.json"


@pytest.mark.parametrize(
    "diameter, match",
    [
        (True, r"diameter is not a number, got True"),
        (0.05, r"diameter 0.05 mm disagrees with the vertex extent"),
    ],
)
def test_diameter_checked(tmp_path, diameter, match):
    images = {(1, 0): [(1, 0.9), (2, 0.8)]}
    gt = build(tmp_path / "ds", images, _targets(images, 0.1))
    info = json.loads(_info_path(tmp_path / "ds").read_text())
    info["1"]["diameter"] = diameter
    _info_path(tmp_path / "ds").write_text(json.dumps(info))
    csv = _gt_results(tmp_path, gt)
    with pytest.raises(DatasetError, match=r"models_info.json: (object|obj_id) 1: " + match):
        evaluate(tmp_path / "ds", csv, protocol="bop19", vsd=False)


def test_model_in_metres_depth_scale_and_camera_checked(tmp_path):
    images = {(1, 0): [(1, 0.9), (2, 0.8)]}
    gt = build(tmp_path / "ds", images, _targets(images, 0.1))
    root = tmp_path / "ds"
    csv = _gt_results(tmp_path, gt)
    # a PLY (and its models_info) in metres
    m = _meshes()
    for o in m:
        m[o].apply_scale(1e-3)
    BopWriter(root).write_models(m, _sym())
    with pytest.raises(DatasetError, match=r"obj_000001.ply: obj_id 1: vertex extent 0.05\d* mm .*in metres"):
        evaluate(root, csv, protocol="bop19", vsd=False)
    BopWriter(root).write_models(_meshes(), _sym())
    evaluate(root, csv, protocol="bop19", vsd=False)
    # depth_scale 0 / -1 in scene_camera.json and camera.json
    cam_path = root / "test/000001/scene_camera.json"
    good = cam_path.read_text()
    for bad in (0, -1, "nan"):
        cam = json.loads(good)
        cam["0"]["depth_scale"] = bad if bad != "nan" else float("nan")
        cam_path.write_text(json.dumps(cam))
        with pytest.raises(
            DatasetError, match=r"scene_camera.json: image 0 depth_scale must be a finite number > 0"
        ):
            evaluate(root, csv, protocol="bop19")
    cam_path.write_text(good)
    camera = json.loads((root / "camera.json").read_text())
    (root / "camera.json").write_text(json.dumps(dict(camera, depth_scale=0)))
    with pytest.raises(DatasetError, match=r"camera.json: depth_scale must be a finite number > 0"):
        evaluate(root, csv, protocol="bop19")
    # no camera.json: MSPD needs the width, no 640 px fallback
    (root / "camera.json").unlink()
    with pytest.raises(DatasetError, match=r"camera.json: file not found.*MSPD.*--image-width"):
        evaluate(root, csv, protocol="bop19", vsd=False)
    res = evaluate(root, csv, protocol="bop19", vsd=False, image_width=W)
    assert res.metrics["overall"]["ar_mspd"] == 100.0


def test_vsd_renders_the_rotation_as_given():
    """bop_toolkit's renderer applies R as it is; a non-orthonormal R (4 % scale here, inside the
    0.1 tolerance of real files) is drawn so, not as its nearest rotation."""
    from sempose.evaluation.vsd import VsdRenderer

    box = _meshes()[1]
    Rg = Rotation.from_euler("xyz", [0.4, -0.3, 0.2]).as_matrix()
    tg = np.array([3.0, -2.0, 400.0])
    Re = 1.04 * Rotation.from_euler("xyz", [0.42, -0.28, 0.2]).as_matrix()
    te = tg + [2.0, 1.0, 3.0]
    ren = Renderer([box])
    D = ren.render(K, W, H, np.array([0]), Rg[None], tg[None]).depth.astype(float)

    def dist(depth):
        xs = (np.arange(W) - K[0, 2]) / K[0, 0]
        ys = (np.arange(H) - K[1, 2]) / K[1, 1]
        return depth * np.sqrt(xs[None] ** 2 + ys[:, None] ** 2 + 1)

    def ref(R):  # the model's vertices moved by R as given, drawn with the identity
        one = Renderer([trimesh.Trimesh(np.asarray(box.vertices) @ R.T, box.faces, process=False)])
        de = dist(one.render(K, W, H, np.array([0]), np.eye(3)[None], te[None]).depth.astype(float))
        dg, dt = dist(D), dist(D)
        vg = (dg > 0) & ((dg - dt <= 15.0) | (D == 0))
        ve = ((de > 0) & ((de - dt <= 15.0) | (D == 0))) | (vg & (de > 0))
        u, i = vg | ve, vg & ve
        cost = np.abs(dg - de)[i] / 50.0
        return np.array([((cost >= tau).sum() + u.sum() - i.sum()) / u.sum() for tau in TH])

    got = VsdRenderer([box]).errors(D, K, 0, Re, te, Rg, tg, 50.0, 15.0, TH)
    np.testing.assert_allclose(got, ref(Re), atol=1e-12)
    U, _, Vt = np.linalg.svd(Re)
    assert not np.allclose(ref(U @ Vt), got)  # the nearest rotation gives other errors


def test_glossary_lists_every_metric_once():
    from sempose.evaluation.names import METRICS, label

    doc = (Path(__file__).resolve().parents[1] / "docs" / "metrics.md").read_text()
    for m in METRICS.values():
        assert f"| {m.name} | `{m.key}` |" in doc, m.key
    names = [m.name for m in METRICS.values()]
    assert len(set(names)) == len(names)
    assert label("mean_add_or_adds_recall_0.1d") == "mean ADD(-S) 0.1d" and label("nope") == "nope"
