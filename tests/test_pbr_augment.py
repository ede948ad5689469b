"""PBR augmentation as the published methods do it: LM-O's config replaces backgrounds from an image
folder in the training pipeline (outside the union of every object's mask_visib), and asks for
the folder clearly."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sempose.data.bop import BopDataset
from sempose.data.dataset import BopTrainDataset
from sempose.errors import ConfigError
from sempose.train.config import load_config

LMO = Path(__file__).resolve().parents[1] / "configs" / "lmo.yaml"


def test_lmo_pipeline_replaces_the_background_outside_all_objects(tiny_bop, tmp_path) -> None:
    bgdir = tmp_path / "bg"
    bgdir.mkdir()
    colour = (10, 200, 30)
    cv2.imwrite(str(bgdir / "x.png"), np.full((60, 80, 3), colour[::-1], np.uint8))  # BGR on disk
    cfg = load_config(LMO, ["data.root=/x", f"data.augment.background_dir={bgdir}"])
    a = cfg.data.augment
    assert a.background_prob == 0.5 and a.blur_prob > 0 and a.noise_prob > 0 and a.dropout_prob > 0
    a.background_prob, a.color_prob = 1.0, 0.0  # only the background step, always
    split = BopDataset(tiny_bop.root).split("test")
    ds = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(64, 48), augment=a, strategy="center")
    key = (1, 2)
    s = ds[(ds.keys.index((0, *key)), 3)]
    img = s["image"].numpy().transpose(1, 2, 0)
    fg = np.zeros((48, 64), bool)
    for m in tiny_bop.masks_visib[key]:  # every object is foreground (all GTs of the image)
        fg |= m
    assert fg.any() and (~fg).any()
    np.testing.assert_array_equal(img[fg], tiny_bop.rgb[key][fg])
    np.testing.assert_array_equal(img[~fg], np.broadcast_to(colour, img[~fg].shape))


def test_background_replacement_without_a_folder_is_a_clear_error(tmp_path) -> None:
    from sempose.train.run import build_trainer

    cfg = load_config(LMO, [f"data.root={tmp_path}"])
    with pytest.raises(ConfigError, match="background_dir"):
        build_trainer(cfg, tmp_path / "out", progress=False)
