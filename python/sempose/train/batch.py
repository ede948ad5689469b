"""A training batch in a few flat buffers: one host-to-device copy per dtype, not one per tensor.

:func:`sempose.data.dataset.collate` keeps the targets as a list of per-image dicts of tensors
(``labels``, ``gt_index``, ``box_targets``, ``rot6d``, ``trans``, ``ignore_labels``, ``sym_R``,
``anchors``, ``strides``): moving them one by one is ~10 small copies per image, ~150 per step at
batch 16, each a separate transfer (and a host stall where the memory is not pinned).
:func:`pack_batch` lays K and every float target into one float32 buffer and every integer
target into one int64 buffer (a :class:`PackedBatch`), in the loader's workers
(:func:`collate_packed`), so the DataLoader pins three tensors (images, floats, integers) and
:func:`to_device` moves them with three non-blocking copies, then rebuilds the per-image dicts
as views on the device.

The anchor points (``anchors``, ``strides``) are the same for every image of one size: they are
compared across the batch on the host and shipped once (``points``), and the step compares them
with the model's points only once per input shape.

:func:`check_targets` reads the class and GT indices on the host (numpy, before the copy): on
the device the same checks would each stall the step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from sempose.errors import InvalidInputError

#: Target keys that are the same for every image of one input size (shipped once, as ``points``).
POINT_KEYS = ("anchors", "strides")


@dataclass
class PackedBatch:
    """``floats`` (float32) and ``ints`` (int64) hold K (first ``9·B`` floats), the points and
    every target; ``layout[b]`` lists ``(key, is_float, offset, shape)`` of image ``b``'s targets;
    ``points`` the ``(key, offset, shape)`` of the shared anchor points (empty when none)."""

    images: Tensor
    floats: Tensor
    ints: Tensor
    layout: list[list[tuple[str, bool, int, tuple[int, ...]]]]
    points: list[tuple[str, int, tuple[int, ...]]]
    batch_size: int

    def pin_memory(self) -> PackedBatch:
        """Called by the DataLoader's pinning thread (``pin_memory=True``)."""
        return PackedBatch(
            self.images.pin_memory(),
            self.floats.pin_memory(),
            self.ints.pin_memory(),
            self.layout,
            self.points,
            self.batch_size,
        )


def _host(x: Any) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().numpy()
    return np.asarray(x)


def pack_batch(batch: Mapping[str, Any], pin: bool = False) -> PackedBatch:
    """Packs a :func:`~sempose.data.dataset.collate` batch (see the module docstring); ``pin``:
    allocate the buffers in pinned memory (for a batch packed outside the DataLoader)."""
    images = batch["images"]
    K = _host(batch["K"]).astype(np.float32, copy=False).reshape(-1, 3, 3)
    targets: Sequence[Mapping[str, Any]] = batch["targets"]
    bsz = len(targets)
    if K.shape[0] != bsz:
        raise InvalidInputError(f"K: expected {bsz} matrices (one per target), got {K.shape[0]}")
    fparts: list[np.ndarray] = [K.reshape(-1)]
    iparts: list[np.ndarray] = []
    foff, ioff = fparts[0].size, 0
    points: list[tuple[str, int, tuple[int, ...]]] = []
    for key in POINT_KEYS:
        if not targets or key not in targets[0]:
            continue
        ref = _host(targets[0][key]).astype(np.float32, copy=False)
        for b in range(1, bsz):
            other = targets[b].get(key)
            if other is None or not np.array_equal(_host(other), ref):
                raise InvalidInputError(
                    f"targets[{b}][{key!r}]: differs from targets[0]'s: targets made for another image size?"
                )
        fparts.append(ref.reshape(-1))
        points.append((key, foff, tuple(ref.shape)))
        foff += ref.size
    layout: list[list[tuple[str, bool, int, tuple[int, ...]]]] = []
    for tgt in targets:
        entries = []
        for key, value in tgt.items():
            if key in POINT_KEYS:
                continue
            x = _host(value)
            if np.issubdtype(x.dtype, np.floating):
                x = x.astype(np.float32, copy=False)
                entries.append((key, True, foff, tuple(x.shape)))
                fparts.append(x.reshape(-1))
                foff += x.size
            else:
                x = x.astype(np.int64, copy=False)
                entries.append((key, False, ioff, tuple(x.shape)))
                iparts.append(x.reshape(-1))
                ioff += x.size
        layout.append(entries)
    floats = torch.empty(foff, dtype=torch.float32, pin_memory=pin)
    ints = torch.empty(ioff, dtype=torch.int64, pin_memory=pin)
    if fparts:
        np.concatenate(fparts, out=floats.numpy())
    if iparts:
        np.concatenate(iparts, out=ints.numpy())
    if pin and not images.is_pinned():
        images = images.pin_memory()
    return PackedBatch(images, floats, ints, layout, points, bsz)


def collate_packed(samples: Sequence[Mapping[str, Any]]) -> PackedBatch:
    """:func:`sempose.data.dataset.collate` then :func:`pack_batch` (runs in the loader workers)."""
    from sempose.data.dataset import collate

    return pack_batch(collate(samples))


def check_targets(packed: PackedBatch, num_classes: int) -> None:
    """Host-side range checks of the packed integer targets: ``labels`` and ``ignore_labels``
    below ``num_classes``, ``gt_index`` within ``sym_R``'s GTs (numpy views, no device read)."""
    ints = packed.ints.numpy()
    for b, entries in enumerate(packed.layout):
        sym_g = next((shape[0] for key, _f, _o, shape in entries if key == "sym_R" and shape), None)
        for key, is_float, off, shape in entries:
            if is_float or key not in ("labels", "ignore_labels", "gt_index"):
                continue
            n = int(np.prod(shape))
            if n == 0:
                continue
            top = int(ints[off : off + n].max())
            if key != "gt_index" and top >= num_classes:
                raise InvalidInputError(
                    f"targets[{b}][{key!r}]: class {top} >= number of classes {num_classes}"
                )
            if key == "gt_index" and sym_g is not None and top >= sym_g:
                raise InvalidInputError(f"targets[{b}]['sym_R']: {sym_g} GTs, but gt_index reaches {top}")


def to_device(
    packed: PackedBatch, device: torch.device
) -> tuple[Tensor, Tensor, list[dict[str, Tensor]], dict[str, Tensor]]:
    """``(images uint8, K (B, 3, 3), per-image targets, points)`` on ``device``: three
    non-blocking copies (asynchronous from pinned memory), then views."""
    images = packed.images.to(device, non_blocking=True)
    floats = packed.floats.to(device, non_blocking=True)
    ints = packed.ints.to(device, non_blocking=True)
    bsz = packed.batch_size
    K = floats[: 9 * bsz].view(bsz, 3, 3)
    targets = []
    for entries in packed.layout:
        tgt = {}
        for key, is_float, off, shape in entries:
            buf = floats if is_float else ints
            tgt[key] = buf[off : off + int(np.prod(shape))].view(shape)
        targets.append(tgt)
    points = {key: floats[off : off + int(np.prod(shape))].view(shape) for key, off, shape in packed.points}
    return images, K, targets, points


__all__ = ["POINT_KEYS", "PackedBatch", "check_targets", "collate_packed", "pack_batch", "to_device"]
