"""``sempose.evaluation`` / ``sempose eval``: every reported number against an independent
numpy/scipy computation on a tiny dataset with predictions of known perturbations."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from sempose.data.bop import BopDataset
from sempose.data.results import Results, write_results
from sempose.errors import DatasetError
from sempose.evaluation import (
    EvalConfig,
    Evaluator,
    PairTable,
    evaluate,
    format_table,
    greedy_match,
    write_report,
)
from support.bop_data import WIDTH, make_dataset

# ---- independent reference (numpy / scipy only) -----------------------------------------------


def ref_symmetries(info: dict, step: float = 0.01) -> list[tuple[np.ndarray, np.ndarray]]:
    """bop_toolkit's recipe: identity + discrete, combined with the continuous discretisation."""
    disc = [(np.eye(3), np.zeros(3))]
    for s in info.get("symmetries_discrete", []):
        S = np.asarray(s, float).reshape(4, 4)
        disc.append((S[:3, :3], S[:3, 3]))
    cont = [(np.eye(3), np.zeros(3))]
    for c in info.get("symmetries_continuous", []):
        axis, offset = np.asarray(c["axis"], float), np.asarray(c["offset"], float)
        n = int(math.ceil(np.pi / step))
        cont = []
        for i in range(n):
            R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * (i * 2 * np.pi / n)).as_matrix()
            cont.append((R, -R @ offset + offset))
    return [(Rc @ Rd, Rc @ td + tc) for Rd, td in disc for Rc, tc in cont]


def ref_errors(pts, syms, Re, te, Rg, tg, K):
    pe = pts @ Re.T + te
    pg = pts @ Rg.T + tg
    add = np.linalg.norm(pe - pg, axis=1).mean()
    adds = cKDTree(pe).query(pg, k=1)[0].mean()
    mssd, mspd = np.inf, np.inf

    def proj(p):
        q = p @ K.T
        return q[:, :2] / q[:, 2:]

    qe = proj(pe)
    for Rs, ts in syms:
        pgs = pts @ (Rg @ Rs).T + (Rg @ ts + tg)
        mssd = min(mssd, np.linalg.norm(pe - pgs, axis=1).max())
        mspd = min(mspd, np.linalg.norm(qe - proj(pgs), axis=1).max())
    re = np.degrees(np.arccos(np.clip((np.trace(Re @ np.linalg.inv(Rg)) - 1) / 2, -1, 1)))  # bop_toolkit re
    te_ = np.linalg.norm(te - tg)
    return {"add": add, "adds": adds, "mssd": mssd, "mspd": mspd, "re": re, "te": te_}


def ref_match(M, th):
    """bop_toolkit ``match_poses`` on one (image, object): rows = estimates in score order,
    columns = valid GTs; an estimate takes the unmatched GT of lowest error below ``th``.
    Returns the list of (row, column)."""
    taken, out = set(), []
    for i, row in enumerate(M):
        best, best_err = -1, th
        for j, v in enumerate(row):
            if j not in taken and v < best_err:
                best, best_err = j, v
        if best >= 0:
            taken.add(best)
            out.append((i, best))
    return out


def ref_evaluate(root, split, ests, sym_ids, targets=None, vmin=0.1, models_dir="models"):
    """Straightforward re-implementation of bop_toolkit's rules (docs/design.md, "Metrics and
    protocols") with nested loops:
    per (image, object) the error matrix of the top inst_count estimates x valid GTs; recall
    at every threshold by per-threshold matching (:func:`ref_match`)."""
    ds = BopDataset(root, models_dir)
    sp = ds.split(split)
    info = ds.models_info
    width = ds.camera["width"]
    scale = width / 640.0
    groups = {}  # (s, im, o) -> inst_count
    valid = {}  # (s, im, o) -> list of (R, t)
    for s, im in sp.image_ids:
        for g in sp.gts(s, im):
            if g["visib_fract"] >= vmin:
                valid.setdefault((s, im, g["obj_id"]), []).append(g)
    if targets is None:
        groups = {k: len(v) for k, v in valid.items()}
    else:
        groups = {(t["scene_id"], t["im_id"], t["obj_id"]): t["inst_count"] for t in targets}
    per_obj = {}
    n_eval = 0
    for key, n_inst in sorted(groups.items()):
        s, im, o = key
        cand = [(i, e) for i, e in enumerate(ests) if (e["scene_id"], e["im_id"], e["obj_id"]) == key]
        cand.sort(key=lambda ie: (-ie[1]["score"], ie[0]))
        cand = cand[:n_inst]
        n_eval += len(cand)
        gts = valid.get(key, [])
        pts = ds.model_points(o)
        syms = ref_symmetries(info[o])
        K = sp.camera(s, im)["K"]
        E = [[ref_errors(pts, syms, e["R"], e["t"], g["R"], g["t"], K) for g in gts] for _, e in cand]
        sym = o in sym_ids
        d = per_obj.setdefault(o, {"groups": [], "targets": 0, "estimates": 0, "re": [], "te": []})
        d["targets"] += n_inst
        d["estimates"] += len(cand)
        mats = {}
        for typ in ("adds", "add_or_adds", "mssd", "mspd"):
            src = "adds" if (typ == "add_or_adds" and sym) else ("add" if typ == "add_or_adds" else typ)
            mats[typ] = [[err[src] for err in row] for row in E]
        mats["diam"] = info[o]["diameter"]
        d["groups"].append(mats)
        for i, j in ref_match(mats["add_or_adds"], np.inf):
            d["re"].append(E[i][j]["re"])
            d["te"].append(E[i][j]["te"])
    out = {}
    for o, d in per_obj.items():
        out[o] = ref_block(d, scale)
    allv = {
        "groups": sum((per_obj[o]["groups"] for o in per_obj), []),
        "re": sum((per_obj[o]["re"] for o in per_obj), []),
        "te": sum((per_obj[o]["te"] for o in per_obj), []),
        "targets": sum(per_obj[o]["targets"] for o in per_obj),
        "estimates": n_eval,
    }
    overall = ref_block(allv, scale)
    return out, overall


def ref_recall(groups, typ, th_of_group, n):
    """Percent of the n targets matched at the threshold ``th_of_group(g)`` (per-threshold rule)."""
    return 100.0 * sum(len(ref_match(g[typ], th_of_group(g))) for g in groups) / n


def ref_vocap(groups, typ, n, max_error):
    """PoseCNN/VOCap as written in its YCB-V evaluation (errors above the limit fail, sorted
    errors vs cumulative accuracy, closed by (0, 0) and (max, last), right-endpoint integration)
    on the per-target errors of per-threshold matching: for each group, the k-th error is the
    smallest error value at which ref_match finds k matches (evaluated just above every value)."""
    errors = []
    for g in groups:
        vals = sorted({v for row in g[typ] for v in row if np.isfinite(v)})
        have = 0
        for v in vals:
            k = len(ref_match(g[typ], np.nextafter(v, np.inf)))
            errors += [v] * max(0, k - have)
            have = max(have, k)
    errors += [np.inf] * (n - len(errors))
    e = np.sort(np.where(np.asarray(errors) > max_error, np.inf, errors))
    prec = np.arange(1, len(e) + 1) / len(e)
    fin = np.isfinite(e)
    rec, prec = e[fin], prec[fin]
    if len(rec) == 0:
        return 0.0
    mrec = np.concatenate([[0.0], rec, [max_error]])
    mpre = np.maximum.accumulate(np.concatenate([[0.0], prec, [prec[-1]]]))
    i = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_error * 100)


def ref_block(d, scale):
    n = d["targets"]
    G = d["groups"]
    r = {"targets": n, "estimates": d["estimates"], "matched": len(d["re"]), "missed": n - len(d["re"])}
    for k in ("add_or_adds", "adds"):
        for th in (0.02, 0.05, 0.1):
            r[f"{k}_recall_{th:g}d"] = ref_recall(G, k, lambda g, th=th: th * g["diam"], n)
        r[f"auc_{k}_vocap"] = ref_vocap(G, k, n, 100.0)
        r[f"auc_{k}_mean_recall"] = np.mean(
            [ref_recall(G, k, lambda g, th=th: th, n) for th in range(10, 101, 10)]
        )
    r["ar_mssd"] = np.mean(
        [ref_recall(G, "mssd", lambda g, k=k: 0.05 * k * g["diam"], n) for k in range(1, 11)]
    )
    r["ar_mspd"] = np.mean([ref_recall(G, "mspd", lambda g, th=th: th * scale, n) for th in range(5, 51, 5)])
    r["mean_rotation_error_deg"] = np.mean(d["re"]) if d["re"] else None
    r["mean_translation_error_cm"] = np.mean(d["te"]) / 10 if d["te"] else None
    return r


# ---- predictions with known perturbations ----------------------------------------------------


def make_estimates(tiny, seed=0):
    """For every GT (also the low-visibility ones): an estimate perturbed by a rotation of 0-40°
    about a random axis and an offset of 0-80 mm; some GT get no estimate (missed), some an
    extra lower-scored estimate (beyond inst_count), time per image."""
    rng = np.random.default_rng(seed)
    ests = []
    for (s, im), gts in sorted(tiny.gt.items()):
        t_img = float(rng.uniform(0.01, 0.1))
        for j, g in enumerate(gts):
            if (s + im + j) % 7 == 3:
                continue  # missed
            ang = rng.choice([0.5, 3.0, 10.0, 40.0])
            off = rng.choice([0.5, 4.0, 15.0, 80.0])
            dR = Rotation.from_rotvec(_unit(rng) * np.radians(ang)).as_matrix()
            ests.append(
                {
                    "scene_id": s,
                    "im_id": im,
                    "obj_id": g["obj_id"],
                    "score": float(rng.uniform(0.3, 1)),
                    "R": dR @ g["R"],
                    "t": g["t"] + _unit(rng) * off,
                    "time": t_img,
                }
            )
            if (s + im + j) % 5 == 0:  # an extra, lower-scored duplicate
                ests.append(
                    {
                        "scene_id": s,
                        "im_id": im,
                        "obj_id": g["obj_id"],
                        "score": 0.1,
                        "R": g["R"],
                        "t": g["t"] + [0, 0, 200.0],
                        "time": t_img,
                    }
                )
    return ests


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


KEYS = (
    [
        "targets",
        "estimates",
        "matched",
        "missed",
        "ar_mssd",
        "ar_mspd",
        "mean_rotation_error_deg",
        "mean_translation_error_cm",
    ]
    + [f"{k}_recall_{th:g}d" for k in ("add_or_adds", "adds") for th in (0.02, 0.05, 0.1)]
    + [f"auc_{k}_{v}" for k in ("adds", "add_or_adds") for v in ("vocap", "mean_recall")]
)


def _compare(got, ref, where):
    for k in KEYS:
        if ref[k] is None:
            assert got[k] is None, f"{where} {k}"
        else:
            assert got[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-9), f"{where} {k}: {got[k]} vs {ref[k]}"


@pytest.fixture
def scored(tmp_path):
    tiny = make_dataset(tmp_path / "ds", n_objects=3, n_scenes=2, n_images=4, write_images=False)
    ests = make_estimates(tiny)
    path = write_results(tmp_path / "sem_tiny-test.csv", Results.from_records(ests))
    return tiny, ests, path


def test_every_number_matches_reference(scored):
    tiny, ests, path = scored
    res = evaluate(tiny.root, path, "test")
    m = res.metrics
    assert m["symmetric_obj_ids"] == [1, 2] and m["symmetric_source"] == "models_info symmetries"
    assert m["targets_source"].endswith("test_targets_bop19.json")
    ref_obj, ref_all = ref_evaluate(tiny.root, "test", ests, {1, 2}, targets=tiny.targets)
    assert sorted(int(k) for k in m["per_object"]) == sorted(ref_obj)
    for o, r in ref_obj.items():
        _compare(m["per_object"][str(o)], r, f"obj {o}")
    _compare(m["overall"], ref_all, "overall")
    for k in KEYS[4:]:  # means of the metrics (counts are not averaged)
        vals = [r[k] for r in ref_obj.values() if r[k] is not None]
        assert m["mean_over_objects"][k] == pytest.approx(np.mean(vals), rel=1e-9), k
    c = m["counts"]
    assert c["estimates_in_file"] == len(ests)
    assert c["targets"] == sum(t["inst_count"] for t in tiny.targets)
    assert c["matched"] + c["missed"] == c["targets"]
    assert c["estimates_evaluated"] + c["estimates_beyond_inst_count"] + c["estimates_not_in_targets"] == len(
        ests
    )
    # the perturbations were chosen so that the thresholds separate them
    assert 0 < m["overall"]["add_or_adds_recall_0.1d"] < 100
    assert 0 < m["overall"]["ar_mspd"] < 100 and c["missed"] > 0 and c["estimates_beyond_inst_count"] > 0
    times = {(e["scene_id"], e["im_id"]): e["time"] for e in ests}
    assert m["time"]["mean_time_per_image_s"] == pytest.approx(np.mean(list(times.values())))


def test_posecnn_protocol_and_override(scored):
    tiny, ests, path = scored
    res = evaluate(tiny.root, path, protocol="posecnn")
    assert res.metrics["symmetric_obj_ids"] == [13, 16, 19, 20, 21]
    ref_obj, _ = ref_evaluate(tiny.root, "test", ests, set(), targets=tiny.targets)  # none of 1..3
    for o, r in ref_obj.items():
        _compare(res.metrics["per_object"][str(o)], r, f"obj {o}")
    res = evaluate(tiny.root, path, symmetric_ids=[3])
    assert res.metrics["symmetric_obj_ids"] == [3] and res.metrics["symmetric_source"] == "user"
    ref_obj, ref_all = ref_evaluate(tiny.root, "test", ests, {3}, targets=tiny.targets)
    _compare(res.metrics["overall"], ref_all, "overall")


def test_targets_from_gt_when_no_file(scored):
    tiny, ests, path = scored
    (tiny.root / "test_targets_bop19.json").unlink()
    res = evaluate(tiny.root, path)
    assert res.metrics["targets_source"] == "all GT with visib_fract >= 0.1"
    _, ref_all = ref_evaluate(tiny.root, "test", ests, {1, 2}, targets=None)
    _compare(res.metrics["overall"], ref_all, "overall")
    assert res.metrics["counts"]["gt_below_visib_gt_min"] == 4  # images 0 and 4 of both scenes


def test_custom_targets_ignore_other_estimates(scored):
    tiny, ests, path = scored
    targets = [t for t in tiny.targets if t["obj_id"] == 3]
    res = evaluate(tiny.root, path, targets=targets)
    n3 = sum(1 for e in ests if e["obj_id"] == 3)
    assert res.metrics["counts"]["estimates_not_in_targets"] == len(ests) - n3
    _, ref_all = ref_evaluate(tiny.root, "test", ests, {1, 2}, targets=targets)
    _compare(res.metrics["overall"], ref_all, "overall")
    assert list(res.metrics["per_object"]) == ["3"]


def test_evaluator_reuse_and_in_memory_results(scored):
    tiny, ests, path = scored
    ev = Evaluator(tiny.root, "test")
    a = ev.evaluate(path, progress=False).metrics["overall"]
    b = ev.evaluate(Results.from_records(ests), progress=False).metrics["overall"]
    assert a == b
    perfect = [
        dict(e, R=g["R"], t=g["t"])
        for (s, im), gts in tiny.gt.items()
        for g in gts
        for e in [{"scene_id": s, "im_id": im, "obj_id": g["obj_id"], "score": 1.0}]
    ]
    m = ev.evaluate(Results.from_records(perfect), progress=False).metrics["overall"]
    assert m["add_or_adds_recall_0.02d"] == 100.0 and m["ar_mssd"] == 100.0 and m["ar_mspd"] == 100.0
    assert m["auc_adds_vocap"] == pytest.approx(100.0) and m["missed"] == 0
    assert m["mean_rotation_error_deg"] == pytest.approx(0.0, abs=1e-5)


def test_models_eval_is_used_when_present(scored):
    from sempose.data.bop import BopWriter

    tiny, ests, path = scored
    finer = {o: m.subdivide() for o, m in tiny.meshes.items()}
    BopWriter(tiny.root).write_models(finer, tiny.models_info_extra, subdir="models_eval")
    res = evaluate(tiny.root, path)
    assert res.metrics["models_dir"] == "models_eval"
    _, ref_all = ref_evaluate(tiny.root, "test", ests, {1, 2}, targets=tiny.targets, models_dir="models_eval")
    _compare(res.metrics["overall"], ref_all, "overall")
    _, ref_coarse = ref_evaluate(tiny.root, "test", ests, {1, 2}, targets=tiny.targets)
    assert ref_coarse["auc_add_or_adds_vocap"] != pytest.approx(ref_all["auc_add_or_adds_vocap"], rel=1e-9)


def test_mspd_scale_follows_image_width(scored):
    tiny, ests, path = scored
    res = evaluate(tiny.root, path, image_width=1280)
    assert res.metrics["thresholds"]["mspd_scale"] == 2.0
    assert res.metrics["thresholds"]["image_width"] == 1280
    res64 = evaluate(tiny.root, path)
    assert res64.metrics["thresholds"]["mspd_scale"] == pytest.approx(WIDTH / 640)
    assert res.metrics["overall"]["ar_mspd"] >= res64.metrics["overall"]["ar_mspd"]


def test_no_estimates_all_missed(scored, tmp_path):
    tiny, _, _ = scored
    path = write_results(tmp_path / "empty.csv", Results.from_records([]))
    m = evaluate(tiny.root, path).metrics["overall"]
    assert m["matched"] == 0 and m["missed"] == m["targets"] > 0
    assert m["add_or_adds_recall_0.1d"] == 0.0 and m["auc_adds_vocap"] == 0.0 and m["ar_mssd"] == 0.0
    assert m["mean_rotation_error_deg"] is None


def test_bad_targets_file(scored, tmp_path):
    tiny, _, path = scored
    p = tmp_path / "t.json"
    p.write_text(json.dumps([{"scene_id": 9, "im_id": 0, "obj_id": 1, "inst_count": 1}]))
    with pytest.raises(
        DatasetError, match=r"t.json: target 0: image \(scene_id=9, im_id=0\) is not in split 'test'"
    ):
        evaluate(tiny.root, path, targets=p)
    p.write_text(json.dumps([{"scene_id": 1, "im_id": 0, "obj_id": 7, "inst_count": 1}]))
    with pytest.raises(DatasetError, match=r"t.json: target 0: unknown obj_id 7"):
        evaluate(tiny.root, path, targets=p)


def test_bad_config():
    with pytest.raises(ValueError, match="protocol: expected one of bop, posecnn"):
        EvalConfig(protocol="linemod")


# ---- matching rule on hand-made cases ---------------------------------------------------------


def test_greedy_match_rules():
    # group 0: 2 estimates (score order) x 2 GTs; est 0 is closest to GT 1 -> takes it, est 1 gets GT 0
    # group 1: 1 estimate x 3 GTs -> the lowest error (GT 4); group 2: 3 estimates x 1 GT -> est 3
    group = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2])
    est = np.array([0, 0, 1, 1, 2, 2, 2, 3, 4, 5])
    gt = np.array([0, 1, 0, 1, 2, 3, 4, 5, 5, 5])
    err = np.array([5.0, 1.0, 9.0, 0.5, 3.0, 2.0, 1.0, 7.0, 0.1, 0.2])
    got = greedy_match(PairTable(group, est, gt), err)
    assert got.tolist() == [1, 2, 6, 7]
    # greedy is by score, not optimal: est 0 (higher score) takes GT 1 although est 1 is closer to it
    assert err[got].tolist() == [1.0, 9.0, 1.0, 7.0]


def test_greedy_match_inf_errors():
    # bop_toolkit: an estimate matches only a GT whose error is below the threshold (here +inf).
    got = greedy_match(
        PairTable(np.array([0, 0]), np.array([0, 0]), np.array([0, 1])), np.array([np.inf, np.inf])
    )
    assert got.tolist() == []


# ---- command line and report ------------------------------------------------------------------


def test_cli_writes_report(scored, tmp_path, capsys):
    from sempose.cli import main

    tiny, _, path = scored
    out = tmp_path / "out"
    rc = main(
        ["eval", "--dataset-root", str(tiny.root), "--results", str(path), "--out", str(out), "--no-progress"]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "symmetric objects (models_info symmetries): 1, 2" in text and "ALL" in text and "MEAN" in text
    m = json.loads((out / "metrics.json").read_text())
    ref = evaluate(tiny.root, path).metrics
    assert m["overall"]["auc_adds_vocap"] == pytest.approx(ref["overall"]["auc_adds_vocap"])
    for name in ("curve_add.png", "curve_add_or_adds_per_object.png", "curve_mssd_mspd.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_reports_bad_results(scored, tmp_path, capsys):
    from sempose.cli import main

    tiny, _, path = scored
    bad = tmp_path / "bad.csv"
    bad.write_text(path.read_text().replace(",1,", ",99,", 1))
    rc = main(["eval", "--dataset-root", str(tiny.root), "--results", str(bad), "--no-progress"])
    assert rc == 2
    assert "bad.csv:2: unknown obj_id 99" in capsys.readouterr().err
    other = tmp_path / "sem_tiny-val.csv"
    other.write_text(path.read_text())
    assert (
        main(
            ["eval", "--dataset-root", str(tiny.root), "--results", str(other), "--no-progress", "--no-plots"]
        )
        == 0
    )
    assert "sem_tiny-val.csv names split 'val', evaluating 'test'" in capsys.readouterr().err


def test_table_and_json_are_finite(scored, tmp_path):
    tiny, _, path = scored
    res = evaluate(tiny.root, path)
    table = format_table(res)
    assert "AUC ADD-S mr" in table and not re.search(r"\b(nan|inf)\b", table, re.IGNORECASE)

    def non_finite(name: str) -> None:  # json.loads accepts NaN/Infinity unless told otherwise
        raise AssertionError(f"metrics.json holds {name}: not strict JSON")

    # a metric without data (an object no estimate was matched to) is NaN in memory ...
    res.metrics["overall"]["mean_rotation_error_deg"] = float("nan")
    res.metrics["overall"]["probe_inf"] = float("inf")
    p = write_report(res, tmp_path / "r", plots=False)["metrics"]
    m = json.loads(p.read_text(), parse_constant=non_finite)  # ... and null in the file
    assert m["overall"]["mean_rotation_error_deg"] is None and m["overall"]["probe_inf"] is None
    want = res.metrics["overall"]["add_or_adds_recall_0.1d"]
    assert m["overall"]["add_or_adds_recall_0.1d"] == pytest.approx(want)


def test_gt_rotation_checked_and_projected(scored):
    tiny, ests, path = scored
    p = tiny.root / "test" / "000001" / "scene_gt.json"
    raw = json.loads(p.read_text())
    R = np.asarray(raw["2"][1]["cam_R_m2c"]).reshape(3, 3)
    raw["2"][1]["cam_R_m2c"] = np.round(R, 4).ravel().tolist()  # 4 decimals: projected, accepted
    p.write_text(json.dumps(raw))
    assert evaluate(tiny.root, path).metrics["counts"]["targets"] > 0
    raw["2"][1]["cam_R_m2c"] = (R * 1.1).ravel().tolist()
    p.write_text(json.dumps(raw))
    with pytest.raises(
        DatasetError, match=r"000001/scene_gt.json: image 2 gt 1: cam_R_m2c is not a rotation"
    ):
        evaluate(tiny.root, path)
