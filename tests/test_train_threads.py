"""CPU threads of a training run (:mod:`sempose.train.threads`): the measured choice of torch's
thread count (with a fake step-time function), the count ``schedule.threads: null`` tries, and
the environment the spawned loader workers start with."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest
import torch

from sempose.train import threads as th
from sempose.train.threads import ThreadChooser, max_threads, worker_env


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def drive(chooser: ThreadChooser, step_time, clock: Clock, steps: int) -> list[int]:
    """Runs ``steps`` fake steps: each takes ``step_time(threads)`` seconds; returns the counts used."""
    used = []
    for _ in range(steps):
        n = chooser.current
        used.append(n)
        dt = step_time(n)
        clock.t += dt
        chooser.after_step(dt)
    return used


def test_the_faster_count_is_chosen_and_a_drift_times_again():
    clock = Clock()
    set_to: list[int] = []
    ch = ThreadChooser((2, 1), set_to.append, skip=2, block=2, rounds=2, clock=clock, recheck_s=1e9)
    idle = {2: 1.0, 1: 1.7}
    used = drive(ch, idle.__getitem__, clock, 14)
    # 2 warm-up steps at the default, then blocks of 2 steps: 2, 1, 2, 1; then the faster one
    assert used[:10] == [2, 2, 2, 2, 1, 1, 2, 2, 1, 1]
    assert used[10:] == [2, 2, 2, 2]
    assert ch.decisions == [
        {"kind": "threads", "threads": 2, "median_s": {"2": 1.0, "1": 1.7}, "why": "start"}
    ]
    assert set_to[-1] == 2 and not ch.trying
    # another process takes a core: 2 threads wait for each other, one thread is faster now
    busy = {2: 3.5, 1: 1.9}
    used = drive(ch, busy.__getitem__, clock, 8 + 8 + 4)
    assert ch.decisions[-1]["threads"] == 1 and ch.decisions[-1]["why"] == "slower"
    assert used[-4:] == [1, 1, 1, 1]
    # a steady machine keeps the choice (no trial while the time stays within the drift)
    n = len(ch.decisions)
    drive(ch, busy.__getitem__, clock, 30)
    assert len(ch.decisions) == n


def test_a_quieter_machine_is_found_by_the_recheck():
    clock = Clock()
    ch = ThreadChooser((2, 1), lambda n: None, skip=0, block=1, rounds=1, clock=clock, recheck_s=100.0)
    busy = {2: 3.0, 1: 2.0}
    drive(ch, busy.__getitem__, clock, 2)
    assert ch.decisions[-1]["threads"] == 1
    # the load goes: one thread is hardly faster (no drift), the recheck finds two faster again
    idle = {2: 1.0, 1: 1.8}
    drive(ch, idle.__getitem__, clock, 80)
    assert ch.decisions[-1]["threads"] == 2 and ch.decisions[-1]["why"] == "recheck"


def test_adopt_takes_a_count_without_a_trial():
    clock = Clock()
    ch = ThreadChooser((2, 1), lambda n: None, clock=clock, recheck_s=1e9)
    ch.adopt(2)
    used = drive(ch, {2: 1.0, 1: 1.5}.__getitem__, clock, 12)
    assert used == [2] * 12 and ch.decisions[-1]["why"] == "adopted"
    # its own first steps are the reference: a slowdown from there times again; all threads 4x
    # slower than one: the trial drops them after one step of one thread
    used = drive(ch, {2: 4.0, 1: 1.0}.__getitem__, clock, 4 + 3 + 2)
    assert used == [2, 2, 2, 2] + [2, 2, 1] + [1, 1]
    last = ch.decisions[-1]
    assert last == {"kind": "threads", "threads": 1, "median_s": {"2": 4.0, "1": 1.0}, "why": "slower"}


def test_one_thread_getting_slower_is_no_reason_to_try_more():
    clock = Clock()
    ch = ThreadChooser((2, 1), lambda n: None, clock=clock, recheck_s=1e9)
    ch.adopt(1)
    drive(ch, {2: 1.0, 1: 1.0}.__getitem__, clock, 8)
    used = drive(ch, {2: 9.0, 1: 3.0}.__getitem__, clock, 20)
    assert used == [1] * 20 and len(ch.decisions) == 1


def test_a_drift_trial_that_keeps_the_count_waits_longer_for_the_next():
    clock = Clock()
    ch = ThreadChooser((2, 1), lambda n: None, clock=clock, recheck_s=1e9)
    ch.adopt(1)
    drive(ch, {1: 2.0}.__getitem__, clock, 8)  # the reference: 2 s
    used = drive(ch, {2: 5.0, 1: 1.0}.__getitem__, clock, 5 + 3)  # faster: a trial, cut short
    assert used[5:] == [1, 2, 1] and ch.decisions[-1]["why"] == "faster" and ch.decisions[-1]["threads"] == 1
    # the load keeps falling: the next drift check comes after two windows, not one
    drive(ch, {2: 5.0, 1: 0.5}.__getitem__, clock, 15)
    assert len(ch.decisions) == 2
    drive(ch, {2: 5.0, 1: 0.5}.__getitem__, clock, 1)
    assert ch.trying


def test_a_recheck_that_keeps_the_count_waits_twice_as_long():
    clock = Clock()
    ch = ThreadChooser((2, 1), lambda n: None, skip=0, block=1, rounds=1, clock=clock, recheck_s=10.0)
    busy = {2: 5.0, 1: 1.0}
    drive(ch, busy.__getitem__, clock, 60)
    rechecks = [d for d in ch.decisions if d["why"] == "recheck"]
    assert [d["threads"] for d in ch.decisions] == [1] * len(ch.decisions)
    # at 1 s per step: the rechecks come after 10, 20, 40 s (+ their own steps)
    assert len(rechecks) == 2 and len(ch.decisions) == 3


def test_max_threads_follows_omp_num_threads():
    assert max_threads({"OMP_NUM_THREADS": "3"}) == 3
    assert max_threads({}) == th.usable_cpus() == max_threads({"OMP_NUM_THREADS": "x"})
    with pytest.raises(ValueError, match="candidates"):
        ThreadChooser((0,), lambda n: None)


def test_worker_env_is_set_for_the_block_and_restored(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    monkeypatch.delenv("RAYON_NUM_THREADS", raising=False)
    with worker_env():
        assert os.environ["OMP_NUM_THREADS"] == "1" and os.environ["RAYON_NUM_THREADS"] == "1"
    assert os.environ["OMP_NUM_THREADS"] == "2" and "RAYON_NUM_THREADS" not in os.environ


class EnvData(torch.utils.data.Dataset):
    """Samples that report the thread settings of the worker that made them (importable by name,
    so the spawned worker can unpickle it)."""

    def __len__(self) -> int:
        return 8

    def __getitem__(self, key: Any) -> dict[str, torch.Tensor]:
        import cv2

        env_ok = all(os.environ.get(k) == v for k, v in th.WORKER_ENV.items())
        info = torch.utils.data.get_worker_info()
        return {
            "image": torch.zeros(3, 4, 4, dtype=torch.uint8),
            "y": torch.zeros(1),
            "in_worker": torch.tensor(info is not None),
            "env_ok": torch.tensor(env_ok),
            "torch_threads": torch.tensor(torch.get_num_threads()),
            "cv_threads": torch.tensor(cv2.getNumThreads()),
        }


# slow-ish: one spawned loader worker (it imports torch)
def test_loader_workers_start_with_one_thread_each(tmp_path, monkeypatch):
    from sempose.data.dataset import ResumableSampler
    from sempose.train.trainer import Trainer
    from support.toy_training import ToyNet, toy_collate, toy_config, toy_step

    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # a worker must not inherit the trainer's threads
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    cfg = toy_config(threads=1, iterations=2)
    cfg.data.num_workers = 1
    seen: list[dict[str, Any]] = []

    def step(model, batch, device):
        seen.append({k: v.tolist() for k, v in batch.items() if k not in ("image", "y")})
        return toy_step(model, batch, device)

    data = EnvData()
    tr = Trainer(cfg, ToyNet(), data, ResumableSampler([len(data)], seed=0), toy_collate, step, tmp_path,
                 model_config={"name": "toy"}, progress=False)  # fmt: skip
    tr.fit()
    assert seen and all(all(s["in_worker"]) for s in seen)
    assert all(all(s["env_ok"]) for s in seen), seen
    assert {t for s in seen for t in s["torch_threads"] + s["cv_threads"]} == {1}
    # the trainer's own process keeps its settings
    assert os.environ["OMP_NUM_THREADS"] == "2" and "OMP_WAIT_POLICY" not in os.environ


def test_trainer_measures_the_count_when_threads_is_null(tmp_path, monkeypatch):
    import sempose.train.trainer as trainer_mod
    from support.toy_training import toy_config, toy_trainer

    monkeypatch.setattr(trainer_mod, "max_threads", lambda: 2)
    monkeypatch.setattr(th, "ABORT", 1e9)  # the whole trial, however the real steps time out
    before = torch.get_num_threads()
    try:
        tr = toy_trainer(toy_config(iterations=12, log_every=1), tmp_path)
        assert tr.thread_chooser is not None and tr.thread_chooser.candidates == [2, 1]
        tr.fit()
    finally:
        torch.set_num_threads(before)
    recs = [r for r in map(__import__("json").loads, (tmp_path / "metrics.jsonl").read_text().splitlines())]
    train = [r for r in recs if r["kind"] == "train"]
    assert [r["threads"] for r in train[:10]] == [2, 2, 2, 2, 1, 1, 2, 2, 1, 1]
    (decision,) = [r for r in recs if r["kind"] == "threads"]
    assert (
        decision["step"] == 10 and decision["threads"] in (1, 2) and set(decision["median_s"]) == {"1", "2"}
    )
    assert np.isfinite(list(decision["median_s"].values())).all()
    # a fixed count or one core: no measurement
    assert toy_trainer(toy_config(threads=1), tmp_path / "b").thread_chooser is None
    monkeypatch.setattr(trainer_mod, "max_threads", lambda: 1)
    assert toy_trainer(toy_config(), tmp_path / "c").thread_chooser is None


def test_passive_openmp_keeps_what_the_caller_set():
    env = {"OMP_WAIT_POLICY": "ACTIVE"}
    assert th.passive_openmp(env) == {"KMP_BLOCKTIME": "0"}
    assert env == {"OMP_WAIT_POLICY": "ACTIVE", "KMP_BLOCKTIME": "0"}


_TORCH_IMPORT_PROBE = """
import importlib.abc, os, sys
seen = []
class Probe(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch" and not seen:
            seen.append(os.environ.get("OMP_WAIT_POLICY"))
        return None
sys.meta_path.insert(0, Probe())
from sempose.cli import main
try:
    main([sys.argv[1], "--help"])  # demo's imports torch (its defaults), train's does not
except SystemExit:
    pass
import torch
print("OMP_WAIT_POLICY when torch loaded:", seen)
"""


@pytest.mark.parametrize(("command", "policy"), [("train", "PASSIVE"), ("demo", "PASSIVE"), ("eval", None)])
def test_the_cli_sets_passive_waiting_before_torch_loads(command, policy):
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "KMP_BLOCKTIME")}
    cmd = [sys.executable, "-c", _TORCH_IMPORT_PROBE, command]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300).stdout
    assert f"OMP_WAIT_POLICY when torch loaded: [{policy!r}]" in out, out[-2000:]
