"""ResNet backbone (torchvision ResNet-18/34/50, optionally with scaled channel widths) returning
C3, C4, C5 (strides 8, 16, 32).

Input: ``(B, 3, H, W)`` float RGB in ``[0, 1]``; ImageNet mean/std normalisation happens here
(one place). Every stride-2 layer is a padded 3×3 (or 7×7/1×1 with matching padding) conv or
pool, so ``C_k`` has exactly ``ceil(H/2^k) × ceil(W/2^k)`` cells for any H, W.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from urllib.parse import urlparse

import torch
import torchvision
from torch import Tensor, nn
from torchvision.ops import FrozenBatchNorm2d as TorchvisionFrozenBN

from sempose.errors import ConfigError
from sempose.model.config import BackboneConfig, resolved_frozen_stages, resolved_norm

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_OUT_CHANNELS = {"resnet18": (128, 256, 512), "resnet34": (128, 256, 512), "resnet50": (512, 1024, 2048)}
_BLOCKS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3), "resnet50": (3, 4, 6, 3)}


class FrozenBatchNorm2d(TorchvisionFrozenBN):
    """torchvision's ``FrozenBatchNorm2d`` (same buffers and state-dict keys) that keeps the
    input's dtype: torchvision's multiplies a bf16/fp16 activation by fp32 statistics, which
    turns it (and every following elementwise op of the backbone) into fp32 under autocast."""

    def forward(self, x: Tensor) -> Tensor:
        scale = self.weight * (self.running_var + self.eps).rsqrt()
        bias = self.bias - self.running_mean * scale
        return x * scale.to(x.dtype).reshape(1, -1, 1, 1) + bias.to(x.dtype).reshape(1, -1, 1, 1)


def scaled_resnet(name: str, width: float, norm: type[nn.Module]) -> torchvision.models.ResNet:
    """torchvision's ResNet ``name`` with every stage's channels times ``width`` (stem
    ``int(64·width)``, stage ``k`` ``int(64·width)·2^k`` planes), built from torchvision's own
    blocks and initialisation; ``width == 1`` is exactly ``torchvision.models.<name>``."""
    if width == 1.0:
        return getattr(torchvision.models, name)(weights=None, norm_layer=norm)
    from torchvision.models.resnet import BasicBlock, Bottleneck

    block = Bottleneck if name == "resnet50" else BasicBlock
    net = torchvision.models.ResNet(block, list(_BLOCKS[name]), norm_layer=norm)
    base = int(64 * width)
    net.inplanes = base
    net.conv1 = nn.Conv2d(3, base, kernel_size=7, stride=2, padding=3, bias=False)
    net.bn1 = norm(base)
    # _make_layer reads and advances net.inplanes, so the stages are rebuilt in order
    net.layer1 = net._make_layer(block, base, _BLOCKS[name][0])
    net.layer2 = net._make_layer(block, base * 2, _BLOCKS[name][1], stride=2)
    net.layer3 = net._make_layer(block, base * 4, _BLOCKS[name][2], stride=2)
    net.layer4 = net._make_layer(block, base * 8, _BLOCKS[name][3], stride=2)
    net.fc = nn.Linear(base * 8 * block.expansion, 1000)
    for m in net.modules():  # torchvision's initialisation of the rebuilt layers
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.constant_(m.weight, 1)
            nn.init.constant_(m.bias, 0)
    return net


def out_channels(name: str, width: float = 1.0) -> tuple[int, int, int]:
    """Channels of C3, C4, C5 of ``name`` at channel multiplier ``width``."""
    expansion = 4 if name == "resnet50" else 1
    base = int(64 * width)
    return (base * 2 * expansion, base * 4 * expansion, base * 8 * expansion)


def load_state_dict_file(path: str | Path) -> dict[str, Tensor]:
    """Reads a state dict from ``.safetensors`` or a torch file (``weights_only=True``: never
    unpickles arbitrary objects). A ``{"state_dict": ...}``/``{"model": ...}`` wrapper is unwrapped."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"backbone.weights: file not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for bad files
        raise ConfigError(f"backbone.weights: cannot read {path}: {exc}") from exc
    for key in ("state_dict", "model"):
        if isinstance(sd, dict) and key in sd and isinstance(sd[key], dict):
            sd = sd[key]
    if not isinstance(sd, dict):
        raise ConfigError(f"backbone.weights: {path} does not hold a state dict")
    return sd


def hub_weight_file(name: str, weights: str) -> tuple[str, Path]:
    """``(url, path)`` of torchvision weight ``weights`` (``IMAGENET1K_V1`` ...) of model
    ``name``: where torch keeps it, ``<torch hub dir>/checkpoints/<file name of the url>``
    (``$TORCH_HOME/hub/checkpoints``; by default ``~/.cache/torch/hub/checkpoints``)."""
    try:
        enum = torchvision.models.get_model_weights(name)[weights]
    except KeyError as exc:
        raise ConfigError(
            f"backbone.weights: {weights!r} is not a file and not a weight of {name} "
            f"({[w.name for w in torchvision.models.get_model_weights(name)]})"
        ) from exc
    url = str(enum.url)
    return url, Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(urlparse(url).path)


def _enum_state_dict(name: str, weights: str) -> dict[str, Tensor]:
    """State dict of a torchvision weight enum, read from the torch hub cache (no network
    needed) or downloaded there first (atomic, hash-checked against the file name), then
    loaded with ``weights_only=True``. Offline without the file, the error names the file and
    the folder to put it in."""
    url, path = hub_weight_file(name, weights)
    if not path.is_file():
        m = re.search(r"-([a-f0-9]+)\.", path.name)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.hub.download_url_to_file(
                url, str(path), hash_prefix=m.group(1) if m else None, progress=False
            )
        except Exception as exc:  # offline: URLError, OSError, ...
            raise ConfigError(
                f"backbone.weights: {name} {weights} needs the file {path.name}, which is not in the "
                f"torch hub cache and cannot be downloaded here ({type(exc).__name__}: {exc}). "
                f"Download {url} on a machine with internet and put it at {path} "
                f"(the folder is $TORCH_HOME/hub/checkpoints), or set backbone.weights to the path "
                "of a local .pth/.safetensors file (or null to train from scratch)."
            ) from exc
    return load_state_dict_file(path)


class ResNetBackbone(nn.Module):
    """torchvision ResNet trunk. ``forward(images) -> [C3, C4, C5]``.

    ``cfg.weights``: None, a torchvision weight name (:func:`hub_weight_file` says where the file
    is kept) or a local ``.pth``/``.safetensors`` path (:func:`load_state_dict_file`). Frozen
    stages (:func:`resolved_frozen_stages`) get ``requires_grad=False``; with ``frozen_bn``
    every BatchNorm is a ``FrozenBatchNorm2d`` (fixed statistics and affine, no parameters)."""

    mean: Tensor
    std: Tensor

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        if cfg.name not in _OUT_CHANNELS:
            raise ConfigError(f"backbone.name: {cfg.name!r} is not one of {sorted(_OUT_CHANNELS)}")
        norm = FrozenBatchNorm2d if resolved_norm(cfg) == "frozen_bn" else nn.BatchNorm2d
        net = scaled_resnet(cfg.name, cfg.width, norm)
        if cfg.weights:
            sd = (
                load_state_dict_file(cfg.weights)
                if Path(cfg.weights).suffix or Path(cfg.weights).exists()
                else _enum_state_dict(cfg.name, cfg.weights)
            )
            sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
            try:
                missing, unexpected = net.load_state_dict(sd, strict=False)
            except RuntimeError as exc:  # shape mismatch
                raise ConfigError(
                    f"backbone.weights: {cfg.weights} does not match {cfg.name}: {exc}"
                ) from exc
            missing = [k for k in missing if not k.startswith("fc.")]
            if missing or unexpected:
                raise ConfigError(
                    f"backbone.weights: {cfg.weights} does not match {cfg.name}: "
                    f"missing {missing[:5]}, unexpected {list(unexpected)[:5]}"
                )
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        self.out_channels: tuple[int, int, int] = out_channels(cfg.name, cfg.width)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        #: On the CPU, run the stem, layer1 and layer2 on channels_last activations (the weights
        #: stay contiguous): oneDNN's convolutions at these resolutions and the stem's max-pool
        #: (about 15x faster on channels_last in bf16 and fp32) take less time, while the small
        #: late stages are faster on contiguous activations and channels_last weights would slow
        #: the fused AdamW (see docs/performance.md, "Where a CPU training step goes"). Same
        #: function up to the convolutions' float rounding; False: every stage contiguous.
        self.cpu_channels_last_early = True
        stages = [self.stem, self.layer1, self.layer2, self.layer3, self.layer4]
        self.frozen_stages = resolved_frozen_stages(cfg)
        for stage in stages[: self.frozen_stages]:
            for p in stage.parameters():
                p.requires_grad_(False)

    def forward(self, images: Tensor) -> list[Tensor]:
        x = (images - self.mean) / self.std
        early_cl = self.cpu_channels_last_early and x.device.type == "cpu" and x.dim() == 4
        if early_cl:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.layer1(self.stem(x))
        c3 = self.layer2(x)
        if early_cl:
            c3 = c3.contiguous()
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        return [c3, c4, c5]


__all__ = [
    "FrozenBatchNorm2d",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "ResNetBackbone",
    "hub_weight_file",
    "load_state_dict_file",
    "out_channels",
    "scaled_resnet",
]
