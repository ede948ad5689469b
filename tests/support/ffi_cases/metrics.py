"""FFI error cases of the metric bindings (py_metrics.rs); see test_ffi_errors.py for the structure."""

import numpy as np
from scipy.spatial.transform import Rotation

from sempose import _geom as g

PTS = np.random.default_rng(0).uniform(-50, 50, (40, 3))
RE = Rotation.random(3, random_state=1).as_matrix()
RG = Rotation.random(3, random_state=2).as_matrix()
TE = np.array([[1.0, 2.0, 800.0], [0.0, -3.0, 900.0], [5.0, 0.0, 700.0]])
TG = np.array([[0.0, 0.0, 810.0], [2.0, -1.0, 905.0], [4.0, 1.0, 690.0]])
K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
NO_SYM = np.zeros((0, 4, 4))
AXES = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
OFFSETS = np.zeros((2, 3))
SYMS = np.ascontiguousarray(g.symmetry_transforms(NO_SYM, AXES[:1].copy(), OFFSETS[:1].copy(), 0.5))
ERRORS = np.array([1.0, 20.0, np.inf, 60.0])
THRESH = np.array([10.0, 50.0])
IDX = np.array([0, 1, 0], dtype=np.int64)
MS = g.ModelSet([PTS, PTS[:10].copy()], [None, SYMS])
POSES = (RE, TE, RG, TG)

# Legitimately accepted mutations: +inf errors (missed targets); a shorter 1-D errors/thresholds
# array (any length is valid); K (1, 3, 3), the "ndim" mutation of a shared K (one K broadcast to
# all pairs, as in the geometry bindings).
INF_OK = {"0:inf", "0:shape", "1:shape"}
K_OK = {"5:ndim"}

VALID = {
    "add": (g.add, (PTS, *POSES), {}, set()),
    "add_s": (g.add_s, (PTS, *POSES), {}, set()),
    "mssd": (g.mssd, (PTS, *POSES), {"symmetries": SYMS}, set()),
    "mspd": (g.mspd, (PTS, *POSES, K), {"symmetries": SYMS}, K_OK),
    "reprojection_error": (g.reprojection_error, (PTS, *POSES, K), {}, K_OK),
    "rotation_error": (g.rotation_error, (RE, RG), {}, set()),
    "translation_error": (g.translation_error, (TE, TG), {}, set()),
    # No discrete symmetry is valid (an empty (0, 4, 4) array).
    "symmetry_transforms": (
        g.symmetry_transforms,
        (NO_SYM, AXES, OFFSETS),
        {"max_sym_disc_step": 0.1},
        {"0:empty"},
    ),
    "recall": (g.recall, (ERRORS, THRESH), {}, INF_OK),
    "auc_vocap": (g.auc_vocap, (ERRORS,), {"max_error": 100.0}, INF_OK),
    "auc_mean_recall": (g.auc_mean_recall, (ERRORS, THRESH), {}, INF_OK),
    "ModelSet.add": (MS.add, (IDX, *POSES), {}, set()),
    "ModelSet.add_s": (MS.add_s, (IDX, *POSES), {}, set()),
    "ModelSet.mssd": (MS.mssd, (IDX, *POSES), {}, set()),
    "ModelSet.mspd": (MS.mspd, (IDX, *POSES, K), {}, K_OK),
    "ModelSet.reprojection_error": (MS.reprojection_error, (IDX, *POSES, K), {}, K_OK),
}

NOT_ROT = RE.copy()
NOT_ROT[1] *= 1.01
BAD_SYM = SYMS.copy()
BAD_SYM[1, 3, 3] = 2.0

CASES = {
    "add": [
        (
            "degenerate",
            lambda: g.add(PTS, NOT_ROT, TE, RG, TG),
            r"R_est: degenerate input at row 1: not a rotation",
        ),
        (
            "shape",
            lambda: g.add(PTS, RE, TE[:2].copy(), RG, TG),
            r"t_est: expected shape \(3, 3\), got \[2, 3\]",
        ),
        ("type", lambda: g.add(PTS.tolist(), *POSES), r"pts: expected a numpy array of shape \(P, 3\)"),
    ],
    "add_s": [
        ("degenerate", lambda: g.add_s(PTS, RE, TE, -RG, TG), r"R_gt: degenerate input at row 0"),
        ("shape", lambda: g.add_s(PTS, RE, TE, RG[:1].copy(), TG), r"R_gt: expected shape \(3, 3, 3\)"),
    ],
    "mssd": [
        (
            "degenerate",
            lambda: g.mssd(PTS, *POSES, BAD_SYM),
            r"symmetries: degenerate input at row 1: last row",
        ),
        ("degenerate", lambda: g.mssd(PTS, *POSES, SYMS * 2.0), r"symmetries: degenerate input at row 0"),
        (
            "empty",
            lambda: g.mssd(PTS, *POSES, NO_SYM),
            r"symmetries: expected shape \(S, 4, 4\) \(non-empty\)",
        ),
    ],
    "mspd": [
        ("degenerate", lambda: g.mspd(PTS, *POSES, K * 0.0), r"K: focal lengths must be positive"),
        (
            "shape",
            lambda: g.mspd(PTS, *POSES, np.repeat(K[None], 2, 0)),
            r"K: expected shape \(3, 3\) or \(3, 3, 3\)",
        ),
    ],
    "reprojection_error": [
        ("degenerate", lambda: g.reprojection_error(PTS, *POSES, np.array(K * [[1], [1], [2]])), r"K: "),
        (
            "shape",
            lambda: g.reprojection_error(PTS, *POSES, K[:2].copy()),
            r"K: expected shape \(3, 3\) or \(B, 3, 3\)",
        ),
    ],
    "rotation_error": [
        ("degenerate", lambda: g.rotation_error(RE * 0.0, RG), r"R_est: degenerate input at row 0"),
    ],
    "translation_error": [
        (
            "shape",
            lambda: g.translation_error(TE, TG[:1].copy()),
            r"t_gt: expected shape \(3, 3\), got \[1, 3\]",
        ),
    ],
    "symmetry_transforms": [
        (
            "degenerate",
            lambda: g.symmetry_transforms(NO_SYM, AXES * 0.0, OFFSETS),
            r"continuous_axes: degenerate",
        ),
        (
            "value",
            lambda: g.symmetry_transforms(NO_SYM, AXES, OFFSETS, 0.0),
            r"max_sym_disc_step: must be a positive",
        ),
        (
            "value",
            lambda: g.symmetry_transforms(NO_SYM, AXES, OFFSETS, 1e-9),
            r"max_sym_disc_step: .* transforms",
        ),
        (
            "shape",
            lambda: g.symmetry_transforms(NO_SYM, AXES, OFFSETS[:1].copy()),
            r"continuous_offsets: expected",
        ),
        (
            "nan",
            lambda: g.symmetry_transforms(BAD_SYM * np.nan, AXES, OFFSETS),
            r"symmetries_discrete: contains",
        ),
        (
            "degenerate",
            lambda: g.symmetry_transforms(BAD_SYM, AXES, OFFSETS),
            r"symmetries_discrete: degenerate",
        ),
    ],
    "recall": [
        ("nan", lambda: g.recall(np.array([1.0, np.nan]), THRESH), r"errors: must be >= 0 or \+inf"),
        ("value", lambda: g.recall(-ERRORS, THRESH), r"errors: must be >= 0"),
        ("inf", lambda: g.recall(ERRORS, np.array([np.inf])), r"thresholds: contains a non-finite value"),
        ("empty", lambda: g.recall(np.zeros(0), THRESH), r"errors: must not be empty"),
    ],
    "auc_vocap": [
        ("value", lambda: g.auc_vocap(ERRORS, -1.0), r"max_error: must be positive"),
        ("value", lambda: g.auc_vocap(ERRORS, np.inf), r"max_error: must be positive and finite"),
        ("empty", lambda: g.auc_vocap(np.zeros(0)), r"errors: must not be empty"),
    ],
    "auc_mean_recall": [
        ("empty", lambda: g.auc_mean_recall(ERRORS, np.zeros(0)), r"thresholds: must not be empty"),
    ],
    "ModelSet": [
        ("empty", lambda: g.ModelSet([]), r"points: expected at least one model"),
        (
            "type",
            lambda: g.ModelSet(PTS),
            r"points: expected a list of arrays, got an array of shape \[40, 3\]",
        ),
        ("type", lambda: g.ModelSet(5), r"points: expected a list of arrays"),
        (
            "shape",
            lambda: g.ModelSet([PTS, PTS[:, :2].copy()]),
            r"points\[1\]: expected shape \(P, 3\), got \[40, 2\]",
        ),
        ("dtype", lambda: g.ModelSet([PTS.astype(np.float32)]), r"points\[0\]: expected dtype float64"),
        (
            "layout",
            lambda: g.ModelSet([np.asfortranarray(PTS)]),
            r"points\[0\]: array of shape \[40, 3\] is not C-cont",
        ),
        ("nan", lambda: g.ModelSet([PTS * np.nan]), r"points\[0\]: contains a non-finite value"),
        (
            "empty",
            lambda: g.ModelSet([np.zeros((0, 3))]),
            r"points\[0\]: expected shape \(P, 3\) \(non-empty\)",
        ),
        ("value", lambda: g.ModelSet([PTS], [None, None]), r"symmetries: expected a list of 1 entries"),
        ("degenerate", lambda: g.ModelSet([PTS], [BAD_SYM]), r"symmetries\[0\]: degenerate input at row 1"),
        (
            "dtype",
            lambda: g.ModelSet([PTS], [SYMS.astype(np.float32)]),
            r"symmetries\[0\]: expected dtype float64",
        ),
        ("type", lambda: g.ModelSet([PTS], 3), r"symmetries: expected a list of arrays"),
    ],
    "ModelSet.add": [
        (
            "value",
            lambda: MS.add(IDX + 1, *POSES),
            r"model_index: value 2 at index 1 is out of range \[0, 2\)",
        ),
        ("value", lambda: MS.add(IDX - 1, *POSES), r"model_index: value -1 at index 0 is out of range"),
        ("shape", lambda: MS.add(IDX[:2].copy(), *POSES), r"model_index: expected shape \(3,\), got \[2\]"),
        (
            "dtype",
            lambda: MS.add(IDX.astype(np.int32), *POSES),
            r"model_index: expected dtype int64, got dtype int32",
        ),
    ],
    "ModelSet.mspd": [
        ("degenerate", lambda: MS.mspd(IDX, *POSES, K * 0.0), r"K: focal lengths must be positive"),
    ],
}
