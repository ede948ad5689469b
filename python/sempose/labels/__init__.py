"""Positive samples from visible parts (paper Sec. 3.4; docs/design.md, Visibility and labels).

- :mod:`sempose.labels.visibility`: minimum-barrier (FastMBD) visibility maps of GT boxes, in the
  Rust core (boxes and images in parallel), as compact box crops (:class:`VisibilityMap`).
- :mod:`sempose.labels.assign`: FCOS level assignment with the ``visible_mbd`` (default),
  ``visible_mask`` and ``center`` strategies and the encoded per-point targets.
- :mod:`sempose.labels.cache`: the ``sempose preprocess`` cache (one ``.npz`` per scene, uint8
  box crops) and :func:`load_or_compute_visibility` for data loaders.
- :mod:`sempose.labels.viz`: the ``sempose viz-labels`` figure.
"""

from sempose.labels.assign import STRATEGIES, assign_targets, assign_targets_batch, num_points
from sempose.labels.cache import (
    load_or_compute_visibility,
    preprocess_split,
    scene_cache_path,
)
from sempose.labels.visibility import (
    MbdParams,
    VisibilityMap,
    boxes_from_bop,
    mask_maps,
    visibility_maps,
    visibility_maps_batch,
)

__all__ = [
    "STRATEGIES",
    "MbdParams",
    "VisibilityMap",
    "assign_targets",
    "assign_targets_batch",
    "boxes_from_bop",
    "load_or_compute_visibility",
    "mask_maps",
    "num_points",
    "preprocess_split",
    "scene_cache_path",
    "visibility_maps",
    "visibility_maps_batch",
]
