"""SEMPose network: output shapes/dtypes for every config and ablation switch, level sizes,
losses and post-processing end to end, configs, backbone weights, ``sempose info``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml

from sempose import ConfigError
from sempose import geometry as g
from sempose.cli import main as cli_main
from sempose.model import ABLATIONS, SEMPoseNet, available_configs, build_model, load_config
from sempose.model.backbone import ResNetBackbone
from sempose.model.config import BackboneConfig
from sempose.model.heads import IterativeHead, Tower
from sempose.model.tsfpn import TSFM
from support.reference_assign import reference_assign
from support.tiny import BASE_CONFIG, narrow

H, W = 75, 100  # odd sizes on purpose
K = np.array([[120.0, 0, 49.5], [0, 120.0, 37.0], [0, 0, 1]])
CONFIGS = ["sempose-r18-cpu", "sempose-r50"]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _small(name, ablations=()):
    """The shipped config at reduced width (the structure, not the width, is under test)."""
    return load_config(name, narrow(), list(ablations))


def _targets(cfg):
    rng = np.random.default_rng(0)
    boxes = np.array([[10.0, 8.0, 40.0, 50.0], [50.0, 20.0, 95.0, 70.0]])
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    t = np.array([[-50.0, -20.0, 600.0], [60.0, 30.0, 700.0]]) + rng.normal(0, 1, (2, 3))
    labels = np.array([0, cfg.num_classes - 1])
    return reference_assign((H, W), boxes, labels, R, t, K)


def test_shipped_configs_are_listed():
    assert set(CONFIGS) <= set(available_configs())
    r50 = load_config("sempose-r50")
    assert (r50.backbone.name, r50.neck.channels, r50.input_size) == ("resnet50", 256, [640, 480])
    assert r50.neck.type == "tsfpn" and r50.head.pose_head == "iterative" and r50.head.iterations == 1


@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("ablation", [None, *ABLATIONS, "all"])
def test_forward_loss_postprocess_shapes(name, ablation):
    rows = list(ABLATIONS) if ablation == "all" else [ablation] if ablation else []
    cfg = _small(name, rows)
    model = SEMPoseNet(cfg)
    x = torch.rand(2, 3, H, W)
    out = model(x)
    sizes = [(math.ceil(H / s), math.ceil(W / s)) for s in cfg.strides]
    P = sum(h * w for h, w in sizes)
    C = cfg.num_classes
    rot_dim = 4 if "C0" in rows else 6
    expected = {
        "cls_logits": (2, P, C),
        "bbox_regression": (2, P, 4),
        "rotation": (2, P, rot_dim),
        "translation": (2, P, 3),
    }
    for key, shape in expected.items():
        assert tuple(out[key].shape) == shape, key
        assert out[key].dtype == torch.float32
    assert out["level_sizes"].tolist() == [list(s) for s in sizes]
    anchors = np.concatenate([g.anchor_points(H, W, s) for s in cfg.strides])
    np.testing.assert_allclose(out["anchors"].numpy(), anchors)
    assert (out["bbox_regression"] >= 0).all()
    # structure switches
    assert any(isinstance(m, TSFM) for m in model.neck.modules()) == ("B0" not in rows)
    assert any(isinstance(m, IterativeHead) for m in model.rot_head.modules()) == ("D0" not in rows)
    assert isinstance(model.rot_head.branch, Tower) == ("D0" in rows)
    assert model.coder.translation == ("direct" if "C1" in rows else "offset_depth")
    assert cfg.assigner == ("center" if "E0" in rows else "visible_mbd")
    # losses: finite, differentiable, the right terms
    tg = _targets(cfg)
    losses = model.compute_loss(out, [tg, tg], torch.tensor(K).expand(2, 3, 3))
    keys = {"loss_cls", "loss_box", "loss_rot", "loss"} | (
        {"loss_trans"} if "C2" in rows else {"loss_trans_xy", "loss_trans_z"}
    )
    assert set(losses) == keys
    assert all(torch.isfinite(v) for v in losses.values())
    losses["loss"].backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())
    model.eval()
    dets = model.predict(x, torch.tensor(K, dtype=torch.float32))
    assert len(dets) == 2
    for d in dets:
        n = len(d["scores"])
        assert n <= cfg.postprocess.max_detections
        assert d["boxes"].shape == (n, 4) and d["R"].shape == (n, 3, 3) and d["t"].shape == (n, 3)
        assert d["obj_ids"].dtype == torch.int64 and set(d["obj_ids"].tolist()) <= set(cfg.objects)


def test_bad_images_raise():
    from sempose import InvalidInputError

    model = SEMPoseNet(_small("sempose-r18-cpu"))
    with pytest.raises(InvalidInputError, match="images"):
        model(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))
    with pytest.raises(InvalidInputError, match="images"):
        model(torch.zeros(1, 32, 32))


def test_level_sizes_at_paper_resolution():
    model = SEMPoseNet(_small("sempose-r18-cpu")).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 3, 480, 640))
    assert out["level_sizes"].tolist() == [[60, 80], [30, 40], [15, 20], [8, 10], [4, 5]]
    assert out["cls_logits"].shape == (1, 4800 + 1200 + 300 + 80 + 20, len(model.objects))


def test_initial_pose_outputs_are_identity_and_unit_depth():
    model = SEMPoseNet(_small("sempose-r18-cpu")).eval()
    with torch.no_grad():
        out = model(torch.rand(1, 3, 64, 64))
    R = model.coder.decode_rotation(out["rotation"])
    from sempose.geometry_torch import geodesic_distance

    ang = geodesic_distance(R, torch.eye(3).expand_as(R))
    assert float(ang.mean()) < 0.05 and float(ang.max()) < 0.3  # radians
    assert out["translation"][..., 2].abs().max() < 0.05  # ln(1 m) at f_ref


def test_iterations_parameter_and_shared_weights():
    one = SEMPoseNet(load_config("sempose-r18-cpu", {"head": {"iterations": 1}}))
    three = SEMPoseNet(load_config("sempose-r18-cpu", {"head": {"iterations": 3}}))
    count = lambda m: sum(p.numel() for p in m.rot_head.parameters())  # noqa: E731
    assert count(one) == count(three)  # refinement weights are shared across iterations
    head = three.rot_head.branch
    calls = []
    head.iter_out.register_forward_hook(lambda *a: calls.append(1))
    head([torch.rand(1, 64, 4, 4)])
    assert len(calls) == 3


# ---- configs ----------------------------------------------------------------------------


def test_unknown_keys_raise_config_error_naming_the_key(tmp_path):
    with pytest.raises(ConfigError, match="'colour'"):
        load_config("sempose-r18-cpu", {"colour": 1})
    with pytest.raises(ConfigError, match=r"'head\.widht'"):
        load_config("sempose-r18-cpu", {"head": {"widht": 3}})
    with pytest.raises(ConfigError, match="neck.type"):
        load_config("sempose-r18-cpu", {"neck": {"type": "bifpn"}})
    with pytest.raises(ConfigError, match="head.iterations"):
        load_config("sempose-r18-cpu", {"head": {"iterations": "two"}})
    with pytest.raises(ConfigError, match="ablations"):
        load_config("sempose-r18-cpu", ablations=["Z9"])
    with pytest.raises(ConfigError, match="no shipped model config"):
        load_config("sempose-r999")
    p = tmp_path / "m.yaml"
    p.write_text(
        yaml.safe_dump({"name": "mine", "backbone": {"name": "resnet34"}, "ablations": ["B0", "C2"]})
    )
    cfg = load_config(str(p))
    assert cfg.name == "mine" and cfg.backbone.name == "resnet34"
    assert cfg.neck.type == "fpn" and cfg.loss.translation == "joint"
    assert load_config(cfg.to_dict()) == cfg  # round trip through a mapping


# ---- backbone ---------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["pth", "safetensors"])
def test_backbone_loads_a_local_weight_file(tmp_path, fmt):
    import torchvision

    ref = torchvision.models.resnet18()
    sd = {k: v for k, v in ref.state_dict().items()}
    path = tmp_path / f"r18.{fmt}"
    if fmt == "pth":
        torch.save({"state_dict": sd}, path)
    else:
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in sd.items()}, str(path))
    bb = ResNetBackbone(BackboneConfig(name="resnet18", weights=str(path)))
    torch.testing.assert_close(bb.layer3[0].conv1.weight, ref.layer3[0].conv1.weight)
    torch.testing.assert_close(bb.stem[0].weight, ref.conv1.weight)
    with pytest.raises(ConfigError, match="does not match"):
        ResNetBackbone(BackboneConfig(name="resnet50", weights=str(path)))


def test_backbone_weight_errors_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        ResNetBackbone(BackboneConfig(name="resnet18", weights=str(tmp_path / "missing.pth")))
    with pytest.raises(ConfigError, match="not a weight"):
        ResNetBackbone(BackboneConfig(name="resnet18", weights="IMAGENET_V9"))
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(ConfigError, match="cannot read"):
        ResNetBackbone(BackboneConfig(name="resnet18", weights=str(bad)))


def test_frozen_stages_and_frozen_bn():
    from torchvision.ops import FrozenBatchNorm2d

    bb = ResNetBackbone(BackboneConfig(name="resnet18", norm="frozen_bn", frozen_stages=2))
    assert not any(p.requires_grad for p in bb.stem.parameters())
    assert not any(p.requires_grad for p in bb.layer1.parameters())
    assert all(p.requires_grad for p in bb.layer2.parameters())
    assert isinstance(bb.stem[1], FrozenBatchNorm2d)
    feats = bb(torch.rand(1, 3, 70, 90))
    assert [tuple(f.shape) for f in feats] == [(1, 128, 9, 12), (1, 256, 5, 6), (1, 512, 3, 3)]


# ---- sempose info -----------------------------------------------------------------------


def test_info_prints_parameter_counts_per_part(capsys):
    assert cli_main(["info", "--config", "sempose-r18-cpu"]) == 0
    text = capsys.readouterr().out
    model = build_model("sempose-r18-cpu")
    for name, part in model.parts().items():
        n = sum(p.numel() for p in part.parameters())
        assert f"{n:,}" in text, name
    assert f"{sum(p.numel() for p in model.parameters()):,}" in text
    assert cli_main(["info", "--config", "sempose-r18-cpu", "--ablation", "B0", "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["ablations"] == ["B0"] and info["neck"].startswith("fpn")
    assert cli_main(["info", "--config", "nope"]) == 2


def test_backbone_width_scales_every_stage():
    """``backbone.width``: 1.0 is torchvision's network (same parameter shapes); 0.5 halves every
    stage's channels (about a quarter of the parameters); pretrained weights need 1.0."""
    import torchvision

    ref = torchvision.models.resnet18(weights=None)
    full = ResNetBackbone(BackboneConfig(name="resnet18"))
    ref_shapes = {k: v.shape for k, v in ref.state_dict().items() if not k.startswith("fc.")}
    rename = {"stem.0.": "conv1.", "stem.1.": "bn1."}
    full_shapes = {}
    for k, v in full.state_dict().items():
        for a, b in rename.items():
            k = k.replace(a, b)
        full_shapes[k] = v.shape
    assert full_shapes == ref_shapes
    half = ResNetBackbone(BackboneConfig(name="resnet18", width=0.5))
    assert half.out_channels == (64, 128, 256)
    feats = half(torch.rand(2, 3, 70, 90))
    assert [tuple(f.shape) for f in feats] == [(2, 64, 9, 12), (2, 128, 5, 6), (2, 256, 3, 3)]
    n_full = sum(p.numel() for p in full.parameters())
    n_half = sum(p.numel() for p in half.parameters())
    assert 0.2 < n_half / n_full < 0.3
    r50 = ResNetBackbone(BackboneConfig(name="resnet50", width=0.25))
    assert r50.out_channels == (128, 256, 512)
    assert [f.shape[1] for f in r50(torch.rand(1, 3, 64, 64))] == [128, 256, 512]
    model = build_model(BASE_CONFIG, **narrow(backbone={"width": 0.5}))
    out = model(torch.rand(1, 3, 64, 80))
    assert out["cls_logits"].shape[0] == 1
    with pytest.raises(ConfigError, match="backbone.width"):
        load_config("sempose-r18-cpu", {"backbone": {"width": 0.5, "weights": "IMAGENET1K_V1"}})
    with pytest.raises(ConfigError, match="backbone.width"):
        load_config("sempose-r18-cpu", {"backbone": {"width": 0.0}})


@pytest.mark.parametrize("levels", [3, 4])
def test_fewer_levels_match_the_assigner(levels):
    """``neck.levels``: the network's points are the assigner's points for the config's strides
    and ranges (the loss checks anchors, so training works end to end), and an object too large
    for the lower levels lands on the open-ended top level."""
    from sempose.labels import assign_targets
    from sempose.labels.assign import DEFAULT_REGRESS_RANGES
    from sempose.model.config import REGRESS_RANGES

    assert REGRESS_RANGES == DEFAULT_REGRESS_RANGES
    small = narrow(neck={"levels": levels})
    cfg = load_config("sempose-r18-cpu", small)
    assert cfg.strides == (8, 16, 32, 64, 128)[:levels]
    assert cfg.regress_ranges[-1][1] == math.inf and cfg.regress_ranges[:-1] == REGRESS_RANGES[: levels - 1]
    model = SEMPoseNet(cfg)
    Hb, Wb = 300, 400
    out = model(torch.rand(2, 3, Hb, Wb))
    assert len(out["level_sizes"]) == levels
    Kb = np.array([[500.0, 0, 200.0], [0, 500.0, 150.0], [0, 0, 1]])
    boxes = np.array([[10.0, 10.0, 50.0, 40.0], [20.0, 20.0, 390.0, 290.0]])  # small, and one > 256 px
    tg = assign_targets(
        (Hb, Wb), boxes, np.array([0, 1]), np.stack([np.eye(3)] * 2),
        np.array([[0, 0, 600.0], [0, 0, 700.0]]), Kb, strategy="center", **cfg.assign_kwargs(),
    )  # fmt: skip
    np.testing.assert_allclose(tg["anchors"], out["anchors"].numpy())
    big = tg["gt_index"] == 1
    assert float(cfg.strides[-1]) in set(tg["strides"][big].tolist())  # beyond the last closed range
    tgt = {k: torch.as_tensor(v) for k, v in tg.items()}
    losses = model.compute_loss(out, [tgt, tgt], torch.tensor(Kb, dtype=torch.float32).expand(2, 3, 3))
    assert torch.isfinite(losses["loss"])
    with pytest.raises(ConfigError, match="neck.levels"):
        load_config("sempose-r18-cpu", {"neck": {"levels": 6}})
