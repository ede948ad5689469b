"""Writing a dataset in the BOP layout (:class:`BopWriter`; the layout is in
:mod:`sempose.data.bop`).

Every file is written atomically (temporary file + ``os.replace``); per-image and per-scene
functions touch disjoint files, so worker processes can write different images/scenes of one
dataset in parallel.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose.data.bop.files import atomic_write_bytes, atomic_write_text, scene_name, write_image
from sempose.data.bop.models_info import compute_model_info
from sempose.errors import InvalidInputError

__all__ = ["BopWriter"]


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


def _dump_id_map(data: Mapping[int, Any]) -> str:
    """BOP-style JSON object keyed by integer ids: one entry per line, keys sorted."""
    items = [f'  "{int(k)}": {json.dumps(_jsonable(v))}' for k, v in sorted(data.items())]
    return "{\n" + ",\n".join(items) + "\n}\n"


def _pick(rec: Mapping[str, Any], names: Iterable[str], what: str) -> Any:
    for n in names:
        if n in rec:
            return rec[n]
    raise InvalidInputError(f"{what}: missing field (one of {', '.join(names)})")


def _flat(value: Any, n: int, what: str) -> list[float]:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size != n:
        raise InvalidInputError(f"{what}: expected {n} values, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{what}: non-finite value")
    return [float(x) for x in arr]


class BopWriter:
    """Writes a dataset in the BOP layout under ``root`` (atomic file writes; see module docs).

    Instances hold only the root path, so they can be pickled to worker processes; different
    workers must write different images (and each scene's JSON files from one process).
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def scene_dir(self, split: str, scene_id: int) -> Path:
        return self.root / split / scene_name(scene_id)

    def write_camera(
        self, K: npt.ArrayLike, width: int, height: int, depth_scale: float = 1.0, name: str = "camera.json"
    ) -> Path:
        """Writes ``camera.json``: ``fx, fy, cx, cy`` from ``K`` (3, 3) px, image ``width`` and
        ``height`` px, ``depth_scale`` (depth png value · depth_scale = mm)."""
        Km = np.asarray(K, dtype=np.float64)
        if Km.shape != (3, 3) or not np.all(np.isfinite(Km)):
            raise InvalidInputError(f"K: expected a finite (3, 3) matrix, got shape {Km.shape}")
        cam = {
            "cx": float(Km[0, 2]),
            "cy": float(Km[1, 2]),
            "depth_scale": float(depth_scale),
            "fx": float(Km[0, 0]),
            "fy": float(Km[1, 1]),
            "height": int(height),
            "width": int(width),
        }
        path = self.root / name
        atomic_write_text(path, json.dumps(cam, indent=2) + "\n")
        return path

    def write_models(
        self,
        meshes: Mapping[int, Any],
        models_info: Mapping[int, Mapping[str, Any]] | None = None,
        subdir: str = "models",
    ) -> Path:
        """Writes ``<subdir>/obj_{id:06d}.ply`` (binary PLY, mm, with vertex normals and vertex
        colours when the mesh has them) and ``<subdir>/models_info.json``.

        ``models_info[obj_id]`` may give any BOP fields (``symmetries_discrete`` as 4×4 arrays or
        flat lists of 16, ``symmetries_continuous`` as ``{axis, offset}``); ``diameter``, ``min_*``
        and ``size_*`` missing from it are computed from the mesh. Returns the info path."""
        from trimesh.exchange.ply import export_ply

        d = self.root / subdir
        info_out: dict[int, dict[str, Any]] = {}
        for oid, mesh in sorted(meshes.items()):
            oid = int(oid)
            data = export_ply(mesh, encoding="binary", vertex_normal=len(getattr(mesh, "faces", [])) > 0)
            atomic_write_bytes(d / f"obj_{oid:06d}.ply", data)
            info = dict(compute_model_info(mesh))
            given = dict((models_info or {}).get(oid, {}))
            if "symmetries_discrete" in given:
                given["symmetries_discrete"] = [
                    _flat(s, 16, f"models_info[{oid}].symmetries_discrete")
                    for s in given["symmetries_discrete"]
                ]
            if "symmetries_continuous" in given:
                given["symmetries_continuous"] = [
                    {
                        "axis": _flat(s["axis"], 3, f"models_info[{oid}] axis"),
                        "offset": _flat(s.get("offset", [0, 0, 0]), 3, f"models_info[{oid}] offset"),
                    }
                    for s in given["symmetries_continuous"]
                ]
            info.update(_jsonable(given))
            info_out[oid] = info
        path = d / "models_info.json"
        atomic_write_text(path, _dump_id_map(info_out))
        return path

    def write_image(
        self,
        split: str,
        scene_id: int,
        im_id: int,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.floating] | None = None,
        masks: Sequence[np.ndarray] | np.ndarray | None = None,
        masks_visib: Sequence[np.ndarray] | np.ndarray | None = None,
        rgb_ext: str = "png",
        depth_scale: float = 1.0,
        jpg_quality: int = 95,
    ) -> None:
        """Writes one image's files: ``rgb/{im:06d}.{rgb_ext}`` from ``rgb`` (H, W, 3) uint8 RGB
        (or (H, W) gray), ``depth/{im:06d}.png`` (uint16 = round(depth mm / depth_scale); depth
        (H, W) float mm, values must fit in 16 bit), and ``mask/``/``mask_visib/``
        ``{im:06d}_{gt:06d}.png`` (0/255) from sequences of (H, W) bool masks indexed by gt."""
        import cv2

        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or not (rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 3)):
            raise InvalidInputError(f"rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        ext = rgb_ext.lower().lstrip(".")
        if ext not in ("png", "jpg"):
            raise InvalidInputError(f"rgb_ext: expected 'png' or 'jpg', got {rgb_ext!r}")
        scene = self.scene_dir(split, scene_id)
        h, w = rgb.shape[:2]
        img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpg_quality)] if ext == "jpg" else []
        write_image(scene / "rgb" / f"{im_id:06d}.{ext}", img, params)
        if depth is not None:
            dep = np.asarray(depth, dtype=np.float64)
            if dep.shape != (h, w):
                raise InvalidInputError(f"depth: expected shape {(h, w)}, got {dep.shape}")
            q = np.round(np.nan_to_num(dep, nan=0.0, posinf=0.0) / float(depth_scale))
            if q.min(initial=0) < 0 or q.max(initial=0) > 65535:
                raise InvalidInputError(
                    f"depth: values / depth_scale must be in [0, 65535], got [{q.min()}, {q.max()}]"
                )
            write_image(scene / "depth" / f"{im_id:06d}.png", q.astype(np.uint16))
        for folder, ms in (("mask", masks), ("mask_visib", masks_visib)):
            if ms is None:
                continue
            for gi, m in enumerate(ms):
                m = np.asarray(m)
                if m.shape != (h, w):
                    raise InvalidInputError(f"{folder}[{gi}]: expected shape {(h, w)}, got {m.shape}")
                write_image(scene / folder / f"{im_id:06d}_{gi:06d}.png", (m > 0).astype(np.uint8) * 255)

    def write_scene_json(
        self,
        split: str,
        scene_id: int,
        scene_camera: Mapping[int, Mapping[str, Any]],
        scene_gt: Mapping[int, Sequence[Mapping[str, Any]]] | None = None,
        scene_gt_info: Mapping[int, Sequence[Mapping[str, Any]]] | None = None,
    ) -> None:
        """Writes ``scene_camera.json``, ``scene_gt.json`` and ``scene_gt_info.json`` of a scene.

        - ``scene_camera[im_id]``: ``K`` (or ``cam_K``) (3, 3) px, ``depth_scale``, optional
          ``cam_R_w2c`` (3, 3), ``cam_t_w2c`` (3,) mm.
        - ``scene_gt[im_id]``: list of ``{obj_id, R (3, 3), t (3,) mm}`` (or ``cam_R_m2c``,
          ``cam_t_m2c``), in gt_idx order.
        - ``scene_gt_info[im_id]``: list (same order) of ``{bbox_obj, bbox_visib (x, y, w, h) px,
          px_count_all, px_count_valid, px_count_visib, visib_fract}``.
        R is stored row-major, keys as strings."""
        scene = self.scene_dir(split, scene_id)
        cams: dict[int, dict[str, Any]] = {}
        for im, c in scene_camera.items():
            what = f"scene_camera[{im}]"
            entry: dict[str, Any] = {"cam_K": _flat(_pick(c, ("K", "cam_K"), what), 9, f"{what}.K")}
            entry["depth_scale"] = float(c.get("depth_scale", 1.0))
            if "cam_R_w2c" in c:
                entry["cam_R_w2c"] = _flat(c["cam_R_w2c"], 9, f"{what}.cam_R_w2c")
            if "cam_t_w2c" in c:
                entry["cam_t_w2c"] = _flat(c["cam_t_w2c"], 3, f"{what}.cam_t_w2c")
            cams[int(im)] = entry
        atomic_write_text(scene / "scene_camera.json", _dump_id_map(cams))
        if scene_gt is not None:
            gts: dict[int, list[dict[str, Any]]] = {}
            for im, recs in scene_gt.items():
                lst = []
                for j, r in enumerate(recs):
                    what = f"scene_gt[{im}][{j}]"
                    lst.append(
                        {
                            "cam_R_m2c": _flat(_pick(r, ("R", "cam_R_m2c"), what), 9, f"{what}.R"),
                            "cam_t_m2c": _flat(_pick(r, ("t", "cam_t_m2c"), what), 3, f"{what}.t"),
                            "obj_id": int(r["obj_id"]),
                        }
                    )
                gts[int(im)] = lst
            atomic_write_text(scene / "scene_gt.json", _dump_id_map(gts))
        if scene_gt_info is not None:
            infos: dict[int, list[dict[str, Any]]] = {}
            for im, recs in scene_gt_info.items():
                if scene_gt is not None and len(recs) != len(scene_gt.get(im, [])):
                    raise InvalidInputError(
                        f"scene_gt_info[{im}]: {len(recs)} records, scene_gt has {len(scene_gt.get(im, []))}"
                    )
                lst = []
                for j, r in enumerate(recs):
                    what = f"scene_gt_info[{im}][{j}]"
                    try:
                        lst.append(
                            {
                                "bbox_obj": [
                                    int(round(x)) for x in _flat(r["bbox_obj"], 4, f"{what}.bbox_obj")
                                ],
                                "bbox_visib": [
                                    int(round(x)) for x in _flat(r["bbox_visib"], 4, f"{what}.bbox_visib")
                                ],
                                "px_count_all": int(r["px_count_all"]),
                                "px_count_valid": int(r["px_count_valid"]),
                                "px_count_visib": int(r["px_count_visib"]),
                                "visib_fract": float(r["visib_fract"]),
                            }
                        )
                    except KeyError as exc:
                        raise InvalidInputError(f"{what}: missing field {exc}") from None
                infos[int(im)] = lst
            atomic_write_text(scene / "scene_gt_info.json", _dump_id_map(infos))

    def write_targets(
        self, targets: Iterable[Mapping[str, Any]], name: str = "test_targets_bop19.json"
    ) -> Path:
        """Writes the evaluation targets ``[{scene_id, im_id, obj_id, inst_count}, ...]``."""
        out = []
        for i, t in enumerate(targets):
            try:
                out.append({k: int(t[k]) for k in ("im_id", "inst_count", "obj_id", "scene_id")})
            except KeyError as exc:
                raise InvalidInputError(f"targets[{i}]: missing field {exc}") from None
        path = self.root / name
        atomic_write_text(path, "[\n" + ",\n".join("  " + json.dumps(t) for t in out) + "\n]\n")
        return path
