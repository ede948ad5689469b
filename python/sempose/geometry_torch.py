"""Differentiable torch counterparts of :mod:`sempose.geometry` (same conventions).

Unlike the numpy/Rust path, degenerate inputs never raise here: normalisations are
eps-guarded so that the network always gets a finite rotation and a finite gradient.
Shapes: leading batch dimensions ``...`` are arbitrary.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from sempose.geometry import DEFAULT_FOCAL_REF

EPS = 1e-8


def rot6d_to_matrix(r6d: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """``(..., 6)`` → ``(..., 3, 3)``; the 6 values are the first two **columns** of R."""
    a1, a2 = r6d[..., 0:3], r6d[..., 3:6]
    e1 = F.normalize(a1, dim=-1, eps=eps)
    u2 = a2 - (e1 * a2).sum(-1, keepdim=True) * e1
    e2 = F.normalize(u2, dim=-1, eps=eps)
    e3 = torch.linalg.cross(e1, e2, dim=-1)
    return torch.stack((e1, e2, e3), dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` → ``(..., 6)``: first column then second column."""
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


def quaternion_to_matrix(q: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """``(..., 4)`` quaternions ``(w, x, y, z)`` (normalised with eps guard) → ``(..., 3, 3)``."""
    q = F.normalize(q, dim=-1, eps=eps)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def geodesic_distance(R_a: torch.Tensor, R_b: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Geodesic angle (radians) ``acos((tr(R_aᵀ R_b) − 1)/2)``, shape ``(...)``.

    The cosine is clamped to ``[−1+eps, 1−eps]`` so that the gradient of acos stays finite."""
    cos = ((R_a.transpose(-1, -2) @ R_b).diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    return torch.acos(cos.clamp(-1.0 + eps, 1.0 - eps))


def _depth_scale(K: torch.Tensor, focal_ref: float) -> torch.Tensor:
    if focal_ref > 0:
        return focal_ref / (0.5 * (K[..., 0, 0] + K[..., 1, 1]))
    return torch.ones_like(K[..., 0, 0])


def decode_translation(
    codes: torch.Tensor,
    anchors: torch.Tensor,
    strides: torch.Tensor,
    K: torch.Tensor,
    focal_ref: float = DEFAULT_FOCAL_REF,
) -> torch.Tensor:
    """Codes ``(..., 3)`` at ``anchors (..., 2)`` px, ``strides (...)`` px, ``K (..., 3, 3)``
    (broadcast) → ``t (..., 3)`` in mm. Inverse of :func:`encode_translation`."""
    tz = torch.exp(codes[..., 2]) * 1000.0 / _depth_scale(K, focal_ref)
    cx = anchors[..., 0] + codes[..., 0] * strides
    cy = anchors[..., 1] + codes[..., 1] * strides
    tx = (cx - K[..., 0, 2]) * tz / K[..., 0, 0]
    ty = (cy - K[..., 1, 2]) * tz / K[..., 1, 1]
    return torch.stack((tx, ty, tz), dim=-1)


def encode_translation(
    t: torch.Tensor,
    anchors: torch.Tensor,
    strides: torch.Tensor,
    K: torch.Tensor,
    focal_ref: float = DEFAULT_FOCAL_REF,
    eps: float = EPS,
) -> torch.Tensor:
    """``t (..., 3)`` mm → codes ``(..., 3)``; ``t_z`` is clamped to ``eps`` to stay finite."""
    tz = t[..., 2].clamp_min(eps)
    cx = K[..., 0, 0] * t[..., 0] / tz + K[..., 0, 2]
    cy = K[..., 1, 1] * t[..., 1] / tz + K[..., 1, 2]
    return torch.stack(
        (
            (cx - anchors[..., 0]) / strides,
            (cy - anchors[..., 1]) / strides,
            torch.log(tz / 1000.0 * _depth_scale(K, focal_ref)),
        ),
        dim=-1,
    )


def ray_rotation(t: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """``t (..., 3)`` (any unit; ``t_z > 0``) → ``R_ray (..., 3, 3)``: the smallest rotation that
    turns the optical axis ``(0, 0, 1)`` onto the viewing ray ``t/‖t‖`` (axis ``z × t̂``, angle
    ``acos(t̂_z)``). Allocentric and egocentric rotations are related by ``R_ego = R_ray · R_allo``
    (GDR-Net's ``allo_to_ego``): ``R_allo`` is what the camera would see of the object were it
    moved onto the optical axis at the same distance, so it is what the object's appearance
    determines, wherever the object lies in the image.

    Rodrigues with ``v = z × t̂``, ``c = t̂_z``: ``R = I + [v]× + [v]×² / (1 + c)``; finite for any
    ray with ``c > −1`` (every object in front of the camera)."""
    d = F.normalize(t, dim=-1, eps=eps)
    dx, dy, dz = d.unbind(-1)
    zero = torch.zeros_like(dx)
    # [v]× for v = (−d_y, d_x, 0)
    vx = torch.stack((zero, zero, dx, zero, zero, dy, -dx, -dy, zero), dim=-1).reshape(d.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=d.dtype, device=d.device).expand_as(vx)
    k = 1.0 / (1.0 + dz).clamp_min(eps)
    return eye + vx + (vx @ vx) * k[..., None, None]


def allocentric_to_egocentric(R_allo: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``R_allo (..., 3, 3)``, ``t (..., 3)`` → ``R_ego = R_ray(t) · R_allo``."""
    return ray_rotation(t) @ R_allo


def egocentric_to_allocentric(R_ego: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``R_ego (..., 3, 3)``, ``t (..., 3)`` → ``R_allo = R_ray(t)ᵀ · R_ego``."""
    return ray_rotation(t).transpose(-1, -2) @ R_ego


__all__ = [
    "allocentric_to_egocentric",
    "decode_translation",
    "egocentric_to_allocentric",
    "encode_translation",
    "geodesic_distance",
    "matrix_to_rot6d",
    "quaternion_to_matrix",
    "ray_rotation",
    "rot6d_to_matrix",
]
