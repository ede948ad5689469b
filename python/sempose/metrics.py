"""Pose-error metrics with bop_toolkit semantics, computed exactly in the Rust core.

Conventions ("Conventions" and "Metrics and protocols" in docs/design.md):

- Model points ``pts`` are ``(P, 3)`` float64 in **millimetres**, in the model frame.
- Poses map model to camera coordinates, ``x_cam = R @ x + t``: rotations ``R_est, R_gt``
  ``(B, 3, 3)`` (rotation matrices within :data:`ROTATION_TOL`; anything else is rejected),
  translations ``t_est, t_gt`` ``(B, 3)`` mm. Every pose error returns a ``(B,)`` float64 array,
  one value per pose pair. ADD-S queries one k-d tree built in the model frame with
  ``R_estᵀ``, so for a rotation that is orthonormal only to ``ε`` it differs from bop_toolkit
  (which uses the matrix as given) by ``O(ε·|x|)``; orthonormalise such inputs first.
- Intrinsics ``K`` are ``(3, 3)`` (shared) or ``(B, 3, 3)`` (one per pair), zero skew, last
  row ``(0, 0, 1)``. A projection of a point behind the camera (``z <= 0``) is undefined:
  pixel errors are then ``+inf``.
- Symmetries are ``(S, 4, 4)`` transforms of the model frame (translation in mm), as built by
  :func:`symmetry_transforms` from a ``models_info.json`` entry (identity first). ``None``
  means "no symmetry" (identity only).

Errors:

- ``add``: mean distance of corresponding points, ``mean_x ‖(R_e x + t_e) − (R_g x + t_g)‖``.
- ``add_s``: mean distance of each GT-posed point to the nearest estimate-posed point (exact
  nearest neighbour, bop_toolkit ``adi``).
- ``mssd`` / ``mspd``: max point distance in 3D (mm) / in the image (px), minimised over the
  symmetries (bop_toolkit ``mssd``/``mspd``).
- ``reprojection_error``: mean 2D distance of the projected points (px).
- ``rotation_error``: ``acos(clip((tr(R_e R_gᵀ) − 1)/2, −1, 1))`` in **degrees**;
  ``translation_error``: ``‖t_e − t_g‖`` in mm.

Recall and AUC take errors ``(N,)`` where a missed target is ``+inf`` (NaN is rejected). An
estimate is correct when its error is **strictly below** a threshold.

For many estimates over a fixed set of objects use :class:`ModelSet`: models are prepared once
(k-d tree in the model frame, symmetry set) and every batch is scored in parallel.

Bad input (wrong shape or dtype, NaN/Inf, empty, a matrix that is not a rotation, …) raises
:class:`sempose.InvalidInputError` naming the argument and the shape received.

What counts as a rotation is one rule of the Rust core, used by every check of the project
(metrics, renderer, results files, evaluator): ``max|RᵀR − I| <= tol``, ``|det R − 1| <= tol``
and ``det R > 0``, with the tolerances :data:`ROTATION_TOL` (strict) and
:data:`EVAL_ROTATION_TOL` (real BOP files); :func:`first_non_rotation` applies it to a batch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, overload

import numpy as np
import numpy.typing as npt

from sempose import _geom
from sempose.errors import InvalidInputError

F64 = npt.NDArray[np.float64]

#: Strict tolerance of the rotation check (``max|RᵀR − I|`` and ``|det R − 1|``): the default of
#: the metrics on ``R_est``/``R_gt`` and the tolerance results files are written with.
ROTATION_TOL: float = _geom.ROTATION_TOL

#: Default tolerance of the evaluation path (``rot_tol=`` of :class:`ModelSet` methods and
#: :func:`rotation_error`): real BOP files are orthonormal only to about 1e-2; a matrix
#: further than this from SO(3), or with ``det R <= 0``, is not a rotation.
EVAL_ROTATION_TOL: float = _geom.EVAL_ROTATION_TOL

#: Largest rotation tolerance any check accepts: up to 0.5, ``|det R − 1| <= tol`` keeps
#: ``det R >= 0.5``; beyond it matrices far from any rotation would pass.
MAX_ROTATION_TOL: float = _geom.MAX_ROTATION_TOL

#: bop_toolkit's default discretisation step of continuous symmetries (radians): 315 steps.
DEFAULT_MAX_SYM_DISC_STEP = 0.01

#: Thresholds of GDR-Net's YCB-V "AUC" (mean recall at 1, 2, …, 10 cm), in mm.
MEAN_RECALL_THRESHOLDS_MM: tuple[float, ...] = tuple(10.0 * i for i in range(1, 11))

#: Upper limit of the VOCap AUC on YCB-V (0.1 m), in mm.
VOCAP_MAX_MM = 100.0


def _f64(x: npt.ArrayLike, name: str) -> F64:
    """``x`` as a C-contiguous float64 array, or InvalidInputError naming ``name``."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    try:
        arr = np.asarray(x)
        if arr.dtype.kind not in "iuf":
            raise TypeError(f"dtype {arr.dtype}")
        return np.ascontiguousarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: cannot convert to a float64 array ({exc})") from None


def _index(x: npt.ArrayLike, name: str = "model_index") -> npt.NDArray[np.int64]:
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: cannot convert to an int64 array ({exc})") from None
    if arr.dtype.kind not in "iu":
        raise InvalidInputError(
            f"{name}: expected integers of shape (B,), got dtype {arr.dtype} shape {list(arr.shape)}"
        )
    return np.ascontiguousarray(arr, dtype=np.int64)


def _poses(
    R_est: npt.ArrayLike, t_est: npt.ArrayLike, R_gt: npt.ArrayLike, t_gt: npt.ArrayLike
) -> tuple[F64, F64, F64, F64]:
    return _f64(R_est, "R_est"), _f64(t_est, "t_est"), _f64(R_gt, "R_gt"), _f64(t_gt, "t_gt")


def _syms(symmetries: npt.ArrayLike | None, name: str = "symmetries") -> F64 | None:
    return None if symmetries is None else _f64(symmetries, name)


def add(
    pts: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike, R_gt: npt.ArrayLike, t_gt: npt.ArrayLike
) -> F64:
    """ADD (mm), ``(B,)``: ``mean_x ‖(R_e x + t_e) − (R_g x + t_g)‖`` over ``pts (P, 3)`` mm."""
    return _geom.add(_f64(pts, "pts"), *_poses(R_est, t_est, R_gt, t_gt))


def add_s(
    pts: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike, R_gt: npt.ArrayLike, t_gt: npt.ArrayLike
) -> F64:
    """ADD-S (mm), ``(B,)``: mean over GT-posed points of the distance to the nearest
    estimate-posed point (exact; one k-d tree in the model frame serves all pairs)."""
    return _geom.add_s(_f64(pts, "pts"), *_poses(R_est, t_est, R_gt, t_gt))


def mssd(
    pts: npt.ArrayLike,
    R_est: npt.ArrayLike,
    t_est: npt.ArrayLike,
    R_gt: npt.ArrayLike,
    t_gt: npt.ArrayLike,
    symmetries: npt.ArrayLike | None = None,
) -> F64:
    """MSSD (mm), ``(B,)``: ``min_S max_x ‖(R_e x + t_e) − (R_g (R_s x + t_s) + t_g)‖``.

    ``symmetries (S, 4, 4)`` from :func:`symmetry_transforms` (should include the identity);
    ``None`` = identity only (then MSSD is the max point distance)."""
    return _geom.mssd(_f64(pts, "pts"), *_poses(R_est, t_est, R_gt, t_gt), _syms(symmetries))


def mspd(
    pts: npt.ArrayLike,
    R_est: npt.ArrayLike,
    t_est: npt.ArrayLike,
    R_gt: npt.ArrayLike,
    t_gt: npt.ArrayLike,
    K: npt.ArrayLike,
    symmetries: npt.ArrayLike | None = None,
) -> F64:
    """MSPD (px), ``(B,)``: as :func:`mssd` with the distance of the projections by ``K``
    (``(3, 3)`` or ``(B, 3, 3)``); ``+inf`` when a point is behind the camera."""
    return _geom.mspd(_f64(pts, "pts"), *_poses(R_est, t_est, R_gt, t_gt), _f64(K, "K"), _syms(symmetries))


def reprojection_error(
    pts: npt.ArrayLike,
    R_est: npt.ArrayLike,
    t_est: npt.ArrayLike,
    R_gt: npt.ArrayLike,
    t_gt: npt.ArrayLike,
    K: npt.ArrayLike,
) -> F64:
    """Mean 2D reprojection error (px), ``(B,)``: ``mean_x ‖π(R_e x + t_e) − π(R_g x + t_g)‖``
    with ``K (3, 3)`` or ``(B, 3, 3)``; ``+inf`` when a point is behind the camera."""
    return _geom.reprojection_error(_f64(pts, "pts"), *_poses(R_est, t_est, R_gt, t_gt), _f64(K, "K"))


def rotation_error(R_est: npt.ArrayLike, R_gt: npt.ArrayLike, rot_tol: float | None = None) -> F64:
    """Rotation error in **degrees**, ``(B,)``: ``acos(clip((tr(R_e R_gᵀ) − 1)/2, −1, 1))``.

    ``rot_tol``: ``None`` (strict, :data:`ROTATION_TOL`) or the tolerance of the evaluation
    path: near-rotations are used as given with ``R_g⁻¹`` in place of ``R_gᵀ`` (bop_toolkit ``re``)."""
    return _geom.rotation_error(_f64(R_est, "R_est"), _f64(R_gt, "R_gt"), rot_tol)


def first_non_rotation(R: npt.ArrayLike, tol: float) -> tuple[int, str] | None:
    """The first of ``R (N, 3, 3)`` (``N >= 0``) that is not a rotation within ``tol`` (in
    ``[0, 0.5]``): ``(index, reason)`` with the reason in the words of every rotation error,
    ``"max|R^T R - I| = 0.3, det R = 0.9; tolerance 0.1"``; ``None`` when all are rotations.

    A matrix fails when ``max|RᵀR − I| > tol``, ``|det R − 1| > tol`` or ``det R <= 0``; NaN or
    Inf entries fail as well (they are not an error here). Use :data:`ROTATION_TOL` or
    :data:`EVAL_ROTATION_TOL` for ``tol``."""
    return _geom.first_non_rotation(_f64(R, "R"), tol)


def translation_error(t_est: npt.ArrayLike, t_gt: npt.ArrayLike) -> F64:
    """Translation error ``‖t_e − t_g‖`` in mm (the unit of the inputs), ``(B,)``."""
    return _geom.translation_error(_f64(t_est, "t_est"), _f64(t_gt, "t_gt"))


def _numbers(value: Any, n: int, name: str) -> list[float]:
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name}: expected {n} numbers, got {value!r}") from None
    if len(out) != n:
        raise InvalidInputError(f"{name}: expected {n} numbers, got {len(out)}")
    return out


def symmetry_transforms(
    model_info: Mapping[str, Any], max_sym_disc_step: float = DEFAULT_MAX_SYM_DISC_STEP
) -> F64:
    """Symmetry transformations ``(S, 4, 4)`` (translation in mm) of one ``models_info.json`` entry.

    bop_toolkit ``get_symmetry_transformations`` semantics: the identity followed by every
    ``symmetries_discrete`` entry (flattened row-major 4×4); each ``symmetries_continuous``
    entry ``{"axis": [3], "offset": [3] mm}`` is discretised into ``ceil(π / max_sym_disc_step)``
    rotations about the axis through ``offset`` (step ``2π/n``, identity included; 315 for the
    default 0.01); the result is every discrete transform followed by every continuous step
    (``R = R_c R_d``, ``t = R_c t_d + t_c``). Without symmetries the result is the identity
    ``(1, 4, 4)``. The first transform is always the identity.
    """
    if not isinstance(model_info, Mapping):
        raise InvalidInputError(f"model_info: expected a dict, got {type(model_info).__name__}")
    disc_raw = model_info.get("symmetries_discrete") or []
    cont_raw = model_info.get("symmetries_continuous") or []
    if not isinstance(disc_raw, Sequence) or not isinstance(cont_raw, Sequence):
        raise InvalidInputError("model_info: symmetries_discrete/symmetries_continuous must be lists")
    disc = [_numbers(s, 16, f"model_info['symmetries_discrete'][{i}]") for i, s in enumerate(disc_raw)]
    axes, offsets = [], []
    for i, s in enumerate(cont_raw):
        name = f"model_info['symmetries_continuous'][{i}]"
        if not isinstance(s, Mapping) or "axis" not in s:
            raise InvalidInputError(f"{name}: expected a dict with 'axis' and 'offset', got {s!r}")
        axes.append(_numbers(s["axis"], 3, f"{name}['axis']"))
        offsets.append(_numbers(s.get("offset", [0.0, 0.0, 0.0]), 3, f"{name}['offset']"))
    return _geom.symmetry_transforms(
        np.array(disc, dtype=np.float64).reshape(-1, 4, 4),
        np.array(axes, dtype=np.float64).reshape(-1, 3),
        np.array(offsets, dtype=np.float64).reshape(-1, 3),
        float(max_sym_disc_step),
    )


@overload
def recall(errors: npt.ArrayLike, thresholds: float) -> float: ...
@overload
def recall(errors: npt.ArrayLike, thresholds: Sequence[float] | npt.NDArray[Any]) -> F64: ...
def recall(errors: npt.ArrayLike, thresholds: Any) -> float | F64:
    """Percentage in ``[0, 100]`` of ``errors (N,)`` strictly below each threshold (the scale of
    every recall and AUC of the package).

    ``errors`` may hold ``+inf`` (missed targets), never NaN or negative values. A scalar
    ``thresholds`` gives a float, a sequence ``(T,)`` an array ``(T,)``."""
    scalar = np.ndim(thresholds) == 0
    th = _f64(np.atleast_1d(np.asarray(thresholds)) if scalar else thresholds, "thresholds")
    out = 100.0 * _geom.recall(_f64(errors, "errors"), th)
    return float(out[0]) if scalar else out


def auc_vocap(errors: npt.ArrayLike, max_error: float = VOCAP_MAX_MM) -> float:
    """Area under the accuracy–threshold curve over ``[0, max_error]``, in ``[0, 100]``
    (PoseCNN's VOCap; YCB-V uses ``max_error`` = 100 mm). Errors above ``max_error`` (and
    ``+inf``) count as failures; ``errors (N,)`` in the unit of ``max_error``."""
    return float(_geom.auc_vocap(_f64(errors, "errors"), float(max_error)))


def auc_mean_recall(
    errors: npt.ArrayLike, thresholds: Sequence[float] | npt.NDArray[Any] = MEAN_RECALL_THRESHOLDS_MM
) -> float:
    """Mean of :func:`recall` over ``thresholds`` in ``[0, 100]`` (GDR-Net's YCB-V AUC: recalls at
    10, 20, …, 100 mm, the default)."""
    return float(_geom.auc_mean_recall(_f64(errors, "errors"), _f64(thresholds, "thresholds")))


class ModelSet:
    """Object models prepared once and scored in batches (Rust, parallel, GIL released).

    ``points``: a list of ``(P_i, 3)`` float64 arrays (mm), one per model;
    ``symmetries``: ``None`` or a list of the same length holding ``(S_i, 4, 4)`` transforms
    (from :func:`symmetry_transforms`) or ``None`` (identity only) per model.

    Every method takes ``model_index (B,)`` (integers in ``[0, len(self))``) selecting the model
    of each pose pair and the poses ``R_est (B,3,3)``, ``t_est (B,3)``, ``R_gt (B,3,3)``,
    ``t_gt (B,3)``, and returns ``(B,)`` errors with the semantics of the module functions.

    ``rot_tol`` (keyword): ``None`` = strict rotation check (:data:`ROTATION_TOL`); a number
    (e.g. :data:`EVAL_ROTATION_TOL`) = the evaluation path: rotations orthonormal only to
    ``rot_tol`` (``det > 0``) are accepted and scored **as given**, as bop_toolkit does (ADD-S
    of such an estimate builds a k-d tree on its posed points, so it stays exact).

    Example::

        ms = ModelSet([pts_a, pts_b], [None, symmetry_transforms(info_b)])
        e = ms.add_s(np.array([0, 1, 1]), R_est, t_est, R_gt, t_gt)
    """

    def __init__(
        self,
        points: Sequence[npt.ArrayLike],
        symmetries: Sequence[npt.ArrayLike | None] | None = None,
    ) -> None:
        if isinstance(points, np.ndarray | str) or not isinstance(points, Sequence):
            raise InvalidInputError(f"points: expected a list of (P, 3) arrays, got {type(points).__name__}")
        pts = [_f64(p, f"points[{i}]") for i, p in enumerate(points)]
        syms: list[F64 | None] | None = None
        if symmetries is not None:
            if isinstance(symmetries, np.ndarray | str) or not isinstance(symmetries, Sequence):
                raise InvalidInputError(
                    "symmetries: expected a list of (S, 4, 4) arrays or None, "
                    f"got {type(symmetries).__name__}"
                )
            syms = [_syms(s, f"symmetries[{i}]") for i, s in enumerate(symmetries)]
        self._core = _geom.ModelSet(pts, syms)

    def __len__(self) -> int:
        return len(self._core)

    @property
    def num_points(self) -> list[int]:
        """Number of points of each model."""
        return self._core.num_points

    @property
    def num_symmetries(self) -> list[int]:
        """Number of symmetry transforms of each model (1 = identity only)."""
        return self._core.num_symmetries

    def add(self, model_index: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike,
            R_gt: npt.ArrayLike, t_gt: npt.ArrayLike, rot_tol: float | None = None) -> F64:  # fmt: skip
        """ADD (mm), ``(B,)``."""
        return self._core.add(_index(model_index), *_poses(R_est, t_est, R_gt, t_gt), rot_tol)

    def add_s(self, model_index: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike,
              R_gt: npt.ArrayLike, t_gt: npt.ArrayLike, rot_tol: float | None = None) -> F64:  # fmt: skip
        """ADD-S (mm), ``(B,)``."""
        return self._core.add_s(_index(model_index), *_poses(R_est, t_est, R_gt, t_gt), rot_tol)

    def mssd(self, model_index: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike,
             R_gt: npt.ArrayLike, t_gt: npt.ArrayLike, rot_tol: float | None = None) -> F64:  # fmt: skip
        """MSSD (mm), ``(B,)``, over each model's symmetry set."""
        return self._core.mssd(_index(model_index), *_poses(R_est, t_est, R_gt, t_gt), rot_tol)

    def mspd(self, model_index: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike,
             R_gt: npt.ArrayLike, t_gt: npt.ArrayLike, K: npt.ArrayLike,
             rot_tol: float | None = None) -> F64:  # fmt: skip
        """MSPD (px), ``(B,)``, over each model's symmetry set; ``K (3, 3)`` or ``(B, 3, 3)``."""
        return self._core.mspd(
            _index(model_index), *_poses(R_est, t_est, R_gt, t_gt), _f64(K, "K"), rot_tol
        )

    def reprojection_error(self, model_index: npt.ArrayLike, R_est: npt.ArrayLike, t_est: npt.ArrayLike,
                           R_gt: npt.ArrayLike, t_gt: npt.ArrayLike, K: npt.ArrayLike,
                           rot_tol: float | None = None) -> F64:  # fmt: skip
        """Mean reprojection error (px), ``(B,)``; ``K (3, 3)`` or ``(B, 3, 3)``."""
        return self._core.reprojection_error(
            _index(model_index), *_poses(R_est, t_est, R_gt, t_gt), _f64(K, "K"), rot_tol
        )


__all__ = [
    "DEFAULT_MAX_SYM_DISC_STEP",
    "EVAL_ROTATION_TOL",
    "MAX_ROTATION_TOL",
    "MEAN_RECALL_THRESHOLDS_MM",
    "ROTATION_TOL",
    "VOCAP_MAX_MM",
    "ModelSet",
    "add",
    "add_s",
    "auc_mean_recall",
    "auc_vocap",
    "first_non_rotation",
    "mspd",
    "mssd",
    "recall",
    "reprojection_error",
    "rotation_error",
    "symmetry_transforms",
    "translation_error",
]
