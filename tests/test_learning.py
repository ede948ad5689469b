"""Learning test: on 2 synthetic images (coloured cuboids with known poses), a few hundred CPU
steps of the small config bring every GT object to a detection with rotation error < 10° and
translation error < 2 cm."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sempose.labels import assign_targets
from sempose.model import build_model
from support.scenes import render_cuboids

SIZE = 128
K = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 63.5], [0.0, 0.0, 1.0]])
EXTENTS = {0: np.array([45.0, 32.0, 22.0]), 1: np.array([38.0, 38.0, 26.0]), 2: np.array([50.0, 25.0, 30.0])}


def _scenes():
    rng = np.random.default_rng(3)
    scenes = []
    layouts = [[(0, -55, -40, 520), (1, 60, 45, 600)], [(2, 50, -50, 560), (0, -50, 55, 480)]]
    for si, layout in enumerate(layouts):
        objs, labels, Rs, ts = [], [], [], []
        for cls, x, y, z in layout:
            R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
            t = np.array([x, y, z], float)
            objs.append((EXTENTS[cls], R, t))
            labels.append(cls)
            Rs.append(R)
            ts.append(t)
        img, boxes = render_cuboids((SIZE, SIZE), K, objs, seed=si)
        boxes = np.clip(boxes, 0, SIZE)
        scenes.append((img, boxes, np.array(labels), np.array(Rs), np.array(ts)))
    return scenes


def _targets(scene):
    img, boxes, labels, Rs, ts = scene
    # the real (Rust) assigner; strategy 'center' (E0) needs no image/visibility
    return assign_targets((SIZE, SIZE), boxes, labels, Rs, ts, K, strategy="center")


@pytest.mark.slow
def test_small_model_learns_two_images():
    torch.manual_seed(0)
    torch.set_num_threads(1)  # 2 OpenMP threads spin-wait badly on a shared 2-core machine
    model = build_model(
        "sempose-r18-cpu",
        objects=[1, 2, 3],
        input_size=[SIZE, SIZE],
        neck={"channels": 32},
        head={"gn_groups": 8, "num_convs": 1, "pose_convs": 1, "iter_convs": 1},
    )
    scenes = _scenes()
    images = torch.stack([torch.from_numpy(s[0]).permute(2, 0, 1).float() / 255.0 for s in scenes])
    targets = [_targets(s) for s in scenes]
    Kb = torch.from_numpy(K).float().expand(2, 3, 3)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-4)
    steps = 200
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps, pct_start=0.1)
    model.train()
    for _ in range(steps):
        losses = model.compute_loss(model(images), targets, Kb)
        opt.zero_grad()
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        opt.step()
        sched.step()
    assert all(torch.isfinite(v) for v in losses.values())
    model.eval()
    dets = model.predict(images, Kb)
    for (_, boxes, labels, Rs, ts), det in zip(scenes, dets, strict=True):
        for box, lab, R, t in zip(boxes, labels, Rs, ts, strict=True):
            same = (det["obj_ids"] == lab + 1).nonzero().flatten()
            assert len(same), f"object {lab + 1} not detected"
            centres = (det["boxes"][same, :2] + det["boxes"][same, 2:]) / 2
            near = same[
                ((centres - torch.tensor((box[:2] + box[2:]) / 2)).norm(dim=1) < 8).nonzero().flatten()
            ]
            assert len(near), f"no detection of object {lab + 1} near its box"
            best = near[det["scores"][near].argmax()]
            R_pred = det["R"][best].double().numpy()
            rot_err = np.degrees(np.arccos(np.clip((np.trace(R_pred.T @ R) - 1) / 2, -1, 1)))
            t_err = np.linalg.norm(det["t"][best].double().numpy() - t)
            assert rot_err < 10.0, f"object {lab + 1}: rotation error {rot_err:.1f} deg"
            assert t_err < 20.0, f"object {lab + 1}: translation error {t_err:.1f} mm"
