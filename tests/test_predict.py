"""Training the real network briefly (the shared ``tiny_run``), then predict -> eval round trip, API
and overlays."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
import torch

from sempose.errors import ConfigError, DatasetError
from sempose.geometry import scale_intrinsics


def test_training_writes_logs_and_checkpoints(tiny_run) -> None:
    _, out = tiny_run
    recs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in recs if r["kind"] == "train"]
    val = [r for r in recs if r["kind"] == "val"]
    assert [r["step"] for r in train] == [1, 2] and all(np.isfinite(r["loss"]) for r in train)
    assert {"loss", "lr", "grad_norm", "images_per_s"} <= set(train[0])
    assert len(val) == 1 and "add_or_adds_recall_0.1d" in val[0] and val[0]["val_images"] == 3
    ck = torch.load(out / "latest.pt", weights_only=True)
    assert ck["obj_ids"] == [1, 2, 3] and ck["model_config"]["input_size"] == [64, 48]
    assert not (out / "best.pt").exists()  # validation on the test split never selects a model
    assert (out / "loss_curve.png").stat().st_size > 0


def test_predict_eval_round_trip(tiny_run, tmp_path) -> None:
    from sempose.cli import main

    root, out = tiny_run
    pred = tmp_path / "pred"
    rc = main(
        [
            "predict",
            "--checkpoint",
            str(out / "latest.pt"),
            "--dataset-root",
            str(root),
            "--split",
            "test",
            "--out",
            str(pred),
            "--batch-size",
            "2",
            "--score-threshold",
            "0",  # an untrained net scores below the default 0.1
            "--raw-topk",  # every candidate: max_detections (4) per image
            "--no-progress",
        ]
    )
    assert rc == 0
    csv_path = pred / "sempose_tiny-test.csv"
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    jsons = sorted((pred / "json").glob("*.json"))
    assert len(jsons) == 3 and len(list((pred / "overlays").glob("*.png"))) == 3
    dets = {p.stem: json.loads(p.read_text()) for p in jsons}
    assert len(rows) == sum(len(d["detections"]) for d in dets.values()) == 3 * 4
    for row in rows:
        d = dets[f"{int(row['scene_id']):06d}_{int(row['im_id']):06d}"]
        assert float(row["time"]) == pytest.approx(d["time_s"], rel=1e-5) and d["time_s"] > 0
        R = np.array(row["R"].split(), float).reshape(3, 3)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-4)
        assert any(np.allclose(np.array(row["t"].split(), float), x["t"], rtol=1e-5) for x in d["detections"])
    rc = main(
        [
            "eval",
            "--dataset-root",
            str(root),
            "--split",
            "test",
            "--results",
            str(csv_path),
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    assert rc == 0
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["counts"]["estimates_in_file"] == len(rows)


def test_api_is_consistent_under_resize(tiny_run) -> None:
    from sempose.predict import SEMPose

    root, out = tiny_run
    net = SEMPose.from_checkpoint(out / "latest.pt", device="cpu")
    from sempose.data.bop import BopDataset

    split = BopDataset(root).split("test")
    key = split.image_ids[0]
    img = cv2.resize(split.rgb(*key), (64, 48), interpolation=cv2.INTER_AREA)  # the network input size
    K = scale_intrinsics(split.camera(*key)["K"], 0.4)
    small = net.predict(img, K, raw=True)  # the candidates: an untrained net scores below 0.1
    big_img = cv2.resize(img, (128, 96), interpolation=cv2.INTER_NEAREST)  # area-downscales back exactly
    big = net.predict(big_img, scale_intrinsics(K, 2.0), raw=True)
    assert len(small) == len(big) == 4
    for a, b in zip(small, big, strict=True):
        assert a.obj_id == b.obj_id and a.score == pytest.approx(b.score, abs=1e-5)
        np.testing.assert_allclose(a.R, b.R, atol=1e-4)
        np.testing.assert_allclose(a.t, b.t, rtol=1e-4)
        # boxes are pixel edges: a 2x larger image doubles them exactly (atol=1.01 used to hide
        # a +0.5 px offset of map_boxes_to_camera, which mapped edges as pixel centres)
        np.testing.assert_allclose(2 * a.box, b.box, rtol=0, atol=1e-3)
        assert a.R.shape == (3, 3) and a.t.shape == (3,) and a.box.shape == (4,)


def test_checkpoint_errors(tiny_run, tmp_path) -> None:
    from sempose import checkpoint as ckpt_io
    from sempose.predict import SEMPose, read_rgb

    _, out = tiny_run
    ck = ckpt_io.load(out / "latest.pt")
    ck["model_config"]["neck"]["channels"] = 32  # a checkpoint whose weights belong to another config
    ckpt_io.save_atomic(ck, tmp_path / "other.pt")
    with pytest.raises(ConfigError, match="other.pt"):
        SEMPose.from_checkpoint(tmp_path / "other.pt")
    with pytest.raises(DatasetError, match="missing.pt"):
        SEMPose.from_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG not really")
    with pytest.raises(DatasetError, match="broken.png"):
        read_rgb(bad)


def test_overlay_draws_the_model_contour_not_its_points() -> None:
    from sempose.overlay import Model
    from sempose.predict import Detection, draw_overlay, object_color

    # a 20 mm square plate facing the camera at 100 mm: its silhouette is the square of half-width
    # 500 * 10 / 100 = 50 px about the principal point (independent projection)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    v = np.array([[-10.0, -10, 0], [10, -10, 0], [10, 10, 0], [-10, 10, 0]])
    plate = Model(v, np.array([[0, 1, 2], [0, 2, 3]]), 28.3, False, "plate")
    R, t = np.eye(3), np.array([0.0, 0, 100.0])
    img = np.zeros((480, 640, 3), np.uint8)
    det = Detection(2, 0.9, np.array([260.0, 180, 380, 300]), R, t)
    out = draw_overlay(img, K, [det], model_points={2: plate}, legend=False)
    assert out.shape == img.shape  # 640 px wide: no upscale
    color = np.all(out == object_color(2), axis=-1)
    assert color[240, 268:272].any() and color[240, 368:372].any()  # left and right edges (x = 270, 370)
    assert not color[200:280, 290:350].any()  # the inside stays the image: no point cloud
    assert object_color(2) != object_color(3)
    info = {2: {"min_x": -5, "min_y": -5, "min_z": -5, "size_x": 10, "size_y": 10, "size_z": 10}}
    boxed = draw_overlay(img, K, [det], models_info=info)
    assert (boxed != 0).any()
    assert boxed.shape[0] > img.shape[0]  # the legend strip below


def test_gt_detections_written_by_predict_score_full_recall(tiny_run, tmp_path) -> None:
    """run_prediction's CSV (R row-major, t mm, ids) must mean to the evaluator what it means to us."""
    from sempose.data.bop import BopDataset
    from sempose.evaluation import Evaluator
    from sempose.predict import Detection, run_prediction, split_items

    root, _ = tiny_run
    split = BopDataset(root).split("test")
    gt = {(s, i): split.gts(s, i) for s, i in split.image_ids}

    class Oracle:
        device = torch.device("cpu")
        calls: list = []

        def predict_batch(self, images, Ks):
            key = self.calls.pop(0)
            return [[Detection(g["obj_id"], 1.0, np.zeros(4), g["R"], g["t"]) for g in gt[k]] for k in key]

    items = split_items(split)
    Oracle.calls = [[(it.scene_id, it.im_id) for it in items[i : i + 2]] for i in range(0, len(items), 2)]
    summary = run_prediction(
        Oracle(), items, tmp_path, "oracle_tiny-test.csv", batch_size=2, overlays=False, progress=False
    )
    res = Evaluator(root, "test").evaluate(summary["csv"], progress=False)
    assert res.metrics["overall"]["add_or_adds_recall_0.1d"] == pytest.approx(100.0)


def test_predict_on_image_files(tiny_run, tmp_path, capsys) -> None:
    from sempose.cli import main
    from sempose.data.bop import BopDataset

    root, out = tiny_run
    split = BopDataset(root).split("test")
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for n, key in enumerate(split.image_ids[:2]):
        cv2.imwrite(str(imgs / f"photo{n}.png"), cv2.cvtColor(split.rgb(*key), cv2.COLOR_RGB2BGR))
    args = [
        "predict",
        "--checkpoint",
        str(out / "latest.pt"),
        "--images",
        str(imgs / "*.png"),
        "--camera",
        str(root / "camera.json"),
        "--models",
        str(root / "models"),
        "--out",
        str(tmp_path / "p"),
        "--score-threshold",
        "0",
        "--no-progress",
    ]
    assert main(args) == 0
    assert sorted(p.name for p in (tmp_path / "p" / "json").iterdir()) == ["photo0.json", "photo1.json"]
    assert len(list((tmp_path / "p" / "overlays").glob("photo*.png"))) == 2
    with open(tmp_path / "p" / "sempose_images-glob.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["scene_id"] for r in rows} == {"0"} and {r["im_id"] for r in rows} == {"0", "1"}
    bad = args.copy()
    bad[bad.index("--camera") + 1] = str(tmp_path / "nocam.json")
    assert main(bad) == 2 and "nocam.json" in capsys.readouterr().err
    (imgs / "photo9.png").write_bytes(b"garbage")
    assert main([*args, "--overwrite"]) == 2 and "photo9.png" in capsys.readouterr().err


def test_overlay_selection_keeps_best_per_object_and_confident_ones():
    import numpy as np

    from sempose.predict import Detection, overlay_selection

    def det(obj_id, score):
        return Detection(obj_id=obj_id, score=score, box=np.zeros(4), R=np.eye(3), t=np.array([0, 0, 500.0]))

    dets = [det(1, 0.05), det(1, 0.02), det(2, 0.9), det(2, 0.6), det(2, 0.1), det(3, 0.01)]
    kept = overlay_selection(dets)
    assert [(d.obj_id, d.score) for d in kept] == [(1, 0.05), (2, 0.9), (2, 0.6), (3, 0.01)]
