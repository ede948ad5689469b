"""Positive-sample assignment over the FCOS levels and the per-point targets (Rust core).

Output contract, for one ``H × W`` image: the points of all levels concatenated in level order
P3..P7, row-major (y then x) within a level, ``P = Σ_l ceil(H/s_l)·ceil(W/s_l)`` points with
anchors at cell centres ``((j+0.5)s, (i+0.5)s)`` (:func:`sempose.geometry.anchor_points`):

- ``gt_index (P,) int64``: index of the assigned GT, −1 = negative;
- ``labels (P,) int64``: class index of that GT, −1 for negatives;
- ``box_targets (P, 4) float32``: ``(l, t, r, b)`` from the anchor to the sides of the GT box
  (clipped to the image), divided by the level stride;
- ``rot6d (P, 6) float32``: first two columns of R (:func:`sempose.geometry.matrix_to_rot6d`);
- ``trans (P, 3) float32``: the translation code ``(Δx/s, Δy/s, ln(t_z/1000·f_ref/f))`` of
  :func:`sempose.geometry.encode_translation` at the anchor;
- ``anchors (P, 2) float32`` ``(x, y)`` px and ``strides (P,) float32``.

Ignored GT (:func:`ignore_points`): an object that is (almost) hidden, ``visib_fract`` below the
training threshold (``data.min_visib_fract``, 0.1 by default as RADet), is not given to the
assigner at all, so it gets no positive (also not through the never-lose-a-GT fallback, which
thus only ever applies to visible GT). Its candidate cells (strictly inside its box, at the level
whose regress range holds the cell's ``max(l, t, r, b)``, as for a visible GT) are marked
``ignore_labels = class`` so that the classification loss treats them as neither positive nor
negative for that class: the image shows the occluder there, and calling the hidden object
absent would be as wrong as calling it present.

Zeros in the targets of negatives. Rules (regress ranges, strictly-inside test, smallest box
first, the ``P(c) > threshold`` rule, never losing a GT, boxes outside the image) are documented
in ``crates/sempose-geom/src/labels.rs`` and summarised in docs/design.md, Visibility and labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose import _geom
from sempose.errors import InvalidInputError
from sempose.labels.visibility import MbdParams, VisibilityMap, mask_maps, visibility_maps

STRATEGIES: tuple[str, ...] = ("visible_mbd", "visible_mask", "center")
DEFAULT_STRIDES: tuple[int, ...] = tuple(_geom.LABEL_STRIDES)
DEFAULT_REGRESS_RANGES: tuple[tuple[float, float], ...] = tuple(
    (float(a), float(b)) for a, b in _geom.LABEL_REGRESS_RANGES
)
DEFAULT_THRESHOLD: float = _geom.LABEL_THRESHOLD
DEFAULT_CENTER_RADIUS: float = _geom.LABEL_CENTER_RADIUS
DEFAULT_FOCAL_REF: float = _geom.DEFAULT_FOCAL_REF


def num_points(image_size: tuple[int, int], strides: Sequence[int] = DEFAULT_STRIDES) -> int:
    """``P = Σ_l ceil(H/s_l)·ceil(W/s_l)`` for ``image_size = (H, W)``."""
    h, w = image_size
    return sum(-(-h // s) * -(-w // s) for s in strides)


def _as_maps(
    visibility: Any, boxes: npt.NDArray[np.float64], height: int, width: int
) -> list[tuple[int, int, npt.NDArray[np.float32]]]:
    """Normalises the accepted visibility forms to ``(x0, y0, crop)`` tuples, one per GT."""
    g = len(boxes)
    if isinstance(visibility, np.ndarray) and visibility.ndim == 3:
        if visibility.shape[1:] != (height, width):
            raise InvalidInputError(
                f"visibility: expected full maps of shape (G, {height}, {width}), got {visibility.shape}"
            )
        items: list[Any] = list(mask_maps(visibility, boxes))
    else:
        items = list(visibility)
    if len(items) != g:
        raise InvalidInputError(f"visibility: expected {g} maps (one per GT), got {len(items)}")
    out = []
    for i, it in enumerate(items):
        if isinstance(it, np.ndarray) and it.ndim == 2:
            if it.shape != (height, width):
                raise InvalidInputError(
                    f"visibility[{i}]: a full map must have shape ({height}, {width}), got {it.shape}"
                )
            it = mask_maps([it], boxes[i : i + 1])[0]
        if it is None:
            # No pixel of the box in the image: a zero map (the GT then keeps its best cell).
            out.append((0, 0, np.zeros((1, 1), np.float32)))
        elif isinstance(it, VisibilityMap):
            out.append(it.as_tuple())
        elif isinstance(it, tuple) and len(it) == 3:
            out.append((int(it[0]), int(it[1]), np.ascontiguousarray(it[2], dtype=np.float32)))
        else:
            raise InvalidInputError(
                f"visibility[{i}]: expected a VisibilityMap, an (x0, y0, crop) tuple or an (H, W) map, "
                f"got {type(it).__name__}"
            )
    return out


def _image_size(size: Sequence[int], name: str) -> tuple[int, int]:
    """``(H, W)`` as positive ints, or an error naming the argument (not an OverflowError)."""
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError) as e:
        raise InvalidInputError(f"{name}: expected (H, W), got {size!r}") from e
    if h <= 0 or w <= 0:
        raise InvalidInputError(f"{name}: height and width must be positive, got ({h}, {w})")
    return h, w


def _labels(labels: npt.ArrayLike, name: str) -> npt.NDArray[np.int64]:
    """Class indices as contiguous int64 ``(G,)``; negative values are an error (−1 means
    'negative point' in the outputs, so it cannot be a GT class)."""
    lab = np.ascontiguousarray(np.asarray(labels, dtype=np.int64).reshape(-1))
    if lab.size and int(lab.min()) < 0:
        raise InvalidInputError(f"{name}: class indices must be >= 0, got {int(lab.min())}")
    return lab


def assign_targets(
    image_size: tuple[int, int],
    boxes: npt.ArrayLike,
    labels: npt.ArrayLike,
    R: npt.ArrayLike,
    t: npt.ArrayLike,
    K: npt.ArrayLike,
    strategy: str = "visible_mbd",
    visibility: Any = None,
    image: npt.ArrayLike | None = None,
    strides: Sequence[int] = DEFAULT_STRIDES,
    focal_ref: float = DEFAULT_FOCAL_REF,
    threshold: float = DEFAULT_THRESHOLD,
    center_radius: float = DEFAULT_CENTER_RADIUS,
    regress_ranges: Sequence[tuple[float, float]] | None = None,
    mbd_params: MbdParams | None = None,
    num_threads: int = 0,
) -> dict[str, np.ndarray]:
    """Positive samples and targets of one image (see the module docstring for the output).

    Args:
        image_size: ``(H, W)`` px of the network input.
        boxes: ``(G, 4)`` float64 ``(x1, y1, x2, y2)`` px, the amodal boxes (``bbox_obj``).
        labels: ``(G,)`` int64 class indices. ``R``: ``(G, 3, 3)``; ``t``: ``(G, 3)`` mm (t_z > 0).
        K: ``(3, 3)`` intrinsics of the input image.
        strategy: ``visible_mbd`` (default), ``visible_mask`` or ``center``.
        visibility: per-GT maps for the ``visible_*`` strategies: a list of
            :class:`VisibilityMap` (or ``(x0, y0, crop)`` tuples, or ``(H, W)`` maps, ``None`` for
            a GT without a map), or a ``(G, H, W)`` array (e.g. ``mask_visib`` stacked).
        image: ``(H, W, 3)`` uint8 RGB; for ``visible_mbd`` without ``visibility`` the maps are
            computed from it (:func:`sempose.labels.visibility_maps` with ``mbd_params``).
        strides, regress_ranges: FCOS levels (default P3–P7 with :data:`DEFAULT_REGRESS_RANGES`,
            ``(−1, 64), (64, 128), (128, 256), (256, 512), (512, ∞)`` px of ``max(l, t, r, b)``).
        focal_ref: reference focal length of the depth code.
        threshold: keep cells with ``P(c) > threshold``. center_radius: in strides.
    """
    if strategy not in STRATEGIES:
        raise InvalidInputError(f"strategy: expected one of {STRATEGIES}, got {strategy!r}")
    h, w = _image_size(image_size, "image_size")
    b = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 4))
    g = len(b)
    lab = _labels(labels, "labels")
    Rm = np.ascontiguousarray(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3) if g else np.zeros((0, 3, 3)))
    tm = np.ascontiguousarray(np.asarray(t, dtype=np.float64).reshape(-1, 3) if g else np.zeros((0, 3)))
    Km = np.ascontiguousarray(np.asarray(K, dtype=np.float64))
    ranges = list(regress_ranges) if regress_ranges is not None else None
    if ranges is None:
        if tuple(strides) != DEFAULT_STRIDES:
            raise InvalidInputError("regress_ranges: required when strides differ from the default levels")
        ranges = list(DEFAULT_REGRESS_RANGES)
    vis = None
    if strategy != "center":
        if visibility is None:
            if strategy == "visible_mask":
                raise InvalidInputError("visibility: strategy 'visible_mask' needs the GT masks (mask_visib)")
            if image is None:
                raise InvalidInputError(
                    "image: strategy 'visible_mbd' needs the image or precomputed visibility"
                )
            img = np.asarray(image)
            if img.shape[:2] != (h, w):
                raise InvalidInputError(f"image: expected shape ({h}, {w}, 3), got {img.shape}")
            valid = [i for i in range(g) if _inside(b[i], h, w)]
            maps = visibility_maps(img, b[valid], mbd_params, num_threads)
            visibility = [None] * g
            for i, m in zip(valid, maps, strict=True):
                visibility[i] = m
        vis = _as_maps(visibility, b, h, w)
    return _geom.assign_targets(
        h,
        w,
        b,
        lab,
        Rm,
        tm,
        Km,
        strategy=strategy,
        visibility=vis,
        strides=[int(s) for s in strides],
        regress_ranges=[(float(lo), float(hi)) for lo, hi in ranges],
        threshold=float(threshold),
        center_radius=float(center_radius),
        focal_ref=float(focal_ref),
    )


def assign_targets_batch(
    image_sizes: Sequence[tuple[int, int]],
    boxes: Sequence[npt.ArrayLike],
    labels: Sequence[npt.ArrayLike],
    R: Sequence[npt.ArrayLike],
    t: Sequence[npt.ArrayLike],
    K: Sequence[npt.ArrayLike],
    strategy: str = "visible_mbd",
    visibility: Sequence[Any] | None = None,
    images: Sequence[npt.ArrayLike] | None = None,
    strides: Sequence[int] = DEFAULT_STRIDES,
    focal_ref: float = DEFAULT_FOCAL_REF,
    threshold: float = DEFAULT_THRESHOLD,
    center_radius: float = DEFAULT_CENTER_RADIUS,
    regress_ranges: Sequence[tuple[float, float]] | None = None,
    mbd_params: MbdParams | None = None,
    num_threads: int = 0,
) -> list[dict[str, np.ndarray]]:
    """:func:`assign_targets` of many images at once, in parallel in the core (one list entry per
    image for every per-image argument; ``visibility`` a list of per-image visibility values,
    ``images`` the RGB images for ``visible_mbd`` without maps). Same outputs, in order."""
    from sempose.labels.visibility import visibility_maps_batch

    if strategy not in STRATEGIES:
        raise InvalidInputError(f"strategy: expected one of {STRATEGIES}, got {strategy!r}")
    n = len(image_sizes)
    for name, v in (("boxes", boxes), ("labels", labels), ("R", R), ("t", t), ("K", K)):
        if len(v) != n:
            raise InvalidInputError(f"{name}: expected one entry per image ({n}), got {len(v)}")
    hw = [_image_size(s, f"image_sizes[{i}]") for i, s in enumerate(image_sizes)]
    bxs = [np.ascontiguousarray(np.asarray(b, dtype=np.float64).reshape(-1, 4)) for b in boxes]
    ranges = list(regress_ranges) if regress_ranges is not None else None
    if ranges is None:
        if tuple(strides) != DEFAULT_STRIDES:
            raise InvalidInputError("regress_ranges: required when strides differ from the default levels")
        ranges = list(DEFAULT_REGRESS_RANGES)
    vis = None
    if strategy != "center":
        if visibility is None:
            if strategy == "visible_mask" or images is None:
                raise InvalidInputError(f"visibility: strategy {strategy!r} needs per-image maps (or images)")
            valid = [
                [i for i in range(len(b)) if _inside(b[i], h, w)] for b, (h, w) in zip(bxs, hw, strict=True)
            ]
            maps = visibility_maps_batch(
                [np.asarray(im) for im in images],
                [b[v] for b, v in zip(bxs, valid, strict=True)],
                mbd_params,
                num_threads,
            )
            visibility = []
            for b, v, ms in zip(bxs, valid, maps, strict=True):
                per: list[Any] = [None] * len(b)
                for i, m in zip(v, ms, strict=True):
                    per[i] = m
                visibility.append(per)
        if len(visibility) != n:
            raise InvalidInputError(f"visibility: expected one entry per image ({n}), got {len(visibility)}")
        vis = [_as_maps(v, b, h, w) for v, b, (h, w) in zip(visibility, bxs, hw, strict=True)]
    g = [len(b) for b in bxs]
    return _geom.assign_targets_batch(
        [h for h, _ in hw],
        [w for _, w in hw],
        bxs,
        [_labels(x, f"labels[{i}]") for i, x in enumerate(labels)],
        [
            np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(k, 3, 3))
            for x, k in zip(R, g, strict=True)
        ],
        [
            np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(k, 3))
            for x, k in zip(t, g, strict=True)
        ],
        [np.ascontiguousarray(np.asarray(x, dtype=np.float64)) for x in K],
        strategy=strategy,
        visibility=vis,
        strides=[int(s) for s in strides],
        regress_ranges=[(float(lo), float(hi)) for lo, hi in ranges],
        threshold=float(threshold),
        center_radius=float(center_radius),
        focal_ref=float(focal_ref),
        num_threads=num_threads,
    )


def ignore_points(
    anchors: npt.ArrayLike,
    strides: npt.ArrayLike,
    boxes: npt.ArrayLike,
    labels: npt.ArrayLike,
    level_strides: Sequence[int] = DEFAULT_STRIDES,
    regress_ranges: Sequence[Sequence[float]] | None = None,
) -> npt.NDArray[np.int64]:
    """``(P,) int64``: the class of the ignored GT whose candidate region holds each point, −1
    elsewhere (see the module docstring).

    Args:
        anchors: ``(P, 2)`` px (x, y) and ``strides (P,)`` of the points (the assigner's outputs).
        boxes: ``(N, 4)`` ``(x1, y1, x2, y2)`` px of the ignored GT (clipped to the image);
            ``labels (N,)`` their class indices.
        level_strides, regress_ranges: the levels (as :func:`assign_targets`).

    A point is a candidate of box ``n`` if ``l, t, r, b > 0`` and ``lo <= max(l, t, r, b) <= hi``
    of its level (the assigner's rule); where ignored boxes overlap the smallest box wins."""
    a = np.asarray(anchors, dtype=np.float64).reshape(-1, 2)
    st = np.asarray(strides, dtype=np.float64).reshape(-1)
    if len(st) != len(a):
        raise InvalidInputError(f"strides: expected {len(a)} values (one per anchor), got {len(st)}")
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    lab = _labels(labels, "labels")
    if len(lab) != len(b):
        raise InvalidInputError(f"labels: expected {len(b)} values (one per box), got {len(lab)}")
    out = np.full(len(a), -1, dtype=np.int64)
    if len(b) == 0 or len(a) == 0:
        return out
    ranges = [tuple(r) for r in (regress_ranges if regress_ranges is not None else DEFAULT_REGRESS_RANGES)]
    if len(ranges) != len(level_strides):
        raise InvalidInputError(
            f"regress_ranges: expected {len(level_strides)} ranges (one per level), got {len(ranges)}"
        )
    lo = np.full(len(a), np.inf)
    hi = np.full(len(a), -np.inf)
    for s, (r0, r1) in zip(level_strides, ranges, strict=True):
        on = st == float(s)
        lo[on], hi[on] = float(r0), float(r1)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    for n in np.argsort(-area, kind="stable"):  # largest first: smaller boxes overwrite
        ltrb = np.stack((a[:, 0] - b[n, 0], a[:, 1] - b[n, 1], b[n, 2] - a[:, 0], b[n, 3] - a[:, 1]), 1)
        m = ltrb.max(1)
        out[(ltrb.min(1) > 0) & (m >= lo) & (m <= hi)] = lab[n]
    return out


def _inside(box: npt.NDArray[np.float64], h: int, w: int) -> bool:
    from sempose.labels.visibility import pixel_box

    return pixel_box(box, h, w) is not None


__all__ = [
    "DEFAULT_CENTER_RADIUS",
    "DEFAULT_REGRESS_RANGES",
    "DEFAULT_STRIDES",
    "DEFAULT_THRESHOLD",
    "STRATEGIES",
    "assign_targets",
    "assign_targets_batch",
    "ignore_points",
    "num_points",
]
