"""Checkpoints: atomic writes, safe loads (``torch.load(weights_only=True)``), RNG states.

This module sits below both training (:mod:`sempose.train`, which writes checkpoints) and
inference (:mod:`sempose.predict`, which reads them).

A checkpoint is a plain dict (tensors, numbers, strings, lists, dicts only)::

    {"format": "sempose-checkpoint", "version": 1,
     "config": {...}          # TrainConfig as a JSON-serialisable dict
     "model_config": {...}    # the network's config dict (what sempose.model builds from)
     "obj_ids": [...],        # class index -> BOP obj_id
     "model": state_dict, "optimizer": ..., "scheduler": ..., "scaler": ... | None,
     "step": int, "epoch": int, "batch_in_epoch": int,
     "rng": {"python": [...], "numpy": {...}, "torch": uint8 tensor, "cuda": [...]},
     "best_metric": float | None, "metrics": {...}}

Writes go through :func:`sempose.atomic.open_atomic` (a temporary file in the same folder, flushed,
fsynced, then ``os.replace``-d onto the target), so an interrupted write never damages the
previous file. The writer holds an exclusive ``flock`` on its temporary file
``.<name>.<random>.tmp``; such files that nobody holds a lock on are orphans of a killed writer
and are removed by the next :func:`save_atomic` or :func:`remove_orphans` (e.g. on resume) in
that folder.
"""

from __future__ import annotations

import os
import pickle
import random
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sempose import atomic
from sempose.errors import ConfigError, DatasetError

FORMAT = "sempose-checkpoint"
VERSION = 1


_TMP_GLOB = ".*.pt.*.tmp"


class _Raced(Exception):
    """A concurrent :func:`remove_orphans` took our temporary file before we locked it."""


def _lock(fd: int, blocking: bool) -> bool:
    """Exclusive ``flock`` on ``fd``; False when ``blocking`` is off and someone holds it."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no locks, so orphans are kept
        return blocking
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


def remove_orphans(folder: str | Path) -> list[Path]:
    """Removes the temporary files ``.<name>.pt.<random>.tmp`` in ``folder`` that no live writer
    holds (a killed :func:`save_atomic` leaves one behind). A file being written is locked by
    its writer and kept; symlinks and non-files are never touched. Returns the removed paths."""
    removed = []
    for p in sorted(Path(folder).glob(_TMP_GLOB)):
        try:
            fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:  # gone meanwhile, a symlink, or unreadable: leave it
            continue
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode) or not _lock(fd, blocking=False):
                continue
            # locked by us: no writer has it; make sure the name still refers to this file
            if os.path.samestat(os.fstat(fd), os.lstat(p)):
                os.unlink(p)
                removed.append(p)
        except OSError:
            continue
        finally:
            os.close(fd)  # releases the lock
    return removed


def save_atomic(obj: Any, path: str | Path) -> None:
    """``torch.save`` to ``path`` through a temp file + fsync + ``os.replace``; first removes
    orphaned temporary checkpoints of the folder (:func:`remove_orphans`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_orphans(path.parent)
    for _ in range(10):
        try:
            with atomic.open_atomic(path) as f:
                _lock(f.fileno(), blocking=True)  # held until the file is closed (renamed)
                if os.fstat(f.fileno()).st_nlink == 0:
                    raise _Raced
                try:
                    torch.save(obj, f)
                except (RuntimeError, OSError) as exc:  # torch may hide the OSError ("unexpected pos")
                    cause = exc if isinstance(exc, OSError) else _write_error(exc)
                    if cause is not None and cause.strerror:
                        raise OSError(cause.errno, cause.strerror, str(path)) from None
                    raise OSError(f"{path}: cannot write the checkpoint: {exc}") from None
            return
        except _Raced:
            continue
    raise OSError(f"{path}: could not create a temporary file that stays (concurrent cleanup)")


def _write_error(exc: BaseException) -> OSError | None:
    """The OSError under a torch write error (its cause or context), named for the user."""
    seen = exc.__cause__ or exc.__context__
    while seen is not None and not isinstance(seen, OSError):
        seen = seen.__cause__ or seen.__context__
    return seen


def load(
    path: str | Path, map_location: str | torch.device = "cpu", require_model: bool = True
) -> dict[str, Any]:
    """Loads a SEMPose checkpoint safely; DatasetError names the file when it is missing/corrupt."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        # torch's message advises weights_only=False, i.e. running the file's code: never do
        # that for a sempose checkpoint (which holds plain data only); name what it refused
        raise DatasetError(
            f"{path} is not a sempose checkpoint: it holds Python objects that a safe load refuses "
            f"({_refusal(str(exc))}); sempose checkpoints contain plain data only"
        ) from None
    except Exception as exc:  # torch raises RuntimeError/EOFError/IndexError/... on damaged files
        raise DatasetError(
            f"cannot read checkpoint {path}: the file is damaged or not a PyTorch checkpoint ({_reason(exc)})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise DatasetError(f"{path} is not a SEMPose checkpoint (no '{FORMAT}' marker)")
    version = ckpt.get("version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise DatasetError(f"{path}: checkpoint version must be an integer, got {str(version)[:40]!r}")
    if version > VERSION:
        raise DatasetError(f"{path}: checkpoint version {version} is newer than {VERSION}")
    check_contents(ckpt, path, require_model)
    return ckpt


_REFUSED = (
    re.compile(r"(?:Unsupported global: |unsupported )(GLOBAL [^\s]+)"),
    re.compile(r"(Unsupported operand [^\s]+)"),
    re.compile(r"WeightsUnpickler error: ([^\n]+)"),
)


def _refusal(message: str) -> str:
    """What a safe load refused (``GLOBAL posix.system``), from torch's message without its
    advice to load the file unsafely."""
    for pattern in _REFUSED:
        m = pattern.search(message)
        if m is not None and "weights_only" not in m.group(1) and "trust" not in m.group(1):
            return m.group(1).rstrip(" .")
    return "unsupported Python objects"


def _reason(exc: BaseException) -> str:
    """A reason a reader can use: the exception's type always, its message's first sentence
    when it has one (torch's can be empty, a bare number or a page of advice)."""
    text = " ".join(str(exc).split()).split(". ")[0]
    if not text or text.isdigit() or len(text) < 4:
        return f"{type(exc).__name__}{': ' + text if text else ''}"
    return f"{type(exc).__name__}: {text[:200]}"


def check_contents(ckpt: dict[str, Any], path: str | Path, require_model: bool = True) -> None:
    """The parts every reader needs: ``model`` (a state dict of finite tensors: a network with NaN
    or infinite weights predicts nothing), ``model_config`` (a dict) and ``obj_ids`` (integers);
    DatasetError names the file and the part."""
    model = ckpt.get("model")
    if model is None and not require_model:
        model = {}
    elif not isinstance(model, dict) or not model:
        raise DatasetError(f"{path}: checkpoint has no 'model' (the network weights)")
    for name, value in model.items():
        if not isinstance(value, torch.Tensor):
            raise DatasetError(f"{path}: model weight {str(name)[:80]!r} is not a tensor")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise DatasetError(
                f"{path}: model weight {name!r} holds NaN or infinite values (a diverged training?); "
                "use an earlier checkpoint"
            )
    if "model_config" in ckpt and not isinstance(ckpt["model_config"], dict):
        raise DatasetError(f"{path}: checkpoint 'model_config' must be a mapping")
    ids = ckpt.get("obj_ids")
    if ids is not None and (
        not isinstance(ids, list) or not all(isinstance(o, int) and not isinstance(o, bool) for o in ids)
    ):
        raise DatasetError(f"{path}: checkpoint 'obj_ids' must be a list of integers, got {str(ids)[:60]!r}")


# ---------------------------------------------------------------------------------------------
# RNG states as plain types (weights_only-safe)


def rng_state() -> dict[str, Any]:
    """Python, numpy (legacy global) and torch (CPU + CUDA) RNG states as safe plain types."""
    py = random.getstate()
    np_state = np.random.get_state(legacy=False)  # noqa: NPY002 (the global legacy RNG is what we save)
    assert isinstance(np_state, dict)
    state: dict[str, Any] = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": {
            "bit_generator": np_state["bit_generator"],
            "key": torch.from_numpy(np.asarray(np_state["state"]["key"], dtype=np.int64)),
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "torch": torch.get_rng_state(),
        "cuda": [s for s in torch.cuda.get_rng_state_all()] if torch.cuda.is_available() else [],
    }
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    py = state["python"]
    random.setstate((int(py[0]), tuple(int(x) for x in py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        {
            "bit_generator": n["bit_generator"],
            "state": {"key": n["key"].numpy().astype(np.uint32), "pos": int(n["pos"])},
            "has_gauss": int(n["has_gauss"]),
            "gauss": float(n["gauss"]),
        }
    )
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda") or []
    if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)


def check_same_config(saved: dict[str, Any], current: dict[str, Any], what: str, path: str | Path) -> None:
    """Raises ConfigError naming the first differing key between two nested config dicts."""

    def diff(a: Any, b: Any, prefix: str) -> str | None:
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b), key=str):
                key = f"{prefix}.{k}" if prefix else str(k)
                if k not in a or k not in b:
                    return key
                d = diff(a[k], b[k], key)
                if d is not None:
                    return d
            return None
        if isinstance(a, list | tuple) and isinstance(b, list | tuple):
            if len(a) != len(b):
                return prefix
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                d = diff(x, y, f"{prefix}[{i}]")
                if d is not None:
                    return d
            return None
        return None if a == b else prefix

    key = diff(saved, current, "")
    if key is not None:
        raise ConfigError(
            f"checkpoint {path} was written with another {what}: key '{key or '<root>'}' differs"
        )


__all__ = [
    "FORMAT",
    "VERSION",
    "check_same_config",
    "load",
    "remove_orphans",
    "rng_state",
    "save_atomic",
    "set_rng_state",
]
