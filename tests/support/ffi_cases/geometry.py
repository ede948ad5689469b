"""FFI error cases of the rotation/translation bindings (py_geometry.rs); see test_ffi_errors.py."""

import numpy as np
from scipy.spatial.transform import Rotation

from sempose import _geom as g

R = Rotation.random(3, random_state=0).as_matrix()
R6 = np.ascontiguousarray(g.matrix_to_rot6d(R))
Q = np.ascontiguousarray(np.array([[1.0, 0, 0, 0], [0.5, 0.5, 0.5, 0.5], [0.0, 1.0, 0, 0]]))
T = np.array([[10.0, -20.0, 800.0], [0.0, 5.0, 1200.0], [-40.0, 0.0, 600.0]])
ANCHORS = np.array([[100.0, 50.0], [320.0, 240.0], [4.0, 4.0]])
STRIDES = np.array([8.0, 16.0, 32.0])
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
CODES = np.ascontiguousarray(g.encode_translation(T, ANCHORS, STRIDES, K))

VALID = {
    "rot6d_to_matrix": (g.rot6d_to_matrix, (R6,), {}, set()),
    "matrix_to_rot6d": (g.matrix_to_rot6d, (R,), {}, set()),
    "quaternion_to_matrix": (g.quaternion_to_matrix, (Q,), {}, set()),
    "matrix_to_quaternion": (g.matrix_to_quaternion, (R,), {"tol": 1e-6}, set()),
    "geodesic_angle": (g.geodesic_angle, (R, R[::-1].copy()), {}, set()),
    # K (1, 3, 3) (the "ndim" mutation of a shared K) is a valid per-sample K broadcast.
    "encode_translation": (g.encode_translation, (T, ANCHORS, STRIDES, K), {"focal_ref": 1000.0}, {"3:ndim"}),
    "decode_translation": (
        g.decode_translation,
        (CODES, ANCHORS, STRIDES, K),
        {"focal_ref": 1000.0},
        {"3:ndim"},
    ),
    # NaN/Inf matrices are "not a rotation" (a result, not an error); N = 0 is valid.
    "first_non_rotation": (g.first_non_rotation, (R, 0.1), {}, {"0:nan", "0:inf", "0:empty"}),
}

CASES = {
    "first_non_rotation": [
        ("value", lambda: g.first_non_rotation(R, 0.6), r"tol: must be a finite number in \[0, 0.5\]"),
    ],
    "rot6d_to_matrix": [
        ("degenerate", lambda: g.rot6d_to_matrix(np.zeros((2, 6))), r"r6d: degenerate input at row 0"),
        (
            "degenerate",
            lambda: g.rot6d_to_matrix(np.array([[1.0, 0, 0, 1.0, 0, 0], [1.0, 0, 0, -3.0, 0, 0]])),
            r"r6d: degenerate input at row 0: second column",
        ),
        ("type", lambda: g.rot6d_to_matrix([[1.0, 0, 0, 0, 1, 0]]), r"r6d: expected a numpy array"),
        ("shape", lambda: g.rot6d_to_matrix(np.zeros((3, 5))), r"r6d: expected shape \(N, 6\), got \[3, 5\]"),
    ],
    "quaternion_to_matrix": [
        ("degenerate", lambda: g.quaternion_to_matrix(np.zeros((2, 4))), r"q: degenerate input at row 0"),
    ],
    "matrix_to_quaternion": [
        ("degenerate", lambda: g.matrix_to_quaternion(R * 2.0), r"R: degenerate input at row 0"),
    ],
    "geodesic_angle": [
        ("shape", lambda: g.geodesic_angle(R, R[:2].copy()), r"R_b: expected shape \(3, 3, 3\)"),
    ],
    "encode_translation": [
        (
            "degenerate",
            lambda: g.encode_translation(T * [1, 1, -1], ANCHORS, STRIDES, K),
            r"t: degenerate input at row 0: t_z must be > 0",
        ),
        (
            "value",
            lambda: g.encode_translation(T, ANCHORS, STRIDES, K * 0.0),
            r"K: focal lengths must be positive",
        ),
    ],
    "decode_translation": [
        ("value", lambda: g.decode_translation(CODES, ANCHORS, STRIDES, K * [[1], [0], [1]]), r"K"),
        ("shape", lambda: g.decode_translation(CODES, ANCHORS[:2].copy(), STRIDES, K), r"anchors"),
    ],
    "anchor_points": [
        (
            "value",
            lambda: g.anchor_points(0, 640, 8),
            r"anchor_points: height, width and stride must be positive",
        ),
        ("value", lambda: g.anchor_points(480, 640, 0), r"got \(480, 640, 0\)"),
        ("value", lambda: g.anchor_points(-1, 640, 8), r"got \(-1, 640, 8\)"),
    ],
}
