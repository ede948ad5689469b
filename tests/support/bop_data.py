"""Builders of tiny BOP datasets for tests (reusable by every test module).

``make_dataset(root)`` writes a complete dataset with :class:`sempose.data.bop.BopWriter` and returns
a :class:`TinyDataset` holding the ground truth it wrote, so tests can compare the reader's output
and compute metric references independently.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from sempose.data.bop import BopWriter

WIDTH, HEIGHT = 64, 48
K_DEFAULT = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])


def make_meshes(n: int = 3, seed: int = 0, subdivisions: int = 1) -> dict[int, trimesh.Trimesh]:
    """``n`` small coloured meshes (mm), obj ids ``1..n``: a box, a cylinder (continuous symmetry
    about z), an ellipsoid, then further boxes; all centred at the origin."""
    rng = np.random.default_rng(seed)
    meshes: dict[int, trimesh.Trimesh] = {}
    for i in range(1, n + 1):
        kind = (i - 1) % 3
        if kind == 0:
            m = trimesh.creation.box(extents=rng.uniform(20, 60, 3))
            m = m.subdivide()
        elif kind == 1:
            m = trimesh.creation.cylinder(
                radius=float(rng.uniform(10, 25)), height=float(rng.uniform(20, 50)), sections=16
            )
        else:
            m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
            m.apply_scale(rng.uniform(10, 30, 3))
        m.apply_translation(-m.bounds.mean(axis=0))
        m.visual.vertex_colors = rng.integers(0, 256, (len(m.vertices), 4)).astype(np.uint8)
        meshes[i] = m
    return meshes


def symmetries_for(meshes: dict[int, trimesh.Trimesh]) -> dict[int, dict[str, Any]]:
    """models_info extras: the box (ids 1, 4, ...) gets the discrete 180° rotation about z, the
    cylinder (ids 2, 5, ...) a continuous symmetry about z."""
    out: dict[int, dict[str, Any]] = {}
    for oid in meshes:
        kind = (oid - 1) % 3
        if kind == 0:
            S = np.eye(4)
            S[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
            out[oid] = {"symmetries_discrete": [S]}
        elif kind == 1:
            out[oid] = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    return out


@dataclass
class TinyDataset:
    """What :func:`make_dataset` wrote: ``gt[(scene_id, im_id)]`` is the list of GT dicts
    (obj_id, R, t, visib_fract, bbox_obj, bbox_visib, px_count_*), ``camera[(scene, im)]`` the
    dict with K and depth_scale, plus the images."""

    root: Path
    split: str
    meshes: dict[int, trimesh.Trimesh]
    models_info_extra: dict[int, dict[str, Any]]
    gt: dict[tuple[int, int], list[dict[str, Any]]] = field(default_factory=dict)
    camera: dict[tuple[int, int], dict[str, Any]] = field(default_factory=dict)
    rgb: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    depth: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    masks: dict[tuple[int, int], list[np.ndarray]] = field(default_factory=dict)
    masks_visib: dict[tuple[int, int], list[np.ndarray]] = field(default_factory=dict)
    targets: list[dict[str, int]] = field(default_factory=list)


def random_rotation(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    return Rotation.random(n, random_state=rng).as_matrix()


def make_dataset(
    root: str | Path,
    n_objects: int = 3,
    n_scenes: int = 2,
    n_images: int = 3,
    split: str = "test",
    seed: int = 0,
    rgb_ext: str = "png",
    duplicate_obj: int | None = 1,
    low_visib: bool = True,
    write_targets: bool = True,
    write_images: bool = True,
) -> TinyDataset:
    """Writes a tiny dataset: every image contains each object once, plus a second instance of
    ``duplicate_obj`` (multi-instance matching); with ``low_visib`` the last GT of images 0, 4, ...
    has ``visib_fract`` 0.05 (not a target); in images 2, 6, ... both instances are targets.
    Scenes use ids 1, 2, ...; images ids 0, 2, 4, ...
    (gaps on purpose). Depth scale 0.1 (values in 0.1 mm)."""
    rng = np.random.default_rng(seed)
    root = Path(root)
    meshes = make_meshes(n_objects, seed=seed)
    extra = symmetries_for(meshes)
    w = BopWriter(root)
    w.write_camera(K_DEFAULT, WIDTH, HEIGHT, depth_scale=0.1)
    w.write_models(meshes, extra)
    ds = TinyDataset(root=root, split=split, meshes=meshes, models_info_extra=extra)
    depth_scale = 0.1
    for sid in range(1, n_scenes + 1):
        scene_cam, scene_gt, scene_info = {}, {}, {}
        for k in range(n_images):
            im = 2 * k
            K = K_DEFAULT.copy()
            K[0, 0] += sid  # per-image intrinsics differ slightly from camera.json
            objs = list(meshes)
            if duplicate_obj is not None:
                objs.append(duplicate_obj)
            gts, infos = [], []
            for j, oid in enumerate(objs):
                R = random_rotation(rng)
                t = np.array([rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(500, 900)])
                vf = (
                    0.05
                    if (low_visib and k % 2 == 0 and j == len(objs) - 1)
                    else float(rng.uniform(0.3, 1.0))
                )
                x, y = int(rng.integers(0, 30)), int(rng.integers(0, 20))
                info = {
                    "bbox_obj": [x, y, 20, 15],
                    "bbox_visib": [x + 1, y + 1, 10, 8],
                    "px_count_all": 300,
                    "px_count_valid": 290,
                    "px_count_visib": int(300 * vf),
                    "visib_fract": vf,
                }
                gts.append({"obj_id": oid, "R": R, "t": t})
                infos.append(info)
            scene_cam[im] = {"K": K, "depth_scale": depth_scale}
            scene_gt[im] = gts
            scene_info[im] = infos
            key = (sid, im)
            ds.gt[key] = [dict(g, **i) for g, i in zip(gts, infos, strict=True)]
            ds.camera[key] = {"K": K, "depth_scale": depth_scale}
            if write_images:
                rgb = rng.integers(0, 256, (HEIGHT, WIDTH, 3)).astype(np.uint8)
                depth = np.round(rng.uniform(400, 1200, (HEIGHT, WIDTH)) / depth_scale) * depth_scale
                masks = [rng.random((HEIGHT, WIDTH)) > 0.5 for _ in gts]
                masks_v = [m & (rng.random((HEIGHT, WIDTH)) > 0.5) for m in masks]
                w.write_image(
                    split,
                    sid,
                    im,
                    rgb,
                    depth=depth,
                    masks=masks,
                    masks_visib=masks_v,
                    rgb_ext=rgb_ext,
                    depth_scale=depth_scale,
                )
                ds.rgb[key], ds.depth[key], ds.masks[key], ds.masks_visib[key] = rgb, depth, masks, masks_v
            for oid in sorted(set(objs)):
                n_valid = sum(1 for g in ds.gt[key] if g["obj_id"] == oid and g["visib_fract"] >= 0.1)
                if n_valid:
                    ds.targets.append({"scene_id": sid, "im_id": im, "obj_id": oid, "inst_count": n_valid})
        w.write_scene_json(split, sid, scene_cam, scene_gt, scene_info)
    if write_targets:
        w.write_targets(ds.targets)
    return ds
