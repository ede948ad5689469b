"""``sempose demo`` end to end on a tiny budget: a few synthetic images, a few training steps, the
report files with the table, and a rerun that reuses every stage."""

from __future__ import annotations

import json
import re

import pytest

from sempose.cli import main
from sempose.demo import DemoConfig, plan_steps, run_demo
from support.tiny import NARROW, set_args

TINY = [
    "schedule.batch_size=2",
    "schedule.log_every=1",
    "data.num_workers=0",
    "data.val.max_images=2",
    *set_args(NARROW),
]


def tiny_config(out) -> DemoConfig:
    return DemoConfig(
        out=out,
        minutes=10.0,  # generous: max_steps caps the run, so a slow machine cannot shrink the plan
        train_images=6,
        test_images=3,
        objects=3,
        objects_per_image=(1, 2),
        workers=1,
        val_points=2,
        probe_steps=3,
        max_steps=4,
        overrides=list(TINY),
        progress=False,
        overlay_images=2,
    )


# slow: the tests that read this run, ``sempose demo`` end to end (synth, preprocess, probe,
# train, predict, eval, report)
@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    return out, run_demo(tiny_config(out))


@pytest.mark.slow
def test_demo_writes_report_with_table(demo_run):
    out, res = demo_run
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for text in (md, html.replace("&#8209;", "-")):  # HTML headers: non-breaking hyphens
        for col in ("ADD(-S) 0.1d", "AUC ADD-S", "AUC ADD(-S)", "AR_MSSD", "te mean (cm)", "re mean (°)",
                    "ALL", "MEAN"):  # fmt: skip
            assert col in text
        assert "Quality targets" in text and "This run" in text and "For reference" in text
    # the evaluator scored every target of the held-out split written by the generator
    targets = json.loads((out / "data" / "test_targets_bop19.json").read_text())
    assert res.metrics["counts"]["targets"] == sum(t["inst_count"] for t in targets) > 0
    assert res.metrics["split"] == "test"
    # report images: relative links that exist; HTML embeds them
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert {"eval/curve_add.png", "eval/curve_mssd_mspd.png", "training.png", "overlays.png"} <= set(links)
    for fact in ("sempose", "git commit", "torch", "date"):  # what made the report
        assert f"| {fact} |" in md and f"<th>{fact}</th>" in html
    assert all((out / link).is_file() for link in links)
    # the overlay grid of the markdown is shown as separate tiles in the HTML (GT + estimates)
    tiles = sorted((out / "report_overlays").glob("*.png"))
    assert len(tiles) == 2
    assert html.count("src='data:image/png;base64,") == len(links) - 1 + len(tiles)
    assert "ALL" in res.table and len(res.checks) == 2


@pytest.mark.slow
def test_demo_training_follows_the_plan(demo_run):
    out, res = demo_run
    plan = json.loads((out / "train" / "plan.json").read_text())
    assert plan["iterations"] == 4 and plan["val_every"] == 2  # max_steps caps the budget's steps
    assert plan["probe"]["step_s"] > 0 and plan["status"] == "finished"
    recs = [json.loads(x) for x in (out / "train" / "metrics.jsonl").read_text().splitlines()]
    vals = [r for r in recs if r["kind"] == "val"]
    assert [r["step"] for r in vals] == [2, 4]
    assert all(r["minutes"] > 0 for r in vals)
    assert vals[0]["minutes"] <= vals[1]["minutes"]
    assert max(r["step"] for r in recs if r["kind"] == "train") == 4
    state = json.loads((out / "demo_state.json").read_text())
    assert set(state) >= {"data", "preprocess", "train", "predict", "eval", "chain"}
    # the learning curve: the held-out last training scene (6 scenes of one image), not the test split
    assert plan["validation"].startswith("held-out training scene 5 of train_pbr")
    val = plan["base"]["data"]["val"]
    assert val["split"] == "train_pbr" and val["scenes"] == [5]
    assert all(r["val_images"] == 1 for r in vals)
    assert set(state["chain"]["load"]) >= {"data", "train", "predict"}


@pytest.mark.slow
def test_demo_report_and_info_agree_on_the_steps(demo_run, capsys):
    out, _ = demo_run
    md = (out / "report.md").read_text()
    made, planned = map(int, re.search(r"\| training steps \| (\d+) of batch 2, (\d+) planned", md).groups())
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["step"], info["planned_steps"]) == (made, planned)
    assert "| machine load (training) |" in md and "held-out training scene 5" in md


@pytest.mark.slow
def test_demo_rerun_reuses_everything(demo_run, capsys):
    out, _ = demo_run
    ckpt = out / "train" / "latest.pt"
    csv = out / "predict" / "sempose_demo-test.csv"
    stamps = (
        ckpt.stat().st_mtime_ns,
        csv.stat().st_mtime_ns,
        (out / "eval" / "metrics.json").stat().st_mtime_ns,
    )
    args = ["demo", "--out", str(out), "--minutes", "2", "--train-images", "6", "--test-images", "3",
            "--object-ids", "1-3", "--objects-per-image", "1-2", "--workers", "1",
            "--no-progress"]  # fmt: skip
    for o in TINY:
        args += ["--set", o]
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "ALL" in printed.out and "MEAN" in printed.out and "report:" in printed.out
    assert re.search(r"ADD\(-S\) recall at 0\.1 d .*(PASS|FAIL)", printed.out)
    assert "reusing" in printed.err
    after = (
        ckpt.stat().st_mtime_ns,
        csv.stat().st_mtime_ns,
        (out / "eval" / "metrics.json").stat().st_mtime_ns,
    )
    assert after == stamps


@pytest.mark.slow
def test_demo_retrains_when_the_data_settings_change(demo_run, capsys):
    """New generator settings regenerate the data under the same root; the model of the old data
    must then be trained again, not resumed or reused (runs after the reuse test: it changes the run)."""
    import dataclasses

    out, _ = demo_run
    ckpt = out / "train" / "latest.pt"
    before = ckpt.stat().st_mtime_ns
    cfg = dataclasses.replace(tiny_config(out), depth_mm=(500.0, 800.0))
    res = run_demo(cfg)
    err = capsys.readouterr().err
    assert "regenerating" in err and "train: settings changed, training again" in err
    assert ckpt.stat().st_mtime_ns != before
    plan = json.loads((out / "train" / "plan.json").read_text())
    assert plan["data"]["depth_mm"] == [500.0, 800.0] and res.metrics["counts"]["targets"] > 0


def test_plan_steps_fills_the_budget():
    p = plan_steps(600.0, step_s=1.5, val_s=20.0, val_points=5, ckpt_every=100)
    # 0.97 x 600 s - 5 x 20 s of validation = 482 s at 1.502 s per step
    assert p["iterations"] == int((0.97 * 600 - 100) / 1.502)
    assert p["val_every"] == -(-p["iterations"] // 5)
    assert plan_steps(10.0, 5.0, 20.0, 3, 0)["iterations"] == 3  # never fewer steps than validations


def test_demo_rejects_a_foreign_data_folder(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "mine.txt").write_text("x")
    with pytest.raises(ValueError, match="not written by sempose demo"):
        run_demo(tiny_config(tmp_path))


def test_wall_clock_scheduler_follows_elapsed_time(monkeypatch):
    import torch

    import sempose.demo.planning as demo

    now = [1000.0]
    monkeypatch.setattr(demo.time, "time", lambda: now[0])
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=0.123)
    optim = {"lr": 2e-3, "div_factor": 25.0, "final_div_factor": 1e4, "warmup_frac": 0.1}
    sched = demo.wall_clock_scheduler(opt, optim, budget_s=100.0, t0=1000.0)

    def lr_at(t: float) -> float:
        now[0] = 1000.0 + t
        sched.step()
        return opt.param_groups[0]["lr"]

    assert lr_at(0.0) == pytest.approx(2e-3 / 25)
    assert lr_at(5.0) == pytest.approx(2e-3 / 25 + (2e-3 - 2e-3 / 25) * 0.5)  # half the warm-up
    assert lr_at(10.0) == pytest.approx(2e-3)  # peak at the end of the warm-up
    end = 2e-3 / 25 / 1e4
    assert lr_at(55.0) == pytest.approx(2e-3 - (2e-3 - end) * 0.5)  # linear decay in time
    assert lr_at(100.0) == pytest.approx(end)
    assert lr_at(500.0) == pytest.approx(end)  # stays at the end after the budget
    assert sched.state_dict()["lr_lambdas"] == [None]  # nothing unpicklable in checkpoints
