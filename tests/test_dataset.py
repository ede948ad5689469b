"""Training dataset: what reaches the label assigner, sampler order/mixing/sharding, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sempose.data.bop import BopDataset
from sempose.data.dataset import BopTrainDataset, ResumableSampler, collate
from sempose.errors import ConfigError, DatasetError, InvalidInputError
from sempose.train.config import AugmentConfig


class Recorder:
    """Stands in for sempose.labels.assign_targets and records its inputs."""

    def __init__(self) -> None:
        self.calls: list[dict] = []

    def __call__(self, image_size, boxes, labels, R, t, K, **kw):
        self.calls.append(dict(image_size=image_size, boxes=boxes, labels=labels, R=R, t=t, K=K, **kw))
        return {"labels": np.full(7, -1, np.int64), "box_targets": np.zeros((7, 4), np.float32)}


def _project(K, t):
    p = K @ t
    return p[:2] / p[2]


def test_sample_geometry_reaches_assigner(tiny_bop) -> None:
    split = BopDataset(tiny_bop.root).split("test")
    rec = Recorder()
    objects = [3, 1]  # class 0 = obj 3, class 1 = obj 1; obj 2 is not trained
    ds = BopTrainDataset([(split, 1.0)], objects, input_size=(32, 24), assign_fn=rec, min_visib_fract=0.1)
    assert len(ds) == 6
    s = ds[(1, 7)]
    assert s["image"].shape == (3, 24, 32) and s["image"].dtype == torch.uint8
    call = rec.calls[-1]
    key = (1, 2)  # second image of scene 1
    gts = [g for g in tiny_bop.gt[key] if g["obj_id"] in objects and g["visib_fract"] >= 0.1]
    assert call["image_size"] == (24, 32)
    np.testing.assert_array_equal(call["labels"], [objects.index(g["obj_id"]) for g in gts])
    np.testing.assert_allclose(call["t"], [g["t"] for g in gts])
    np.testing.assert_allclose(call["R"], [g["R"] for g in gts])
    # K follows the 2x downscale: the projected origin moves as pixel centres do
    K0 = tiny_bop.camera[key]["K"]
    for g in gts:
        np.testing.assert_allclose(
            _project(call["K"], g["t"]), (_project(K0, g["t"]) + 0.5) / 2 - 0.5, atol=1e-9
        )
    # boxes: bbox_obj (x, y, w, h) -> x1y1x2y2 clipped at 64x48, then halved
    ref = np.array(
        [
            [
                g["bbox_obj"][0],
                g["bbox_obj"][1],
                g["bbox_obj"][0] + g["bbox_obj"][2],
                g["bbox_obj"][1] + g["bbox_obj"][3],
            ]
            for g in gts
        ],
        float,
    )
    ref = np.clip(ref, 0, [64, 48, 64, 48]) / 2
    np.testing.assert_allclose(call["boxes"], ref)
    # without augmentation the image is the resized RGB
    import cv2

    np.testing.assert_array_equal(
        s["image"].numpy().transpose(1, 2, 0),
        cv2.resize(tiny_bop.rgb[key], (32, 24), interpolation=cv2.INTER_AREA),
    )
    batch = collate([ds[(0, 1)], ds[(3, 2)]])
    assert batch["images"].shape == (2, 3, 24, 32) and batch["K"].shape == (2, 3, 3)
    assert len(batch["targets"]) == 2 and batch["targets"][0]["labels"].dtype == torch.int64


def test_augmentation_is_a_function_of_the_seed(tiny_bop) -> None:
    split = BopDataset(tiny_bop.root).split("test")
    rec = Recorder()
    aug = AugmentConfig(scale=0.2, shift=0.1, color_prob=1.0)
    ds = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(64, 48), augment=aug, assign_fn=rec)
    a, b, c = ds[(2, 11)], ds[(2, 11)], ds[(2, 12)]
    torch.testing.assert_close(a["image"], b["image"])
    assert not torch.equal(a["image"], c["image"])
    # scale/shift: poses unchanged, boxes and K move together. With zoom s = f'/f, every box edge
    # keeps its offset to the principal point up to the zoom: x' - (c'+0.5) = s (x - (c+0.5)).
    plain = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(64, 48), assign_fn=Recorder())
    plain[(2, 11)]
    ref = plain._assign.calls[-1]
    for call in (rec.calls[0], rec.calls[2]):
        np.testing.assert_allclose(call["t"], ref["t"])
        np.testing.assert_allclose(call["R"], ref["R"])
        K0, K1 = ref["K"], call["K"]
        sc = K1[0, 0] / K0[0, 0]
        assert abs(K1[1, 1] / K0[1, 1] - sc) < 1e-12 and 0.8 <= sc <= 1.2
        for j, (lo, hi) in enumerate(((0, 64), (0, 48), (0, 64), (0, 48))):
            c0, c1 = K0[j % 2, 2] + 0.5, K1[j % 2, 2] + 0.5
            want = sc * (ref["boxes"][:, j] - c0) + c1
            inside = (want > lo) & (want < hi)
            np.testing.assert_allclose(call["boxes"][inside, j], want[inside], atol=1e-9)
            np.testing.assert_allclose(call["boxes"][~inside, j], np.clip(want[~inside], lo, hi), atol=1e-9)
    assert not np.allclose(rec.calls[0]["K"], rec.calls[2]["K"])


def test_random_crop_cuts_image_k_and_boxes_together(tiny_bop) -> None:
    """``augment.crop``: a window of the input-size image; the crop is where the uncropped
    sample's pixels, boxes and principal point say it is."""
    split = BopDataset(tiny_bop.root).split("test")
    none = dict(color_prob=0.0, blur_prob=0.0, noise_prob=0.0, dropout_prob=0.0)
    rec, full_rec = Recorder(), Recorder()
    ds = BopTrainDataset(
        [(split, 1.0)], [1, 2, 3], (64, 48), augment=AugmentConfig(crop=[40, 30], **none), assign_fn=rec
    )
    full = BopTrainDataset(
        [(split, 1.0)], [1, 2, 3], (64, 48), augment=AugmentConfig(**none), assign_fn=full_rec
    )
    offsets = set()
    for seed in range(6):
        s, f = ds[(2, seed)], full[(2, seed)]
        call, ref = rec.calls[-1], full_rec.calls[-1]
        assert s["image"].shape == (3, 30, 40) and call["image_size"] == (30, 40)
        x0, y0 = ref["K"][0, 2] - call["K"][0, 2], ref["K"][1, 2] - call["K"][1, 2]
        assert float(x0).is_integer() and float(y0).is_integer() and 0 <= x0 <= 24 and 0 <= y0 <= 18
        x0, y0 = int(x0), int(y0)
        offsets.add((x0, y0))
        torch.testing.assert_close(s["image"], f["image"][:, y0 : y0 + 30, x0 : x0 + 40])
        np.testing.assert_allclose(call["K"][[0, 1], [0, 1]], ref["K"][[0, 1], [0, 1]])
        want = np.clip(ref["boxes"] - [x0, y0, x0, y0], 0, [40, 30, 40, 30])
        kept = (want[:, 2] - want[:, 0]) * (want[:, 3] - want[:, 1]) >= 1.0
        np.testing.assert_allclose(call["boxes"], want[kept])
        np.testing.assert_allclose(call["t"], ref["t"][kept])
    assert len(offsets) > 1, "the window should move with the seed"
    with pytest.raises(InvalidInputError, match="augment.crop"):
        BopTrainDataset([(split, 1.0)], [1], (64, 48), augment=AugmentConfig(crop=[80, 30]))


def test_visible_mask_strategy_passes_masks(tiny_bop) -> None:
    split = BopDataset(tiny_bop.root).split("test")
    rec = Recorder()
    ds = BopTrainDataset(
        [(split, 1.0)], [1, 2, 3], input_size=(64, 48), strategy="visible_mask", assign_fn=rec
    )
    ds[0]
    call = rec.calls[-1]
    key = split.image_ids[0]
    masks = tiny_bop.masks_visib[key]
    assert call["strategy"] == "visible_mask" and len(call["visibility"]) == len(masks)
    for m, v in zip(masks, call["visibility"], strict=True):
        np.testing.assert_array_equal(v > 0, m)


def test_missing_dataset_and_corrupt_image_errors(tiny_bop_copy, tmp_path) -> None:
    with pytest.raises(DatasetError, match="nowhere"):
        BopDataset(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="train_pbr"):
        BopDataset(tiny_bop_copy.root).split("train_pbr")
    split = BopDataset(tiny_bop_copy.root).split("test")
    path = split.rgb_path(1, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    ds = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(64, 48), assign_fn=Recorder())
    with pytest.raises(DatasetError, match=str(path.name)):
        ds[0]


def test_sampler_order_mixing_and_shards() -> None:
    s = ResumableSampler([10], seed=1)
    s.set_epoch(0)
    e0 = [i for i, _ in s]
    assert sorted(e0) == list(range(10))
    s.set_epoch(1)
    assert [i for i, _ in s] != e0
    s.set_epoch(0)
    s.set_start(4)
    assert [i for i, _ in s] == e0[4:] and len(s) == 6
    # mixing 2 sources 3:1 over an epoch of 40: 30 from the first (size 5), 10 from the second
    m = ResumableSampler([5, 20], ratios=[3, 1], epoch_size=40, seed=0)
    idx = np.array([i for i, _ in m])
    assert (idx < 5).sum() == 30 and (idx >= 5).sum() == 10
    assert np.bincount(idx[idx < 5], minlength=5).tolist() == [6] * 5  # without replacement per pass
    # DDP shards: disjoint, together the whole (padded) epoch
    r0 = ResumableSampler([9], seed=2, rank=0, world_size=2)
    r1 = ResumableSampler([9], seed=2, rank=1, world_size=2)
    a, b = [i for i, _ in r0], [i for i, _ in r1]
    assert len(a) == len(b) == 5 and set(a) | set(b) == set(range(9))


def test_rust_assigner_with_and_without_preprocess_cache(tiny_synth_copy) -> None:
    from sempose.labels import preprocess_split

    split = BopDataset(tiny_synth_copy).split("train_pbr")  # the cache is written into the dataset
    live = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(160, 120))
    preprocess_split(split, workers=1, progress=False)
    cached = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(160, 120), visibility_cache="default")
    n_pos = 0
    for i in range(len(live)):
        a, b = live[i]["targets"], cached[i]["targets"]
        n_pos += int((a["labels"] >= 0).sum())
        # the cache stores maps as uint8: a cell at the P(c) threshold could flip, nothing else
        assert (a["labels"] != b["labels"]).sum() <= 2
        pos = (a["labels"] >= 0) & (b["labels"] >= 0)
        torch.testing.assert_close(a["box_targets"][pos], b["box_targets"][pos])
        torch.testing.assert_close(a["trans"][pos], b["trans"][pos])
    assert n_pos > 0
    # the cached path also follows a resize (maps warped with the image)
    small = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(80, 60), visibility_cache="default")
    assert (small[0]["targets"]["labels"] >= 0).any()


def test_symmetry_targets_from_models_info(tiny_bop) -> None:
    """sym_R per GT = the models_info symmetries (coarse continuous step), identity-padded."""
    from scipy.spatial.transform import Rotation

    from sempose.train.run import LOSS_SYM_STEP, loss_symmetries

    dataset = BopDataset(tiny_bop.root)
    syms = loss_symmetries(dataset, [1, 2, 3])
    n_cont = int(np.ceil(np.pi / LOSS_SYM_STEP))
    assert syms[1].shape == (2, 3, 3)  # identity + the discrete 180° about z
    assert syms[2].shape == (n_cont, 3, 3)  # continuous about z
    assert syms[3].shape == (1, 3, 3)
    # independent reference: rotations about z by multiples of 2π/n
    angles = Rotation.from_matrix(syms[2]).as_rotvec()
    np.testing.assert_allclose(angles[:, :2], 0, atol=1e-9)
    steps = np.sort(np.mod(angles[:, 2], 2 * np.pi))
    np.testing.assert_allclose(steps, 2 * np.pi * np.arange(n_cont) / n_cont, atol=1e-9)
    np.testing.assert_allclose(syms[1][1], np.diag([-1.0, -1.0, 1.0]), atol=1e-9)
    split = dataset.split("test")
    rec = Recorder()
    ds = BopTrainDataset([(split, 1.0)], [1, 2, 3], input_size=(32, 24), assign_fn=rec, symmetries=syms)
    s = ds[0]
    sym_R = s["targets"]["sym_R"].numpy()
    assert sym_R.shape[1:] == (n_cont, 3, 3) and len(sym_R) == len(rec.calls[-1]["labels"])
    objects = [1, 2, 3]
    for i, label in enumerate(rec.calls[-1]["labels"]):
        want = syms[objects[label]]
        np.testing.assert_allclose(sym_R[i, : len(want)], want, atol=1e-6)
        np.testing.assert_allclose(
            sym_R[i, len(want) :], np.broadcast_to(np.eye(3), (n_cont - len(want), 3, 3))
        )
    with pytest.raises(ConfigError, match="obj_id 9"):
        loss_symmetries(dataset, [1, 9])
