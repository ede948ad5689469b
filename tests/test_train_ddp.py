"""2-process DDP on CPU (gloo): ranks stay in sync and match the single-process large batch."""

from __future__ import annotations

import socket

import pytest
import torch
import torch.multiprocessing as mp

from sempose import checkpoint as ckpt_io
from support.toy_training import ddp_worker, toy_config, toy_trainer


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# slow: two spawned DDP processes (each imports torch and sets up gloo)
@pytest.mark.slow
def test_two_process_gloo_matches_single_process(tmp_path) -> None:
    out = tmp_path / "ddp"
    out.mkdir()
    mp.spawn(ddp_worker, args=(2, _free_port(), str(out)), nprocs=2, join=True)
    r0 = torch.load(out / "rank0.pt", weights_only=True)
    r1 = torch.load(out / "rank1.pt", weights_only=True)
    assert r0["status"] == r1["status"] == "finished" and r0["steps"] == r1["steps"] == 12
    # disjoint shards of the data order
    assert not set(r0["order"]) & set(r1["order"]) and len(r0["order"]) + len(r1["order"]) == 24
    for a, b in zip(r0["params"], r1["params"], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # DDP keeps ranks identical
    assert ckpt_io.load(out / "latest.pt")["step"] == 12  # rank 0 wrote the checkpoint
    # 2 ranks x batch 2 see exactly the batches of 1 process x batch 4: same trajectory
    single = toy_trainer(toy_config(batch_size=4, device="cpu"), tmp_path / "single")
    init = [p.detach().clone() for p in single.model.parameters()]  # the same seeded init as the ranks
    # the weights moved (else equal ranks and equal trajectories would hold trivially, e.g. with
    # a no-op optimiser step or gradients that are never all-reduced but also never applied)
    assert max(float((a - b).abs().max()) for a, b in zip(r0["params"], init, strict=True)) > 1e-2
    single.fit()
    for a, b in zip(r0["params"], single.model.parameters(), strict=True):
        torch.testing.assert_close(a, b.detach(), rtol=1e-4, atol=1e-5)
