"""Symmetry-aware rotation error, overlays that show right and wrong, the report's
facts / references / names, and ``sempose info`` on checkpoints and run folders."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sempose.cli import main
from sempose.data.results import Results
from sempose.evaluation import evaluate
from sempose.evaluation.scoring import symmetric_rotation_error
from sempose.overlay import (
    CORRECT_COLOR,
    WRONG_COLOR,
    Estimate,
    Model,
    draw_evaluated,
    scored_estimates,
    silhouette_contours,
)
from support.tiny import BASE_CONFIG, tiny_model

# ---------------------------------------------------------------------------------------------
# symmetry-aware rotation error


def test_symmetric_rotation_error_is_the_minimum_over_the_set():
    rng = np.random.default_rng(0)
    R_gt = Rotation.random(20, random_state=1).as_matrix()
    S = np.stack([np.eye(3), Rotation.from_euler("z", 180, degrees=True).as_matrix()])
    delta = rng.uniform(1, 20, 20)
    # estimates: the GT turned by the symmetry, then by delta degrees about x
    R_est = R_gt @ S[1] @ Rotation.from_euler("x", delta[:, None], degrees=True).as_matrix()
    got = symmetric_rotation_error(R_est, R_gt, S)
    # independent: scipy's angle of R_est^T R_gt S_k, minimum over k
    ref = np.min(
        [Rotation.from_matrix(np.swapaxes(R_est, 1, 2) @ R_gt @ s).magnitude() for s in S], axis=0
    )
    np.testing.assert_allclose(got, np.degrees(ref), atol=1e-6)
    np.testing.assert_allclose(got, delta, atol=1e-6)


def test_evaluator_reports_symmetry_reduced_re_and_medians(tiny_bop):
    flip = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    records = []
    for (sid, im), gts in sorted(tiny_bop.gt.items()):
        for j, g in enumerate(gts):
            # every estimate is its GT turned by 180 deg about z: a symmetry of the box (id 1),
            # not of the ellipsoid (id 3)
            records.append({"scene_id": sid, "im_id": im, "obj_id": g["obj_id"], "score": 0.9 - 0.01 * j,
                            "R": g["R"] @ flip, "t": g["t"], "time": 0.0})  # fmt: skip
    m = evaluate(tiny_bop.root, Results.from_records(records), "test", progress=False).metrics
    box, ell = m["per_object"]["1"], m["per_object"]["3"]
    assert box["mean_rotation_error_deg"] == pytest.approx(180.0, abs=1e-4)
    assert box["mean_rotation_error_sym_deg"] == pytest.approx(0.0, abs=1e-4)
    assert box["median_rotation_error_sym_deg"] == pytest.approx(0.0, abs=1e-4)
    assert ell["mean_rotation_error_sym_deg"] == pytest.approx(ell["mean_rotation_error_deg"])
    assert ell["median_rotation_error_deg"] == pytest.approx(180.0, abs=1e-4)
    assert box["median_translation_error_cm"] == pytest.approx(0.0, abs=1e-6)


# ---------------------------------------------------------------------------------------------
# overlays

K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])


def box_model(symmetric: bool = False) -> Model:
    import trimesh

    m = trimesh.creation.box(extents=(40.0, 30.0, 20.0))
    return Model(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64),
                 float(np.linalg.norm([40, 30, 20])), symmetric, "brick")  # fmt: skip


def test_silhouette_contour_matches_the_projected_box():
    model = box_model()
    t = np.array([5.0, -3.0, 400.0])
    (c,) = silhouette_contours(model, np.eye(3), t, K, (120, 160))
    pts = np.asarray(c).reshape(-1, 2)
    # independent: the front face (z = -10) is the largest in the image: u = fx X / Z + cx
    z = 400.0 - 10.0
    u = 200.0 * (np.array([-20.0, 20.0]) + 5.0) / z + 79.5
    v = 200.0 * (np.array([-15.0, 15.0]) - 3.0) / z + 59.5
    assert abs(pts[:, 0].min() - u[0]) <= 1.0 and abs(pts[:, 0].max() - u[1]) <= 1.0
    assert abs(pts[:, 1].min() - v[0]) <= 1.0 and abs(pts[:, 1].max() - v[1]) <= 1.0
    # behind the camera: nothing
    assert silhouette_contours(model, np.eye(3), np.array([0.0, 0, -50]), K, (120, 160)) == []


def _count(img: np.ndarray, color: tuple[int, int, int]) -> int:
    return int(np.all(img == np.array(color, np.uint8), axis=-1).sum())


def test_overlay_colours_right_green_and_wrong_red():
    model = box_model()
    img = np.full((120, 160, 3), 90, np.uint8)
    R, t = np.eye(3), np.array([0.0, 0.0, 400.0])
    gts = [{"obj_id": 1, "R": R, "t": t}]
    right = draw_evaluated(img, K, gts, [Estimate(1, 0.9, R, t + [2.0, 0, 0])], {1: model})
    wrong = draw_evaluated(img, K, gts, [Estimate(1, 0.9, R, t + [30.0, 0, 0])], {1: model})
    none = draw_evaluated(img, K, gts, [], {1: model})
    assert right.shape[1] >= 640  # small images are upscaled
    assert _count(right, CORRECT_COLOR) > 100 and _count(right[: -40], WRONG_COLOR) == 0
    assert _count(wrong, WRONG_COLOR) > 100 and _count(wrong[: -40], CORRECT_COLOR) == 0
    # no estimate: the GT is drawn and labelled missed (red edge of the label), nothing green
    assert _count(none[: -40], CORRECT_COLOR) == 0 and _count(none[: -40], WRONG_COLOR) > 0
    assert _count(none, (255, 255, 255)) > 100  # white GT contour and label text


def test_scored_estimates_are_the_top_inst_count_of_target_objects():
    R, t = np.eye(3), np.zeros(3)
    ests = [Estimate(1, s, R, t) for s in (0.2, 0.9, 0.5)] + [Estimate(2, 0.99, R, t)]
    got = scored_estimates(ests, {1: 2})
    assert [(e.obj_id, e.score) for e in got] == [(1, 0.9), (1, 0.5)]


def test_predict_overlay_label_is_white_on_dark():
    from sempose.predict import Detection, draw_overlay

    img = np.full((240, 320, 3), 128, np.uint8)
    det = Detection(2, 0.87, np.array([100.0, 120, 180, 200]), np.eye(3), np.array([0.0, 0, 500]))
    out = draw_overlay(img, K, [det], models_info={2: {"name": "crate", "min_x": -5, "min_y": -5,
                       "min_z": -5, "size_x": 10, "size_y": 10, "size_z": 10}})  # fmt: skip
    label = out[216:237, 200:300]  # just above the box, at the 2x upscale of a 320 px image
    assert (label.max(axis=-1) < 80).mean() > 0.3  # a dark box
    assert (label.min(axis=-1) > 230).sum() > 20  # white text


# ---------------------------------------------------------------------------------------------
# report


def test_report_has_facts_references_names_and_tiles(tiny_bop_copy, tmp_path):
    from sempose.demo.report import DEMO_REFERENCE, PAPER_REFERENCE, machine_facts, write_report

    info = json.loads((tiny_bop_copy.root / "models" / "models_info.json").read_text())
    info["1"]["name"] = "brick"
    (tiny_bop_copy.root / "models" / "models_info.json").write_text(json.dumps(info))
    recs = [{"scene_id": s, "im_id": i, "obj_id": g["obj_id"], "score": 0.9, "R": g["R"], "t": g["t"],
             "time": 0.0} for (s, i), gts in sorted(tiny_bop_copy.gt.items()) for g in gts]  # fmt: skip
    m = evaluate(tiny_bop_copy.root, Results.from_records(recs), "test", progress=False).metrics
    tile = tmp_path / "t.png"
    import cv2

    cv2.imwrite(str(tile), np.zeros((48, 64, 3), np.uint8))
    facts = {**machine_facts(), "training steps": "123 of batch 8"}
    paths = write_report(tmp_path / "r", m, facts=facts, overlays=[tile, tile],
                         references=DEMO_REFERENCE + PAPER_REFERENCE)  # fmt: skip
    html, md = paths["html"].read_text(), paths["md"].read_text()
    for text in (html, md):
        assert "This run" in text and "native bf16" in text and "CPU" in text
        assert "brick (1, sym)" in text and "| 3 |" in md  # a name where models_info has one
        assert "AR_MSSD" in text and "AR_MSPD" in text and "re median" in text
        assert "92.2" in text and "2663" in text and "| this run |" in md
        assert "| this run | 100.0 |" in md and "| 123 |" in md  # the run's own row and steps
        assert not re.search(r"issue \d", text)
    assert "<th>ADD(&#8209;S) 0.1d</th>" in html  # headers never break at a hyphen
    assert html.count("class='tiles'") == 1 and html.count("onclick=") == 2


# ---------------------------------------------------------------------------------------------
# sempose info


@pytest.fixture
def run_folder(tmp_path, tiny_bop_copy):
    from sempose import checkpoint as ckpt_io
    from sempose.model import load_config
    from sempose.model.sempose import SEMPoseNet

    info = json.loads((tiny_bop_copy.root / "models" / "models_info.json").read_text())
    info["2"]["name"] = "tube"
    (tiny_bop_copy.root / "models" / "models_info.json").write_text(json.dumps(info))
    cfg = load_config(BASE_CONFIG, tiny_model(objects=[1, 2], input_size=[96, 64]))
    model = SEMPoseNet(cfg)
    run = tmp_path / "run"
    ckpt_io.save_atomic(
        {"format": "sempose-checkpoint", "version": 1, "model_config": cfg.to_dict(), "obj_ids": [1, 2],
         "config": {"data": {"root": str(tiny_bop_copy.root)},
                    "schedule": {"iterations": 50, "batch_size": 4}},
         "model": model.state_dict(), "step": 37, "epoch": 1, "metrics": {}},
        run / "latest.pt",
    )  # fmt: skip
    (run / "metrics.jsonl").write_text(
        json.dumps({"kind": "val", "step": 30, "add_or_adds_recall_0.1d": 12.5, "auc_adds_vocap": 40.0})
        + "\n"
    )
    (run / "config.json").write_text(json.dumps({"model": "sempose-r18-cpu", "data": {}, "schedule": {}}))
    n_params = sum(p.numel() for p in model.parameters())
    return run, n_params


def test_info_on_a_run_folder_and_a_checkpoint(run_folder, capsys):
    run, n_params = run_folder
    for target in (run, run / "latest.pt"):
        assert main(["info", str(target)]) == 0
        out = capsys.readouterr().out
        assert "96x64" in out and "2: 1 obj 1, 2 tube" in out
        assert f"{n_params:,}" in out and "37 steps of 50 planned" in out
        assert "step 30, ADD(-S) 0.1d 12.5 %, AUC ADD-S 40.0" in out
    assert main(["info", str(run), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["input_size"] == [96, 64] and js["classes"] == {"1": "obj 1", "2": "tube"}
    assert js["step"] == 37 and js["total_params"] == n_params


def test_info_errors_are_one_clean_line(run_folder, tmp_path, capsys):
    run, _ = run_folder
    binary = tmp_path / "noise.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    empty = tmp_path / "empty"
    empty.mkdir()
    cases = [
        (["--config", str(run / "latest.pt")], "use sempose info"),
        (["--config", str(run / "config.json")], "a training config"),
        (["--config", str(binary)], "binary file"),
        ([str(binary)], "not a checkpoint"),
        ([str(empty)], "no checkpoint in this folder"),
        ([str(tmp_path / "missing")], "no such file"),
    ]
    for args, msg in cases:
        assert main(["info", *args]) == 2, args
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1 and "Traceback" not in err, (args, err)


def test_info_config_says_it_is_untrained(capsys):
    assert main(["info", "--config", "sempose-r18-cpu"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("model config sempose-r18-cpu as configured, untrained")
