"""Argument types shared by the sub-commands (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse


def int_range(text: str) -> tuple[int, int]:
    """``N`` → ``(N, N)``; ``MIN-MAX`` or ``MIN:MAX`` → ``(MIN, MAX)``."""
    try:
        parts = [int(p) for p in text.replace(":", "-").split("-")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}") from None
    if len(parts) == 1:
        return parts[0], parts[0]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}")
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
