"""CPU z-buffer renderer (Rust core, :class:`sempose._geom.MeshSet`): depth, instance ids and a
Lambert-shaded colour image of posed meshes, and amodal silhouettes of single instances.

Conventions (``docs/design.md``, Conventions): millimetres; ``x_cam = R @ x_model + t``; OpenCV
camera (x right, y down, z forward); pixel ``(u, v)`` covers ``[u, u+1) × [v, v+1)`` and is
sampled at its centre.

- Depth is the camera-frame ``z`` (mm, not the ray length) of the nearest surface, ``0`` where
  nothing is drawn; it is exact for planar faces (perspective-correct ``1/z`` interpolation).
- Back faces (the side opposite to the winding's normal: counter-clockwise seen from outside, as
  trimesh writes meshes) are culled unless ``cull_backfaces=False``; drawn back faces are lit with
  the flipped normal (meshes built ``double_sided`` are never culled). Geometry closer than
  ``near`` mm is clipped away.
- Colour: ``255 · L ⊙ (m ⊙ c · (ambient + (1 − ambient) · max(0, n · l)) + s · max(0, n · h)^p)``
  with ``c`` the surface colour in [0, 1] (the interpolated vertex colour, or for a textured mesh
  its texture sampled bilinearly at the perspective-correct interpolated UV), ``n`` the
  interpolated vertex normal, ``l`` the unit direction *towards* the light in camera coordinates
  (default ``(0, 0, −1)``: light at the camera) and ``h`` the half vector of ``l`` and the
  direction to the camera; ``L`` is ``light_color`` and each instance's material row
  ``(m_r, m_g, m_b, s, p)`` gives the tint ``m``, the specular weight ``s`` (where ``n · l > 0``)
  and the exponent ``p`` (default ``(1, 1, 1, 0, 32)``: plain Lambert).
- Textures: ``(H, W, 3)`` uint8 RGB with row 0 at the top; ``u`` runs left to right and ``v``
  bottom to top (OpenGL, BOP and trimesh convention); texel centres at ``((i + 0.5) / W,
  1 − (j + 0.5) / H)``; coordinates outside [0, 1] repeat; samples clamp to the edge texels.

Meshes stay resident in Rust: build a :class:`Renderer` once and call :meth:`Renderer.render`
per frame. The Rust work releases the GIL and runs on rayon threads (``RAYON_NUM_THREADS``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose import _geom
from sempose.errors import InvalidInputError

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RenderOutput:
    """One rendered frame.

    - ``depth`` (H, W) float32, mm, 0 = background;
    - ``instance`` (H, W) int32, index into the instance list, -1 = background;
    - ``rgb`` (H, W, 3) uint8, shaded colour, 0 on background.
    """

    depth: npt.NDArray[np.float32]
    instance: npt.NDArray[np.int32]
    rgb: npt.NDArray[np.uint8]


def _f64(x: npt.ArrayLike) -> F64:
    return np.ascontiguousarray(x, dtype=np.float64)


def _poses(
    mesh_ids: npt.ArrayLike, R: npt.ArrayLike, t: npt.ArrayLike
) -> tuple[npt.NDArray[np.int64], F64, F64]:
    ids = np.asarray(mesh_ids)
    if ids.dtype.kind not in "iu":
        raise InvalidInputError(f"mesh_ids: expected integers, got dtype {ids.dtype}")
    ids64 = np.ascontiguousarray(ids.reshape(-1) if ids.ndim == 0 else ids, dtype=np.int64)
    return ids64, _f64(R), _f64(t)


def mesh_arrays(mesh: Any) -> tuple[F64, npt.NDArray[np.int64], F64, F64]:
    """``(vertices (V,3) mm, faces (F,3) int64, colors (V,3) in [0,1], normals (V,3))`` of a
    trimesh mesh, C-contiguous, as :class:`Renderer` takes them (grey without vertex colours)."""
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    vc = getattr(mesh.visual, "vertex_colors", None)
    if vc is not None and len(vc) == len(v) and getattr(mesh.visual, "kind", None) == "vertex":
        c = np.ascontiguousarray(np.asarray(vc)[:, :3], dtype=np.float64) / 255.0
    else:
        c = np.full((len(v), 3), 0.7)
    n = np.ascontiguousarray(mesh.vertex_normals, dtype=np.float64)
    return v, f, c, n


class Renderer:
    """Resident meshes for repeated rendering.

    Args:
        meshes: trimesh meshes (vertices in mm; ``visual.vertex_colors`` used when present,
            grey otherwise; ``vertex_normals``). Instances refer to them by list index.
    """

    def __init__(self, meshes: Sequence[object]) -> None:
        if len(meshes) == 0:
            raise InvalidInputError("meshes: need at least one mesh")
        arrays = [mesh_arrays(m) for m in meshes]
        self._set = _geom.MeshSet(
            [a[0] for a in arrays], [a[1] for a in arrays], [a[2] for a in arrays], [a[3] for a in arrays]
        )

    @classmethod
    def from_arrays(
        cls,
        vertices: Sequence[npt.ArrayLike],
        faces: Sequence[npt.ArrayLike],
        colors: Sequence[npt.ArrayLike],
        normals: Sequence[npt.ArrayLike],
        uvs: Sequence[npt.ArrayLike | None] | None = None,
        textures: Sequence[npt.ArrayLike | None] | None = None,
        double_sided: Sequence[bool] | None = None,
    ) -> Renderer:
        """From per-mesh arrays: ``vertices (V,3)`` mm, ``faces (F,3)`` int, ``colors (V,3)``
        in [0, 1], ``normals (V,3)``; optionally per mesh ``uvs (V,2)`` and ``textures (H,W,3)``
        uint8 RGB (both or neither per mesh; a textured mesh ignores its ``colors``) and
        ``double_sided`` (never back-face culled: open surfaces show their inside)."""
        n = len(vertices)
        uv_list = [None] * n if uvs is None else list(uvs)
        tex_list = [None] * n if textures is None else list(textures)
        self = cls.__new__(cls)
        self._set = _geom.MeshSet(
            [_f64(v) for v in vertices],
            [np.ascontiguousarray(f, dtype=np.int64) for f in faces],
            [_f64(c) for c in colors],
            [_f64(n) for n in normals],
            [None if u is None else _f64(u) for u in uv_list],
            [None if x is None else np.ascontiguousarray(x, dtype=np.uint8) for x in tex_list],
            None if double_sided is None else [bool(d) for d in double_sided],
        )
        return self

    def __len__(self) -> int:
        return len(self._set)

    @property
    def num_faces(self) -> list[int]:
        """Faces per mesh."""
        return list(self._set.num_faces)

    def render(
        self,
        K: npt.ArrayLike,
        width: int,
        height: int,
        mesh_ids: npt.ArrayLike,
        R: npt.ArrayLike,
        t: npt.ArrayLike,
        light_dir: npt.ArrayLike | None = None,
        ambient: float = 0.3,
        cull_backfaces: bool = True,
        near: float = 1.0,
        light_color: npt.ArrayLike | None = None,
        materials: npt.ArrayLike | None = None,
        shade: bool = True,
    ) -> RenderOutput:
        """Renders instances ``mesh_ids (N,)``, ``R (N,3,3)``, ``t (N,3)`` mm seen by ``K (3,3)``
        on a ``width × height`` image; nearer surfaces win (ties: the earlier instance).
        ``light_color (3,)`` and ``materials (N, 5)`` as in the module docstring. ``shade=False``:
        only ``instance`` and the z-buffer depth (interpolated ``1/z`` of the snapped vertices,
        not the exact plane depth) are computed, ``rgb`` stays 0: the cheap pass for visibility."""
        ids, Rm, tm = _poses(mesh_ids, R, t)
        ld = None if light_dir is None else _f64(light_dir)
        depth, inst, rgb = self._set.render(
            _f64(K),
            int(width),
            int(height),
            ids,
            Rm,
            tm,
            ld,
            float(ambient),
            bool(cull_backfaces),
            float(near),
            None if light_color is None else _f64(light_color),
            None if materials is None else _f64(materials),
            bool(shade),
        )
        return RenderOutput(depth=depth, instance=inst, rgb=rgb)

    def silhouettes(
        self,
        K: npt.ArrayLike,
        width: int,
        height: int,
        mesh_ids: npt.ArrayLike,
        R: npt.ArrayLike,
        t: npt.ArrayLike,
        pad: int = 0,
        cull_backfaces: bool = True,
        near: float = 1.0,
    ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64]]:
        """Amodal silhouettes: each instance drawn alone, occluders ignored (BOP ``mask``).

        Returns ``masks (N, H, W) bool`` and ``bbox (N, 4) int64`` = ``(x_min, y_min, x_max,
        y_max)`` inclusive pixel bounds of the silhouette on the image enlarged by ``pad`` px per
        side, so a truncated object keeps its full box (may be negative or beyond the image);
        an empty silhouette has ``x_max < x_min``."""
        ids, Rm, tm = _poses(mesh_ids, R, t)
        masks, bbox = self._set.silhouettes(
            _f64(K), int(width), int(height), ids, Rm, tm, int(pad), bool(cull_backfaces), float(near)
        )
        return masks.view(np.bool_), bbox


__all__ = ["RenderOutput", "Renderer", "mesh_arrays"]
