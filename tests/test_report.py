"""report.md / report.html writer (sempose.demo.report) on a real evaluator output of a tiny dataset."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from sempose.data.results import Results
from sempose.demo.report import (
    DEMO_TARGETS,
    Target,
    learning_curve,
    overlay_grid,
    results_table,
    target_checks,
    text_table,
    write_report,
)
from sempose.errors import InvalidInputError
from sempose.evaluation import evaluate
from sempose.evaluation import write_report as write_eval_report


@pytest.fixture
def evaluated(tiny_bop, tmp_path):
    """Evaluator metrics + curve PNGs for estimates = GT moved by 0 mm (half) or 40 mm (half)."""
    records = []
    for n, ((sid, im), gts) in enumerate(sorted(tiny_bop.gt.items())):
        for j, g in enumerate(gts):
            shift = 0.0 if (n + j) % 2 == 0 else 40.0
            records.append(
                {"scene_id": sid, "im_id": im, "obj_id": g["obj_id"], "score": 0.9 - 0.01 * j,
                 "R": g["R"], "t": g["t"] + [shift, 0.0, 0.0], "time": 0.05}
            )  # fmt: skip
    res = evaluate(tiny_bop.root, Results.from_records(records), "test", progress=False)
    paths = write_eval_report(res, tmp_path / "eval")
    return res.metrics, paths


def history() -> list[dict]:
    recs = []
    for step in range(10, 101, 10):
        recs.append({"kind": "train", "step": step, "loss": 5.0 / step, "loss_cls": 2.0 / step, "lr": 1e-3})
        if step % 50 == 0:
            recs.append(
                {"kind": "val", "step": step, "minutes": step / 20.0,
                 "add_or_adds_recall_0.1d": step / 2.0, "auc_adds_vocap": 30.0 + step / 3.0}
            )  # fmt: skip
    return recs


def overlays(tmp_path: Path, n: int = 3) -> list[Path]:
    out = []
    rng = np.random.default_rng(1)
    for i in range(n):
        p = tmp_path / f"ov{i}.png"
        cv2.imwrite(str(p), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8))
        out.append(p)
    return out


def test_table_has_the_paper_columns_and_the_evaluator_values(evaluated):
    metrics, _ = evaluated
    header, rows = results_table(metrics)
    assert header[:6] == ["object", "targets", "ADD(-S) 0.1d", "AUC ADD-S", "AUC ADD(-S)", "AR_MSSD"]
    assert {"AR_MSPD", "te mean (cm)", "te median (cm)", "re mean (°)", "re median (°)"} <= set(header)
    assert [r[0] for r in rows[-2:]] == ["ALL", "MEAN"]
    assert len(rows) == len(metrics["per_object"]) + 2
    all_row = dict(zip(header, rows[-2], strict=True))
    ov = metrics["overall"]
    assert all_row["ADD(-S) 0.1d"] == f"{ov['add_or_adds_recall_0.1d']:.1f}"
    assert all_row["AUC ADD-S"] == f"{ov['auc_adds_vocap']:.1f}"
    assert all_row["targets"] == str(ov["targets"])
    # half the estimates are exact, half 40 mm off (more than 0.1 d of these small objects)
    assert 0.0 < ov["add_or_adds_recall_0.1d"] < 100.0
    sym_rows = [r[0] for r in rows[:-2] if r[0].endswith("(sym)")]
    assert len(sym_rows) == sum(1 for p in metrics["per_object"].values() if p["symmetric"])
    txt = text_table(header, rows)
    assert txt.splitlines()[0].startswith("object") and "ALL" in txt and "MEAN" in txt


def test_target_checks_do_not_round_up():
    m = {"overall": {"add_or_adds_recall_0.1d": 49.96, "auc_adds_vocap": 70.0}}
    (t1, v1, ok1), (t2, v2, ok2) = target_checks(m, DEMO_TARGETS)
    assert (v1, ok1) == (49.96, False)
    assert (v2, ok2) == (70.0, True)
    assert target_checks({"overall": {}}, [Target("x", "nope", 1.0)])[0][1:] == (None, False)


def test_write_report_md_and_self_contained_html(evaluated, tmp_path):
    metrics, eval_paths = evaluated
    figs = {"Accuracy–threshold curves": eval_paths["curve_add.png"]}
    out = tmp_path / "report"
    paths = write_report(
        out, metrics, history(), figs, overlays(tmp_path), info={"train minutes": 12.5, "steps": 100},
        title="Demo", overlay_labels=["a", "b", "c"],
    )  # fmt: skip
    md = paths["md"].read_text()
    html_text = paths["html"].read_text()
    assert paths["md"] == out / "report.md" and paths["html"] == out / "report.html"
    # the table, the target verdicts and the learning curve are in both files
    for text in (md, html_text.replace("&#8209;", "-")):  # HTML headers: non-breaking hyphens
        assert "ADD(-S) 0.1d" in text and "AUC ADD-S" in text and "ALL" in text and "MEAN" in text
        assert f"{metrics['overall']['add_or_adds_recall_0.1d']:.1f}" in text
        assert "PASS" in text or "FAIL" in text
        assert "12.5" in text
    assert "| 2.5 | 50 | 25.0 | 46.7 |" in md and "| 5.0 | 100 | 50.0 | 63.3 |" in md
    # markdown links are relative and resolve to the files
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(links) == 3  # curves, training, overlay grid
    for link in links:
        assert not Path(link).is_absolute()
        assert (out / link).is_file()
    # HTML embeds every image; nothing is loaded from elsewhere
    srcs = re.findall(r"src='([^']+)'", html_text)
    # curves, training and the 3 overlays as separate tiles
    assert len(srcs) == 5 and all(s.startswith("data:image/png;base64,") for s in srcs)
    decoded = [base64.b64decode(s.split(",", 1)[1]) for s in srcs]
    assert eval_paths["curve_add.png"].read_bytes() in decoded
    assert all(d[:8] == b"\x89PNG\r\n\x1a\n" for d in decoded)
    assert paths["training"].is_file() and paths["overlays"].is_file()
    # atomic writes leave no temporary files
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_html_escapes_text(evaluated, tmp_path):
    metrics, _ = evaluated
    paths = write_report(tmp_path / "r", metrics, info={"<script>": "a & b"}, title="x<y")
    text = paths["html"].read_text()
    assert "<script>" not in text and "&lt;script&gt;" in text and "a &amp; b" in text


def test_overlay_grid_layout_and_content(tmp_path):
    imgs = overlays(tmp_path, 3)
    path = overlay_grid(imgs, tmp_path / "grid.png", cols=2, cell_width=100)
    grid = cv2.imread(str(path))
    cell_h = round(48 * 100 / 64)
    assert grid.shape == (2 * cell_h + 4, 2 * 100 + 4, 3)
    first = cv2.resize(cv2.imread(str(imgs[0])), (100, cell_h), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(grid[:cell_h, :100], first)
    assert (grid[:, 100:104] == 255).all()  # gap between columns
    assert (grid[cell_h + 4 :, 104:] == 255).all()  # the missing 4th tile stays blank
    assert overlay_grid([], tmp_path / "none.png") is None
    with pytest.raises(InvalidInputError, match="nope.png"):
        overlay_grid([tmp_path / "nope.png"], tmp_path / "g.png")


def test_learning_curve_and_bad_inputs(tmp_path):
    rows = learning_curve(history())
    assert [(r["step"], r["minutes"]) for r in rows] == [(50, 2.5), (100, 5.0)]
    with pytest.raises(InvalidInputError, match="overall"):
        results_table({"per_object": {}})
    m = {"overall": {}, "per_object": {}, "mean_over_objects": {}}
    with pytest.raises(InvalidInputError, match="missing.png"):
        write_report(tmp_path / "r", m, figures={"x": tmp_path / "missing.png"})
