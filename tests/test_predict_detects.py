"""Predict with a model that actually detects: the real Trainer overfits a 2-image fixture (one
object per image), then :class:`sempose.predict.SEMPose` must find each object with the right
id, box and translation (the other predict tests check shapes of an untrained net)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sempose.data.bop import BopDataset
from sempose.predict import SEMPose
from sempose.synth import CameraSpec, SynthConfig, generate
from sempose.synth.scenes import SceneConfig
from sempose.train.config import config_from_dict
from sempose.train.run import build_trainer
from support.tiny import tiny_train_config


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


# slow: 80 training steps of the real network
@pytest.mark.slow
def test_overfit_model_detects_its_training_objects(tmp_path) -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # 2 threads on 2 busy cores are many times slower than 1
    try:
        cam = CameraSpec(width=128, height=96, fx=213.3, fy=213.5, cx=62.6, cy=48.2)
        scene = SceneConfig(min_objects=1, max_objects=1, min_depth=500.0, max_depth=700.0)
        syn = SynthConfig(
            train_images=2, test_images=0, seed=0, num_objects=3, target_faces=300, workers=1,
            camera=cam, scene=scene,
        )  # fmt: skip
        root = generate(tmp_path / "d", syn, progress=False).root
        d = tiny_train_config(root, iterations=80, batch_size=2)
        d["data"]["val"]["split"] = None
        d["data"]["augment"] = {"enabled": False}
        d["optim"] = {"lr": 1e-2, "warmup_frac": 0.1}
        d["model_overrides"]["backbone"] = {"width": 0.25}
        d["model_overrides"]["postprocess"] = {"score_thresh": 0.0, "max_detections": 3}
        res = build_trainer(config_from_dict(d), tmp_path / "run", progress=False).fit()
        assert res.status == "finished"
        net = SEMPose.from_checkpoint(tmp_path / "run" / "latest.pt", device="cpu")
        split = BopDataset(root).split("train_pbr")
        for key in split.image_ids:
            (gt,) = split.gts(*key)
            top = net.predict(split.rgb(*key), split.camera(*key)["K"])[0]
            x, y, w, h = (float(v) for v in gt["bbox_obj"])
            assert top.obj_id == gt["obj_id"] and top.score > 0.5, (key, top)
            assert _iou(top.box, np.array([x, y, x + w, y + h])) > 0.7, (key, top.box, gt["bbox_obj"])
            assert np.linalg.norm(top.t - gt["t"]) < 0.05 * gt["t"][2], (key, top.t, gt["t"])
    finally:
        torch.set_num_threads(threads)
