"""Trainer: exact resume, Ctrl-C, atomic checkpoints, schedule, config errors (toy model)."""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest
import torch

from sempose import checkpoint as ckpt_io
from sempose.errors import ConfigError, DatasetError
from support.toy_training import toy_config, toy_step, toy_trainer


def _records(out, kind="train"):
    return [
        json.loads(x)
        for x in (out / "metrics.jsonl").read_text().splitlines()
        if json.loads(x)["kind"] == kind
    ]


# slow with workers: two spawned loader workers per run, each imports torch
@pytest.mark.parametrize("workers", [0, pytest.param(2, marks=pytest.mark.slow)])
def test_resume_reproduces_loss_sequence_after_ctrl_c(tmp_path, workers) -> None:
    # The uninterrupted reference always runs in the main process: the data order must not
    # depend on the loader workers (and a run with workers costs their start-up, seconds each).
    full = toy_trainer(toy_config(), tmp_path / "a").fit()
    assert full.status == "finished" and full.step == full.total_steps == 12
    assert len(full.losses) == 12
    cfg = toy_config()
    cfg.data.num_workers = workers

    # Second run: Ctrl-C (a real SIGINT to this process) during step 4, i.e. mid-epoch.
    tr = toy_trainer(cfg, tmp_path / "b")
    calls = {"n": 0}

    def interrupting_step(model, batch, device):
        calls["n"] += 1
        if calls["n"] == 4:
            os.kill(os.getpid(), signal.SIGINT)
        return toy_step(model, batch, device)

    tr.step_fn = interrupting_step
    first = tr.fit()
    assert first.status == "interrupted" and first.step == 4
    ck = torch.load(tmp_path / "b" / "latest.pt", weights_only=True)
    assert ck["step"] == 4 and ck["batch_in_epoch"] == 4 and ck["epoch"] == 0
    json.dumps(ck["config"])  # the config is stored as plain JSON data

    # Resume in a fresh trainer (fresh RNG state) and finish.
    torch.manual_seed(12345)
    np.random.seed(99)  # noqa: NPY002 - disturb the global state that resume must restore
    second = toy_trainer(cfg, tmp_path / "b").fit(resume=tmp_path / "b" / "latest.pt")
    assert second.status == "finished"
    resumed = first.losses + second.losses
    assert resumed == full.losses  # bit-identical loss sequence
    # the log was continued, not restarted
    steps = [r["step"] for r in _records(tmp_path / "b")]
    assert steps == list(range(1, 13))
    assert (tmp_path / "b" / "loss_curve.png").stat().st_size > 0


def test_lr_schedule_is_one_cycle_linear(tmp_path) -> None:
    cfg = toy_config(epochs=5)  # 30 steps, warm-up 10 % -> 3 steps
    toy_trainer(cfg, tmp_path).fit()
    lrs = np.array([r["lr"] for r in _records(tmp_path)])
    peak, initial = cfg.optim.lr, cfg.optim.lr / cfg.optim.div_factor
    final = initial / cfg.optim.final_div_factor
    total, end_up = len(lrs), cfg.optim.warmup_frac * len(lrs) - 1
    # independent reference: linear up from `initial` to `peak` at step end_up, linear down to `final`
    ref = np.where(
        np.arange(total) <= end_up,
        initial + (peak - initial) * np.arange(total) / end_up,
        peak + (final - peak) * (np.arange(total) - end_up) / (total - 1 - end_up),
    )
    np.testing.assert_allclose(lrs, ref, rtol=1e-9, atol=1e-12)


def test_interrupted_checkpoint_write_keeps_previous(tmp_path, monkeypatch) -> None:
    tr = toy_trainer(toy_config(iterations=3), tmp_path)
    tr.fit()
    good = ckpt_io.load(tmp_path / "latest.pt")
    assert good["step"] == 3

    def broken_save(obj, f, *a, **k):
        f.write(b"PK\x03\x04 half a checkpoint")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(ckpt_io.torch, "save", broken_save)
    tr.step = 99
    with pytest.raises(OSError, match="simulated"):
        tr.save("latest.pt")
    again = ckpt_io.load(tmp_path / "latest.pt")
    assert again["step"] == 3
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_checkpoint_from_another_config_is_rejected(tmp_path) -> None:
    tr = toy_trainer(toy_config(iterations=2), tmp_path)
    tr.fit()
    other = toy_trainer(toy_config(iterations=2), tmp_path / "o")
    other.model_config = {"name": "toy", "width": 8}
    with pytest.raises(ConfigError, match="width"):
        other.fit(resume=tmp_path / "latest.pt")
    changed = toy_trainer(toy_config(iterations=2, batch_size=2), tmp_path / "p")
    with pytest.raises(ConfigError, match="schedule.batch_size"):
        changed.fit(resume=tmp_path / "latest.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DatasetError, match="junk.pt"):
        ckpt_io.load(tmp_path / "junk.pt")
    with pytest.raises(DatasetError, match="not found"):
        ckpt_io.load(tmp_path / "missing.pt")


def test_best_checkpoint_follows_validation_metric(tmp_path) -> None:
    cfg = toy_config(iterations=6, val_every=2)
    tr = toy_trainer(cfg, tmp_path)
    values = iter([0.2, 0.5, 0.3])
    tr.validate_fn = lambda model, step: {"add_or_adds_recall_0.1d": next(values), "step_seen": step}
    tr.fit()
    val = _records(tmp_path, "val")
    assert [v["step"] for v in val] == [2, 4, 6]
    minutes = [v["elapsed_min"] for v in val]  # wall time of the learning curve
    assert minutes == sorted(minutes) and 0 <= minutes[0] < 5
    best = ckpt_io.load(tmp_path / "best.pt")
    assert best["step"] == 4 and best["best_metric"] == 0.5


def test_amp_resolution_on_cpu(monkeypatch) -> None:
    """CPU: ``auto``/``none`` train in fp32; ``bf16`` autocasts where the CPU has native bf16
    and is a ConfigError elsewhere; ``fp16`` needs CUDA."""
    from sempose import device as tr

    cpu = torch.device("cpu")
    assert tr.resolve_amp("auto", cpu) is None and tr.resolve_amp("none", cpu) is None
    with pytest.raises(ConfigError, match="fp16"):
        tr.resolve_amp("fp16", cpu)
    monkeypatch.setattr(tr, "cpu_has_native_bf16", lambda: True)
    assert tr.resolve_amp("bf16", cpu) is torch.bfloat16
    monkeypatch.setattr(tr, "cpu_has_native_bf16", lambda: False)
    with pytest.raises(ConfigError, match="native bf16"):
        tr.resolve_amp("bf16", cpu)
