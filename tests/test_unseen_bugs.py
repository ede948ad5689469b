"""Tests for classes of bugs that tests comparing the code with itself do not see.

- augmentation that moves pixels without moving the labels: after the whole augmentation of the
  training pipeline, over many seeds, the positive samples and the projected GT must still lie on
  the object's own pixels;
- training features that never fire at test scale (gradient clipping at 35 against gradients of
  about 0.5): made to fire, and what the optimiser receives compared with the clipped gradient;
- batch-level reductions: a batch of images with different numbers of positives (and different
  intrinsics) against the documented normalisation over the batch's positives, computed from
  the images one by one;
- the trainer against an independent expectation: what the sampler hands out in each epoch, and
  the gradients the optimiser receives, recomputed outside the trainer from the batch it was given.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from support.toy_training import ToyData, ToyNet, toy_collate, toy_step

# ---------------------------------------------------------------------------------------------
# augmentation keeps pixels and labels together

#: Object colours painted into the images (obj_id -> RGB): pure, so that no background is taken
#: for an object; a pixel belongs to object ``o`` when its channel is high and the others low.
PAINT = {1: (255, 0, 0), 2: (0, 255, 0), 3: (0, 0, 255)}


def _is_obj(img: np.ndarray, obj: int) -> np.ndarray:
    c = int(np.argmax(PAINT[obj]))
    others = [k for k in range(3) if k != c]
    return (img[..., c] > 150) & (img[..., others[0]] < 100) & (img[..., others[1]] < 100)


@pytest.fixture(scope="module")
def painted(tmp_path_factory):
    """A tiny rendered train_pbr split whose images are the objects' visible masks painted in
    PAINT on black, and a folder of grey background photos."""
    from sempose.data.bop import BopDataset
    from sempose.synth import CameraSpec, SynthConfig, generate

    base = tmp_path_factory.mktemp("paint")
    cam = CameraSpec(width=160, height=120, fx=266.7, fy=266.9, cx=78.2, cy=60.3)
    synth = SynthConfig(train_images=6, test_images=1, num_objects=3, target_faces=300, workers=1,
                        images_per_scene=3, camera=cam)  # fmt: skip
    sp = BopDataset(generate(base / "ds", synth, progress=False).root).split("train_pbr")
    for s, i in sp.image_ids:
        img = np.zeros_like(sp.rgb(s, i))
        for j, g in enumerate(sp.gts(s, i)):
            img[sp.mask_visib(s, i, j)] = PAINT[int(g["obj_id"])]
        path = sp.scene_dir(s) / "rgb" / f"{i:06d}.png"
        assert cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    bg = base / "bg"
    bg.mkdir()
    for k in range(3):
        grey = np.random.default_rng(k).integers(0, 200, (50, 70), dtype=np.uint8)
        cv2.imwrite(str(bg / f"{k}.jpg"), np.stack([grey] * 3, -1))
    return sp, bg


def test_augmentation_keeps_labels_on_the_object_pixels(painted):
    """Over 40 seeds of zoom, shift, crop and background replacement: every GT box holds its
    object's pixels, every positive cell covers some of them (the visible-part rule), and the GT
    centre projects with the new K onto them (the pose is unchanged by augmentation)."""
    from sempose.data.dataset import BopTrainDataset
    from sempose.train.config import AugmentConfig

    sp, bg = painted
    aug = AugmentConfig(color_prob=0.0, blur_prob=0.0, noise_prob=0.0, dropout_prob=0.0, scale=0.3,
                        shift=0.15, background_dir=str(bg), background_prob=0.5, crop=[80, 56])  # fmt: skip
    ds = BopTrainDataset([(sp, 1.0)], sorted(PAINT), (96, 72), augment=aug, strategy="visible_mask")
    n = {"px": 0, "px_in": 0, "cells": 0, "cells_on": 0, "centres": 0, "centres_on": 0}
    for seed in range(40):
        for index in range(len(ds)):
            s = ds.load(index, seed)
            img = s["image"].numpy().transpose(1, 2, 0)
            assert img.shape == (56, 80, 3)
            gts = sp.gts(s["meta"]["scene_id"], s["meta"]["im_id"])
            once = {c for c in range(3) if sum(int(g["obj_id"]) == c + 1 for g in gts) == 1}
            tg = {k: v.numpy() for k, v in s["targets"].items()}
            pos = np.flatnonzero(tg["labels"] >= 0)
            boxes: dict[int, np.ndarray] = {}
            for p in pos:
                c, (ax, ay), st = int(tg["labels"][p]), tg["anchors"][p], float(tg["strides"][p])
                obj = _is_obj(img, c + 1)
                l, t, r, b = tg["box_targets"][p] * st
                boxes[c] = np.array([ax - l, ay - t, ax + r, ay + b])
                x0, y0 = int(np.floor(ax - st / 2)), int(np.floor(ay - st / 2))
                cell = obj[max(y0, 0) : y0 + int(st), max(x0, 0) : x0 + int(st)]
                n["cells"] += 1
                n["cells_on"] += bool(cell.any())
            for c, (x1, y1, x2, y2) in boxes.items():
                if c not in once:  # two instances of one object share its colour
                    continue
                ys, xs = np.nonzero(_is_obj(img, c + 1))
                inside = (
                    (xs + 0.5 >= x1 - 1) & (xs + 0.5 <= x2 + 1) & (ys + 0.5 >= y1 - 1) & (ys + 0.5 <= y2 + 1)
                )
                n["px"] += len(xs)
                n["px_in"] += int(inside.sum())
            K = s["K"].numpy()
            for g in gts:
                q = K @ np.asarray(g["t"], np.float64)
                u, v = q[:2] / q[2]
                if not (2 <= u < 78 and 2 <= v < 54):
                    continue  # left the window
                near = _is_obj(img, int(g["obj_id"]))[int(v) - 1 : int(v) + 2, int(u) - 1 : int(u) + 2]
                n["centres"] += 1
                n["centres_on"] += bool(near.any())
    assert n["cells"] > 1000 and n["px"] > 10000 and n["centres"] > 300, n
    # nearest-neighbour masks against the linearly warped image differ on edge pixels only
    assert n["px_in"] / n["px"] > 0.99, n
    assert n["cells_on"] / n["cells"] > 0.97, n
    # the same check on the painted originals with their own K (occluded centres, the bracket's
    # notch): augmentation may not lose more than a few per cent of them
    base = []
    for sc, im in sp.image_ids:
        img0 = sp.rgb(sc, im)
        for g in sp.gts(sc, im):
            q = np.asarray(sp.camera(sc, im)["K"], np.float64) @ np.asarray(g["t"], np.float64)
            u, v = (q[:2] / q[2]).astype(int)
            base.append(bool(_is_obj(img0, int(g["obj_id"]))[v - 1 : v + 2, u - 1 : u + 2].any()))
    assert n["centres_on"] / n["centres"] > np.mean(base) - 0.05, (n, np.mean(base))


# ---------------------------------------------------------------------------------------------
# the trainer, observed from outside


class RecordingData(ToyData):
    """ToyData that records which ``(index, seed)`` the loader asked for, in order."""

    def __init__(self, n: int = 24) -> None:
        super().__init__(n)
        self.calls: list[tuple[int, int]] = []

    def __getitem__(self, key):
        self.calls.append((int(key[0]), int(key[1])))
        return super().__getitem__(key)


def _trainer(tmp_path, clip: float, epochs: int = 2, loss_scale: float = 1.0):
    from sempose.data.dataset import ResumableSampler
    from sempose.train.config import config_from_dict
    from sempose.train.trainer import Trainer

    cfg = config_from_dict(
        {
            "data": {"num_workers": 0},
            "optim": {"lr": 1e-2, "warmup_frac": 0.1, "clip_grad_norm": clip},
            "schedule": {"batch_size": 4, "epochs": epochs, "log_every": 1, "val_every": 0, "ckpt_every": 0,
                         "seed": 3, "device": "cpu"},
        }
    )  # fmt: skip
    torch.manual_seed(3)
    data = RecordingData()

    def step(model, batch, device):
        out = toy_step(model, batch, device)
        return {**out, "loss": out["loss"] * loss_scale}

    tr = Trainer(cfg, ToyNet(), data, ResumableSampler([len(data)], seed=3), toy_collate, step,
                 tmp_path, model_config={"name": "toy"}, progress=False)  # fmt: skip
    received: list[dict[str, list[torch.Tensor]]] = []

    def before_step(opt, args, kwargs):  # what the optimiser is handed, and the weights it updates
        received.append(
            {
                "params": [p.detach().clone() for p in tr.model.parameters()],
                "grads": [p.grad.detach().clone() for p in tr.model.parameters()],
            }
        )

    tr.optimizer.register_step_pre_hook(before_step)
    return tr, data, received, step


def _reference_grads(params, items, step) -> list[torch.Tensor]:
    """The gradient of ``step``'s loss on ``items`` at ``params``, outside the trainer."""
    net = ToyNet()
    with torch.no_grad():
        for p, q in zip(net.parameters(), params, strict=True):
            p.copy_(q)
    data = ToyData()
    loss = step(net, toy_collate([data[k] for k in items]), torch.device("cpu"))["loss"]
    return list(torch.autograd.grad(loss, list(net.parameters())))


def _norm(ts) -> float:
    return float(torch.linalg.vector_norm(torch.stack([t.norm() for t in ts])))


def test_sampler_order_and_optimiser_input_against_an_independent_expectation(tmp_path):
    tr, data, received, step = _trainer(tmp_path, clip=35.0, epochs=3)
    tr.fit()
    n, bs = 24, 4
    assert len(data.calls) == 3 * n and len(received) == 3 * n // bs
    epochs = [data.calls[e * n : (e + 1) * n] for e in range(3)]
    for ep in epochs:  # one source: each epoch hands out every image exactly once
        assert sorted(i for i, _ in ep) == list(range(n))
    orders = [[i for i, _ in ep] for ep in epochs]
    assert orders[0] != orders[1] != orders[2] != orders[0]  # reshuffled every epoch
    seeds = [s for _, s in data.calls]
    assert len(set(seeds)) == len(seeds)  # no augmentation seed repeats, across epochs either
    for k, rec in enumerate(received):  # the gradient of exactly the k-th batch at the weights it had
        ref = _reference_grads(rec["params"], data.calls[k * bs : (k + 1) * bs], step)
        assert _norm(ref) < 35.0  # clipping does not fire here
        for got, want in zip(rec["grads"], ref, strict=True):
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)


def test_gradient_clipping_fires_and_the_optimiser_gets_the_clipped_gradient(tmp_path):
    # the loss scaled so that the gradients are far above the clipping norm, as early real steps
    clip = 35.0
    tr, data, received, step = _trainer(tmp_path, clip=clip, epochs=1, loss_scale=1e4)
    tr.fit()
    logged = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    logged = [r for r in logged if r["kind"] == "train"]
    assert len(received) == len(logged) == 6
    for k, rec in enumerate(received):
        ref = _reference_grads(rec["params"], data.calls[4 * k : 4 * k + 4], step)
        raw = _norm(ref)
        assert raw > 10 * clip  # it fires
        assert logged[k]["grad_norm"] == pytest.approx(raw, rel=1e-4)  # the log shows the norm before
        assert _norm(rec["grads"]) == pytest.approx(clip, rel=1e-4)
        coef = clip / (raw + 1e-6)  # torch.nn.utils.clip_grad_norm_: same direction, norm = clip
        for got, want in zip(rec["grads"], ref, strict=True):
            torch.testing.assert_close(got, want * coef, rtol=1e-4, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# batch-level reductions


def test_loss_normalises_over_the_positives_of_the_whole_batch(painted):
    """Images with different numbers of positives (and different K): each mean term of the batch
    is (Σ over all positives) / (all positives), the classification loss the sum over every
    (point, class) pair / all positives, both computed from the images one at a time."""
    from sempose.data.dataset import BopTrainDataset, collate
    from sempose.model import build_model

    sp, _ = painted
    ds = BopTrainDataset([(sp, 1.0)], [1, 2, 3], (64, 48), strategy="visible_mask")
    samples = [ds.load(i) for i in range(len(ds))]
    npos = [int((s["targets"]["labels"] >= 0).sum()) for s in samples]
    a = int(np.argmin(npos))
    b = int(np.argmax(npos))
    assert npos[b] > npos[a] > 0
    samples[b]["K"] = samples[b]["K"] * torch.tensor(
        [[1.3], [1.3], [1.0]], dtype=torch.float64
    )  # another camera
    torch.manual_seed(0)
    net = build_model(
        "sempose-r18-cpu",
        objects=[1, 2, 3],
        input_size=[64, 48],
        neck={"channels": 16},
        head={"gn_groups": 4, "num_convs": 1},
    )
    batch = collate([samples[a], samples[b]])
    x = batch["images"].float() / 255.0
    with torch.no_grad():
        out = net(x)
        # the second image's predictions far off: per-image losses differ, as they do in training
        for key, shift in (
            ("cls_logits", 1.0),
            ("bbox_regression", 1.5),
            ("rotation", 0.7),
            ("translation", 0.4),
        ):
            out[key][1] += shift
    per_image = ("cls_logits", "bbox_regression", "rotation", "translation")

    def loss_of(idx):
        o = {k: (v[idx] if k in per_image else v) for k, v in out.items()}
        return net.compute_loss(o, [batch["targets"][i] for i in idx], batch["K"][idx].float())

    both, la, lb = loss_of([0, 1]), loss_of([0]), loss_of([1])
    na, nb = npos[a], npos[b]
    apart = 0
    for key in ("loss_cls", "loss_box", "loss_rot", "loss_trans_xy", "loss_trans_z", "loss"):
        want = (la[key] * na + lb[key] * nb) / (na + nb)
        torch.testing.assert_close(both[key], want, rtol=1e-5, atol=1e-6, msg=key)
        apart += not torch.isclose(want, (la[key] + lb[key]) / 2, rtol=1e-2)
    assert apart >= 4  # the weighted mean is told apart from the mean of the per-image losses
