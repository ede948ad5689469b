"""Where computation runs: device and AMP choice, CPU probes, and the DDP process group.

This module sits on the bottom floor (it imports only torch and :mod:`sempose.errors`), so the
trainer, the predictor, the demo and its report all ask the same probes the same question.

- :func:`resolve_device`: the training device (``schedule.device``: ``auto`` | ``cpu`` |
  ``cuda``, one GPU per local rank); :func:`select_device`: the inference device.
- :func:`cpu_has_native_bf16` / :func:`resolve_amp`: which autocast dtype a run uses.
- :func:`init_distributed` / :func:`current_dist`: the ``torchrun`` process group (gloo on the
  CPU, NCCL on CUDA) as a :class:`DistInfo`; :func:`convert_sync_batchnorm` and :func:`unwrap`
  for the model under DDP.
- :func:`device_name` / :func:`cpu_model`: the GPU's or the CPU's name, for logs and reports.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn

from sempose.errors import ConfigError


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str = "auto") -> DistInfo:
    """Initialises the process group when launched by torchrun (``WORLD_SIZE > 1`` in the env).

    Backend: NCCL when training on CUDA, gloo otherwise. Returns rank/world size (1 process
    when not distributed)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", str(rank)))
    use_cuda = resolve_device(device, local).type == "cuda"
    if not dist.is_initialized():
        if use_cuda:
            torch.cuda.set_device(local)
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return DistInfo(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local)


def current_dist() -> DistInfo:
    if dist.is_available() and dist.is_initialized():
        return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))
    return DistInfo()


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("config key 'schedule.device' is 'cuda' but no CUDA device is available")
    return torch.device("cuda", local_rank)


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 convolutions natively (AMX or AVX512-BF16 through oneDNN);
    elsewhere PyTorch emulates bf16 on the CPU and it is slower than fp32."""
    try:
        native = torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()
    except AttributeError:  # older torch without the probes
        native = False
    return bool(native and torch.backends.mkldnn.is_available())


def resolve_amp(amp: str, device: torch.device) -> torch.dtype | None:
    """``auto``: bf16 on CUDA when supported, else fp16; none on CPU (fp32, reproducible on any
    CPU). ``bf16`` on the CPU: autocast to bf16 where the CPU has native bf16 (see
    :func:`cpu_has_native_bf16`; a :class:`ConfigError` elsewhere); ``fp16`` needs CUDA."""
    if amp == "none":
        return None
    if device.type != "cuda":
        if amp == "auto":
            return None
        if amp == "fp16":
            raise ConfigError(
                "config key 'schedule.amp' is 'fp16', which needs CUDA; on the CPU use bf16 or none"
            )
        if not cpu_has_native_bf16():
            raise ConfigError(
                "config key 'schedule.amp' is 'bf16' but this CPU has no native bf16 (AMX or AVX512-BF16): "
                "PyTorch would emulate it, slower than fp32; use 'none'"
            )
        return torch.bfloat16
    if amp == "auto":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return torch.bfloat16 if amp == "bf16" else torch.float16


def convert_sync_batchnorm(model: nn.Module, device: torch.device, enabled: bool = True) -> nn.Module:
    """Under DDP on CUDA, trainable ``BatchNorm*`` layers become ``SyncBatchNorm`` (statistics
    over the global batch, not the 4 images of one GPU under ``torchrun --nproc_per_node 4``).
    ``FrozenBatchNorm2d`` (pretrained backbones) is not a BatchNorm subclass and stays as it is;
    so does everything on the CPU (torch's SyncBatchNorm needs a GPU: gloo runs keep per-rank BN)."""
    if not enabled or device.type != "cuda":
        return model
    if not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules()):
        return model
    return nn.SyncBatchNorm.convert_sync_batchnorm(model)


def unwrap(model: nn.Module) -> nn.Module:
    """The network inside a ``DistributedDataParallel`` wrapper (or ``model`` itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def select_device(device: str | torch.device = "auto") -> torch.device:
    """The inference device: ``auto`` (CUDA when available, else the CPU), or what ``device``
    names (``cpu``, ``cuda``, ``cuda:1``, a ``torch.device``)."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else the platform's processor or machine)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def device_name(device: torch.device) -> str:
    """The GPU's name (``torch.cuda.get_device_name``) or the CPU's model and torch thread count."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"{cpu_model()}, {torch.get_num_threads()} torch threads"


__all__ = [
    "DistInfo",
    "convert_sync_batchnorm",
    "cpu_has_native_bf16",
    "cpu_model",
    "current_dist",
    "device_name",
    "init_distributed",
    "resolve_amp",
    "resolve_device",
    "select_device",
    "unwrap",
]
