"""Object names: the ``name`` fields of a dataset's ``models_info.json``.

The synthetic set (``sempose synth``) writes them, BOP datasets do not; reports, curves and
overlays label an object ``<id> <name>`` where one is known.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def object_names(metrics: Mapping[str, Any]) -> dict[int, str]:
    """``obj_id -> name`` from the ``models_info.json`` named in ``metrics["models_info"]`` (its
    ``name`` fields: the synthetic set has them, BOP datasets do not); ``{}`` when unavailable."""
    path = metrics.get("models_info")
    if not isinstance(path, str) or not Path(path).is_file():
        return {}
    try:
        info = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(info, Mapping):
        return {}
    return {
        int(k): str(v["name"])
        for k, v in info.items()
        if str(k).isdigit() and isinstance(v, Mapping) and isinstance(v.get("name"), str)
    }


__all__ = ["object_names"]
