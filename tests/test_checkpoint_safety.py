"""Checkpoint files: a file that a safe load refuses is named as not a sempose
checkpoint (no advice to load it unsafely); ``.tmp`` files of a killed save are removed by the
next save or resume in that folder, while a file being written and symlinks are left alone."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from sempose import checkpoint as ckpt_io
from sempose.errors import DatasetError
from support.toy_training import toy_config, toy_trainer


class _Evil:
    def __reduce__(self):  # runs print("pwned") when unpickled unsafely
        return (print, ("pwned",))


def test_unsafe_file_is_not_a_sempose_checkpoint(tmp_path, capsys) -> None:
    p = tmp_path / "evil.pt"
    torch.save({"format": ckpt_io.FORMAT, "payload": _Evil()}, p)
    with pytest.raises(DatasetError) as info:
        ckpt_io.load(p)
    msg = str(info.value)
    assert msg.startswith(f"{p} is not a sempose checkpoint") and "print" in msg, msg
    assert "weights_only" not in msg and "trust" not in msg, msg  # no advice to run its code
    assert "pwned" not in capsys.readouterr().out


def _orphan_by_kill(folder) -> None:
    """A real SIGKILL in the middle of save_atomic (inside torch.save)."""
    code = textwrap.dedent(
        f"""
        import os, signal, torch
        from sempose import checkpoint as ckpt_io
        real = torch.save
        def dying_save(obj, f, *a, **k):
            f.write(b"half a checkpoint")
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        torch.save = dying_save
        ckpt_io.save_atomic({{"x": 1}}, {str(folder / "latest.pt")!r})
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=300)
    assert proc.returncode == -9, proc.stderr


def test_orphaned_tmp_files_are_removed_safely(tmp_path) -> None:
    folder = tmp_path / "run"
    folder.mkdir()
    _orphan_by_kill(folder)
    orphans = list(folder.glob(".latest.pt.*.tmp"))
    assert len(orphans) == 1 and orphans[0].read_bytes() == b"half a checkpoint"
    # a save in progress (its writer holds the lock), a symlink and an unrelated file stay
    busy = folder / ".best.pt.busy0001.tmp"
    busy.write_bytes(b"being written")
    fd = os.open(busy, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    outside = tmp_path / "precious.bin"
    outside.write_bytes(b"keep me")
    link = folder / ".x.pt.link0001.tmp"
    link.symlink_to(outside)
    other = folder / "notes.tmp"
    other.write_text("mine")
    try:
        ckpt_io.save_atomic({"format": ckpt_io.FORMAT, "version": 1, "step": 3}, folder / "latest.pt")
        assert not orphans[0].exists()
        assert busy.read_bytes() == b"being written" and link.is_symlink() and other.exists()
        assert outside.read_bytes() == b"keep me"
    finally:
        os.close(fd)
    assert ckpt_io.load(folder / "latest.pt", require_model=False)["step"] == 3
    # once its writer is gone, the next save removes it too
    ckpt_io.save_atomic({"format": ckpt_io.FORMAT, "version": 1, "step": 4}, folder / "latest.pt")
    assert not busy.exists() and link.is_symlink()
    assert sorted(p.name for p in folder.iterdir()) == [".x.pt.link0001.tmp", "latest.pt", "notes.tmp"]


def test_resume_removes_orphans(tmp_path) -> None:
    cfg = toy_config(epochs=1)
    out = tmp_path / "run"
    toy_trainer(cfg, out).fit()
    _orphan_by_kill(out)
    assert len(list(out.glob(".latest.pt.*.tmp"))) == 1
    tr = toy_trainer(cfg, out)
    tr.resume(out / "latest.pt")
    assert list(out.glob("*.tmp")) == [] and list(out.glob(".*.tmp")) == []
