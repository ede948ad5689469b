"""PoseCoder round trips and agreement with the Rust coder (sempose.geometry)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sempose import geometry as g
from sempose.model.coder import PoseCoder, matrix_to_quaternion
from support.rotation_refs import ray_rotation_reference

K = np.array([[1066.8, 0, 313.0], [0, 1067.5, 241.3], [0, 0, 1]])


def _points(n, seed):
    rng = np.random.default_rng(seed)
    t = np.column_stack([rng.uniform(-200, 200, n), rng.uniform(-200, 200, n), rng.uniform(300, 2000, n)])
    anchors = rng.uniform(0, 640, (n, 2))
    strides = rng.choice([8.0, 16.0, 32.0, 64.0, 128.0], n)
    return t, anchors, strides


@pytest.mark.parametrize("focal_ref", [1000.0, 0.0, 572.4])
def test_translation_code_matches_rust(focal_ref):
    t, a, s = _points(64, 0)
    coder = PoseCoder(focal_ref=focal_ref)
    T = lambda x: torch.from_numpy(np.asarray(x))  # noqa: E731
    code_t = coder.encode_translation(T(t), T(a), T(s), T(K))
    code_r = g.encode_translation(t, a, s, K, focal_ref)
    np.testing.assert_allclose(code_t.numpy(), code_r, rtol=1e-10, atol=1e-10)
    # decode a Rust code in torch and a torch code in Rust
    np.testing.assert_allclose(coder.decode_translation(T(code_r), T(a), T(s), T(K)).numpy(), t, rtol=1e-10)
    np.testing.assert_allclose(g.decode_translation(code_t.numpy(), a, s, K, focal_ref), t, rtol=1e-10)
    np.testing.assert_allclose(
        coder.decode_target_translation(T(code_r), T(a), T(s), T(K)).numpy(), t, rtol=1e-10
    )


def test_translation_float32_round_trip_per_image_K():
    t, a, s = _points(32, 1)
    Ks = np.repeat(K[None], 32, 0)
    Ks[:, 0, 0] *= np.linspace(0.5, 2, 32)
    coder = PoseCoder()
    args = [torch.tensor(x, dtype=torch.float32) for x in (a, s, Ks)]
    code = coder.encode_translation(torch.tensor(t, dtype=torch.float32), *args)
    np.testing.assert_allclose(code.numpy(), g.encode_translation(t, a, s, Ks), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(coder.decode_translation(code, *args).numpy(), t, rtol=1e-4)


def test_direct_translation_is_metres():
    coder = PoseCoder(translation="direct")
    t = torch.tensor([[10.0, -20.0, 750.0]])
    code = coder.encode_translation(t, torch.zeros(1, 2), torch.ones(1), torch.eye(3))
    torch.testing.assert_close(code, torch.tensor([[0.01, -0.02, 0.75]]))
    torch.testing.assert_close(
        coder.decode_translation(code, torch.zeros(1, 2), torch.ones(1), torch.eye(3)), t
    )


def test_rotation_6d_matches_rust_columns():
    R = Rotation.random(40, random_state=2).as_matrix()
    coder = PoseCoder()
    r6 = coder.encode_rotation(torch.from_numpy(R))
    np.testing.assert_allclose(r6.numpy(), g.matrix_to_rot6d(R), atol=1e-12)
    # non-orthogonal 6D input decodes like the Rust Gram-Schmidt
    noisy = g.matrix_to_rot6d(R) + np.random.default_rng(3).normal(0, 0.2, (40, 6))
    np.testing.assert_allclose(
        coder.decode_rotation(torch.from_numpy(noisy)).numpy(),
        g.rot6d_to_matrix(np.ascontiguousarray(noisy)),
        atol=1e-10,
    )


def test_quaternion_matches_rust_and_scipy():
    rot = Rotation.random(200, random_state=4)
    R = rot.as_matrix()
    q = matrix_to_quaternion(torch.from_numpy(R)).numpy()
    q_rust = g.matrix_to_quaternion(R)
    np.testing.assert_allclose(q, q_rust, atol=1e-9)  # both have w >= 0
    xyzw = rot.as_quat()
    ref = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1) * np.sign(xyzw[:, 3:])
    np.testing.assert_allclose(q, ref, atol=1e-9)
    coder = PoseCoder(rotation="quat")
    assert coder.rot_dim == 4
    np.testing.assert_allclose(coder.decode_rotation(torch.from_numpy(q)).numpy(), R, atol=1e-9)
    # 180-degree rotations (w = 0) are well conditioned too
    R180 = Rotation.from_rotvec(np.pi * np.eye(3)).as_matrix()
    np.testing.assert_allclose(
        coder.decode_rotation(coder.encode_rotation(torch.from_numpy(R180))).numpy(), R180, atol=1e-9
    )


def test_box_coder_round_trip_and_values():
    coder = PoseCoder()
    anchors = torch.tensor([[12.0, 20.0], [100.0, 4.0]])
    strides = torch.tensor([8.0, 16.0])
    boxes = torch.tensor([[4.0, 10.0, 30.0, 44.0], [80.0, 0.0, 132.0, 36.0]])
    reg = coder.encode_boxes(boxes, anchors, strides)
    torch.testing.assert_close(reg[0], torch.tensor([1.0, 1.25, 2.25, 3.0]))
    torch.testing.assert_close(coder.decode_boxes(reg, anchors, strides), boxes)


def test_coder_rejects_unknown_modes():
    with pytest.raises(ValueError, match="rotation"):
        PoseCoder(rotation="euler")
    with pytest.raises(ValueError, match="translation"):
        PoseCoder(translation="polar")


@pytest.mark.parametrize("rotation", ["6d", "quat"])
def test_allocentric_decode_applies_the_ray_of_the_predicted_translation(rotation):
    t, a, s = _points(32, 5)
    R_code = Rotation.random(32, random_state=5).as_matrix()
    T = lambda x: torch.from_numpy(np.asarray(x))  # noqa: E731
    ego, allo = PoseCoder(rotation), PoseCoder(rotation, rotation_frame="allocentric")
    code_t = ego.encode_translation(T(t), T(a), T(s), T(K))
    code_r = ego.encode_rotation(T(R_code))
    _, R_ego, t_ego = ego.decode(torch.zeros(32, 4, dtype=torch.float64), code_r, code_t, T(a), T(s), T(K))
    _, R_allo, t_allo = allo.decode(torch.zeros(32, 4, dtype=torch.float64), code_r, code_t, T(a), T(s), T(K))
    np.testing.assert_allclose(R_ego.numpy(), R_code, atol=1e-10)
    np.testing.assert_allclose(t_allo.numpy(), t_ego.numpy(), rtol=1e-12)
    np.testing.assert_allclose(R_allo.numpy(), ray_rotation_reference(t) @ R_code, atol=1e-10)
    # the loss's target is the inverse map
    np.testing.assert_allclose(allo.rotation_target(R_allo, t_allo).numpy(), R_code, atol=1e-10)
    np.testing.assert_allclose(ego.rotation_target(R_allo, t_allo).numpy(), R_allo.numpy())


def test_coder_rejects_unknown_rotation_frame():
    with pytest.raises(ValueError, match="rotation_frame"):
        PoseCoder(rotation_frame="object")
