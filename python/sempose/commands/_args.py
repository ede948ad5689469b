"""Argument types shared by the sub-commands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Any


def int_range(text: str) -> tuple[int, int]:
    """``N`` → ``(N, N)``; ``MIN-MAX`` or ``MIN:MAX`` → ``(MIN, MAX)``."""
    try:
        parts = [int(p) for p in text.replace(":", "-").split("-")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or not 0 <= parts[0] <= parts[1]:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX with 0 <= MIN <= MAX, got {text!r}")
    return parts[0], parts[1]


def float_range(text: str) -> tuple[float, float]:
    """``MIN-MAX`` or ``MIN:MAX`` (non-negative numbers) → ``(MIN, MAX)`` with MIN < MAX."""
    try:
        lo, hi = (float(p) for p in text.replace(":", "-").split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN-MAX, got {text!r}") from None
    if not 0 < lo < hi:
        raise argparse.ArgumentTypeError(f"expected 0 < MIN < MAX, got {text!r}")
    return lo, hi


def object_ids(text: str) -> tuple[int, ...]:
    """``1,2,6`` / ``1-8`` / a mix: distinct obj_ids of the synthetic set (1..8)."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            ids.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ids like 1,2,6-8, got {text!r}") from None
    if not ids or len(set(ids)) != len(ids) or not all(1 <= i <= 8 for i in ids):
        raise argparse.ArgumentTypeError(f"expected distinct ids in 1..8, got {text!r}")
    return tuple(ids)


def count_or_all(text: str) -> int | None:
    """A positive count, or ``0`` / ``all`` for no limit (``None``)."""
    if text.strip().lower() in ("0", "all"):
        return None
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a count or 'all', got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a count >= 1, 0 or 'all', got {text!r}")
    return n


def _number(text: str, kind: type, what: str) -> float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    n = int(_number(text, int, "an integer >= 1"))
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return n


#: Most worker processes or threads a command may start: beyond it a machine hangs or runs out
#: of memory starting them (the training config's data.num_workers has the same limit).
MAX_WORKERS = 256


def worker_count(text: str) -> int:
    """A number of workers in 1..:data:`MAX_WORKERS`."""
    n = positive_int(text)
    if n > MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_WORKERS} workers, got {text!r}")
    return n


def nonneg_int(text: str) -> int:
    """An integer >= 0."""
    n = int(_number(text, int, "an integer >= 0"))
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return n


def positive_float(text: str) -> float:
    """A finite number > 0."""
    x = _number(text, float, "a number > 0")
    if not x > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return x


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    x = _number(text, float, "a number >= 0")
    if x < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return x


def unit_float(text: str) -> float:
    """A number in [0, 1] (a probability, a fraction, a score)."""
    x = _number(text, float, "a number in [0, 1]")
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return x


def _safe_name(text: str, what: str, allow_underscore: bool) -> str:
    bad = (
        not text
        or text in (".", "..")
        or any(c in text for c in "/\\\0")
        or text != text.strip()
        or (not allow_underscore and "_" in text)
    )
    if bad:
        rule = "" if allow_underscore else ", '_'"
        raise argparse.ArgumentTypeError(
            f"expected a {what} (not empty, no '/', '\\'{rule}, not '.' or '..'), got {text!r}"
        )
    return text


def split_name(text: str) -> str:
    """A split folder name (``train_pbr``, ``test``): one path component, so that nothing is read or
    written outside the dataset root."""
    return _safe_name(text, "split folder name", allow_underscore=True)


def method_name(text: str) -> str:
    """A BOP method name, the first part of ``{method}_{dataset}-{split}.csv``: one path
    component without ``_`` (the BOP file-name separator)."""
    return _safe_name(text, "method name", allow_underscore=False)


_DEVICE = re.compile(r"(auto|cpu|mps|cuda(:\d+)?)")


def device_name(text: str) -> str:
    """``auto``, ``cpu``, ``cuda``, ``cuda:N`` or ``mps``."""
    if not _DEVICE.fullmatch(text):
        raise argparse.ArgumentTypeError(f"expected auto, cpu, cuda, cuda:N or mps, got {text!r}")
    return text


def output_path(text: str) -> Path:
    """A path to write (a folder or a file): rejected when an existing parent is not a folder
    (``--out results.csv/run``) or the path itself names something that cannot be written."""
    if not text:
        raise argparse.ArgumentTypeError("expected a path, got ''")
    path = Path(text)
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(f"{text}: {parent} is a file, not a folder")
            break
    return path


class DeprecatedAlias(argparse.Action):
    """A hidden old spelling of an option: stores into the new option's ``dest`` and warns once."""

    def __init__(self, *args: Any, new: str, **kwargs: Any) -> None:
        self.new = new
        kwargs.setdefault("help", argparse.SUPPRESS)
        super().__init__(*args, **kwargs)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        print(f"{parser.prog}: warning: {option_string} is deprecated, use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """One help style for every subcommand: ``(default: X)`` after each option that has a default
    (added unless the help already says ``default:``), the description and the examples (epilog)
    kept as written."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (
            "default:" not in text
            and "%(default)" not in text
            and action.option_strings
            and action.default is not None
            and action.default is not False
            and action.default is not argparse.SUPPRESS
            and action.default != []
            and not action.required
            and action.nargs != 0
        ):
            text += " (default: %(default)s)"
        return text
