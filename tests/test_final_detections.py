"""Final detections of the predictor: a handful per object by default, raw top-k on request, a
score threshold chosen on validation and stored in the checkpoint."""

from __future__ import annotations

import csv
import itertools
from collections import Counter

import numpy as np
import pytest
import torch

from sempose.predict import Detection, SEMPose
from sempose.predict.final import (
    DEFAULT_MAX_PER_OBJECT,
    DEFAULT_SCORE_THRESHOLD,
    box_iou,
    choose_score_threshold,
    final_detections,
)


def _det(obj: int, score: float, box=(0.0, 0.0, 10.0, 10.0)) -> Detection:
    return Detection(obj, score, np.asarray(box, np.float64), np.eye(3), np.zeros(3))


def test_final_detections_cap_threshold_and_duplicates():
    dets = [_det(1, s, (20.0 * k, 0, 20.0 * k + 10, 10)) for k, s in enumerate((0.9, 0.8, 0.7, 0.6, 0.5))]
    dets += [_det(1, 0.95, (1, 1, 11, 11))]  # overlaps the 0.9 one (IoU 0.68): one instance
    dets += [_det(2, 0.05), _det(2, 0.3, (50, 50, 60, 60))]
    got = final_detections(dets, score_threshold=0.1, max_per_object=3)
    assert [(d.obj_id, d.score) for d in got] == [(1, 0.95), (1, 0.8), (1, 0.7), (2, 0.3)]
    assert box_iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)


def _f1_brute(records, counts, thr):
    kept = [r for r in records if r["score"] >= thr]
    right = 0
    for key, n in counts.items():
        mine = sorted(
            (r["score"] for r in kept if (r["scene_id"], r["im_id"], r["obj_id"]) == key), reverse=True
        )
        right += min(n, len(mine))
    return 2 * right / (len(kept) + sum(counts.values()))


def test_threshold_is_the_best_f1_cut():
    rng = np.random.default_rng(3)
    counts = {(0, i, o): int(rng.integers(1, 3)) for i in range(6) for o in (1, 2)}
    records = []
    for (s, i, o), n in counts.items():  # the present objects score high, duplicates and absent ones low
        records += [
            {"scene_id": s, "im_id": i, "obj_id": o, "score": float(rng.uniform(0.4, 0.9))} for _ in range(n)
        ]
        records += [{"scene_id": s, "im_id": i, "obj_id": o, "score": float(rng.uniform(0.0, 0.5))}]
    records += [
        {"scene_id": 0, "im_id": i, "obj_id": 3, "score": float(rng.uniform(0, 0.6))} for i in range(6)
    ]
    thr = choose_score_threshold(records, counts)
    best = max(_f1_brute(records, counts, r["score"]) for r in records)
    assert _f1_brute(records, counts, thr) == pytest.approx(best)
    assert 0.3 < thr < 0.9
    assert choose_score_threshold([], counts) is None
    absent = [{"scene_id": 0, "im_id": 0, "obj_id": 9, "score": 0.5}]
    assert choose_score_threshold(absent, counts) is None  # no right detection: no threshold


@pytest.fixture(scope="module")
def demo_net():
    """The demo's network (its model config, postprocess floor 0.01 and all) before training: an
    under-confident network whose top-k candidates are near ties, as the short demo runs are."""
    from sempose.demo.config import TRAIN_CONFIG
    from sempose.model import build_model

    torch.manual_seed(0)
    m = TRAIN_CONFIG["model_overrides"]
    model = build_model(TRAIN_CONFIG["model"], **m)
    with torch.no_grad():  # scores about 0.5 everywhere: every candidate passes the threshold
        model.cls_head.out.bias.fill_(0.0)
    return SEMPose(model, device="cpu")


def test_demo_model_returns_a_handful_per_object_and_raw_topk_on_request(demo_net):
    rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    K = np.array([[533.4, 0, 156.5], [0, 533.7, 120.7], [0, 0, 1]])
    raw = demo_net.predict(rgb, K, raw=True)
    final = demo_net.predict(rgb, K)
    per_raw = Counter(d.obj_id for d in raw)
    assert len(raw) >= 50 and max(per_raw.values()) > DEFAULT_MAX_PER_OBJECT  # what users saw
    per_final = Counter(d.obj_id for d in final)
    assert final and max(per_final.values()) <= DEFAULT_MAX_PER_OBJECT
    assert all(d.score >= DEFAULT_SCORE_THRESHOLD for d in final) and demo_net.threshold_source == "default"
    for a, b in itertools.combinations(final, 2):
        assert a.obj_id != b.obj_id or box_iou(a.box, b.box) <= 0.5
    demo_net.max_per_object = 1
    assert max(Counter(d.obj_id for d in demo_net.predict(rgb, K)).values()) == 1
    demo_net.max_per_object = DEFAULT_MAX_PER_OBJECT


def test_checkpoint_threshold_from_validation_and_cli_raw_topk(tmp_path, capsys):
    """`sempose train` validating on a held-out training scene stores the chosen threshold in the
    checkpoint; `sempose predict` uses it, `--raw-topk` writes the candidates."""
    import yaml

    from sempose.cli import main
    from sempose.synth import CameraSpec, SynthConfig, generate

    cam = CameraSpec(width=160, height=120, fx=266.7, fy=266.9, cx=78.2, cy=60.3)
    synth = SynthConfig(train_images=4, test_images=3, num_objects=3, target_faces=500, workers=1,
                        images_per_scene=2, camera=cam)  # fmt: skip
    root = generate(tmp_path / "tiny", synth, progress=False).root
    scenes = sorted(int(p.name) for p in (root / "train_pbr").iterdir())
    cfg = {
        "model": "sempose-r18-cpu",
        "model_overrides": {"objects": [1, 2, 3], "input_size": [64, 48], "neck": {"channels": 16},
                            "head": {"gn_groups": 4, "num_convs": 1},
                            "postprocess": {"score_thresh": 0.0, "max_detections": 40}},
        "data": {"root": str(root), "train": [{"split": "train_pbr"}], "num_workers": 0,
                 "val": {"split": "train_pbr", "scenes": [scenes[-1]], "max_images": 2, "batch_size": 2,
                         "score_threshold": 0.0}},
        "schedule": {"iterations": 2, "batch_size": 2, "log_every": 1, "val_every": 2, "ckpt_every": 0,
                     "device": "cpu"},
    }  # fmt: skip
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    assert (
        main(["train", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "run"), "--no-progress"])
        == 0
    )
    ck = torch.load(tmp_path / "run" / "latest.pt", weights_only=True)
    thr = ck["metrics"]["score_threshold"]
    assert 0.0 <= thr <= 1.0
    net = SEMPose.from_checkpoint(tmp_path / "run" / "latest.pt", device="cpu")
    assert net.threshold_source == "validation" and net.score_threshold == thr

    def rows(*extra):
        out = tmp_path / ("p" + "".join(extra))
        argv = ["predict", "--checkpoint", str(tmp_path / "run" / "latest.pt"), "--dataset-root", str(root),
                "--split", "test", "--out", str(out), "--no-progress", "--no-overlays", *extra]  # fmt: skip
        assert main(argv) == 0
        with open(out / "sempose_tiny-test.csv") as f:
            return list(csv.DictReader(f))

    final, raw = rows(), rows("--raw-topk")
    assert "from validation" in capsys.readouterr().out
    per = Counter((r["im_id"], r["obj_id"]) for r in final)
    assert not per or max(per.values()) <= DEFAULT_MAX_PER_OBJECT
    assert all(float(r["score"]) >= thr for r in final)
    assert len(raw) > len(final) and max(Counter((r["im_id"], r["obj_id"]) for r in raw).values()) > 3
