"""Exact resume with the real pipeline: SEMPose network, augmentation, Rust labels, a loader worker."""

from __future__ import annotations

import os
import signal

import pytest

from sempose.train.config import config_from_dict
from sempose.train.run import build_trainer
from support.tiny import make_tiny_synth, tiny_train_config


# slow: three training runs of the real network with a spawned loader worker
@pytest.mark.slow
def test_resume_reproduces_sempose_losses(tmp_path) -> None:
    root = make_tiny_synth(tmp_path / "data", train_images=6)
    d = tiny_train_config(root, iterations=5, batch_size=2)
    d["data"]["val"]["split"] = None  # no validation: only the training trajectory matters here
    d["data"]["augment"].update({"color_prob": 1.0, "noise_prob": 0.5})
    # the reference runs without loader workers (the data order and augmentation follow the
    # sampler's seeds, not the process that loads them); the interrupted run and its resume use one
    full = build_trainer(config_from_dict(d), tmp_path / "a", progress=False).fit()
    assert full.status == "finished" and len(full.losses) == 5
    d["data"]["num_workers"] = 1
    cfg = config_from_dict(d)

    tr = build_trainer(cfg, tmp_path / "b", progress=False)
    step_fn, n = tr.step_fn, {"calls": 0}

    def interrupt_at_2(model, batch, device):
        n["calls"] += 1
        if n["calls"] == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return step_fn(model, batch, device)

    tr.step_fn = interrupt_at_2
    first = tr.fit()
    assert first.status == "interrupted" and first.step == 2
    second = build_trainer(cfg, tmp_path / "b", progress=False).fit(resume=tmp_path / "b" / "latest.pt")
    assert first.losses + second.losses == full.losses
