"""Visible Surface Discrepancy (VSD, Hodaň et al. 2016/2018) as bop_toolkit's ``pose_error.vsd``
with ``cost_type="step"`` and BOP19's visibility rule, rendered by the Rust CPU renderer
(:class:`sempose.render.Renderer`) in place of bop_toolkit's OpenGL one.

For an estimate ``(R_e, t_e)``, its GT ``(R_g, t_g)``, the test depth image ``D`` (mm) and the
camera ``K``:

1. render the model's depth in both poses (``d_e``, ``d_g``: camera z, 0 = background) and turn
   every depth image into a distance image, ``dist = depth · ‖((x − c_x)/f_x, (y − c_y)/f_y, 1)‖``
   with integer pixel coordinates ``x, y`` (bop_toolkit ``depth_im_to_dist_im_fast``);
2. visibility (BOP19): ``V_g = dist_g > 0 ∧ (dist_g − dist_D ≤ δ ∨ D = 0)``;
   ``V_e = (dist_e > 0 ∧ (dist_e − dist_D ≤ δ ∨ D = 0)) ∨ (V_g ∧ dist_e > 0)``;
3. ``e_τ = (#{p ∈ V_e ∩ V_g : |dist_g − dist_e| / diameter ≥ τ} + |V_e ∪ V_g| − |V_e ∩ V_g|) /
   |V_e ∪ V_g|`` (1 when the union is empty), for each τ (fractions of the diameter).

BOP19: δ = 15 mm, τ = 0.05, 0.10, ..., 0.50; an estimate is correct for (τ, θ) when
``e_τ < θ`` with θ = 0.05, ..., 0.50; AR_VSD is the mean recall over all (τ, θ).

Rotations are rendered **as given**, as bop_toolkit's renderer does (real files are orthonormal
only to about 1e-2): a rotation that is not orthonormal to 1e-12 is applied to the model's vertices
here and the result drawn with the identity, since the Rust renderer accepts only rotations.

Each model is drawn on the crop of the image that its projected bounding box covers (the camera's
principal point shifted by the crop's corner), and VSD is computed on the union of the two crops
of a pair: pixels outside both silhouettes take no part in VSD, so the errors are those of
full-image renders, at a fraction of the cost.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = ["VsdRenderer", "depth_to_dist", "vsd_from_depths"]

F64 = npt.NDArray[np.float64]


def depth_to_dist(depth: npt.ArrayLike, K: npt.ArrayLike) -> F64:
    """Distance image (mm from the camera centre) of a depth image ``(H, W)`` (mm, 0 = none)."""
    d = np.asarray(depth, dtype=np.float64)
    Km = np.asarray(K, dtype=np.float64)
    h, w = d.shape
    xs = (np.arange(w) - Km[0, 2]) / Km[0, 0]
    ys = (np.arange(h) - Km[1, 2]) / Km[1, 1]
    return d * np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)


def vsd_from_depths(
    dist_test: F64,
    dist_est: F64,
    dist_gt: F64,
    depth_test_valid: npt.NDArray[np.bool_],
    delta: float,
    taus: Sequence[float],
    diameter: float,
) -> F64:
    """VSD errors ``(T,)`` for the taus (fractions of ``diameter``) from distance images; see the
    module docs. ``depth_test_valid``: pixels where the test depth is known (``D > 0``)."""
    unknown = ~depth_test_valid
    vis_gt = (dist_gt > 0) & ((dist_gt - dist_test <= delta) | unknown)
    vis_est = (dist_est > 0) & ((dist_est - dist_test <= delta) | unknown)
    vis_est |= vis_gt & (dist_est > 0)
    inter = vis_gt & vis_est
    n_union = int(np.count_nonzero(vis_gt | vis_est))
    if n_union == 0:
        return np.ones(len(taus))
    n_comp = n_union - int(np.count_nonzero(inter))
    dists = np.abs(dist_gt[inter] - dist_est[inter]) / diameter
    return np.array([(np.count_nonzero(dists >= tau) + n_comp) / n_union for tau in taus], np.float64)


_EXACT_ROTATION = 1e-12
"""Largest max|RᵀR − I| drawn by the renderer directly; beyond it the vertices are rotated here."""
_NEAR_MM = 1.0
"""The renderer's near plane (mm): a model crossing it is drawn on the whole image."""

Box = tuple[int, int, int, int]
"""``(x0, y0, x1, y1)``: pixel columns x0..x1-1, rows y0..y1-1 of the image."""


def _union(a: Box, b: Box) -> Box:
    if a[0] >= a[2] or a[1] >= a[3]:
        return b
    if b[0] >= b[2] or b[1] >= b[3]:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def _paste(dist: F64, box: Box, into: Box) -> F64:
    """``dist`` (drawn on ``box``) on the canvas of ``into`` (which contains it), 0 elsewhere."""
    out = np.zeros((into[3] - into[1], into[2] - into[0]))
    if box[0] < box[2] and box[1] < box[3]:
        out[box[1] - into[1] : box[3] - into[1], box[0] - into[0] : box[2] - into[0]] = dist
    return out


class VsdRenderer:
    """Model meshes resident in the Rust renderer; :meth:`errors` scores pose pairs of one image.

    ``meshes``: trimesh meshes (mm) in model-index order."""

    def __init__(self, meshes: Sequence[object]) -> None:
        from sempose.render import Renderer, mesh_arrays

        self._renderer = Renderer(meshes)
        self._arrays = [mesh_arrays(m) for m in meshes]
        self._corners = []
        for v, *_ in self._arrays:
            lo, hi = v.min(0), v.max(0)
            self._corners.append(
                np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            )
        self._gt_cache: dict[tuple[int, int], tuple[F64, Box]] = {}

    def _box(self, model: int, R: F64, t: F64, K: F64, w: int, h: int) -> Box:
        """The pixels the model can cover: its projected bounding box, one pixel wider per side."""
        P = self._corners[model] @ R.T + t
        if not (P[:, 2] > _NEAR_MM).all():
            return (0, 0, w, h)
        u = K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]
        v = K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]
        x0 = int(np.clip(np.floor(u.min()) - 1, 0, w))
        x1 = int(np.clip(np.ceil(u.max()) + 2, 0, w))
        y0 = int(np.clip(np.floor(v.min()) - 1, 0, h))
        y1 = int(np.clip(np.ceil(v.max()) + 2, 0, h))
        return (x0, y0, max(x0, x1), max(y0, y1))

    def _dist(self, model: int, R: F64, t: F64, K: F64, w: int, h: int) -> tuple[F64, Box]:
        """Distance image of the model at ``(R, t)`` (R as given) on its crop, and the crop."""
        from sempose.render import Renderer

        box = self._box(model, R, t, K, w, h)
        bw, bh = box[2] - box[0], box[3] - box[1]
        if bw <= 0 or bh <= 0:
            return np.zeros((0, 0)), box
        Kc = K.copy()
        Kc[0, 2] -= box[0]
        Kc[1, 2] -= box[1]
        if np.abs(R.T @ R - np.eye(3)).max() <= _EXACT_ROTATION and np.linalg.det(R) > 0:
            out = self._renderer.render(Kc, bw, bh, np.array([model]), R[None], t[None])
        else:  # as given: rotate the vertices here (bop_toolkit's renderer takes R as it is)
            v, f, c, n = self._arrays[model]
            one = Renderer.from_arrays([np.ascontiguousarray(v @ R.T)], [f], [c], [n])
            out = one.render(Kc, bw, bh, np.array([0]), np.eye(3)[None], t[None])
        return _crop_dist(out.depth, K, box), box

    def errors(
        self,
        depth_test: npt.ArrayLike,
        K: npt.ArrayLike,
        model: int,
        R_est: F64,
        t_est: F64,
        R_gt: F64,
        t_gt: F64,
        diameter: float,
        delta: float,
        taus: Sequence[float],
        gt_key: int | None = None,
    ) -> F64:
        """VSD errors ``(T,)`` of one pose pair on the test depth image ``(H, W)`` mm. ``gt_key``:
        an id of the GT instance to cache its render (within one image)."""
        D = np.asarray(depth_test)
        Km = np.ascontiguousarray(K, dtype=np.float64)
        h, w = D.shape
        key = (model, gt_key) if gt_key is not None else None
        cached = self._gt_cache.get(key) if key is not None else None
        if cached is None:
            cached = self._dist(model, np.asarray(R_gt, np.float64), np.asarray(t_gt, np.float64), Km, w, h)
            if key is not None:
                self._gt_cache[key] = cached
        dist_gt, box_gt = cached
        dist_est, box_est = self._dist(
            model, np.asarray(R_est, np.float64), np.asarray(t_est, np.float64), Km, w, h
        )
        u = _union(box_gt, box_est)
        if u[0] >= u[2] or u[1] >= u[3]:
            return np.ones(len(taus))
        Dc = np.asarray(D[u[1] : u[3], u[0] : u[2]], np.float64)
        return vsd_from_depths(
            _crop_dist(Dc, Km, u),
            _paste(dist_est, box_est, u),
            _paste(dist_gt, box_gt, u),
            Dc > 0,
            delta,
            taus,
            diameter,
        )

    def clear(self) -> None:
        """Forgets the cached GT renders (call between images)."""
        self._gt_cache.clear()


def _crop_dist(depth: npt.ArrayLike, K: F64, box: Box) -> F64:
    """:func:`depth_to_dist` of the crop ``box`` of an image (pixel coordinates of the image)."""
    d = np.asarray(depth, dtype=np.float64)
    xs = (np.arange(box[0], box[0] + d.shape[1]) - K[0, 2]) / K[0, 0]
    ys = (np.arange(box[1], box[1] + d.shape[0]) - K[1, 2]) / K[1, 1]
    return d * np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)
