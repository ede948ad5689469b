"""Small file helpers of the BOP reader and writer: JSON with errors naming the file, images,
atomic writes of the many small dataset files."""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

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


#: Largest image file read (bytes): far above any camera image, below what exhausts memory.
MAX_IMAGE_BYTES = 1 << 30


def open_regular(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> BinaryIO:
    """A binary file object of a regular file of at most ``max_bytes``. A FIFO, a device
    (``/dev/zero``), a folder or a larger file raises DatasetError naming it, without blocking."""
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO with no writer must not hang; a regular file ignores it
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise DatasetError(f"{_shown(path)}: {what} not found") from None
    except OSError as exc:
        raise DatasetError(f"{_shown(path)}: cannot read: {exc.strerror or exc}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_size > max_bytes:
        os.close(fd)
        if stat.S_ISDIR(st.st_mode):
            raise DatasetError(f"{_shown(path)}: {what} is a folder")
        if not stat.S_ISREG(st.st_mode):
            raise DatasetError(f"{_shown(path)}: {what} is not a regular file (a pipe or a device?)")
        raise DatasetError(f"{_shown(path)}: {what} of {st.st_size} bytes, larger than the limit {max_bytes}")
    return os.fdopen(fd, "rb")


def read_regular_file(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (checks of :func:`open_regular`)."""
    with open_regular(path, max_bytes, what) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise DatasetError(f"{_shown(Path(path))}: cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # grew meanwhile
        raise DatasetError(f"{_shown(Path(path))}: {what} larger than the limit {max_bytes} bytes")
    return data


def read_image(path: str | os.PathLike[str], flags: int) -> np.ndarray:
    """Decodes an image file with OpenCV, reading its bytes in Python (``cv2.imread`` crashes on
    a file name that is not valid UTF-8). DatasetError names the file when it is missing, not a
    regular file, larger than :data:`MAX_IMAGE_BYTES` or not an image."""
    import cv2

    data = read_regular_file(path, MAX_IMAGE_BYTES, "image file")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if img is None:
        raise DatasetError(f"{_shown(Path(path))}: cannot decode image")
    return img


def _shown(path: Path) -> str:
    """``path`` printable: bytes that are not UTF-8 as ``\\xNN`` escapes."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def write_image(path: Path, img: np.ndarray, params: Sequence[int] = ()) -> None:
    import cv2

    ok, buf = cv2.imencode(path.suffix, img, list(params))
    if not ok:
        raise InvalidInputError(f"cannot encode image for {path}")
    atomic_write_bytes(path, buf.tobytes())


def scene_name(scene_id: int) -> str:
    return f"{int(scene_id):06d}"
