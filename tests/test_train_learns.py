"""The real :class:`Trainer` learns: its weights move and a held-out loss drops, also across a
resume. These tests catch a broken trainer where the others cannot: with the optimiser step
made a no-op, bit-exact resume and DDP = single process still hold, these do not."""

from __future__ import annotations

import os
import signal

import torch

from support.toy_training import ToyData, toy_collate, toy_config, toy_step, toy_trainer


def _heldout_loss(model: torch.nn.Module) -> float:
    """Mean squared error of the brightness regression on 32 images the trainer never sees
    (indices 1000..1031, no jitter): an independent measure of what the weights learnt."""
    data = ToyData(n=0)
    batch = toy_collate([data[(1000 + i, 0)] for i in range(32)])
    model.eval()
    with torch.no_grad():
        loss = float(toy_step(model, batch, torch.device("cpu"))["loss"])
    model.train()
    return loss


def _params(model: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.parameters()]


def _moved(a: list[torch.Tensor], b: list[torch.Tensor]) -> float:
    return max(float((x - y).abs().max()) for x, y in zip(a, b, strict=True))


def test_trainer_moves_weights_and_lowers_heldout_loss(tmp_path) -> None:
    cfg = toy_config(epochs=6)  # 36 steps of batch 4
    tr = toy_trainer(cfg, tmp_path / "run")
    w0, loss0 = _params(tr.model), _heldout_loss(tr.model)
    res = tr.fit()
    assert res.status == "finished" and res.step == 36
    assert _moved(w0, _params(tr.model)) > 1e-2  # every optimiser step moves them a little
    loss1 = _heldout_loss(tr.model)
    assert loss1 < 0.25 * loss0, (loss0, loss1)
    # and the training loss itself went down (first vs last quarter of the steps)
    q = len(res.losses) // 4
    assert sum(res.losses[-q:]) < 0.5 * sum(res.losses[:q])


def test_resumed_run_continues_to_learn(tmp_path) -> None:
    cfg = toy_config(epochs=6)
    tr = toy_trainer(cfg, tmp_path / "b")
    calls = {"n": 0}

    def interrupting_step(model, batch, device):
        calls["n"] += 1
        if calls["n"] == 12:
            os.kill(os.getpid(), signal.SIGINT)
        return toy_step(model, batch, device)

    tr.step_fn = interrupting_step
    first = tr.fit()
    assert first.status == "interrupted" and first.step == 12
    w_mid, loss_mid = _params(tr.model), _heldout_loss(tr.model)

    ck = torch.load(tmp_path / "b" / "latest.pt", weights_only=True)
    assert _moved([ck["model"][k] for k, _ in tr.model.named_parameters()], w_mid) == 0.0
    second = toy_trainer(cfg, tmp_path / "b")
    assert _moved(_params(second.model), w_mid) > 1e-2  # a fresh init is far from the checkpoint
    second.fit(resume=tmp_path / "b" / "latest.pt")
    assert second.step == 36
    # the 24 resumed steps moved the weights further and lowered the held-out loss again
    assert _moved(w_mid, _params(second.model)) > 1e-3
    assert _heldout_loss(second.model) < 0.8 * loss_mid, (loss_mid, _heldout_loss(second.model))
