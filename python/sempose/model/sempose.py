"""The SEMPose network: ResNet → TS-FPN (or FPN) → class, box, rotation and translation heads.

Structure follows torchvision FCOS: :meth:`SEMPoseNet.forward` returns a dict of raw tensors;
:meth:`SEMPoseNet.compute_loss` (:mod:`sempose.model.losses`) and :meth:`SEMPoseNet.postprocess`
(:mod:`sempose.model.postprocess`) are separate; :class:`~sempose.model.coder.PoseCoder` owns
every encode/decode.

Input images: ``(B, 3, H, W)`` float RGB in ``[0, 1]`` (normalised inside). Any ``H, W``; level
``l`` (stride ``s`` in 8, 16, 32, 64, 128) has ``ceil(H/s) × ceil(W/s)`` points whose anchors are
the cell centres ``((j+0.5)s, (i+0.5)s)`` (:func:`sempose.geometry.anchor_points`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from sempose.errors import InvalidInputError
from sempose.model.backbone import ResNetBackbone
from sempose.model.coder import PoseCoder
from sempose.model.config import ModelConfig
from sempose.model.heads import (
    BoxHead,
    ClassificationHead,
    RotationHead,
    Tower,
    TranslationHead,
    can_fuse_iterative,
    can_fuse_towers,
    fused_iterative,
    fused_towers,
)
from sempose.model.losses import SEMPoseLoss
from sempose.model.postprocess import postprocess_detections
from sempose.model.tsfpn import PyramidNeck


def make_anchors(
    level_sizes: Sequence[tuple[int, int]], strides: Sequence[int], device: torch.device | None = None
) -> tuple[Tensor, Tensor]:
    """Anchor points ``(P, 2)`` (x, y) px and strides ``(P,)`` of all levels, level-major,
    row-major within a level; anchor of cell (i, j) = ``((j+0.5)s, (i+0.5)s)``."""
    anchors, all_strides = [], []
    for (h, w), s in zip(level_sizes, strides, strict=True):
        ys = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * s
        xs = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * s
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        anchors.append(torch.stack((gx.reshape(-1), gy.reshape(-1)), dim=1))
        all_strides.append(torch.full((h * w,), float(s), device=device))
    return torch.cat(anchors), torch.cat(all_strides)


class SEMPoseNet(nn.Module):
    """SEMPose built from a :class:`~sempose.model.config.ModelConfig`.

    ``forward(images)`` returns ``{"cls_logits" (B,P,C), "bbox_regression" (B,P,4)
    (l,t,r,b)/stride, "rotation" (B,P,6|4), "translation" (B,P,3) code, "anchors" (P,2) px,
    "strides" (P,), "level_sizes" (L,2) int64 (H_l, W_l) of the L = ``neck.levels`` levels,
    "image_size" (2,) int64 (H, W)}``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.strides = tuple(cfg.strides)
        self.coder = PoseCoder(
            cfg.coder.rotation, cfg.coder.translation, cfg.coder.focal_ref, cfg.coder.rotation_frame
        )
        self.backbone = ResNetBackbone(cfg.backbone)
        ch = cfg.neck.channels
        self.neck = PyramidNeck(
            self.backbone.out_channels, ch, cfg.neck.type, cfg.neck.attention_kernel, cfg.neck.levels
        )
        h = cfg.head
        width = h.channels or ch
        self.cls_head = ClassificationHead(ch, width, cfg.num_classes, h.num_convs, h.gn_groups, h.prior_prob)
        self.box_head = BoxHead(ch, width, h.num_convs, h.gn_groups)
        rot_init = self.coder.rotation_init()
        self.rot_head = RotationHead(ch, width, self.coder.rot_dim, h, h.pose_head, rot_init)
        self.trans_head = TranslationHead(ch, width, h, h.pose_head, self.coder.translation_init())
        self.loss_fn = SEMPoseLoss(cfg.loss, self.coder, cfg.num_classes)
        #: Run the heads' branches batched (:func:`~sempose.model.heads.fused_towers`,
        #: :func:`~sempose.model.heads.fused_iterative`; same function up to float rounding,
        #: several times fewer ops); False: each head's own per-branch forward (the reference).
        self.fused_heads = True

    def _branches(self) -> tuple[dict[str, nn.Module], dict[str, nn.Module]]:
        """The heads' branches by output name: FCOS-style towers and iterative branches."""
        towers: dict[str, nn.Module] = {"cls": self.cls_head, "box": self.box_head}
        iterative: dict[str, nn.Module] = {}
        rot = self.rot_head.branch
        (towers if isinstance(rot, Tower) else iterative)["rot"] = rot
        if self.trans_head.kind == "simple":
            towers["trans"] = self.trans_head.branch
        else:
            iterative["xy"], iterative["z"] = self.trans_head.xy, self.trans_head.z
        return towers, iterative

    def head_outputs(self, feats: Sequence[Tensor]) -> dict[str, Tensor]:
        """The four heads on the pyramid levels: ``cls_logits``, ``bbox_regression``,
        ``rotation``, ``translation``, each ``(B, P, K)`` (see :meth:`forward`)."""
        if not self.fused_heads:
            return {
                "cls_logits": self.cls_head(feats),
                "bbox_regression": self.box_head(feats),
                "rotation": self.rot_head(feats),
                "translation": self.trans_head(feats),
            }
        out: dict[str, Tensor] = {}
        towers, iterative = self._branches()
        for group, fuse, can_fuse in (
            (towers, fused_towers, can_fuse_towers),
            (iterative, fused_iterative, can_fuse_iterative),
        ):
            mods = list(group.values())
            if can_fuse(mods):
                out.update(zip(group, fuse(mods, feats), strict=True))  # type: ignore[arg-type]
            else:
                out.update({k: m(feats) for k, m in group.items()})
        trans = torch.cat((out["xy"], out["z"]), dim=-1) if "xy" in out else out["trans"]
        return {
            "cls_logits": out["cls"],
            "bbox_regression": torch.relu(out["box"]),  # BoxHead's ReLU
            "rotation": out["rot"],
            "translation": trans,
        }

    @property
    def objects(self) -> list[int]:
        return list(self.cfg.objects)

    def parts(self) -> dict[str, nn.Module]:
        """Named parts for summaries (``sempose info``)."""
        return {
            "backbone": self.backbone,
            "neck": self.neck,
            "class head": self.cls_head,
            "box head": self.box_head,
            "rotation head": self.rot_head,
            "translation head": self.trans_head,
        }

    def forward(self, images: Tensor) -> dict[str, Tensor]:
        if images.ndim != 4 or images.shape[1] != 3 or not images.is_floating_point():
            raise InvalidInputError(
                f"images: expected float (B, 3, H, W) RGB in [0, 1], got {images.dtype} {tuple(images.shape)}"
            )
        feats = self.neck(self.backbone(images))
        sizes = [(int(f.shape[-2]), int(f.shape[-1])) for f in feats]
        anchors, strides = make_anchors(sizes, self.strides, images.device)
        return {
            **self.head_outputs(feats),
            "anchors": anchors,
            "strides": strides,
            "level_sizes": torch.tensor(sizes, dtype=torch.int64),
            "image_size": torch.tensor(images.shape[-2:], dtype=torch.int64),
        }

    def compute_loss(
        self,
        outputs: Mapping[str, Tensor],
        targets: Sequence[Mapping[str, Any]],
        K: Tensor,
        reduce_positives: bool = False,
    ) -> dict[str, Tensor]:
        """Losses (see :mod:`sempose.model.losses`); ``K (B, 3, 3)`` of the network input;
        ``reduce_positives``: normalise by the mean positives over the DDP processes."""
        return self.loss_fn(outputs, targets, K, reduce_positives=reduce_positives)

    def postprocess(
        self,
        outputs: Mapping[str, Tensor],
        K: Tensor,
        orig_K: Tensor | None = None,
        orig_sizes: Sequence[tuple[int, int]] | None = None,
    ) -> list[dict[str, Tensor]]:
        """Detections per image (see :func:`~sempose.model.postprocess.postprocess_detections`)."""
        return postprocess_detections(
            outputs, self.coder, self.cfg.postprocess, K, self.cfg.objects, orig_K, orig_sizes
        )

    @torch.no_grad()
    def predict(
        self,
        images: Tensor,
        K: Tensor,
        orig_K: Tensor | None = None,
        orig_sizes: Sequence[tuple[int, int]] | None = None,
    ) -> list[dict[str, Tensor]]:
        """Forward + post-processing (the caller sets ``eval()``)."""
        return self.postprocess(self(images), K, orig_K, orig_sizes)


def build_model(cfg: ModelConfig | str | Mapping[str, Any], **overrides: Any) -> SEMPoseNet:
    """SEMPose from a config object, a shipped config name / YAML path, or a mapping."""
    from sempose.model.config import load_config

    if not isinstance(cfg, ModelConfig):
        cfg = load_config(cfg, overrides or None)
    return SEMPoseNet(cfg)


__all__ = ["SEMPoseNet", "build_model", "make_anchors"]
