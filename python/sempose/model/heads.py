"""The four heads shared across the five levels (paper Sec. 3.3; docs/design.md, Network).

Every head maps ``[P3..P7]`` (each ``(B, C, H_l, W_l)``) to one tensor ``(B, P, K)`` over all
points of all levels, concatenated in level order, row-major (y then x) within a level — the
order of the label assigner's targets.

- :class:`ClassificationHead` / :class:`BoxHead`: FCOS towers, ``num_convs`` × (3×3 conv,
  GroupNorm, ReLU) + an output conv. Box outputs are ReLU'd ``(l, t, r, b) / stride``.
- :class:`IterativeHead`: PInM = ``concat(F, coord(F))`` → conv (+GN+Swish) → ``pose_convs`` ×
  DS-conv (+GN+Swish) = ``r_pre``; DS-conv → ``r_init``. PItM = ``concat(r_pre, r)`` →
  ``iter_convs`` × DS-conv (+GN+Swish) → DS-conv → ``Δr``; ``r ← r + Δr``, repeated
  ``iterations`` times with shared weights (EfficientPose).
- :class:`RotationHead`: one iterative branch (6 or 4 outputs);
  :class:`TranslationHead`: two iterative branches, ``(Δx, Δy)`` and ``t_z``, concatenated.
- Ablation D0 (``pose_head: simple``): both with the class-head structure.

All weights, GroupNorms included, are shared across levels (FCOS; GroupNorm has no running
statistics, so one per level as in EfficientPose's BatchNorms is not needed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from sempose.model.config import HeadConfig


def group_norm(channels: int, groups: int) -> nn.GroupNorm:
    g = math.gcd(channels, groups)
    return nn.GroupNorm(g, channels)


def flatten_levels(maps: Sequence[Tensor]) -> Tensor:
    """``[(B, K, H_l, W_l)]`` → ``(B, Σ H_l W_l, K)``, row-major within a level."""
    return torch.cat([m.flatten(2).transpose(1, 2) for m in maps], dim=1)


def coord_channels(x: Tensor) -> Tensor:
    """Two CoordConv channels ``(B, 2, H, W)``: x then y, normalised to [0, 1] then mapped to
    [−1, 1] (a 1-cell axis gets 0)."""
    b, _, h, w = x.shape
    xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype) if w > 1 else x.new_zeros(1)
    ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype) if h > 1 else x.new_zeros(1)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack((gx, gy)).unsqueeze(0).expand(b, 2, h, w)


class DSConv(nn.Sequential):
    """Depthwise-separable conv: depthwise 3×3 + pointwise 1×1 (bias on the pointwise)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(
            nn.Conv2d(cin, cin, 3, padding=1, groups=cin, bias=False),
            nn.Conv2d(cin, cout, 1),
        )

    @property
    def pointwise(self) -> nn.Conv2d:
        """The 1×1 conv (the one with the bias)."""
        conv = self[1]
        assert isinstance(conv, nn.Conv2d)
        return conv


def _norm_act(conv: nn.Module, channels: int, groups: int, act: type[nn.Module]) -> nn.Sequential:
    return nn.Sequential(conv, group_norm(channels, groups), act())


class Tower(nn.Module):
    """FCOS tower: ``num_convs`` × (3×3 conv, GN, ReLU) then a 3×3 output conv to ``out``."""

    def __init__(self, cin: int, width: int, out: int, num_convs: int, groups: int) -> None:
        super().__init__()
        layers = []
        for i in range(num_convs):
            layers.append(
                _norm_act(nn.Conv2d(cin if i == 0 else width, width, 3, padding=1), width, groups, nn.ReLU)
            )
        self.tower = nn.Sequential(*layers)
        self.out = nn.Conv2d(width if num_convs else cin, out, 3, padding=1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.normal_(m.weight, std=0.01)
                if m.bias is not None:
                    nn.init.constant_(m.bias, 0.0)

    def forward_level(self, x: Tensor) -> Tensor:
        return self.out(self.tower(x))

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        return flatten_levels([self.forward_level(f) for f in feats])


class ClassificationHead(Tower):
    """Class logits ``(B, P, num_classes)``; output bias from the focal prior ``prior_prob``."""

    def __init__(
        self, cin: int, width: int, num_classes: int, num_convs: int, groups: int, prior_prob: float
    ):
        super().__init__(cin, width, num_classes, num_convs, groups)
        assert self.out.bias is not None
        nn.init.constant_(self.out.bias, -math.log((1 - prior_prob) / prior_prob))


class BoxHead(Tower):
    """Box regression ``(B, P, 4)`` = ReLU'd ``(l, t, r, b) / stride`` (torchvision FCOS)."""

    def __init__(self, cin: int, width: int, num_convs: int, groups: int):
        super().__init__(cin, width, 4, num_convs, groups)

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        return torch.relu(super().forward(feats))


class IterativeHead(nn.Module):
    """One PInM/PItM branch with ``out`` outputs per point (see the module docstring).

    ``init_bias``: bias of ``r_init``'s output (e.g. the identity rotation); the ``Δr`` output
    starts at zero so that the first refinement is the identity."""

    def __init__(
        self,
        cin: int,
        width: int,
        out: int,
        pose_convs: int = 3,
        iter_convs: int = 2,
        iterations: int = 1,
        groups: int = 32,
        first_kernel: int = 3,
        init_bias: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        self.iterations = iterations
        conv0 = nn.Conv2d(cin + 2, width, first_kernel, padding=first_kernel // 2)
        pre = [_norm_act(conv0, width, groups, nn.SiLU)]
        pre += [_norm_act(DSConv(width, width), width, groups, nn.SiLU) for _ in range(pose_convs)]
        self.pre = nn.Sequential(*pre)
        self.init_out = DSConv(width, out)
        it: list[nn.Module] = []
        for i in range(iter_convs):
            it.append(_norm_act(DSConv(width + out if i == 0 else width, width), width, groups, nn.SiLU))
        self.iter = nn.Sequential(*it)
        self.iter_out = DSConv(width if iter_convs else width + out, out)
        # Default (Kaiming) init inside; GroupNorm follows every hidden conv. Small outputs.
        for out_conv in (self.init_out.pointwise, self.iter_out.pointwise):
            assert out_conv.bias is not None
            nn.init.normal_(out_conv.weight, std=0.01)
            nn.init.constant_(out_conv.bias, 0.0)
        if init_bias is not None:
            bias = self.init_out.pointwise.bias
            assert bias is not None
            with torch.no_grad():
                bias.copy_(torch.as_tensor(init_bias, dtype=torch.float32))

    def forward_level(self, x: Tensor) -> Tensor:
        r_pre = self.pre(torch.cat((x, coord_channels(x)), dim=1))
        r = self.init_out(r_pre)
        for _ in range(self.iterations):
            r = r + self.iter_out(self.iter(torch.cat((r_pre, r), dim=1)))
        return r

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        return flatten_levels([self.forward_level(f) for f in feats])


def _pose_branch(
    kind: str, cin: int, width: int, out: int, cfg: HeadConfig, init_bias: Sequence[float]
) -> nn.Module:
    if kind == "simple":
        tower = Tower(cin, width, out, cfg.num_convs, cfg.gn_groups)
        with torch.no_grad():
            assert tower.out.bias is not None
            tower.out.bias.copy_(torch.as_tensor(init_bias, dtype=torch.float32))
        return tower
    return IterativeHead(
        cin,
        width,
        out,
        cfg.pose_convs,
        cfg.iter_convs,
        cfg.iterations,
        cfg.gn_groups,
        cfg.first_kernel,
        init_bias,
    )


class RotationHead(nn.Module):
    """Rotation code ``(B, P, D)``; ``init`` = the code it starts from
    (:meth:`~sempose.model.coder.PoseCoder.rotation_init`; default: the identity of the 6D code
    for D = 6, of the quaternion for D = 4)."""

    def __init__(
        self,
        cin: int,
        width: int,
        dim: int,
        cfg: HeadConfig,
        kind: str = "iterative",
        init: Sequence[float] | None = None,
    ) -> None:
        super().__init__()
        if init is None:
            init = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0) if dim == 6 else (1.0, 0.0, 0.0, 0.0)
        if len(init) != dim:
            raise ValueError(f"init: expected {dim} values (the code's size), got {len(init)}")
        self.branch = _pose_branch(kind, cin, width, dim, cfg, init)

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        return self.branch(feats)


class TranslationHead(nn.Module):
    """Translation code ``(B, P, 3)``. Iterative: two branches, ``(Δx, Δy)`` and ``t_z``,
    concatenated; simple (D0): one tower with 3 outputs. ``init`` = the code's initial value."""

    def __init__(
        self,
        cin: int,
        width: int,
        cfg: HeadConfig,
        kind: str = "iterative",
        init: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        super().__init__()
        self.kind = kind
        if kind == "simple":
            self.branch = _pose_branch(kind, cin, width, 3, cfg, init)
        else:
            self.xy = _pose_branch(kind, cin, width, 2, cfg, init[:2])
            self.z = _pose_branch(kind, cin, width, 1, cfg, init[2:])

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        if self.kind == "simple":
            return self.branch(feats)
        return torch.cat((self.xy(feats), self.z(feats)), dim=-1)


__all__ = [
    "BoxHead",
    "ClassificationHead",
    "DSConv",
    "IterativeHead",
    "RotationHead",
    "Tower",
    "TranslationHead",
    "coord_channels",
    "flatten_levels",
]
