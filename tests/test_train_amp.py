"""The training loop's CUDA paths, exercised on the CPU where torch allows it (a CPU-only CI must
still catch a broken GPU path): fp16 autocast + GradScaler (skip on overflow, scale back-off,
checkpointed scale), and the channels_last input of the SEMPose step."""

from __future__ import annotations

import torch
from torch import nn

from sempose import checkpoint as ckpt_io
from support.toy_training import toy_config, toy_trainer


class _InfGrad(torch.autograd.Function):
    """Identity forward; backward multiplies the gradient by inf (an fp16 overflow)."""

    @staticmethod
    def forward(ctx, x):  # type: ignore[override]
        return x.view_as(x)

    @staticmethod
    def backward(ctx, g):  # type: ignore[override]
        return g * float("inf")


def test_fp16_grad_scaler_skips_overflowing_steps_and_backs_off(tmp_path, monkeypatch) -> None:
    from sempose.train import trainer as tr

    monkeypatch.setattr(tr, "resolve_amp", lambda amp, device: torch.float16)
    t = toy_trainer(toy_config(iterations=3, device="cpu"), tmp_path)
    assert t.scaler.is_enabled() and t.amp_dtype is torch.float16
    scale0 = t.scaler.get_scale()
    snaps: list[list[torch.Tensor]] = []
    calls = {"n": 0}

    def step(model: nn.Module, batch, device):
        snaps.append([p.detach().clone() for p in model.parameters()])
        calls["n"] += 1
        x = batch["image"].to(device).float() / 255.0
        pred = model(x)
        assert pred.dtype == torch.float16  # the autocast region reaches the step
        if calls["n"] == 2:  # this step's gradients overflow
            pred = _InfGrad.apply(pred)
        loss = ((pred.float() - batch["y"].to(device)) ** 2).mean()
        return {"loss": loss}

    t.step_fn = step
    t.fit()
    final = [p.detach().clone() for p in t.model.parameters()]
    snaps.append(final)
    # step 1 moved the weights; step 2 (inf gradients) was skipped; step 3 moved them again
    assert any(not torch.equal(a, b) for a, b in zip(snaps[0], snaps[1], strict=True))
    assert all(torch.equal(a, b) for a, b in zip(snaps[1], snaps[2], strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(snaps[2], snaps[3], strict=True))
    assert t.scaler.get_scale() == scale0 * t.scaler.get_backoff_factor()
    assert all(torch.isfinite(p).all() for p in final)
    ck = ckpt_io.load(tmp_path / "latest.pt")  # the scale is part of the exact-resume state
    assert ck["scaler"]["scale"] == t.scaler.get_scale()


def test_sempose_step_feeds_channels_last_float_images() -> None:
    from sempose.train.trainer import sempose_step

    seen = {}

    class Net(nn.Module):
        _sempose_channels_last = True

        def forward(self, x):
            seen["x"] = x
            return {"y": x.mean()}

        def compute_loss(self, outputs, targets, K):
            return {"loss": outputs["y"]}

    batch = {
        "images": torch.randint(0, 256, (2, 3, 8, 10), dtype=torch.uint8),
        "K": torch.eye(3).repeat(2, 1, 1),
        "targets": [{"labels": torch.zeros(3)}, {"labels": torch.zeros(3)}],
    }
    out = sempose_step(Net(), batch, torch.device("cpu"))
    x = seen["x"]
    assert x.dtype == torch.float32 and x.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(x, batch["images"].float() / 255.0)
    assert torch.isfinite(out["loss"])


def test_projected_wall_time_after_the_first_steps(tmp_path, capsys) -> None:
    from sempose.train.trainer import PROJECTION_SKIP, PROJECTION_STEPS, project_wall_time

    n = PROJECTION_SKIP + PROJECTION_STEPS
    t = toy_trainer(toy_config(iterations=n + 2, log_every=n + 2, device="cpu"), tmp_path)
    assert t.projection is None
    t.fit()
    p = t.projection
    assert p is not None and p["s_per_step"] > 0
    assert abs(p["total_h"] - p["s_per_step"] * (n + 2) / 3600.0) < 1e-12
    assert abs(p["remaining_h"] - p["s_per_step"] * 2 / 3600.0) < 1e-12  # measured at step n
    assert "s/step measured on" in capsys.readouterr().err
    rec = [r for r in _records(tmp_path) if r["kind"] == "train"][-1]
    assert rec["projected_total_h"] == p["total_h"]
    q = project_wall_time(0.5, 0, 150_000, torch.device("cpu"))
    assert abs(q["total_h"] - 150_000 * 0.5 / 3600) < 1e-9 and "150000 steps" in q["text"]


def _records(out):
    import json

    return [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
