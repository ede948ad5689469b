"""benchmarks/ablation.py (the ablation table) and benchmarks/bench_objects.py (run time against
the number of objects): the table's statistics against numpy, and tiny end-to-end runs of both
scripts (resumability of the ablation runner, exact detection counts of both pipelines)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _run(row: str, seed: int, auc: float, te: float) -> dict:
    return {
        "row": row,
        "seed": seed,
        "steps": 100 + seed,
        "cpu_min": 2.0,
        "wall_min_train": 5.0,
        "s_per_step_cpu": 0.6,
        "overall": {
            "auc_adds_vocap": auc,
            "auc_add_or_adds_vocap": auc - 10,
            "mean_translation_error_cm": te,
            "mean_rotation_error_deg": 50.0 + seed,
            "add_or_adds_recall_0.1d": auc / 4,
        },
        "curve": [{"step": 50, "cpu_min": 1.0, "auc_adds_vocap": auc / 2}],
    }


def test_summary_mean_spread_delta_and_verdict_match_numpy():
    ab = load("ablation")
    runs = {
        "A0": [(0, 50.0, 4.0), (1, 54.0, 5.0)],
        "B0": [(0, 40.0, 6.0), (1, 42.0, 7.0)],  # clearly worse on both: beyond the spread
        "C1": [(0, 56.0, 4.2), (1, 49.0, 4.8), (2, 54.0, 4.5)],  # within the spread
        # |delta| 2 exceeds the row's own half-range (0.5) but not the sum with A0's (2): overlap
        "C2": [(0, 53.5, 5.6), (1, 54.5, 5.4)],
    }
    results = [_run(row, s, a, t) for row, rs in runs.items() for s, a, t in rs]
    summary = ab.summarize(results)
    assert list(summary) == ["A0", "B0", "C1", "C2"]  # the paper's row order
    for row, rs in runs.items():
        for col, idx in (("auc_adds_vocap", 1), ("mean_translation_error_cm", 2)):
            v = np.array([r[idx] for r in rs])
            base = np.array([r[idx] for r in runs["A0"]])
            c = summary[row]["columns"][col]
            assert c["mean"] == pytest.approx(v.mean())
            assert c["spread"] == pytest.approx(np.ptp(v) / 2)
            if row == "A0":
                assert c["delta"] is None
                continue
            assert c["delta"] == pytest.approx(v.mean() - base.mean())
            # the seed ranges do not overlap <=> |delta| > sum of the half-ranges
            disjoint = v.max() < base.min() or v.min() > base.max()
            assert c["exceeds"] == disjoint
    b0 = summary["B0"]["columns"]
    assert b0["auc_adds_vocap"]["paper_way"] is True  # lower AUC: the paper's direction
    assert b0["mean_translation_error_cm"]["paper_way"] is True  # higher error: the paper's direction
    assert summary["C1"]["columns"]["auc_adds_vocap"]["paper_way"] is False  # 53 > 52: against the paper
    assert summary["C2"]["columns"]["auc_adds_vocap"]["exceeds"] is False
    assert summary["C2"]["columns"]["mean_translation_error_cm"]["exceeds"] is True  # [5.4, 5.6] vs [4, 5]
    md = ab.markdown(summary, results, {"command": "x", "cpu_minutes": 2, "machine": "m", "data_desc": "d",
                                        "test_images": 3})  # fmt: skip
    table = [ln for ln in md.splitlines() if ln.startswith("| B0")][0]
    assert "41.0 ± 1.0" in table and "85.7" in table and "**-11.0** ✓" in table
    assert sum(ln.startswith("| C1 | ") for ln in md.splitlines()) == 3  # every run listed
    # the README's short table: verdict per row, and a one-seed row is never called "within"
    results.append(_run("E0", 0, 30.0, 9.0))
    short = {ln.split(" | ")[0][2:]: ln for ln in ab.short_table(ab.summarize(results)).splitlines()[2:]}
    assert list(short) == ["A0", "B0", "C1", "C2", "E0"]
    assert "41.0 ± 1.0 (85.7)" in short["B0"]
    assert "**-11.0** (beyond the spread, the paper's way)" in short["B0"]
    assert short["C1"].endswith("+1.0 (within the spread) |") and short["E0"].endswith("-22.0 (1 seed) |")


def test_fill_block_replaces_only_between_markers(tmp_path):
    ab = load("ablation")
    page = tmp_path / "README.md"
    page.write_text("# T\n\nbefore\n<!-- ABLATION_SHORT -->\nold\ntable\n<!-- /ABLATION_SHORT -->\nafter\n")
    assert ab.fill_block(page, "ABLATION_SHORT", "| new |")
    want = "# T\n\nbefore\n<!-- ABLATION_SHORT -->\n| new |\n<!-- /ABLATION_SHORT -->\nafter\n"
    assert page.read_text() == want
    assert not ab.fill_block(page, "TABLE", "x")  # no such markers: untouched
    assert not ab.fill_block(tmp_path / "missing.md", "TABLE", "x")


# slow: the ablation runner end to end: generation, a training subprocess, evaluation, plots
@pytest.mark.slow
def test_ablation_runner_end_to_end_and_reuses_finished_runs(tmp_path, capsys):
    """Tiny data and 2 steps: the runner trains, evaluates and writes ablation.json/md; a rerun
    reuses the finished run instead of training again."""
    ab = load("ablation")
    args = ["--out", str(tmp_path / "abl"), "--train-images", "8", "--test-images", "2", "--rows", "A0",
            "--seeds", "1", "--max-steps", "2", "--val-points", "1", "--workers", "1",
            "--docs", str(tmp_path / "docs")]  # fmt: skip
    assert ab.main(args) == 0
    data = json.loads((tmp_path / "abl" / "ablation.json").read_text())
    (run,) = data["runs"]
    assert run["row"] == "A0" and run["seed"] == 0 and run["steps"] == 2 and run["status"] == "finished"
    assert 0.0 <= run["overall"]["auc_adds_vocap"] <= 100.0
    assert run["config"]["model_overrides"]["ablations"] == []
    assert run["curve"] and run["curve"][-1]["step"] == 2
    assert (tmp_path / "docs" / "ablation_table.md").read_text().count("| A0 (full SEMPose) |") == 1
    assert (tmp_path / "docs" / "ablation_curves.png").stat().st_size > 1000
    result = tmp_path / "abl" / "runs" / "A0-s0" / "result.json"
    mtime = result.stat().st_mtime_ns
    capsys.readouterr()
    assert ab.main(args) == 0
    assert "reusing" in capsys.readouterr().err
    assert result.stat().st_mtime_ns == mtime
    # the assignment analysis (docs/ablation.md, E0) on the same data: every positive is counted
    # once, and the three assigners see the same GTs
    res = load("ablation_analysis").analyze(tmp_path / "abl" / "data", 3)
    for per in res["bins"].values():
        assert len({v["gts"] for v in per.values()}) == 1
        for v in per.values():
            if v["gts"]:
                total = v["on_own_visible"] + v["on_other_object"] + v["on_background"]
                assert total == pytest.approx(1.0, abs=2e-3)
    assert 0.0 <= res["jaccard_positive_sets"] <= 1.0


def test_bench_objects_tiny_gives_exact_counts_and_writes_table(tmp_path, capsys):
    bo = load("bench_objects")
    out = tmp_path / "bo"
    rc = bo.main(["--model", "sempose-r18-cpu", "--size", "96", "72", "--objects", "1,3", "--repeats", "1",
                  "--crop", "32", "--out", str(out)])  # fmt: skip
    assert rc == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["benchmark"] == "objects" and last["figures"][0]["target"] == "<= 1.1"
    data = json.loads((out / "bench_objects.json").read_text())
    assert set(data["seconds"]) == {"sempose", "two_stage"} and set(data["seconds"]["sempose"]) == {"1", "3"}
    md = (out / "bench_objects.md").read_text()
    assert "| **ratio 3/1** |" in md
    assert (out / "bench_objects.png").stat().st_size > 1000


def test_injected_objects_come_out_of_sempose_postprocessing_one_each():
    """The benchmark's N objects are N separate detections of SEMPose's own post-processing."""
    import torch

    bo = load("bench_objects")
    from sempose.model import build_model

    model = build_model("sempose-r18-cpu", input_size=[96, 72]).eval()
    K = torch.tensor([[100.0, 0, 48], [0, 100.0, 36], [0, 0, 1]])
    with torch.inference_mode():
        out = dict(model(torch.rand(1, 3, 72, 96)))
        for n in (1, 5):
            out.update(bo.object_outputs(out, n))
            dets = model.postprocess(out, K)[0]
            assert len(dets["scores"]) == n
            assert len(torch.unique(dets["boxes"], dim=0)) == n
    with pytest.raises(SystemExit, match="too small"):
        bo.object_cells(4, 4, 5)


def test_control_run_changes_only_the_rotation_loss(tmp_path):
    """The A0g control (A0 with the paper's geodesic loss) differs from A0 in that one key."""
    ab = load("ablation")
    (tmp_path / "train_pbr" / "000000").mkdir(parents=True)
    (tmp_path / "train_pbr" / "000001").mkdir()
    a0 = ab.run_spec("A0", 0, tmp_path, 7.0, 4, None)["config"]
    ctl = ab.run_spec("A0g", 0, tmp_path, 7.0, 4, None)["config"]
    assert a0["model_overrides"]["loss"]["rotation_loss"] == "chordal"
    assert ctl["model_overrides"]["loss"]["rotation_loss"] == "geodesic"
    ctl["model_overrides"]["loss"]["rotation_loss"] = "chordal"
    assert ctl == a0
    # the learning curves use the last training scene, held out of training
    assert a0["data"]["val"]["split"] == "train_pbr" and a0["data"]["val"]["scenes"] == [1]
    with pytest.raises(SystemExit):
        ab.main(["--rows", "A0x", "--out", str(tmp_path / "o")])  # unknown rows: a usage error
