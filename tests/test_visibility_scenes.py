"""The occlusion scene of :mod:`support.scenes` (shared by the visibility, label and preprocess
tests) is as its docstring describes."""

from __future__ import annotations

import numpy as np

from support.scenes import occlusion_scene


def test_scene_is_as_described() -> None:
    s = occlusion_scene()
    assert s.image.dtype == np.uint8 and s.image.shape == (240, 320, 3)
    # The visible part of object 0 is its left ~55 %; the occluder covers the rest of its box.
    x1, y1, x2, y2 = s.boxes[0].astype(int)
    frac = s.visible[0][y1:y2, x1:x2].mean()
    assert 0.35 < frac < 0.55
    assert s.occluder[y1:y2, x1:x2].mean() > 0.35
    assert not (s.visible[0] & s.occluder).any()
