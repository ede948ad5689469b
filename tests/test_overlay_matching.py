"""The overlays colour estimates by the evaluator's matching (sempose.evaluation.matching):
per object, by descending score, each estimate takes the unmatched GT with the lowest error."""

from __future__ import annotations

import math

import numpy as np

from sempose.overlay import Estimate, Model, match_estimates


def _model(symmetric: bool = False) -> Model:
    pts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], np.float64)
    return Model(pts, None, 20.0, symmetric, "m")


def _gt(obj_id: int, x: float) -> dict:
    return {"obj_id": obj_id, "R": np.eye(3), "t": np.array([x, 0.0, 500.0])}


def _est(obj_id: int, score: float, x: float) -> Estimate:
    return Estimate(obj_id, score, np.eye(3), np.array([x, 0.0, 500.0]))


def test_higher_score_takes_its_nearest_gt_first() -> None:
    gts = [_gt(1, 0.0), _gt(1, 30.0), _gt(2, 0.0)]
    # the 0.9 estimate is nearest to GT 1 (x = 30); the 0.5 one, nearer to GT 1 too, gets GT 0
    ests = [_est(1, 0.5, 28.0), _est(1, 0.9, 25.0), _est(2, 0.7, 1.0), _est(3, 0.8, 0.0)]
    got = match_estimates(ests, gts, {1: _model(), 2: _model(), 3: _model()})
    assert [j for j, _ in got] == [0, 1, 2, -1]
    assert got[0][1] == 28.0 and got[1][1] == 5.0 and got[2][1] == 1.0
    assert got[3] == (-1, math.inf)  # no GT of its object


def test_estimates_without_a_model_or_beyond_the_gts_stay_unmatched() -> None:
    gts = [_gt(1, 0.0)]
    ests = [_est(1, 0.2, 0.0), _est(1, 0.6, 3.0), _est(4, 0.9, 0.0)]
    got = match_estimates(ests, gts, {1: _model()})
    assert got == [(-1, math.inf), (0, 3.0), (-1, math.inf)]
    assert match_estimates([], gts, {1: _model()}) == []
