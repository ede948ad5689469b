"""The demo on a busy machine: the pacer re-plans from the measured speed and ends within the
budget, the load monitor measures what others took, the report and ``sempose info`` agree on the
planned and made steps, and the learning curve comes from a held-out training scene."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from sempose.cli import main
from sempose.demo import DemoConfig, train_config_dict
from sempose.demo.config import held_out_scene, scene_size
from sempose.demo.load import LoadMonitor, describe, process_started, read_machine, read_tree
from sempose.demo.planning import Pacer, step_counts
from sempose.demo.run import training_lines
from sempose.demo.stages import validation_source


class FakeTrainer:
    def __init__(self) -> None:
        self.step = 0
        self.stop = False
        self.validate = False

    def request_stop(self) -> None:
        self.stop = True

    def request_validation(self) -> None:
        self.validate = True


def simulate(pacer: Pacer, clock: list[float], step_s, val_s, steps_max: int = 100000):
    """Runs fake steps until the pacer stops them: ``step_s(t)`` / ``val_s(t)`` seconds at time t.
    Returns (the validations' times, the time the final validation + checkpoint end)."""
    tr = FakeTrainer()
    vals = []
    while not tr.stop and tr.step < steps_max:
        dt = step_s(clock[0])
        clock[0] += dt
        tr.step += 1
        pacer(tr, dt)
        if tr.validate:
            tr.validate = False
            v = val_s(clock[0])
            clock[0] += v
            pacer.validated(v)
            vals.append(clock[0])
    clock[0] += val_s(clock[0]) + 1.0  # the trainer's last validation and latest.pt
    return tr, vals, clock[0]


def tail(val_s: float, images: int) -> float:
    return 20.0 + 3.0 * val_s  # stands for prediction + evaluation: slower where validation is


def test_pacer_ends_the_chain_at_its_deadline_on_an_idle_machine():
    clock = [0.0]
    p = Pacer(deadline=1000.0, t_start=0.0, tail_s=tail, val_points=5, step_bound=10**6, step_s=1.0,
              val_s=10.0, val_images=24, clock=lambda: clock[0])  # fmt: skip
    tr, vals, end = simulate(p, clock, lambda t: 1.0, lambda t: 10.0)
    chain_end = end + tail(10.0, 24)
    assert 1000.0 - 2.0 <= chain_end <= 1000.0  # within a step of the deadline, never past it
    # 4 validations during the run at even shares of it (the 5th is the trainer's at the stop)
    stop_at = 1000.0 - tail(10.0, 24) - 10.0 - 1.0
    assert len(vals) == 4
    for k, t in enumerate(vals, 1):
        assert abs((t - 10.0) - k / 5 * stop_at) <= 1.0 + 1e-9
    assert p.replans[0]["expected_steps"] == pytest.approx(stop_at - 4 * 10.0, abs=2)


def test_pacer_replans_when_the_machine_gets_busy():
    clock = [0.0]
    p = Pacer(deadline=900.0, t_start=0.0, tail_s=tail, val_points=10, step_bound=10**6, step_s=0.7,
              val_s=8.0, val_images=24, clock=lambda: clock[0])  # fmt: skip

    # from minute 3 another process: 2.3 s per step, stalls of 20 s, validations 2.5x as long
    def step_s(t: float) -> float:
        if t < 180.0:
            return 0.7
        return 20.0 if int(t) % 97 == 0 else 2.3

    def val_s(t: float) -> float:
        return 8.0 if t < 180.0 else 20.0

    tr, vals, end = simulate(p, clock, step_s, val_s)
    chain_end = end + tail(20.0, 24)
    assert chain_end <= 900.0 and chain_end >= 900.0 - 25.0  # stopped in time, within one stall
    planned = p.replans[0]["expected_steps"]
    assert tr.step < 0.5 * planned  # far fewer steps than the idle plan ...
    assert p.replans[-1]["expected_steps"] == pytest.approx(tr.step, rel=0.15)  # ... and it knew
    assert len(vals) == 9 and all(b > a for a, b in zip(vals, vals[1:], strict=False))


def test_pacer_keeps_a_stall_in_hand():
    """Every fifth step stalls for 12 s: whatever the phase of the stalls at the end, the run
    stops in time (the next step is estimated as the slowest of the last ones, not the median)."""

    def run(deadline: float) -> float:
        clock = [0.0]
        p = Pacer(deadline=deadline, t_start=0.0, tail_s=tail, val_points=3, step_bound=10**6,
                  step_s=1.0, val_s=5.0, val_images=24, clock=lambda: clock[0])  # fmt: skip
        n = [0]

        def step_s(t: float) -> float:
            n[0] += 1
            return 12.0 if n[0] % 5 == 0 else 1.0

        return simulate(p, clock, step_s, lambda t: 5.0)[2] + tail(5.0, 24)

    for shift in range(12):
        assert run(600.0 + shift) <= 600.0 + shift, shift


def test_pacer_with_a_step_bound_validates_by_steps():
    clock = [0.0]
    p = Pacer(deadline=1e6, t_start=0.0, tail_s=tail, val_points=2, step_bound=4, step_s=1.0,
              val_s=1.0, val_images=2, clock=lambda: clock[0])  # fmt: skip
    tr = FakeTrainer()
    asked = []
    for _ in range(4):
        clock[0] += 1.0
        tr.step += 1
        p(tr, 1.0)
        asked.append(tr.validate)
        tr.validate = False
    assert asked == [False, True, False, False] and not tr.stop  # step 4 is the trainer's last
    assert p.progress() == 1.0


# ---------------------------------------------------------------------------------------------
# load


def test_load_monitor_counts_the_cores_others_used():
    t = [0.0]
    own = [0.0]
    busy = [0.0]

    def tick(others: float, mine: float) -> None:
        t[0] += 5.0
        busy[0] += 5.0 * (others + mine)
        own[0] += 5.0 * mine

    mon = LoadMonitor(machine=lambda: (busy[0], 0.0), tree=lambda: own[0], loadavg=lambda: (2.5, 0, 0),
                      clock=lambda: t[0], cores=2)  # fmt: skip
    mon.set_stage("data")
    for _ in range(4):
        tick(0.0, 1.9)
        mon.sample()
    mon.set_stage("train")
    for _ in range(6):
        tick(1.0, 1.0)
        mon.sample()
    s = mon.summary()
    assert s["data"]["others_cores"] == 0.0 and s["data"]["busy"] is False and s["data"]["seconds"] == 20.0
    assert s["train"]["others_cores"] == 1.0 and s["train"]["own_cores"] == 1.0 and s["train"]["busy"]
    assert describe(s["train"]).startswith("busy: other processes used 1.00 of 2 cores, the demo 1.00")
    assert describe(s["data"]).startswith("idle")
    assert describe(None) == "not measured"


def test_proc_readers_parse_stat_files(tmp_path):
    import os

    hz = os.sysconf("SC_CLK_TCK")
    (tmp_path / "stat").write_text("cpu  100 20 50 1000 7 3 2 40 0 0\ncpu0 1 2 3\nbtime 1000\n")
    busy, steal = read_machine(tmp_path)
    assert busy == pytest.approx(175 / hz) and steal == pytest.approx(40 / hz)
    fields = "S {ppid} 1 1 0 -1 0 0 0 0 0 {u} {s} {cu} {cs} 20 0 1 0 4200 9 9"
    for pid, ppid, name, u in (
        (50, 1, "python (demo) x", 300),
        (51, 50, "pt_worker", 100),
        (52, 1, "other", 999),
    ):
        (tmp_path / str(pid)).mkdir()
        (tmp_path / str(pid) / "stat").write_text(
            f"{pid} ({name}) " + fields.format(ppid=ppid, u=u, s=10, cu=5, cs=5)
        )
    (tmp_path / "self").mkdir()  # not a pid
    assert read_tree(50, tmp_path) == pytest.approx((300 + 10 + 5 + 5 + 100 + 10) / hz)
    assert read_machine(tmp_path / "missing") is None and read_tree(99, tmp_path) is None
    assert process_started(50, tmp_path) == pytest.approx(1000 + 4200 / hz)  # btime + starttime
    assert process_started(99, tmp_path) is None


# ---------------------------------------------------------------------------------------------
# the report and sempose info agree


@pytest.fixture
def demo_folder(tmp_path):
    from sempose import checkpoint as ckpt_io
    from sempose.model import load_config
    from sempose.model.sempose import SEMPoseNet
    from support.tiny import BASE_CONFIG, tiny_model

    cfg = load_config(BASE_CONFIG, tiny_model())
    train = tmp_path / "demo" / "train"
    # a wall-clock run: its step bound (schedule.iterations) is 3x the timing run's plan
    ckpt_io.save_atomic(
        {"format": "sempose-checkpoint", "version": 1, "model_config": cfg.to_dict(), "obj_ids": [1, 2, 3],
         "config": {"data": {"root": str(tmp_path / "gone")},
                    "schedule": {"iterations": 3375, "batch_size": 8}},
         "model": SEMPoseNet(cfg).state_dict(), "step": 351, "epoch": 0, "metrics": {}},
        train / "latest.pt",
    )  # fmt: skip
    plan = {"iterations": 1125, "val_every": 113, "step": 351, "status": "time_limit",
            "replans": [{"minute": 0.0, "step": 1, "s_per_step": 0.66, "expected_steps": 1125},
                        {"minute": 3.1, "step": 250, "s_per_step": 2.3, "expected_steps": 360}],
            "base": {"model": "sempose-r18-cpu", "schedule": {"batch_size": 8, "threads": None}},
            "threads": 1, "thread_decisions": [{"kind": "threads", "threads": 1, "why": "slower",
                                                "median_s": {"2": 3.1, "1": 2.2}}],
            "validation": "held-out training scene 39 of train_pbr"}  # fmt: skip
    (train / "plan.json").write_text(json.dumps(plan))
    return tmp_path / "demo", plan


def test_report_and_info_agree_on_planned_and_made_steps(demo_folder, capsys):
    out, plan = demo_folder
    load = {"train": {"seconds": 600.0, "load_mean": 2.9, "load_max": 3.4, "others_cores": 0.95,
                      "steal_cores": 0.0, "own_cores": 1.0, "cores": 2, "busy": True}}  # fmt: skip
    lines = training_lines(plan, out / "train", load)
    made, planned = map(int, re.match(r"(\d+) of batch 8, (\d+) planned", lines["training steps"]).groups())
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["step"], info["planned_steps"]) == (made, planned) == (351, 1125)
    assert info["step_bound"] == 3375
    assert main(["info", str(out)]) == 0
    assert "351 steps of 1125 planned" in capsys.readouterr().out
    # the report says the machine was busy, and how busy
    assert (
        "re-planned to 360" in lines["training steps"] and "machine was busy: 31%" in lines["training steps"]
    )
    assert lines["machine load (training)"].startswith("busy: other processes used 0.95 of 2 cores")
    assert lines["torch threads (training)"].startswith("1 (chosen by measurement")
    assert step_counts(out / "train") == {
        "planned": 1125,
        "made": 351,
        "expected": 360,
        "status": "time_limit",
    }
    assert step_counts(out) is None


# ---------------------------------------------------------------------------------------------
# the learning curve: a held-out training scene


def test_demo_validates_on_the_last_training_scene(tmp_path):
    cfg = DemoConfig(out=tmp_path)
    assert scene_size(4000) == 100 and held_out_scene(cfg) == 39
    d = train_config_dict(cfg, tmp_path / "data")
    v = d["data"]["val"]
    assert v["split"] == "train_pbr" and v["scenes"] == [39] and v["select_best"] is False
    assert d["data"]["train"] == [{"split": "train_pbr", "ratio": 1.0, "root": None}]
    assert validation_source(d).startswith("held-out training scene 39 of train_pbr")
    # tiny test settings: scenes of one image, the last one held out
    small = DemoConfig(out=tmp_path, train_images=6)
    assert held_out_scene(small) == 5 and train_config_dict(small, tmp_path)["data"]["val"]["scenes"] == [5]
    # a single training scene: nothing to hold out, the curve is drawn on the test split and says so
    one = DemoConfig(out=tmp_path, train_images=6, images_per_scene=10)
    assert held_out_scene(one) is None
    d1 = train_config_dict(one, tmp_path)
    assert d1["data"]["val"]["split"] == "test" and d1["data"]["val"]["scenes"] is None
    assert "single scene" in validation_source(d1)
    # an explicit choice wins
    d2 = train_config_dict(DemoConfig(out=tmp_path, overrides=["data.val.scenes=[3]"]), tmp_path)
    assert d2["data"]["val"]["scenes"] == [3]


def test_the_held_out_scene_never_reaches_training(tmp_path):
    from sempose.demo.stages import make_data
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer
    from support.tiny import TINY_MODEL, set_args

    cfg = DemoConfig(out=tmp_path, train_images=6, test_images=2, objects=3, objects_per_image=(1, 2),
                     workers=1, progress=False,
                     overrides=["data.num_workers=0", "schedule.threads=1", "schedule.batch_size=2",
                                *set_args(TINY_MODEL)])  # fmt: skip
    root = tmp_path / "data"
    make_data(cfg, root, workers=1)
    tr = build_trainer(config_from_dict(train_config_dict(cfg, root)), tmp_path / "run", progress=False)
    (split,) = tr.dataset.splits
    assert {s for s, _ in tr.validate_fn.image_ids} == {5}
    assert {s for s, _ in split.image_ids} == {0, 1, 2, 3, 4} and len(tr.dataset) == 5
    assert Path(root, "train_pbr", "000005").is_dir()
