"""Small file helpers of the BOP reader and writer: JSON with errors naming the file, images,
atomic writes of the many small dataset files."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose import atomic
from sempose.errors import DatasetError, InvalidInputError


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (:func:`sempose.atomic.write_bytes`, no fsync: the
    dataset and result files are many and small). Parent folders are created.

    The writer's own entry point; other modules call :mod:`sempose.atomic` directly."""
    atomic.write_bytes(path, data, fsync=False)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """:func:`atomic_write_bytes` for UTF-8 text."""
    atomic.write_text(path, text, fsync=False)


def load_json(path: str | os.PathLike[str]) -> Any:
    """Parses a JSON file; a missing or malformed file raises :class:`DatasetError` naming it."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(
            f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc}") from None


def int_keys(data: Any, path: Path) -> dict[int, Any]:
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object keyed by integer ids")
    out: dict[int, Any] = {}
    for k, v in data.items():
        try:
            out[int(k)] = v
        except (TypeError, ValueError):
            raise DatasetError(f"{path}: key {k!r} is not an integer id") from None
    return out


def floats(value: Any, n: int, path: Path, what: str) -> npt.NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise DatasetError(f"{path}: {what} is not a list of numbers") from None
    if arr.size != n:
        raise DatasetError(f"{path}: {what} has {arr.size} values, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{path}: {what} contains a non-finite value")
    return arr


def read_image(path: Path, flags: int) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DatasetError(f"{path}: cannot decode image")
    return img


def write_image(path: Path, img: np.ndarray, params: Sequence[int] = ()) -> None:
    import cv2

    ok, buf = cv2.imencode(path.suffix, img, list(params))
    if not ok:
        raise InvalidInputError(f"cannot encode image for {path}")
    atomic_write_bytes(path, buf.tobytes())


def scene_name(scene_id: int) -> str:
    return f"{int(scene_id):06d}"
