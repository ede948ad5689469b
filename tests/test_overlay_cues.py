"""The overlays and the report as a reader sees them: the comparison that decided right or wrong,
a cue besides colour, captions that cover nothing, and what made the report."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

import sempose.overlay as ov
from sempose.overlay import Estimate, Model, draw_evaluated, error_text

K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])


def _parse(text: str) -> tuple[float, bool]:
    m = re.fullmatch(r"(\d+\.\d+)d (<|>=) 0\.1d", text)
    assert m, text
    return float(m.group(1)), m.group(2) == "<"


@pytest.mark.parametrize(
    ("ratio", "want"),
    [
        (0.09996, "0.09996d < 0.1d"),
        (0.1, "0.10d >= 0.1d"),
        (0.10004, "0.10d >= 0.1d"),
        (0.0712, "0.07d < 0.1d"),
    ],
)
def test_error_text_shows_the_comparison(ratio, want):
    assert error_text(ratio * 50.0, 50.0) == want


def test_error_text_never_contradicts_itself_near_the_threshold():
    rng = np.random.default_rng(0)
    diam = rng.uniform(10, 300, 2000)
    ratio = 0.1 + rng.normal(0, 1e-4, 2000) * rng.choice([1, 1e-2, 1e-4], 2000)
    for d, r in zip(diam, ratio, strict=True):
        err = r * d
        shown, right = _parse(error_text(err, d))
        assert right == ov.is_right(err, d) == (err / d < 0.1)  # the sign is the overlay's decision
        assert (shown < 0.1) == right  # and the printed number agrees with it
    assert error_text(float("inf"), 10.0) == "no GT"


def _plate_model(diameter: float) -> Model:
    v = np.array([[-20.0, -15, 0], [20, -15, 0], [20, 15, 0], [-20, 15, 0]])
    return Model(v, np.array([[0, 1, 2], [0, 2, 3]]), diameter, False, "plate")


def test_right_and_wrong_differ_without_colour(monkeypatch):
    """With one colour for right and wrong, the drawings still differ: solid against dashed."""
    monkeypatch.setattr(ov, "CORRECT_COLOR", (0, 200, 255))
    monkeypatch.setattr(ov, "WRONG_COLOR", (0, 200, 255))
    texts: list[str] = []
    real = ov.draw_label
    monkeypatch.setattr(
        ov, "draw_label", lambda img, text, *a, **k: texts.append(text) or real(img, text, *a, **k)
    )
    img = np.full((120, 160, 3), 90, np.uint8)
    R, t = np.eye(3), np.array([0.0, 0.0, 400.0])
    gts = [{"obj_id": 1, "R": R, "t": t}]
    est = [Estimate(1, 0.9, R, t + [5.0, 0, 0])]  # ADD 5 mm
    right = draw_evaluated(img, K, gts, est, {1: _plate_model(60.0)}, legend=False)  # 0.083 d
    wrong = draw_evaluated(img, K, gts, est, {1: _plate_model(40.0)}, legend=False)  # 0.125 d
    assert texts == ["plate 0.90 0.08d < 0.1d", "plate 0.90 0.12d >= 0.1d"]
    h = right.shape[0]
    body = slice(h // 2 - 20, h // 2 + 20)  # the plate's left and right edges, below the labels
    n_right = int(np.all(right[body] == (0, 200, 255), axis=-1).sum())
    n_wrong = int(np.all(wrong[body] == (0, 200, 255), axis=-1).sum())
    assert n_right > 100 and n_wrong < 0.8 * n_right  # the dashes leave gaps


def test_grid_captions_cover_nothing_of_the_tile(tmp_path):
    from sempose.demo.report import overlay_grid

    tile = np.zeros((100, 200, 3), np.uint8)
    tile[-20:] = (0, 0, 255)  # a "legend strip" at the bottom of the tile
    p = tmp_path / "t.png"
    cv2.imwrite(str(p), tile)
    grid = cv2.imread(
        str(overlay_grid([p, p], tmp_path / "g.png", cols=2, cell_width=200, labels=["a", "b"]))
    )
    band = grid.shape[0] - 100
    assert band > 0
    np.testing.assert_array_equal(grid[band:, :200], tile)  # the tile, legend and all, untouched
    assert (grid[:band, :200] < 128).any()  # the caption is drawn in the band above


def test_report_says_what_made_it():
    import torch

    import sempose
    from sempose.demo.report import software_facts

    f = software_facts()
    assert f["sempose"] == sempose.__version__
    assert f["torch"].startswith(torch.__version__)
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", f["date"])
    head = subprocess.run(
        ["git", "rev-parse", "--short=12", "HEAD"],
        cwd=Path(sempose.__file__).parent,
        capture_output=True,
        text=True,
    )
    if head.returncode == 0:  # a checkout: the commit it runs from
        assert f["git commit"].startswith(head.stdout.strip())
    else:
        assert f["git commit"] == "not a git checkout"
