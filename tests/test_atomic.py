"""sempose.atomic: every atomic writer of the package gives the file the mode a plain ``open()``
gives under the current umask (not mkstemp's 0600), leaves no temporary file and keeps the old
file when the write fails."""

from __future__ import annotations

import os
import stat

import pytest
import torch

from sempose import atomic
from sempose import checkpoint as ckpt_io
from sempose.data import bop
from sempose.labels import cache


def _writers():
    return {
        "atomic.write_bytes": lambda p: atomic.write_bytes(p, b"x"),
        "atomic.write_text": lambda p: atomic.write_text(p, "x"),
        "atomic.write": lambda p: atomic.write(p, "x"),
        "bop.atomic_write_text": lambda p: bop.atomic_write_text(p, "x"),
        "bop.atomic_write_bytes": lambda p: bop.atomic_write_bytes(p, b"x"),
        "checkpoint.save_atomic": lambda p: ckpt_io.save_atomic({"a": torch.zeros(2)}, p),
        "cache.write_scene_cache": lambda p: cache.write_scene_cache(p, "key", {}),
    }


@pytest.fixture
def umask():
    """Sets a umask for the test and restores the previous one."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(m: int) -> None:
        os.umask(m)

    yield set_mask
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o002])
@pytest.mark.parametrize("name", sorted(_writers()))
def test_mode_follows_umask(tmp_path, umask, mask, name) -> None:
    umask(mask)
    ref = tmp_path / "plain.txt"
    with open(ref, "w") as f:  # the reference: what the OS gives a plain open()
        f.write("x")
    target = tmp_path / "sub" / "out.bin"
    _writers()[name](target)
    assert stat.S_IMODE(target.stat().st_mode) == stat.S_IMODE(ref.stat().st_mode) == 0o666 & ~mask
    # an existing file is replaced with the same rule
    umask(0o077)
    _writers()[name](target)
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    assert [p.name for p in target.parent.iterdir()] == ["out.bin"]


def test_current_umask_reads_the_process_umask(umask) -> None:
    for m in (0o022, 0o077, 0o002):
        umask(m)
        assert atomic.current_umask() == m


def test_failed_write_keeps_old_file_and_removes_temp(tmp_path) -> None:
    target = tmp_path / "out.txt"
    atomic.write_text(target, "old")
    with pytest.raises(RuntimeError, match="boom"), atomic.open_atomic(target) as f:
        f.write(b"half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
