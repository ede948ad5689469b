"""Atomic file writes: the one place where SEMPose writes a file through temp + rename.

Every writer of the package (CSV, JSON, PNG, reports, visibility caches, checkpoints, ONNX, the
trainer's logs and figures) goes through :func:`write` (``str`` as UTF-8, or ``bytes``; also
spelled :func:`write_text` / :func:`write_bytes`) or, for writers that need a file object
(``torch.save``), :func:`open_atomic`::

    from sempose import atomic
    atomic.write("out/metrics.json", text)
    with atomic.open_atomic("runs/x/latest.pt") as f:
        torch.save(state, f)

``fsync=False`` skips the flush to disk for outputs written by the thousand (a dataset's files,
per-image predictions) that a crash would have the run write again anyway; the rename stays
atomic.

The data goes to a temporary file ``.<name>.<random>.tmp`` in the target's folder, is flushed
and (by default) fsynced, gets the permissions a plain ``open(path, "w")`` would give
(``0o666`` minus the process umask; ``tempfile.mkstemp`` alone makes ``0o600``), and is then
``os.replace``-d onto the target: readers see the old file or the new one, never a partial one.
On any error (or KeyboardInterrupt) the temporary file is removed and the old file is untouched.
Parent folders are created.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

#: Suffix of the temporary files (``.<name>.<random>.tmp`` beside the target).
TMP_SUFFIX = ".tmp"

_umask_lock = threading.Lock()


def current_umask() -> int:
    """The process umask (read from ``/proc/self/status`` where available, else by setting and
    restoring it under a lock)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def tmp_path_for(path: str | os.PathLike[str]) -> tuple[int, Path]:
    """Creates the temporary file for ``path`` (folder created); returns ``(fd, tmp_path)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    return fd, Path(tmp)


@contextlib.contextmanager
def open_atomic(path: str | os.PathLike[str], fsync: bool = True) -> Iterator[BinaryIO]:
    """A binary file object whose content replaces ``path`` when the block ends without error."""
    path = Path(path)
    fd, tmp = tmp_path_for(path)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            if fsync:
                os.fsync(f.fileno())
            # mkstemp creates 0o600: give the file the mode a plain open() would give
            os.fchmod(f.fileno(), 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike[str], data: bytes, fsync: bool = True) -> Path:
    """Writes ``data`` to ``path`` atomically (see the module docstring); returns the path."""
    with open_atomic(path, fsync=fsync) as f:
        f.write(data)
    return Path(path)


def write_text(path: str | os.PathLike[str], text: str, fsync: bool = True) -> Path:
    """:func:`write_bytes` of ``text`` encoded as UTF-8."""
    return write_bytes(path, text.encode("utf-8"), fsync=fsync)


def write(path: str | os.PathLike[str], data: bytes | str, fsync: bool = True) -> Path:
    """:func:`write_text` for ``str``, :func:`write_bytes` for ``bytes``."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return write_bytes(path, raw, fsync=fsync)


__all__ = ["TMP_SUFFIX", "current_umask", "open_atomic", "tmp_path_for", "write", "write_bytes", "write_text"]
