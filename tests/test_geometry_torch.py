"""The torch coders agree with the Rust ones (float64, 1e-6) and stay finite, with finite
gradients, on degenerate input."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sempose import geometry as g
from sempose import geometry_torch as tgeo
from support.rotation_refs import ray_rotation_reference

TOL = 1e-6
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def t64(x):
    return torch.from_numpy(np.ascontiguousarray(x))


def test_rot6d_to_matrix_agrees_with_rust():
    r6 = np.random.default_rng(0).normal(size=(200, 6))
    np.testing.assert_allclose(tgeo.rot6d_to_matrix(t64(r6)).numpy(), g.rot6d_to_matrix(r6), atol=TOL, rtol=0)
    R = Rotation.random(50, random_state=1).as_matrix()
    np.testing.assert_allclose(tgeo.matrix_to_rot6d(t64(R)).numpy(), g.matrix_to_rot6d(R), atol=1e-15)


def test_quaternion_to_matrix_agrees_with_rust():
    q = np.random.default_rng(2).normal(size=(200, 4))
    np.testing.assert_allclose(
        tgeo.quaternion_to_matrix(t64(q)).numpy(), g.quaternion_to_matrix(q), atol=TOL, rtol=0
    )


def test_geodesic_distance_agrees_with_rust():
    a = Rotation.random(200, random_state=3).as_matrix()
    # Include small and large angles, away from the eps clamp at 0 and pi.
    b = (
        Rotation.from_matrix(a) * Rotation.from_rotvec(np.random.default_rng(4).normal(size=(200, 3)))
    ).as_matrix()
    got = tgeo.geodesic_distance(t64(a), t64(b)).numpy()
    np.testing.assert_allclose(got, g.geodesic_angle(a, b), atol=TOL)


@pytest.mark.parametrize("focal_ref", [0.0, g.DEFAULT_FOCAL_REF])
def test_translation_coders_agree_with_rust(focal_ref):
    rng = np.random.default_rng(5)
    n = 100
    t = np.column_stack([rng.uniform(-200, 200, (n, 2)), rng.uniform(300, 2000, n)])
    anchors = rng.uniform(0, 640, (n, 2))
    strides = rng.choice([8.0, 16.0, 32.0, 64.0, 128.0], n)
    Ks = np.repeat(K[None], n, 0) * rng.uniform(0.8, 1.2, (n, 1, 1))
    Ks[:, 2] = [0, 0, 1]
    codes = g.encode_translation(t, anchors, strides, Ks, focal_ref)
    codes_t = tgeo.encode_translation(t64(t), t64(anchors), t64(strides), t64(Ks), focal_ref)
    np.testing.assert_allclose(codes_t.numpy(), codes, atol=TOL, rtol=0)
    back = tgeo.decode_translation(t64(codes), t64(anchors), t64(strides), t64(Ks), focal_ref)
    np.testing.assert_allclose(
        back.numpy(), g.decode_translation(codes, anchors, strides, Ks, focal_ref), rtol=1e-9
    )


def _finite_grad(fn, x):
    x = x.clone().requires_grad_(True)
    y = fn(x)
    assert torch.isfinite(y).all(), y
    y.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all(), x.grad
    return y


@pytest.mark.parametrize(
    "r6",
    [
        [0.0, 0, 0, 0, 0, 0],  # zero
        [1.0, 2, 3, 2, 4, 6],  # parallel columns
        [1e-12, 0, 0, 0, 1e-12, 0],  # tiny
        [0.0, 0, 0, 0, 1, 0],  # zero first column
    ],
)
def test_rot6d_degenerate_is_finite_with_finite_gradient(r6):
    _finite_grad(tgeo.rot6d_to_matrix, torch.tensor([r6], dtype=torch.float64))


def test_quaternion_zero_is_finite_with_finite_gradient():
    _finite_grad(tgeo.quaternion_to_matrix, torch.zeros(2, 4, dtype=torch.float64))


@pytest.mark.parametrize("angle", [0.0, np.pi])
def test_geodesic_at_zero_and_pi_has_finite_gradient(angle):
    R_b = torch.from_numpy(Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix())[None]
    d = _finite_grad(lambda R: tgeo.geodesic_distance(R, R_b), torch.eye(3, dtype=torch.float64)[None])
    assert abs(float(d.detach()[0]) - angle) < 2e-3  # the clamp at 1 - eps costs ~sqrt(2 eps)


def test_encode_non_positive_depth_is_finite_with_finite_gradient():
    t = torch.tensor([[10.0, 5.0, 0.0], [1.0, 1.0, -100.0]], dtype=torch.float64)
    anchors = torch.tensor([[100.0, 100.0], [50.0, 50.0]], dtype=torch.float64)
    strides = torch.tensor([8.0, 16.0], dtype=torch.float64)
    Kt = torch.from_numpy(K)
    _finite_grad(lambda x: tgeo.encode_translation(x, anchors, strides, Kt), t)


def test_ray_rotation_is_the_smallest_rotation_onto_the_ray():
    """Independent reference: scipy's rotation vector (axis z × t̂, angle acos t̂_z)."""
    rng = np.random.default_rng(3)
    t = np.column_stack([rng.uniform(-600, 600, 50), rng.uniform(-400, 400, 50), rng.uniform(50, 2000, 50)])
    t[0] = (0.0, 0.0, 700.0)  # on the optical axis: the identity
    d = t / np.linalg.norm(t, axis=1, keepdims=True)
    want = ray_rotation_reference(t)
    got = tgeo.ray_rotation(torch.from_numpy(t)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(got @ np.array([0.0, 0.0, 1.0]), d, atol=1e-12)


def test_allocentric_round_trip_and_invariance_along_the_ray():
    rng = np.random.default_rng(4)
    R = torch.from_numpy(Rotation.random(20, random_state=4).as_matrix())
    t = torch.from_numpy(np.column_stack([rng.uniform(-300, 300, (20, 2)), rng.uniform(300, 1500, 20)]))
    allo = tgeo.egocentric_to_allocentric(R, t)
    torch.testing.assert_close(tgeo.allocentric_to_egocentric(allo, t), R, atol=1e-12, rtol=0)
    # the allocentric rotation depends on the ray only, not on the distance along it
    torch.testing.assert_close(tgeo.egocentric_to_allocentric(R, 2.5 * t), allo, atol=1e-12, rtol=0)
    # the rotation between the viewing ray and the object is what the allocentric R keeps:
    # R_egoᵀ t̂ (the ray in the object frame) equals R_alloᵀ z
    ray_obj = (R.transpose(-1, -2) @ (t / t.norm(dim=-1, keepdim=True))[..., None])[..., 0]
    torch.testing.assert_close(ray_obj, allo[..., 2, :], atol=1e-12, rtol=0)
