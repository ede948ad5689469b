"""Minimum-barrier visibility maps of ground-truth boxes (Rust core; "Visibility and labels" in
docs/design.md).

The procedure and every constant are documented in ``crates/sempose-geom/src/visibility/mod.rs``;
:class:`MbdParams` exposes them with their defaults (margin 0.05, short edge 150 px, 9×9
Gaussian with σ from the kernel size (1.7), seeds every 3 px, 4 FastMBD passes, α = 0.1,
k = 400 (·⌊hw/300²⌋ for large crops), boxes with ``(w+1)(h+1) <= 32²`` → all ones).

Boxes are ``(x1, y1, x2, y2)`` px. A box covers pixel columns ``floor(x1) .. ceil(x2) − 1`` and
rows ``floor(y1) .. ceil(y2) − 1``, clipped to the image (:func:`pixel_box`); NaN/Inf, ``x2 < x1``
and boxes with no pixel inside the image raise :class:`sempose.InvalidInputError` naming the box.
A map is returned as a :class:`VisibilityMap`: its values on that pixel rectangle (float32, high =
visible object); the full-image map is zero elsewhere (:meth:`VisibilityMap.full`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose import _geom
from sempose.errors import InvalidInputError

_D = _geom.VISIBILITY_DEFAULTS


@dataclass(frozen=True)
class MbdParams:
    """Constants of the visibility procedure (defaults: see the module docstring)."""

    small_box_area: int = int(_D["small_box_area"])
    margin: float = float(_D["margin"])
    short_edge: int = int(_D["short_edge"])
    blur_ksize: int = int(_D["blur_ksize"])
    blur_sigma: float = float(_D["blur_sigma"])
    seed_step: int = int(_D["seed_step"])
    passes: int = int(_D["passes"])
    alpha: float = float(_D["alpha"])
    k_base: float = float(_D["k_base"])
    k_area: int = int(_D["k_area"])
    fill_seed: int = int(_D["fill_seed"])

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class VisibilityMap:
    """One GT's map on its pixel rectangle: ``values`` (h, w) float32 at top-left ``(x0, y0)`` px;
    the map is zero outside the rectangle."""

    x0: int
    y0: int
    values: npt.NDArray[np.float32] = field(repr=False)

    @property
    def height(self) -> int:
        return int(self.values.shape[0])

    @property
    def width(self) -> int:
        return int(self.values.shape[1])

    @property
    def rect(self) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)`` px, end exclusive."""
        return self.x0, self.y0, self.x0 + self.width, self.y0 + self.height

    def full(self, height: int, width: int) -> npt.NDArray[np.float32]:
        """The map pasted into a zero ``(height, width)`` float32 image."""
        out = np.zeros((height, width), np.float32)
        x1, y1 = min(self.x0 + self.width, width), min(self.y0 + self.height, height)
        if x1 > self.x0 and y1 > self.y0:
            out[self.y0 : y1, self.x0 : x1] = self.values[: y1 - self.y0, : x1 - self.x0]
        return out

    def as_tuple(self) -> tuple[int, int, npt.NDArray[np.float32]]:
        return self.x0, self.y0, np.ascontiguousarray(self.values, dtype=np.float32)


def boxes_from_bop(bbox: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """BOP ``bbox_obj``/``bbox_visib`` ``(N, 4)`` as ``(x, y, w, h)`` → ``(N, 4)`` float64
    ``(x1, y1, x2, y2) = (x, y, x + w, y + h)``."""
    b = np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
    return np.ascontiguousarray(np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1))


def pixel_box(
    box: Sequence[float] | npt.NDArray[np.float64], height: int, width: int
) -> tuple[int, int, int, int] | None:
    """Pixel rectangle ``(x0, y0, x1, y1)`` (end exclusive) of a box after rounding outwards and
    clipping, as the Rust core computes it; ``None`` for NaN, reversed or outside boxes."""
    x1, y1, x2, y2 = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)) or x2 < x1 or y2 < y1:
        return None
    a = min(max(math.floor(x1), 0), width)
    b = min(max(math.floor(y1), 0), height)
    c = min(max(math.ceil(x2), 0), width)
    d = min(max(math.ceil(y2), 0), height)
    if c <= a or d <= b:
        return None
    return a, b, c, d


def _boxes(boxes: npt.ArrayLike, name: str = "boxes") -> npt.NDArray[np.float64]:
    b = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64))
    if b.ndim == 1 and b.size == 0:
        b = b.reshape(0, 4)
    if b.ndim != 2 or b.shape[1] != 4:
        raise InvalidInputError(f"{name}: expected shape (G, 4) (x1, y1, x2, y2 px), got {b.shape}")
    return b


def _image(image: npt.ArrayLike, name: str = "image") -> npt.NDArray[np.uint8]:
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise InvalidInputError(f"{name}: expected an (H, W, 3) uint8 RGB image, got {a.shape} {a.dtype}")
    return np.ascontiguousarray(a)


def visibility_maps(
    image: npt.ArrayLike,
    boxes: npt.ArrayLike,
    params: MbdParams | None = None,
    num_threads: int = 0,
) -> list[VisibilityMap]:
    """Maps of ``boxes (G, 4)`` ``(x1, y1, x2, y2)`` px of ``image (H, W, 3)`` uint8 RGB, one
    per box in order; boxes run in parallel on ``num_threads`` threads (0 = all cores)."""
    p = (params or MbdParams()).as_dict()
    out = _geom.visibility_maps(_image(image), _boxes(boxes), num_threads=num_threads, **p)
    return [VisibilityMap(x0, y0, v) for x0, y0, v in out]


def visibility_maps_batch(
    images: Sequence[npt.ArrayLike],
    boxes: Sequence[npt.ArrayLike],
    params: MbdParams | None = None,
    num_threads: int = 0,
) -> list[list[VisibilityMap]]:
    """:func:`visibility_maps` of many images at once (all boxes of all images in parallel)."""
    if len(images) != len(boxes):
        raise InvalidInputError(f"boxes: expected one box array per image ({len(images)}), got {len(boxes)}")
    imgs = [_image(im, f"images[{i}]") for i, im in enumerate(images)]
    bxs = [_boxes(b, f"boxes[{i}]") for i, b in enumerate(boxes)]
    p = (params or MbdParams()).as_dict()
    out = _geom.visibility_maps_batch(imgs, bxs, num_threads=num_threads, **p)
    return [[VisibilityMap(x0, y0, v) for x0, y0, v in per] for per in out]


def mask_maps(
    masks: Sequence[npt.ArrayLike] | npt.NDArray[np.generic], boxes: npt.ArrayLike
) -> list[VisibilityMap | None]:
    """Full-image maps or masks ``(G, H, W)`` (e.g. BOP ``mask_visib``; bool → 0/1) as box crops
    on each box's pixel rectangle; ``None`` where a box has no pixel inside the image."""
    b = _boxes(boxes)
    if len(masks) != len(b):
        raise InvalidInputError(f"masks: expected {len(b)} maps (one per box), got {len(masks)}")
    out: list[VisibilityMap | None] = []
    for i, (m, box) in enumerate(zip(masks, b, strict=True)):
        a = np.asarray(m)
        if a.ndim != 2:
            raise InvalidInputError(f"masks[{i}]: expected shape (H, W), got {a.shape}")
        r = pixel_box(box, a.shape[0], a.shape[1])
        if r is None:
            out.append(None)
            continue
        x0, y0, x1, y1 = r
        out.append(VisibilityMap(x0, y0, np.ascontiguousarray(a[y0:y1, x0:x1], dtype=np.float32)))
    return out


__all__ = [
    "MbdParams",
    "VisibilityMap",
    "boxes_from_bop",
    "mask_maps",
    "pixel_box",
    "visibility_maps",
    "visibility_maps_batch",
]
