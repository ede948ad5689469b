"""Bad dataset files are rejected with the file named instead of silently dropping or
truncating labels: masks of the wrong size, an rgb of the wrong size, a
fractional obj_id, an absurd diameter."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from sempose.data.bop import BopDataset
from sempose.data.dataset import BopTrainDataset
from sempose.errors import DatasetError
from sempose.labels.cache import compute_image_maps


def _halve_png(path) -> None:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(path), cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2)))


def test_mask_of_the_wrong_size_is_named(tiny_bop_copy) -> None:
    split = BopDataset(tiny_bop_copy.root).split("test")
    bad = split.mask_path(1, 0, 0, visib=True)  # the FIRST mask: its shape used to be the image's
    _halve_png(bad)
    with pytest.raises(
        DatasetError, match=r"mask_visib/000000_000000.png: mask of size 32x24, the image is 64x48"
    ):
        compute_image_maps(split, 1, 0, strategy="visible_mask")
    ds = BopTrainDataset([(split, 1.0)], objects=[1, 2, 3], input_size=(64, 48), strategy="visible_mask")
    with pytest.raises(DatasetError, match=r"mask_visib/000000_000000.png: mask of size 32x24"):
        ds.load(0)
    # the other images still load, with one visibility map per GT
    assert ds.load(1)["meta"]["num_gt"] > 0


def test_rgb_of_the_wrong_size_is_named(tiny_bop_copy) -> None:
    split = BopDataset(tiny_bop_copy.root).split("test")
    assert split.rgb(1, 2).shape == (48, 64, 3)
    _halve_png(split.rgb_path(1, 2))
    with pytest.raises(
        DatasetError,
        match=r"rgb/000002.png: image of size 32x24, the dataset camera \(camera.json\) is 64x48",
    ):
        split.rgb(1, 2)


def test_fractional_obj_id_is_rejected_not_truncated(tiny_bop_copy) -> None:
    p = tiny_bop_copy.root / "test" / "000001" / "scene_gt.json"
    d = json.loads(p.read_text())
    d["2"][1]["obj_id"] = 2.7
    p.write_text(json.dumps(d))
    split = BopDataset(tiny_bop_copy.root).split("test")
    with pytest.raises(
        DatasetError, match=r"000001/scene_gt.json: image 2 gt 1: .*'obj_id' \(expected an integer, got 2.7\)"
    ):
        split.gts(1, 2)
    d["2"][1]["obj_id"] = 2.0  # an integral float is the integer
    p.write_text(json.dumps(d))
    assert BopDataset(tiny_bop_copy.root).split("test").gts(1, 2)[1]["obj_id"] == 2


@pytest.mark.parametrize("diameter", [0.0, -3.0, float("nan"), 5.0e7])
def test_absurd_diameter_is_rejected(tiny_bop_copy, diameter) -> None:
    p = tiny_bop_copy.root / "models" / "models_info.json"
    info = json.loads(p.read_text())
    info["2"]["diameter"] = diameter
    p.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"models_info.json: object 2: diameter must be positive"):
        BopDataset(tiny_bop_copy.root).models_info  # noqa: B018
    info["2"]["diameter"] = 250.0
    p.write_text(json.dumps(info))
    assert BopDataset(tiny_bop_copy.root).models_info[2]["diameter"] == 250.0


def test_visible_mbd_dataset_still_loads(tiny_bop) -> None:
    split = BopDataset(tiny_bop.root).split("test")
    ds = BopTrainDataset([(split, 1.0)], objects=[1, 2, 3], input_size=(64, 48), strategy="visible_mbd")
    s = ds.load(0)
    assert s["image"].shape == (3, 48, 64) and np.isfinite(s["K"].numpy()).all()
