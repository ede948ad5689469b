"""ONNX export (sempose.export, ``sempose export``): onnxruntime reproduces the PyTorch network
and its post-processing on images other than the tracing example."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from sempose.cli import main
from sempose.errors import InvalidInputError
from sempose.export import FULL_OUTPUTS, RAW_OUTPUTS, OnnxSEMPose, export_onnx
from sempose.geometry_torch import ray_rotation
from sempose.model import build_model
from sempose.predict import SEMPose as Predictor
from support.tiny import BASE_CONFIG, merged, tiny_model

W, H = 128, 96


#: The tiny network with other object ids, a larger input and a prior of 0.2 (a random network
#: scores around it, so there is something to post-process).
EXPORT_CHANGES = {
    "objects": [3, 7, 9],
    "input_size": [W, H],
    "head": {"prior_prob": 0.2},
    "postprocess": {"score_thresh": 0.2, "topk_candidates": 40, "pre_nms_topk": 80, "max_detections": 15},
}


def export_model(seed: int = 0, **changes) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build_model(BASE_CONFIG, **tiny_model(**merged(EXPORT_CHANGES, changes))).eval()


@pytest.fixture(scope="module")
def model() -> torch.nn.Module:
    return export_model()


@pytest.fixture(scope="module")
def full_onnx(model, tmp_path_factory):
    return export_onnx(model, tmp_path_factory.mktemp("onnx") / "full.onnx", postprocess="full")


def _K(fx: float, cx: float, cy: float) -> torch.Tensor:
    return torch.tensor([[[fx, 0.0, cx], [0.0, fx * 1.01, cy], [0.0, 0.0, 1.0]]])


def test_full_export_matches_pytorch_postprocess(model, full_onnx):
    sess = ort.InferenceSession(str(full_onnx), providers=["CPUExecutionProvider"])
    counts = []
    for seed, K in ((5, _K(200.0, 64.0, 48.0)), (6, _K(150.0, 60.0, 50.0)), (7, _K(300.0, 70.0, 40.0))):
        x = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(seed))
        ref = model.predict(x, K)[0]
        got = dict(
            zip(FULL_OUTPUTS, sess.run(list(FULL_OUTPUTS), {"image": x.numpy(), "K": K.numpy()}), strict=True)
        )
        n = len(ref["scores"])
        counts.append(n)
        for key in FULL_OUTPUTS:
            assert got[key].shape == tuple(ref[key].shape), key
        np.testing.assert_array_equal(got["obj_ids"], ref["obj_ids"].numpy())
        assert set(got["obj_ids"].tolist()) <= {3, 7, 9}
        np.testing.assert_allclose(got["scores"], ref["scores"].numpy(), atol=1e-5)
        np.testing.assert_allclose(got["boxes"], ref["boxes"].numpy(), atol=1e-3)
        np.testing.assert_allclose(got["R"], ref["R"].numpy(), atol=1e-5)
        np.testing.assert_allclose(got["t"], ref["t"].numpy(), rtol=1e-4, atol=1e-2)
        if n:
            # the rotations are rotations, and scores are sorted as the PyTorch code sorts them
            np.testing.assert_allclose(
                got["R"] @ got["R"].transpose(0, 2, 1), np.eye(3)[None].repeat(n, 0), atol=1e-5
            )
            assert np.all(np.diff(got["scores"]) <= 0)
    assert max(counts) > 0, "the test model should produce detections"
    assert len(set(counts)) > 1 or max(counts) == 15, "detection counts should vary between images"


def test_allocentric_full_export_applies_the_ray_rotation(tmp_path):
    model = export_model(1, coder={"rotation_frame": "allocentric"})
    path = export_onnx(model, tmp_path / "allo.onnx", postprocess="full")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(8))
    K = _K(200.0, 64.0, 48.0)
    ref = model.predict(x, K)[0]
    assert len(ref["scores"]) > 0
    got = dict(
        zip(FULL_OUTPUTS, sess.run(list(FULL_OUTPUTS), {"image": x.numpy(), "K": K.numpy()}), strict=True)
    )
    np.testing.assert_allclose(got["R"], ref["R"].numpy(), atol=1e-5)
    # and the PyTorch rotation is the ray rotation of t times the decoded code
    ego = export_model(1)
    ego.load_state_dict(model.state_dict())
    ref_ego = ego.eval().predict(x, K)[0]
    torch.testing.assert_close(ref["t"], ref_ego["t"])
    torch.testing.assert_close(ref["R"], ray_rotation(ref["t"]) @ ref_ego["R"], atol=1e-5, rtol=0)


def test_raw_export_dynamic_batch(model, tmp_path):
    path = export_onnx(model, tmp_path / "raw.onnx", postprocess="none")
    x = torch.rand(3, 3, H, W, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        ref = model(x)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = sess.run(list(RAW_OUTPUTS), {"image": x.numpy()})
    for key, g in zip(RAW_OUTPUTS, got, strict=True):
        assert g.shape == tuple(ref[key].shape), key
        np.testing.assert_allclose(g, ref[key].numpy(), atol=2e-5, err_msg=key)
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["sempose.postprocess"] == "none"
    assert json.loads(meta["sempose.input_size"]) == [W, H]


def test_export_leaves_model_mode_and_weights(tmp_path):
    model = export_model(1).train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    export_onnx(model, tmp_path / "m.onnx", postprocess="none")
    assert model.training
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_onnx_predictor_matches_torch_predictor(model, full_onnx):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (150, 200, 3), dtype=np.uint8)  # not the network size: resized
    K = np.array([[260.0, 0, 101.0], [0, 262.0, 74.0], [0, 0, 1]])
    torch_net, onnx_net = Predictor(model, device="cpu", score_threshold=0.0), OnnxSEMPose(full_onnx)
    onnx_net.score_threshold = 0.0  # an untrained network scores below the default threshold
    # the final detections agree (the same threshold and cap on both sides) ...
    fin_t, fin_o = torch_net.predict(image, K), onnx_net.predict(image, K)
    assert [d.obj_id for d in fin_o] == [d.obj_id for d in fin_t] and fin_t
    # ... and so do the candidates they come from
    ref = torch_net.predict(image, K, raw=True)
    got = onnx_net.predict(image, K, raw=True)
    assert len(got) == len(ref) > 0
    for g, r in zip(got, ref, strict=True):
        assert g.obj_id == r.obj_id
        assert g.score == pytest.approx(r.score, abs=1e-5)
        np.testing.assert_allclose(g.box, r.box, atol=1e-2)
        np.testing.assert_allclose(g.R, r.R, atol=1e-5)
        np.testing.assert_allclose(g.t, r.t, rtol=1e-4, atol=1e-2)


def test_bad_mode_and_model():
    with pytest.raises(InvalidInputError, match="postprocess"):
        export_onnx(export_model(), "x.onnx", postprocess="nms")
    with pytest.raises(InvalidInputError, match="model"):
        export_onnx(torch.nn.Conv2d(3, 3, 1), "x.onnx")


def test_cli_export_from_checkpoint(tmp_path, capsys):
    from sempose import checkpoint as ckpt_io

    model = export_model(2)
    ck = tmp_path / "best.pt"
    ckpt_io.save_atomic(
        {"format": ckpt_io.FORMAT, "version": ckpt_io.VERSION, "model_config": model.cfg.to_dict(),
         "model": model.state_dict()},
        ck,
    )  # fmt: skip
    out = tmp_path / "model.onnx"
    assert main(["export", "--checkpoint", str(ck), "--out", str(out), "--verify"]) == 0
    text = capsys.readouterr().out
    assert "max |difference|" in text
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert json.loads(meta["sempose.objects"]) == [3, 7, 9]
    assert OnnxSEMPose(out).objects == [3, 7, 9]
    # a missing checkpoint is a clear error naming the file, not a traceback
    assert main(["export", "--checkpoint", str(tmp_path / "nope.pt"), "--out", str(out)]) == 2
    assert "nope.pt" in capsys.readouterr().err
