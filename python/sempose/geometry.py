"""Rotation and translation coders on numpy arrays (Rust core, exact, batched).

Conventions (fixed once for the whole project; "Conventions" in docs/design.md):

- ``R`` maps model to camera coordinates, ``x_cam = R @ x_model + t``; ``t`` in millimetres.
- 6D rotation = the first two **columns** of ``R``: ``r6d = [R[:,0], R[:,1]]`` flattened,
  decoded by Gram–Schmidt. Degenerate 6D vectors raise :class:`sempose.InvalidInputError`.
- Quaternions are ``(w, x, y, z)``, scalar first.
- Translation code at anchor ``a`` (px) of a level with stride ``s``:
  ``(Δx/s, Δy/s, ln(t_z/1000 · f_ref/f))`` with ``Δ = K t / t_z − a`` and ``f = (f_x+f_y)/2``;
  ``focal_ref <= 0`` turns the focal normalisation off.
- Anchor of cell ``(i, j)`` = cell centre ``((j+0.5)s, (i+0.5)s)``; a level has
  ``ceil(H/s) × ceil(W/s)`` cells.

All inputs must be C-contiguous float64 arrays; see :func:`as_f64` to convert.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sempose import _geom

DEFAULT_FOCAL_REF: float = _geom.DEFAULT_FOCAL_REF

F64 = npt.NDArray[np.float64]


def as_f64(x: npt.ArrayLike) -> F64:
    """Returns ``x`` as a C-contiguous float64 array (no copy when it already is one)."""
    return np.ascontiguousarray(x, dtype=np.float64)


def rot6d_to_matrix(r6d: F64) -> F64:
    """``(N, 6)`` 6D rotations → ``(N, 3, 3)`` rotation matrices."""
    return _geom.rot6d_to_matrix(r6d)


def matrix_to_rot6d(R: F64) -> F64:
    """``(N, 3, 3)`` rotations → ``(N, 6)``: first column then second column."""
    return _geom.matrix_to_rot6d(R)


def quaternion_to_matrix(q: F64) -> F64:
    """``(N, 4)`` quaternions ``(w, x, y, z)`` (normalised internally) → ``(N, 3, 3)``."""
    return _geom.quaternion_to_matrix(q)


def matrix_to_quaternion(R: F64, tol: float = 1e-6) -> F64:
    """``(N, 3, 3)`` rotations → ``(N, 4)`` unit quaternions with ``w >= 0``.

    Raises :class:`sempose.InvalidInputError` when a matrix is not a rotation within ``tol``."""
    return _geom.matrix_to_quaternion(R, tol)


def geodesic_angle(R_a: F64, R_b: F64) -> F64:
    """Geodesic angle in **radians**, ``(N,)``, between paired rotations ``(N, 3, 3)``."""
    return _geom.geodesic_angle(R_a, R_b)


def encode_translation(
    t: F64, anchors: F64, strides: F64, K: F64, focal_ref: float = DEFAULT_FOCAL_REF
) -> F64:
    """Translations ``t (N, 3)`` mm at ``anchors (N, 2)`` px with ``strides (N,)`` px and
    intrinsics ``K (3, 3)`` or ``(N, 3, 3)`` → codes ``(N, 3)``. ``t_z`` must be positive."""
    return _geom.encode_translation(t, anchors, strides, K, focal_ref)


def decode_translation(
    codes: F64, anchors: F64, strides: F64, K: F64, focal_ref: float = DEFAULT_FOCAL_REF
) -> F64:
    """Inverse of :func:`encode_translation`: codes ``(N, 3)`` → ``t (N, 3)`` mm."""
    return _geom.decode_translation(codes, anchors, strides, K, focal_ref)


def anchor_points(height: int, width: int, stride: int) -> F64:
    """Anchor points ``(ceil(H/s)·ceil(W/s), 2)`` as ``(x, y)`` px, row-major over cells."""
    return _geom.anchor_points(height, width, stride)


def scale_intrinsics(K: F64, sx: float, sy: float | None = None) -> F64:
    """K of an image resized by ``(sx, sy)`` (new size = old size · s), pixel-centre exact.

    The one place where K follows an image resize: ``u' = sx·(u + 0.5) − 0.5``."""
    sy = sx if sy is None else sy
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[..., 0, 0] *= sx
    K2[..., 0, 2] = sx * (K2[..., 0, 2] + 0.5) - 0.5
    K2[..., 1, 1] *= sy
    K2[..., 1, 2] = sy * (K2[..., 1, 2] + 0.5) - 0.5
    return K2


def crop_intrinsics(K: F64, x0: float, y0: float) -> F64:
    """K of an image cropped at top-left ``(x0, y0)`` px (or padded, for negative values)."""
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[..., 0, 2] -= x0
    K2[..., 1, 2] -= y0
    return K2


__all__ = [
    "DEFAULT_FOCAL_REF",
    "anchor_points",
    "as_f64",
    "crop_intrinsics",
    "decode_translation",
    "encode_translation",
    "geodesic_angle",
    "matrix_to_quaternion",
    "matrix_to_rot6d",
    "quaternion_to_matrix",
    "rot6d_to_matrix",
    "scale_intrinsics",
]
