"""Independent (scipy) references shared by the rotation tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def ray_rotation_reference(t: np.ndarray) -> np.ndarray:
    """``t (N, 3)`` → ``(N, 3, 3)``: the rotation by ``acos(t̂_z)`` about ``z × t̂`` (the identity
    on the optical axis), from scipy's rotation vectors."""
    d = t / np.linalg.norm(t, axis=-1, keepdims=True)
    axis = np.cross([0.0, 0.0, 1.0], d)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    unit = np.where(sin > 1e-12, axis / np.maximum(sin, 1e-300), 0.0)
    return Rotation.from_rotvec(unit * np.arctan2(sin, d[:, 2:])).as_matrix()
