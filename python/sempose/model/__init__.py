"""The SEMPose network, its losses and post-processing (paper Sec. 3; docs/design.md, Network).

Quick use::

    from sempose.model import build_model
    model = build_model("sempose-r18-cpu").eval()
    out = model(images)                       # (B, 3, H, W) float RGB in [0, 1] -> raw tensors
    dets = model.postprocess(out, K)          # per image: obj_ids, scores, boxes, R, t (mm)
    losses = model.compute_loss(out, targets, K)   # training; targets from sempose.labels

Modules: :mod:`~sempose.model.config` (YAML configs, ablation switches),
:mod:`~sempose.model.backbone`, :mod:`~sempose.model.tsfpn` (TS-FPN / FPN),
:mod:`~sempose.model.heads`, :mod:`~sempose.model.coder` (PoseCoder),
:mod:`~sempose.model.losses`, :mod:`~sempose.model.postprocess`, :mod:`~sempose.model.sempose`.
"""

from sempose.model.coder import PoseCoder
from sempose.model.config import ABLATIONS, ModelConfig, apply_ablation, available_configs, load_config
from sempose.model.sempose import SEMPoseNet, build_model, make_anchors

__all__ = [
    "ABLATIONS",
    "ModelConfig",
    "PoseCoder",
    "SEMPoseNet",
    "apply_ablation",
    "available_configs",
    "build_model",
    "load_config",
    "make_anchors",
]
