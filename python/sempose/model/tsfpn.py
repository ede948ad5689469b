"""TS-FPN neck (paper Sec. 3.1; docs/design.md, Network) and the plain FPN of ablation B0.

Both take ``[C3, C4, C5]`` and return ``[P3, P4, P5, P6, P7]`` with ``channels`` channels and
strides 8…128. Top-down: lateral 1×1 convs; the higher level is upsampled (nearest) **to the
lateral's size** (not ×2, so odd sizes stay ``ceil(H/s)``), then merged — by addition (FPN) or
by the texture–shape fusion module :class:`TSFM` (TS-FPN); a 3×3 output conv per level; P6 and
P7 by stride-2 3×3 convs on the P5 output (P7 after a ReLU), as torchvision FCOS does.

TSFM(F_h = lateral "texture", F_l = upsampled "shape"):

1. spatial step ``A = σ(Conv7×7(ChannelPool(cat(F_h, F_l))))`` (ChannelPool = max and mean
   over the 2C channels), ``F̂_h = F_h + F_l·A``, ``F̂_l = F_l + F_h·A``;
2. cross-dimension steps (triplet attention, Misra et al. 2021): "rotate" both by 90° so that
   C and H swap, concatenate, Z-pool (max and mean over the new leading dim), Conv7×7, σ, weight
   each rotated tensor, rotate back → F̃1, F̃2; the same with C and W → F̃3, F̃4;
   ``F_fu = (F̃1 + F̃2 + F̃3 + F̃4) / 4``.

The rotation is the one of triplet attention's reference code, a permutation of the two axes
(:func:`rotate_ch`, :func:`rotate_cw`); a literal ``rot90`` differs from it only by a flip of one
axis of the 7×7 attention input, which the learned kernel absorbs. :meth:`TSFM.forward` computes
the same values without materialising rotated tensors (pooling over H, resp. W, directly and
``F_fu = (F̂_h + F̂_l)·(W_ch + W_cw)/4``); :meth:`TSFM.forward_reference` is the literal
rotate → pool → weight → rotate-back form, kept as the executable specification (tests check
that both agree). The attention convs have a bias and no normalisation (results do not depend
on the batch).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def channel_pool(x: Tensor, dim: int = 1) -> Tensor:
    """Max and mean over ``dim`` → 2 maps stacked at ``dim`` (the "C-Pool"/"Z-Pool")."""
    return torch.cat((x.amax(dim=dim, keepdim=True), x.mean(dim=dim, keepdim=True)), dim=dim)


def rotate_ch(x: Tensor) -> Tensor:
    """``(B, C, H, W)`` → ``(B, H, C, W)``: the C↔H "rotation" of triplet attention."""
    return x.permute(0, 2, 1, 3)


def unrotate_ch(x: Tensor) -> Tensor:
    """Inverse of :func:`rotate_ch`."""
    return x.permute(0, 2, 1, 3)


def rotate_cw(x: Tensor) -> Tensor:
    """``(B, C, H, W)`` → ``(B, W, H, C)``: the C↔W "rotation" of triplet attention."""
    return x.permute(0, 3, 2, 1)


def unrotate_cw(x: Tensor) -> Tensor:
    """Inverse of :func:`rotate_cw`."""
    return x.permute(0, 3, 2, 1)


class AttentionGate(nn.Module):
    """``σ(Conv_k×k(pool(x)))``: 2 pooled maps → 1 weight map in (0, 1)."""

    def __init__(self, kernel: int = 7) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel, padding=kernel // 2)

    def forward(self, x: Tensor) -> Tensor:
        return torch.sigmoid(self.conv(channel_pool(x, dim=1)))


class TSFM(nn.Module):
    """Texture–shape fusion of ``f_h`` (lateral) and ``f_l`` (upsampled), both ``(B, C, H, W)``.

    ``forward`` returns ``F_fu (B, C, H, W)``; with ``return_attention=True`` also the three
    weight maps ``{"spatial": (B,1,H,W), "ch": (B,1,C,W), "cw": (B,1,H,C)}``."""

    def __init__(self, kernel: int = 7) -> None:
        super().__init__()
        self.spatial = AttentionGate(kernel)
        self.gate_ch = AttentionGate(kernel)
        self.gate_cw = AttentionGate(kernel)

    def forward(
        self, f_h: Tensor, f_l: Tensor, return_attention: bool = False
    ) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        # Spatial step: ChannelPool over the 2C channels of cat(f_h, f_l).
        pooled = torch.stack((torch.maximum(f_h.amax(1), f_l.amax(1)), (f_h + f_l).mean(1) * 0.5), dim=1)
        a = torch.sigmoid(self.spatial.conv(pooled))  # (B, 1, H, W)
        g_h = f_h + f_l * a
        g_l = f_l + f_h * a
        g_sum = g_h + g_l
        # C<->H step: Z-pool over H of cat(rot(g_h), rot(g_l)) -> (B, 2, C, W) -> weights (B, 1, C, W).
        p_ch = torch.stack((torch.maximum(g_h.amax(2), g_l.amax(2)), g_sum.mean(2) * 0.5), dim=1)
        w_ch = torch.sigmoid(self.gate_ch.conv(p_ch))
        # C<->W step: Z-pool over W -> (B, 2, H, C) -> weights (B, 1, H, C).
        p_cw = torch.stack(
            (torch.maximum(g_h.amax(3), g_l.amax(3)).transpose(1, 2), (g_sum.mean(3) * 0.5).transpose(1, 2)),
            dim=1,
        )
        w_cw = torch.sigmoid(self.gate_cw.conv(p_cw))
        # (F1 + F2 + F3 + F4)/4 = (g_h + g_l)·(W_ch + W_cw)/4, weights broadcast back to (B, C, H, W).
        weight = w_ch.transpose(1, 2) + w_cw.permute(0, 3, 2, 1)  # (B,C,1,W) + (B,C,H,1)
        fused = g_sum * weight * 0.25
        if return_attention:
            return fused, {"spatial": a, "ch": w_ch, "cw": w_cw}
        return fused

    def forward_reference(self, f_h: Tensor, f_l: Tensor) -> Tensor:
        """The literal form of the paper's equations (slow; the specification of :meth:`forward`)."""
        a = self.spatial(torch.cat((f_h, f_l), dim=1))
        g_h = f_h + f_l * a
        g_l = f_l + f_h * a
        rh, rl = rotate_ch(g_h), rotate_ch(g_l)  # (B, H, C, W)
        w = self.gate_ch(torch.cat((rh, rl), dim=1))
        f1, f2 = unrotate_ch(rh * w), unrotate_ch(rl * w)
        rh, rl = rotate_cw(g_h), rotate_cw(g_l)  # (B, W, H, C)
        w = self.gate_cw(torch.cat((rh, rl), dim=1))
        f3, f4 = unrotate_cw(rh * w), unrotate_cw(rl * w)
        return (f1 + f2 + f3 + f4) / 4


class PyramidNeck(nn.Module):
    """TS-FPN (``fusion="tsfpn"``) or plain FPN (``fusion="fpn"``, ablation B0).

    ``forward([C3, C4, C5]) -> [P3, P4, P5, P6, P7]``, each ``(B, channels, ceil(H/s), ceil(W/s))``;
    ``levels`` 4 or 3 stops after P6 or P5."""

    def __init__(
        self,
        in_channels: tuple[int, int, int],
        channels: int = 256,
        fusion: str = "tsfpn",
        kernel: int = 7,
        levels: int = 5,
    ) -> None:
        super().__init__()
        if fusion not in ("tsfpn", "fpn"):
            raise ValueError(f"fusion: expected 'tsfpn' or 'fpn', got {fusion!r}")
        if levels not in (3, 4, 5):
            raise ValueError(f"levels: expected 3, 4 or 5, got {levels}")
        self.fusion = fusion
        self.levels = levels
        self.lateral = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.output = nn.ModuleList(nn.Conv2d(channels, channels, 3, padding=1) for _ in in_channels)
        # One TSFM per top-down merge (P4 <- P5, P3 <- P4).
        self.tsfm = nn.ModuleList(TSFM(kernel) for _ in in_channels[:-1]) if fusion == "tsfpn" else None
        self.p6 = nn.Conv2d(channels, channels, 3, stride=2, padding=1) if levels >= 4 else None
        self.p7 = nn.Conv2d(channels, channels, 3, stride=2, padding=1) if levels >= 5 else None
        for m in self.modules():
            if isinstance(m, nn.Conv2d) and m.out_channels == channels:
                nn.init.kaiming_uniform_(m.weight, a=1)
                if m.bias is not None:
                    nn.init.constant_(m.bias, 0)

    def merge(self, level: int, lateral: Tensor, top: Tensor) -> Tensor:
        """Merges the lateral of ``level`` (0 = C3) with the upsampled higher level."""
        up = F.interpolate(top, size=lateral.shape[-2:], mode="nearest")
        if self.tsfm is None:
            return lateral + up
        return self.tsfm[level](lateral, up)  # type: ignore[return-value]

    def forward(self, feats: list[Tensor]) -> list[Tensor]:
        inner = self.lateral[-1](feats[-1])
        outs = [self.output[-1](inner)]
        for level in range(len(feats) - 2, -1, -1):
            inner = self.merge(level, self.lateral[level](feats[level]), inner)
            outs.insert(0, self.output[level](inner))
        if self.p6 is None:
            return outs
        p6 = self.p6(outs[-1])
        if self.p7 is None:
            return [*outs, p6]
        return [*outs, p6, self.p7(F.relu(p6))]


__all__ = [
    "TSFM",
    "AttentionGate",
    "PyramidNeck",
    "channel_pool",
    "rotate_ch",
    "rotate_cw",
    "unrotate_ch",
    "unrotate_cw",
]
