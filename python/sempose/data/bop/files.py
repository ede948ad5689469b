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


#: Largest JSON file read (bytes): a BOP scene_gt.json of a large scene is tens of MB.
MAX_JSON_BYTES = 2 << 30


def load_json(path: str | os.PathLike[str]) -> Any:
    """Parses a JSON file; a missing, unreadable or malformed file (invalid UTF-8, nesting too
    deep, a number too long to convert) raises :class:`DatasetError` naming it."""
    path = Path(path)
    data = read_regular_file(path, MAX_JSON_BYTES, "file")
    try:
        return json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise DatasetError(
            f"{_shown(path)}: invalid JSON at line {line}: not UTF-8 text (byte {exc.start})"
        ) from None
    except json.JSONDecodeError as exc:
        raise DatasetError(
            f"{_shown(path)}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    except RecursionError:
        raise DatasetError(f"{_shown(path)}: invalid JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise DatasetError(f"{_shown(path)}: invalid JSON: {exc}") from None


def strict_int(text: Any) -> int:
    """An integer from a JSON key or a field: ``int`` itself, or a string of ASCII digits (an
    optional ``-``), at most 19 digits. ``int()`` alone also takes e.g. Arabic-Indic digits,
    spaces, ``_`` and 5000-digit numbers; anything else raises ValueError."""
    if isinstance(text, bool):
        raise ValueError(text)
    if isinstance(text, int):
        if abs(text) >= 2**63:
            raise ValueError(text)
        return text
    if not isinstance(text, str):
        raise ValueError(text)
    digits = text[1:] if text.startswith("-") else text
    if not (digits.isascii() and digits.isdigit()) or len(digits) > 19:
        raise ValueError(text)
    return int(text)


def int_keys(data: Any, path: Path) -> dict[int, Any]:
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object keyed by integer ids")
    out: dict[int, Any] = {}
    for k, v in data.items():
        try:
            key = strict_int(k)
        except ValueError:
            raise DatasetError(f"{path}: key {k[:40]!r} is not an integer id (ASCII digits)") from None
        if key in out:
            raise DatasetError(f"{path}: key {k!r} is the id {key} given twice")
        out[key] = v
    return out


def number(value: Any, path: Path, what: str) -> float:
    """A finite JSON number (not a string, a bool or null): DatasetError names ``what``."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise DatasetError(f"{path}: {what} must be a number, got {str(value)[:40]!r}")
    return float(value)


def _numbers_only(value: Any) -> bool:
    """A (nested) list of JSON numbers: no strings (numpy would parse them), bools or nulls."""
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, int | float) and not isinstance(value, bool)


def floats(value: Any, n: int, path: Path, what: str) -> npt.NDArray[np.float64]:
    if not _numbers_only(value):
        raise DatasetError(f"{path}: {what} is not a list of numbers")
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

    data = read_regular_file(path, MAX_IMAGE_BYTES, "file")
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
