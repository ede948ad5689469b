"""Checks of the model tests' references: the numpy reference assigner
(:mod:`support.reference_assign`) and the cuboid renderer (:mod:`support.scenes`)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sempose import geometry as g
from support.reference_assign import level_sizes, reference_assign
from support.scenes import FACE_COLOURS, render_cuboids


def test_reference_assigner_format_and_codes():
    K = np.array([[150.0, 0, 63.5], [0, 150.0, 63.5], [0, 0, 1]])
    R = Rotation.random(2, random_state=0).as_matrix()
    t = np.array([[0.0, 0.0, 600.0], [40.0, 30.0, 500.0]])
    boxes = np.array([[40.0, 40.0, 80.0, 80.0], [60.0, 55.0, 110.0, 100.0]])
    tg = reference_assign((100, 130), boxes, np.array([0, 2]), R, t, K)
    P = sum(h * w for h, w in level_sizes(100, 130))
    assert tg["labels"].shape == (P,) and tg["labels"].dtype == np.int64
    assert tg["box_targets"].shape == (P, 4) and tg["rot6d"].shape == (P, 6) and tg["trans"].shape == (P, 3)
    assert set(np.unique(tg["labels"])) == {-1, 0, 2}
    pos = tg["labels"] >= 0
    # decoding the codes gives back the GT t (Rust decoder)
    dec = g.decode_translation(
        g.as_f64(tg["trans"][pos]), g.as_f64(tg["anchors"][pos]), g.as_f64(tg["strides"][pos]), K
    )
    np.testing.assert_allclose(dec, t[tg["gt_index"][pos]], rtol=1e-4)


def test_render_cuboids_boxes_cover_the_drawing():
    K = np.array([[150.0, 0, 63.5], [0, 150.0, 63.5], [0, 0, 1]])
    img, boxes = render_cuboids(
        (128, 128), K, [(np.array([40.0, 30, 20]), np.eye(3), np.array([0, 0, 500.0]))]
    )
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    x1, y1, x2, y2 = boxes[0]
    np.testing.assert_allclose([x1, x2], [63.5 - 40 * 150 / 480, 63.5 + 40 * 150 / 480], atol=1e-6)
    inner = img[int(y1) + 2 : int(y2) - 2, int(x1) + 2 : int(x2) - 2]
    assert (inner == np.array(FACE_COLOURS[4], np.uint8)).all(-1).mean() > 0.9  # -z face seen


def test_reference_assigner_agrees_with_the_rust_center_strategy():
    from sempose.labels import assign_targets

    K = np.array([[150.0, 0, 63.5], [0, 150.0, 63.5], [0, 0, 1]])
    R = Rotation.random(3, random_state=5).as_matrix()
    t = np.array([[0.0, 0.0, 600.0], [40.0, 30.0, 500.0], [-30.0, 20.0, 700.0]])
    boxes = np.array([[40.0, 40.0, 80.0, 80.0], [60.0, 55.0, 110.0, 100.0], [5.0, 10.0, 120.0, 95.0]])
    labels = np.array([0, 2, 1])
    ref = reference_assign((100, 130), boxes, labels, R, t, K)
    real = assign_targets((100, 130), boxes, labels, R, t, K, strategy="center")
    np.testing.assert_array_equal(real["labels"], ref["labels"])
    np.testing.assert_array_equal(real["gt_index"], ref["gt_index"])
    pos = ref["labels"] >= 0
    for key in ("box_targets", "rot6d", "trans"):
        np.testing.assert_allclose(real[key][pos], ref[key][pos], atol=1e-5)
    for key in ("anchors", "strides"):
        np.testing.assert_allclose(real[key], ref[key])
