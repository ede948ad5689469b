"""Losses against independent numpy/scipy computations."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sempose import InvalidInputError
from sempose import geometry as g
from sempose.model.coder import PoseCoder
from sempose.model.config import LossConfig
from sempose.model.losses import SEMPoseLoss, chordal_loss, geodesic_loss, quaternion_loss
from support.rotation_refs import ray_rotation_reference

K = np.array([[500.0, 0, 160.0], [0, 500.0, 120.0], [0, 0, 1]])
P, C = 6, 3


def _case(seed=0, rotation="6d", translation="offset_depth"):
    """Outputs and targets over P points, points 1, 3, 4 positive."""
    rng = np.random.default_rng(seed)
    anchors = rng.uniform(0, 300, (P, 2))
    strides = np.array([8.0, 8.0, 16.0, 16.0, 32.0, 64.0])
    labels = np.array([-1, 0, -1, 2, 1, -1])
    R_gt = Rotation.random(P, random_state=seed).as_matrix()
    t_gt = np.column_stack([rng.uniform(-100, 100, P), rng.uniform(-100, 100, P), rng.uniform(400, 900, P)])
    R_pr = Rotation.random(P, random_state=seed + 1).as_matrix()
    t_pr = t_gt + rng.normal(0, 30, (P, 3))
    coder = PoseCoder(rotation, translation)
    f32 = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
    box_gt = rng.uniform(0.5, 3, (P, 4))
    box_pr = box_gt + rng.uniform(-0.3, 0.3, (P, 4))
    outputs = {
        "cls_logits": f32(rng.normal(0, 2, (1, P, C))),
        "bbox_regression": f32(box_pr[None]),
        "rotation": coder.encode_rotation(f32(R_pr))[None],
        "translation": coder.encode_translation(f32(t_pr), f32(anchors), f32(strides), f32(K))[None],
        "anchors": f32(anchors),
        "strides": f32(strides),
    }
    target = {
        "labels": labels,
        "gt_index": np.where(labels >= 0, np.arange(P), -1),
        "box_targets": box_gt.astype(np.float32),
        "rot6d": g.matrix_to_rot6d(R_gt).astype(np.float32),
        "trans": g.encode_translation(t_gt, anchors, strides, K).astype(np.float32),
        "anchors": anchors.astype(np.float32),
        "strides": strides.astype(np.float32),
    }
    ref = dict(labels=labels, R_gt=R_gt, t_gt=t_gt, R_pr=R_pr, t_pr=t_pr, box_gt=box_gt, box_pr=box_pr)
    return outputs, target, ref


def _giou_np(a, b):
    """GIoU loss of boxes given as (l, t, r, b) around the same anchor."""
    A = np.stack([-a[:, 0], -a[:, 1], a[:, 2], a[:, 3]], 1)
    B = np.stack([-b[:, 0], -b[:, 1], b[:, 2], b[:, 3]], 1)
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    lt, rb = np.maximum(A[:, :2], B[:, :2]), np.minimum(A[:, 2:], B[:, 2:])
    inter = np.clip(rb - lt, 0, None).prod(1)
    union = area(A) + area(B) - inter
    hull = (np.maximum(A[:, 2:], B[:, 2:]) - np.minimum(A[:, :2], B[:, :2])).prod(1)
    return 1 - (inter / union - (hull - union) / hull)


def test_loss_terms_match_numpy_reference():
    outputs, target, ref = _case()
    cfg = LossConfig(cls=1.0, box=2.0, rot=3.0, trans_xy=10.0, trans_z=5.0)
    losses = SEMPoseLoss(cfg, PoseCoder(), C)(outputs, [target], torch.tensor(K))
    pos = ref["labels"] >= 0
    # focal loss, alpha 0.25, gamma 2, summed / num_pos
    x = outputs["cls_logits"][0].double().numpy()
    y = np.zeros((P, C))
    y[pos, ref["labels"][pos]] = 1
    p = 1 / (1 + np.exp(-x))
    ce = -(y * np.log(p) + (1 - y) * np.log(1 - p))
    p_t = p * y + (1 - p) * (1 - y)
    focal = ((0.25 * y + 0.75 * (1 - y)) * ce * (1 - p_t) ** 2).sum() / pos.sum()
    np.testing.assert_allclose(float(losses["loss_cls"]), focal, rtol=1e-4)
    np.testing.assert_allclose(
        float(losses["loss_box"]), 2.0 * _giou_np(ref["box_pr"][pos], ref["box_gt"][pos]).mean(), rtol=1e-4
    )
    ang = (Rotation.from_matrix(ref["R_gt"][pos]).inv() * Rotation.from_matrix(ref["R_pr"][pos])).magnitude()
    np.testing.assert_allclose(float(losses["loss_rot"]), 3.0 * ang.mean(), rtol=1e-4)
    d = (ref["t_pr"][pos] - ref["t_gt"][pos]) / 1000.0  # metres
    np.testing.assert_allclose(
        float(losses["loss_trans_xy"]), 10.0 * np.linalg.norm(d[:, :2], axis=1).mean(), rtol=1e-4
    )
    np.testing.assert_allclose(float(losses["loss_trans_z"]), 5.0 * np.abs(d[:, 2]).mean(), rtol=1e-4)
    total = sum(float(v) for k, v in losses.items() if k != "loss")
    np.testing.assert_allclose(float(losses["loss"]), total, rtol=1e-6)


@pytest.mark.parametrize(
    "rotation,translation,joint", [("quat", "offset_depth", False), ("6d", "direct", True)]
)
def test_ablation_losses(rotation, translation, joint):
    outputs, target, ref = _case(1, rotation, translation)
    cfg = LossConfig(translation="joint" if joint else "split")
    losses = SEMPoseLoss(cfg, PoseCoder(rotation, translation), C)(outputs, [target], torch.tensor(K))
    pos = ref["labels"] >= 0
    ang = (Rotation.from_matrix(ref["R_gt"][pos]).inv() * Rotation.from_matrix(ref["R_pr"][pos])).magnitude()
    np.testing.assert_allclose(float(losses["loss_rot"]), ang.mean(), rtol=1e-3)  # 2 acos|<q,q>| = angle
    d = (ref["t_pr"][pos] - ref["t_gt"][pos]) / 1000.0
    if joint:
        assert "loss_trans_xy" not in losses
        np.testing.assert_allclose(
            float(losses["loss_trans"]), 10 * np.linalg.norm(d, axis=1).mean(), rtol=1e-3
        )
    else:
        np.testing.assert_allclose(float(losses["loss_trans_z"]), 10 * np.abs(d[:, 2]).mean(), rtol=1e-3)


def test_geodesic_and_quaternion_loss_known_angles():
    theta = torch.tensor([0.1, 1.0, 2.5], dtype=torch.float64)
    R_gt = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    Rz = torch.zeros(3, 3, 3, dtype=torch.float64)
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = (
        theta.cos(), -theta.sin(), theta.sin(), theta.cos(), 1.0)  # fmt: skip
    torch.testing.assert_close(geodesic_loss(Rz, R_gt), theta)
    q = (
        torch.stack([torch.cos(theta / 2), 0 * theta, 0 * theta, -torch.sin(theta / 2)], 1) * 3.0
    )  # unnormalised, sign-flipped axis
    torch.testing.assert_close(quaternion_loss(q, R_gt), theta)


def test_chordal_loss_is_two_sin_half_angle_with_a_gradient_at_180_degrees():
    theta = torch.tensor([1e-3, 0.1, 1.0, 2.5, np.pi], dtype=torch.float64)
    axes = Rotation.random(5, random_state=3).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R_gt = torch.tensor(Rotation.random(5, random_state=4).as_matrix())
    R_pred = R_gt @ torch.tensor(Rotation.from_rotvec(axes * theta.numpy()[:, None]).as_matrix())
    want = np.sqrt(0.5 * ((R_pred - R_gt).numpy() ** 2).sum(axis=(1, 2)))  # numpy Frobenius
    got = chordal_loss(R_pred, R_gt)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(got.numpy(), 2 * np.sin(theta.numpy() / 2), rtol=1e-5, atol=1e-6)
    # 180°: the geodesic angle's gradient direction degenerates there, the chordal one does not
    x = R_pred.clone().requires_grad_(True)
    chordal_loss(x, R_gt).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and float(x.grad[-1].norm()) > 0.1
    # symmetric: the minimum over R_gt·S_k
    S = torch.tensor(np.stack([np.eye(3), Rotation.from_rotvec([0, 0, np.pi]).as_matrix()]))
    sym = S.expand(5, 2, 3, 3)
    got_sym = chordal_loss(R_gt @ S[1], R_gt, sym)
    assert float(got_sym.max()) < 1e-5


def test_chordal_rotation_loss_option_in_the_total_loss():
    outputs, target, ref = _case(5)
    losses = SEMPoseLoss(LossConfig(rotation_loss="chordal"), PoseCoder(), C)(
        outputs, [target], torch.tensor(K)
    )
    pos = ref["labels"] >= 0
    d = ref["R_pr"][pos] - ref["R_gt"][pos]
    want = np.sqrt(0.5 * (d**2).sum(axis=(1, 2))).mean()
    np.testing.assert_allclose(float(losses["loss_rot"]), want, rtol=1e-4)


def test_symmetric_rotation_loss_takes_the_closest_symmetry():
    outputs, target, ref = _case(2)
    S = Rotation.from_rotvec([0, 0, np.pi]).as_matrix()
    # predictions are GT·S (a symmetric object seen "the other way round")
    R_sym = ref["R_gt"] @ S
    outputs["rotation"] = PoseCoder().encode_rotation(torch.tensor(R_sym, dtype=torch.float32))[None]
    target["sym_R"] = np.stack([np.stack([np.eye(3), S])] * P).astype(np.float32)  # (G, 2, 3, 3)
    plain = SEMPoseLoss(LossConfig(), PoseCoder(), C)(outputs, [target], torch.tensor(K))
    sym = SEMPoseLoss(LossConfig(symmetric_rotation=True), PoseCoder(), C)(outputs, [target], torch.tensor(K))
    np.testing.assert_allclose(float(plain["loss_rot"]), np.pi, rtol=1e-3)
    assert float(sym["loss_rot"]) < 1e-2
    del target["sym_R"]
    with pytest.raises(InvalidInputError, match="sym_R"):
        SEMPoseLoss(LossConfig(symmetric_rotation=True), PoseCoder(), C)(outputs, [target], torch.tensor(K))


def test_no_positives_gives_finite_zero_pose_losses_with_gradient():
    outputs, target, _ = _case(3)
    target["labels"][:] = -1
    target["gt_index"][:] = -1
    for v in outputs.values():
        v.requires_grad_(v.is_floating_point())
    losses = SEMPoseLoss(LossConfig(), PoseCoder(), C)(outputs, [target], torch.tensor(K))
    assert losses["loss_rot"].item() == 0.0 and losses["loss_box"].item() == 0.0
    losses["loss"].backward()
    assert torch.isfinite(outputs["cls_logits"].grad).all() and outputs["cls_logits"].grad.abs().sum() > 0


def test_bad_targets_name_the_key():
    outputs, target, _ = _case(4)
    loss = SEMPoseLoss(LossConfig(), PoseCoder(), C)
    bad = dict(target, rot6d=target["rot6d"][:, :4])
    with pytest.raises(InvalidInputError, match="rot6d"):
        loss(outputs, [bad], torch.tensor(K))
    with pytest.raises(InvalidInputError, match="trans"):
        loss(outputs, [{k: v for k, v in target.items() if k != "trans"}], torch.tensor(K))
    with pytest.raises(InvalidInputError, match="anchors"):
        loss(outputs, [dict(target, anchors=target["anchors"] + 4)], torch.tensor(K))
    with pytest.raises(InvalidInputError, match="K"):
        loss(outputs, [target], torch.eye(4))


@pytest.mark.parametrize("rotation_loss", ["geodesic", "chordal"])
def test_allocentric_rotation_loss_compares_the_code_with_the_ray_relative_gt(rotation_loss):
    """The code is R relative to the GT viewing ray (scipy reference: rotation by acos t̂_z
    about z × t̂); symmetries still act on the model side."""
    outputs, target, ref = _case(7)
    coder = PoseCoder(rotation_frame="allocentric")
    pos = ref["labels"] >= 0
    R_ray = ray_rotation_reference(ref["t_gt"][pos])
    R_allo_gt = np.transpose(R_ray, (0, 2, 1)) @ ref["R_gt"][pos]
    losses = SEMPoseLoss(LossConfig(rotation_loss=rotation_loss), coder, C)(
        outputs, [target], torch.tensor(K)
    )
    if rotation_loss == "chordal":
        diff = ref["R_pr"][pos] - R_allo_gt
        want = np.sqrt(0.5 * (diff**2).sum(axis=(1, 2))).mean()
    else:
        want = (
            (Rotation.from_matrix(R_allo_gt).inv() * Rotation.from_matrix(ref["R_pr"][pos]))
            .magnitude()
            .mean()
        )
    np.testing.assert_allclose(float(losses["loss_rot"]), want, rtol=1e-4)
    # a code equal to the allocentric GT costs nothing, with symmetries or without
    outputs["rotation"][0, pos] = coder.encode_rotation(torch.tensor(R_allo_gt, dtype=torch.float32))
    target["sym_R"] = np.stack([np.eye(3), Rotation.from_rotvec([0, 0, np.pi]).as_matrix()])[None].repeat(
        P, 0
    )
    for sym in (False, True):
        cfg = LossConfig(rotation_loss=rotation_loss, symmetric_rotation=sym)
        losses = SEMPoseLoss(cfg, coder, C)(outputs, [target], torch.tensor(K))
        assert float(losses["loss_rot"]) < 2e-3
