"""The one rotation-validity rule of the core (``sempose.metrics.first_non_rotation`` and the
tolerances ``ROTATION_TOL`` / ``EVAL_ROTATION_TOL``) against NumPy."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sempose import InvalidInputError, _geom, metrics


def _numpy_first_bad(R: np.ndarray, tol: float) -> int | None:
    RtR = np.einsum("nji,njk->nik", R, R)
    orth = np.abs(RtR - np.eye(3)).reshape(-1, 9).max(axis=1)
    det = np.linalg.det(R)
    bad = np.flatnonzero(~((orth <= tol) & (np.abs(det - 1.0) <= tol) & (det > 0)))
    return int(bad[0]) if len(bad) else None


def test_tolerances_come_from_the_core() -> None:
    assert metrics.ROTATION_TOL == _geom.ROTATION_TOL == 1e-4
    assert metrics.EVAL_ROTATION_TOL == _geom.EVAL_ROTATION_TOL == 0.1


def test_reason_reads_like_the_error_messages() -> None:
    R = np.stack([np.eye(3), 1.1 * np.eye(3)])
    assert metrics.first_non_rotation(R, 0.1) == (1, "max|R^T R - I| = 0.21, det R = 1.331; tolerance 0.1")
    flip = np.diag([1.0, 1.0, -1.0])[None]
    assert metrics.first_non_rotation(flip, 0.5) == (0, "max|R^T R - I| = 0, det R = -1; tolerance 0.5")
    assert metrics.first_non_rotation(np.eye(3)[None], 0.0001) is None


@pytest.mark.parametrize("tol", [0.0, 1e-4, 0.02, 0.1, 0.5])
def test_first_non_rotation_matches_numpy(tol: float) -> None:
    rng = np.random.default_rng(7)
    base = Rotation.random(400, random_state=3).as_matrix()
    # Rotations, noisy ones (defects on both sides of every tolerance), scaled ones (only the
    # determinant out for some), reflections.
    noise = rng.normal(size=base.shape) * 10.0 ** rng.uniform(-7, -0.5, (len(base), 1, 1))
    R = base + np.where(rng.random((len(base), 1, 1)) < 0.7, noise, 0.0)
    scale = rng.uniform(0.97, 1.03, len(base))
    R[::7] *= scale[::7, None, None]
    R[::53] *= -1.0
    for start in range(0, len(R), 10):
        chunk = R[start:]
        got = metrics.first_non_rotation(chunk, tol)
        want = _numpy_first_bad(chunk, tol)
        assert (got[0] if got else None) == want, start
        if got is not None:
            i, why = got
            m = re.fullmatch(r"max\|R\^T R - I\| = (\S+), det R = (\S+); tolerance (\S+)", why)
            assert m, why
            orth = np.abs(chunk[i].T @ chunk[i] - np.eye(3)).max()
            det = np.linalg.det(chunk[i])
            assert float(m[1]) == pytest.approx(orth, rel=5e-3, abs=1e-12)
            assert float(m[2]) == pytest.approx(det, rel=5e-4, abs=1e-12)
            assert float(m[3]) == tol


def test_nan_is_not_a_rotation_and_empty_is_fine() -> None:
    R = np.stack([np.eye(3), np.full((3, 3), np.nan)])
    i, why = metrics.first_non_rotation(R, 0.1)
    assert i == 1 and "nan" in why
    assert metrics.first_non_rotation(np.zeros((0, 3, 3)), 0.1) is None


def test_bad_arguments() -> None:
    with pytest.raises(InvalidInputError, match=r"tol: must be a finite number in \[0, 0.5\]"):
        metrics.first_non_rotation(np.eye(3)[None], 0.7)
    with pytest.raises(InvalidInputError, match=r"R: expected shape \(N, 3, 3\)"):
        metrics.first_non_rotation(np.eye(3), 0.1)


def test_strict_checks_of_the_core_use_the_rule() -> None:
    """The metrics' own check (strict, and at the evaluation tolerance) rejects what the rule
    rejects, with the rule's words."""
    R = Rotation.random(2, random_state=0).as_matrix()
    R_bad = R.copy()
    R_bad[1] *= 1.0 + 2e-4  # defect ~4e-4: beyond ROTATION_TOL, within EVAL_ROTATION_TOL
    assert metrics.first_non_rotation(R_bad, metrics.ROTATION_TOL)[0] == 1
    assert metrics.first_non_rotation(R_bad, metrics.EVAL_ROTATION_TOL) is None
    rx = r"R_est: degenerate input at row 1: not a rotation \(max\|R\^T R"
    with pytest.raises(InvalidInputError, match=rx):
        metrics.rotation_error(R_bad, R)
    metrics.rotation_error(R_bad, R, rot_tol=metrics.EVAL_ROTATION_TOL)
