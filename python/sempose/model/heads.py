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
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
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


# ---------------------------------------------------------------------------------------------
# Batched execution: the branches that read the same feature maps run as one wider network.
#
# The four heads are five branches over the same levels (class and box towers; rotation and the
# two translation branches), each a chain of small convolutions run once per level: at the
# demo's 160x120 input the levels P5-P7 hold 28 of 408 cells but cost as much per op as P3, so
# the step is dominated by per-op overhead. Branches of one structure are fused into one chain
# whose every layer is the branches' layers side by side, assembled from the branches' own
# parameters at each call (the modules, their state-dict keys and their initialisation stay as
# they are; gradients flow back through the assembly):
#
# - a first layer on the shared input: output channels concatenated (one conv);
# - a hidden layer: a grouped conv (``groups`` = number of branches), weights concatenated;
# - GroupNorm: the branches' groups side by side (a group never spans two branches);
# - output layers of unequal widths and the iterative heads' ``cat(r_pre, r)`` inputs:
#   block-diagonal weights (zeros between branches), so each output reads only its own branch.
#
# Same function as the per-branch forward up to float rounding (tests/test_train_compile.py).


def _at(module: nn.Module, *index: int) -> nn.Module:
    """``module[i][j]...`` of nested ``nn.Sequential`` layers."""
    for i in index:
        assert isinstance(module, nn.Sequential)
        module = module[i]
    return module


def _conv(module: nn.Module, *index: int) -> nn.Conv2d:
    conv = _at(module, *index)
    assert isinstance(conv, nn.Conv2d)
    return conv


def _block_diagonal(weights: Sequence[Tensor]) -> Tensor:
    """``[(O_b, I_b, k, k)]`` → ``(Σ O_b, Σ I_b, k, k)``: block ``b`` on the diagonal, zeros
    elsewhere (built by concatenation, so that the gradient reaches every block)."""
    in_ch = sum(int(w.shape[1]) for w in weights)
    rows, col = [], 0
    for w in weights:
        left, right = col, in_ch - col - int(w.shape[1])
        parts = [w.new_zeros((w.shape[0], left, *w.shape[2:]))] if left else []
        parts.append(w)
        if right:
            parts.append(w.new_zeros((w.shape[0], right, *w.shape[2:])))
        rows.append(torch.cat(parts, dim=1) if len(parts) > 1 else w)
        col += int(w.shape[1])
    return torch.cat(rows, dim=0)


class _Layer:
    """One fused conv layer: weight, bias (both cast once to the autocast dtype: an assembled
    weight is no leaf tensor, which autocast would cast again at every call, i.e. per level),
    ``groups`` and padding."""

    def __init__(self, weight: Tensor, bias: Tensor | None, groups: int, dtype: torch.dtype | None) -> None:
        self.weight = weight if dtype is None else weight.to(dtype)
        self.bias = bias if bias is None or dtype is None else bias.to(dtype)
        self.groups = groups
        self.padding = int(weight.shape[-1]) // 2

    def __call__(self, x: Tensor) -> Tensor:
        return F.conv2d(x, self.weight, self.bias, padding=self.padding, groups=self.groups)


def _autocast_dtype(x: Tensor) -> torch.dtype | None:
    t = x.device.type
    return torch.get_autocast_dtype(t) if torch.is_autocast_enabled(t) else None


def _cat_bias(convs: Sequence[nn.Conv2d]) -> Tensor | None:
    biases = [c.bias for c in convs]
    if any(b is None for b in biases):
        assert all(b is None for b in biases)
        return None
    return torch.cat([b for b in biases if b is not None])


def _stacked(convs: Sequence[nn.Conv2d], groups: int, dtype: torch.dtype | None) -> _Layer:
    """The branches' convs side by side: output channels concatenated; ``groups`` = 1 when they
    read one shared input, the number of branches when each reads its own slice, the channel
    count for depthwise convs."""
    return _Layer(torch.cat([c.weight for c in convs]), _cat_bias(convs), groups, dtype)


def _diagonal(convs: Sequence[nn.Conv2d], dtype: torch.dtype | None) -> _Layer:
    """The branches' convs of unequal widths as one block-diagonal conv."""
    return _Layer(_block_diagonal([c.weight for c in convs]), _cat_bias(convs), 1, dtype)


class _Norm:
    """The branches' GroupNorms as one (their groups side by side) followed by ``act``."""

    def __init__(self, norms: Sequence[nn.Module], act: Callable[[Tensor], Tensor]) -> None:
        gns = [n for n in norms if isinstance(n, nn.GroupNorm)]
        assert len(gns) == len(norms)
        self.groups = sum(g.num_groups for g in gns)
        self.weight = torch.cat([g.weight for g in gns])
        self.bias = torch.cat([g.bias for g in gns])
        self.eps = gns[0].eps
        self.act = act

    def __call__(self, x: Tensor) -> Tensor:
        return self.act(F.group_norm(x, self.groups, self.weight, self.bias, self.eps))


def _uniform(modules: Sequence[nn.Module]) -> bool:
    """Whether the branches have the same layers (names and types below the root; the channel
    counts are checked by the callers)."""
    ref = [(n, type(m)) for n, m in modules[0].named_modules() if n]
    return all([(n, type(m)) for n, m in other.named_modules() if n] == ref for other in modules[1:])


def can_fuse_towers(towers: Sequence[nn.Module]) -> bool:
    """Whether :func:`fused_towers` applies: two or more :class:`Tower` of one structure."""
    if len(towers) < 2 or not all(isinstance(t, Tower) for t in towers) or not _uniform(towers):
        return False
    shapes = set()
    for t in towers:
        assert isinstance(t, Tower)
        shapes.add((_conv(t.tower, 0, 0).in_channels if len(t.tower) else 0, t.out.in_channels))
    return len(shapes) == 1


def fused_towers(towers: Sequence[nn.Module], feats: Sequence[Tensor]) -> list[Tensor]:
    """The towers' raw outputs ``[(B, P, out_b)]`` (before a head's own post-op, e.g. the box
    head's ReLU), computed as one network (see the section comment above)."""
    ts = [t for t in towers if isinstance(t, Tower)]
    assert len(ts) == len(towers)
    n, dtype = len(ts), _autocast_dtype(feats[0])
    layers = [
        (
            _stacked([_conv(t.tower, i, 0) for t in ts], 1 if i == 0 else n, dtype),
            _Norm([_at(t.tower, i, 1) for t in ts], torch.relu),
        )
        for i in range(len(ts[0].tower))
    ]
    outs = [t.out for t in ts]
    out = _diagonal(outs, dtype) if layers else _stacked(outs, 1, dtype)
    maps = []
    for x in feats:
        for conv, norm in layers:
            x = norm(conv(x))
        maps.append(out(x))
    return list(flatten_levels(maps).split([c.out_channels for c in outs], dim=-1))


def can_fuse_iterative(heads: Sequence[nn.Module]) -> bool:
    """Whether :func:`fused_iterative` applies: two or more :class:`IterativeHead` of one
    structure (same width, depths, iterations, kernel)."""
    if len(heads) < 2 or not all(type(h) is IterativeHead for h in heads) or not _uniform(heads):
        return False
    keys = set()
    for h in heads:
        assert isinstance(h, IterativeHead)
        c = _conv(h.pre, 0, 0)
        keys.add((h.iterations, c.in_channels, c.out_channels, c.kernel_size))
    return len(keys) == 1


def fused_iterative(heads: Sequence[nn.Module], feats: Sequence[Tensor]) -> list[Tensor]:
    """The iterative branches' outputs ``[(B, P, out_b)]`` computed as one network (see the
    section comment above): ``r_pre`` of all branches side by side (``n·width`` channels) and
    ``r`` of all branches (``Σ out_b`` channels)."""
    hs = [h for h in heads if isinstance(h, IterativeHead)]
    assert len(hs) == len(heads)
    n, dtype, h0 = len(hs), _autocast_dtype(feats[0]), hs[0]
    width = _conv(h0.pre, 0, 0).out_channels
    wide = n * width

    def ds_layer(blocks: Sequence[nn.Module]) -> tuple[_Layer, _Layer]:  # a hidden DS-conv per branch
        return _stacked([_conv(b, 0) for b in blocks], wide, dtype), _stacked(
            [_conv(b, 1) for b in blocks], n, dtype
        )

    first = (
        _stacked([_conv(h.pre, 0, 0) for h in hs], 1, dtype),
        _Norm([_at(h.pre, 0, 1) for h in hs], F.silu),
    )
    pre = [(ds_layer([_at(h.pre, i, 0) for h in hs]), _Norm([_at(h.pre, i, 1) for h in hs], F.silu))
           for i in range(1, len(h0.pre))]  # fmt: skip
    init = (
        _stacked([_conv(h.init_out, 0) for h in hs], wide, dtype),
        _diagonal([_conv(h.init_out, 1) for h in hs], dtype),
    )
    sizes = [_conv(h.init_out, 1).out_channels for h in hs]
    narrow = sum(sizes)
    n_iter = len(h0.iter)
    # PItM's first DS-conv (or, without hidden layers, its output) reads cat(r_pre, r): split into
    # the r_pre part (grouped over the branches, or block-diagonal into the outputs) and the r part
    cat_ds = [_at(h.iter, 0, 0) for h in hs] if n_iter else [h.iter_out for h in hs]
    dws, pws = [_conv(d, 0) for d in cat_ds], [_conv(d, 1) for d in cat_ds]
    dw_pre = _Layer(torch.cat([c.weight[:width] for c in dws]), None, wide, dtype)
    dw_r = _Layer(torch.cat([c.weight[width:] for c in dws]), None, narrow, dtype)
    pre_parts = [c.weight[:, :width] for c in pws]
    pw_pre = _Layer(
        torch.cat(pre_parts) if n_iter else _block_diagonal(pre_parts),
        _cat_bias(pws),
        n if n_iter else 1,
        dtype,
    )
    pw_r = _Layer(_block_diagonal([c.weight[:, width:] for c in pws]), None, 1, dtype)
    norm_first = _Norm([_at(h.iter, 0, 1) for h in hs], F.silu) if n_iter else None
    rest = [(ds_layer([_at(h.iter, i, 0) for h in hs]), _Norm([_at(h.iter, i, 1) for h in hs], F.silu))
            for i in range(1, n_iter)]  # fmt: skip
    out = (
        _stacked([_conv(h.iter_out, 0) for h in hs], wide, dtype),
        _diagonal([_conv(h.iter_out, 1) for h in hs], dtype),
    )

    maps = []
    for x in feats:
        r_pre = first[1](first[0](torch.cat((x, coord_channels(x)), dim=1)))
        for (dw, pw), norm in pre:
            r_pre = norm(pw(dw(r_pre)))
        r = init[1](init[0](r_pre))
        a_pre = pw_pre(dw_pre(r_pre))  # the r_pre part of cat(r_pre, r): the same every iteration
        for _ in range(h0.iterations):
            a = a_pre + pw_r(dw_r(r))
            if norm_first is not None:
                a = norm_first(a)
                for (dw, pw), norm in rest:
                    a = norm(pw(dw(a)))
                a = out[1](out[0](a))
            r = r + a
        maps.append(r)
    return list(flatten_levels(maps).split(sizes, dim=-1))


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
    "can_fuse_iterative",
    "can_fuse_towers",
    "coord_channels",
    "flatten_levels",
    "fused_iterative",
    "fused_towers",
]
