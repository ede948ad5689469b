"""A small BOP dataset with the quirks of the real LM-O and YCB-V downloads.

:func:`make_real_layout` writes, with :class:`sempose.data.bop.BopWriter` and the Rust renderer:

- non-contiguous object ids (LM-O: 1, 5, 6, 8, 9, 10, 11, 12; or YCB-V's 1..21) with
  ``models/`` and a sub-sampled ``models_eval/`` beside it (BOP evaluates on models_eval),
  symmetries for LM-O 10 and 11 / YCB-V 13, 16, 19, 20, 21 in models_info;
- ``train_pbr`` with JPEG rgb, scenes numbered 000000, 000049 whose image ids restart at 0
  (PBR's 1,000-image scenes), depth_scale 0.1; ``train_real`` (YCB-V) and ``test`` with PNG rgb,
  depth_scale 1.0, non-contiguous test image ids, per-image ``cam_K`` (differs from camera.json);
- test images where one object has 2-3 instances, so ``inst_count > 1`` in
  ``test_targets_bop19.json``;
- GT rotations written with defects up to 1e-2 (as 4-6 decimal real files);
- a PoseCNN-style ``keyframe.txt`` (``0048/000001`` lines) of some test images.

Everything is rendered (depth, masks, visibility) so the whole chain (preprocess, train,
predict, eval) runs on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from sempose.data.bop import BopWriter
from sempose.render import Renderer
from sempose.synth.scenes import whole_silhouettes

LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
LMO_SYMMETRIC = (10, 11)
YCBV_IDS = tuple(range(1, 22))
YCBV_SYMMETRIC = (13, 16, 19, 20, 21)
W, H = 128, 96
K_CAM = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 47.5], [0.0, 0.0, 1.0]])


@dataclass
class RealLayout:
    root: Path
    obj_ids: tuple[int, ...]
    test_scene: int
    keyframe: Path
    targets: list[dict[str, int]] = field(default_factory=list)
    gt: dict[tuple[str, int, int], list[dict[str, Any]]] = field(default_factory=dict)


def _meshes(ids: tuple[int, ...], rng: np.random.Generator) -> dict[int, trimesh.Trimesh]:
    out = {}
    for k, oid in enumerate(ids):
        ext = rng.uniform(30.0, 60.0, 3)
        m = (
            trimesh.creation.box(extents=ext)
            if k % 2 == 0
            else trimesh.creation.icosphere(1, radius=ext[0] / 2)
        )
        if k % 3 == 2:
            m = trimesh.creation.cylinder(radius=ext[0] / 2, height=ext[1], sections=16)
        col = np.tile(np.r_[rng.integers(40, 255, 3), 255], (len(m.vertices), 1)).astype(np.uint8)
        m.visual.vertex_colors = col
        out[oid] = m
    return out


def _near(R: np.ndarray, rng: np.random.Generator, defect: float) -> np.ndarray:
    """R with entries perturbed so that max|RᵀR − I| is up to about ``defect``, then rounded."""
    return np.round(R + rng.uniform(-1, 1, (3, 3)) * defect / 2.5, 6)


def _write_split(
    w: BopWriter,
    ren: Renderer,
    ids: tuple[int, ...],
    split: str,
    scenes: dict[int, list[int]],
    rng: np.random.Generator,
    rgb_ext: str,
    depth_scale: float,
    multi: bool,
    defect: float,
    out: RealLayout,
) -> None:
    for sid, im_ids in scenes.items():
        cams, gts, infos = {}, {}, {}
        for im in im_ids:
            K = K_CAM.copy()
            K[0, 0] += 0.5 * (im % 3)  # per-image intrinsics
            n = min(3, len(ids))
            objs = [int(o) for o in rng.choice(ids, n, replace=False)]
            if multi and im % 2 == 0:
                objs += [objs[0]] * int(rng.integers(1, 3))  # 2-3 instances of one object
            cols = np.linspace(-40.0, 40.0, len(objs))
            R = Rotation.random(len(objs), random_state=rng).as_matrix()
            t = np.stack([[c, rng.uniform(-15, 15), rng.uniform(380, 460)] for c in cols])
            mesh_idx = np.array([ids.index(o) for o in objs], np.int64)
            out_r = ren.render(K, W, H, mesh_idx, R, t)
            masks, bbox, px_all = whole_silhouettes(ren, K, W, H, mesh_idx, R, t)
            rgb = np.full((H, W, 3), 90, np.uint8)
            rgb += rng.integers(0, 30, (H, W, 3)).astype(np.uint8)
            fg = out_r.instance >= 0
            rgb[fg] = out_r.rgb[fg]
            vis = [(out_r.instance == j) & masks[j] for j in range(len(objs))]
            depth = out_r.depth.astype(np.float64)
            w.write_image(
                split, sid, im, rgb, depth=depth, masks=list(masks), masks_visib=vis,
                rgb_ext=rgb_ext, depth_scale=depth_scale,
            )  # fmt: skip
            cams[im] = {"K": K, "depth_scale": depth_scale}
            g_list, i_list = [], []
            for j, o in enumerate(objs):
                n_vis = int(vis[j].sum())
                ys, xs = np.nonzero(vis[j])
                x0, y0, x1, y1 = (int(v) for v in bbox[j])
                g_list.append({"obj_id": o, "R": _near(R[j], rng, defect), "t": np.round(t[j], 4)})
                i_list.append(
                    {
                        "bbox_obj": [x0, y0, x1 - x0, y1 - y0],
                        "bbox_visib": [int(xs.min()), int(ys.min()), int(np.ptp(xs)), int(np.ptp(ys))]
                        if n_vis
                        else [-1, -1, -1, -1],
                        "px_count_all": int(px_all[j]),
                        "px_count_valid": int((masks[j] & (depth > 0)).sum()),
                        "px_count_visib": n_vis,
                        "visib_fract": float(n_vis / px_all[j]) if px_all[j] else 0.0,
                    }
                )
            gts[im], infos[im] = g_list, i_list
            out.gt[(split, sid, im)] = [dict(g, **i) for g, i in zip(g_list, i_list, strict=True)]
            if split == "test":
                for o in sorted(set(objs)):
                    c = sum(
                        1 for g in out.gt[(split, sid, im)] if g["obj_id"] == o and g["visib_fract"] >= 0.1
                    )
                    if c:
                        out.targets.append({"scene_id": sid, "im_id": im, "obj_id": o, "inst_count": c})
        w.write_scene_json(split, sid, cams, gts, infos)


def make_real_layout(root: str | Path, kind: str = "lmo", seed: int = 0, n_test: int = 4) -> RealLayout:
    """Writes the dataset under ``root`` (name it ``lmo`` / ``ycbv`` so that predictions are
    called ``sempose_lmo-test.csv``). ``kind``: ``"lmo"`` or ``"ycbv"``."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    ids = LMO_IDS if kind == "lmo" else YCBV_IDS
    sym = LMO_SYMMETRIC if kind == "lmo" else YCBV_SYMMETRIC
    meshes = _meshes(ids, rng)
    w = BopWriter(root)
    w.write_camera(K_CAM, W, H, depth_scale=1.0)
    info = {
        o: ({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]} if o in sym else {})
        for o in ids
    }
    w.write_models(meshes, info)
    # models_eval: the same models sub-sampled (BOP's evaluation point sets)
    ev = {
        o: trimesh.Trimesh(m.vertices[::2], np.zeros((0, 3), int), process=False) for o, m in meshes.items()
    }
    w.write_models(
        ev,
        {o: dict(info[o], diameter=float(meshes[o].bounding_sphere.primitive.radius * 2)) for o in ids},
        subdir="models_eval",
    )
    ren = Renderer([meshes[o] for o in ids])
    test_scene = 2 if kind == "lmo" else 48
    out = RealLayout(root=root, obj_ids=ids, test_scene=test_scene, keyframe=root / "keyframe.txt")
    # scene 49: the held-out validation scene of configs/lmo.yaml and configs/ycbv.yaml
    _write_split(w, ren, ids, "train_pbr", {0: [0, 1, 2], 49: [0, 1]}, rng, "jpg", 0.1, True, 1e-6, out)
    if kind == "ycbv":
        _write_split(w, ren, ids, "train_real", {0: [1, 2]}, rng, "png", 1.0, False, 1e-2, out)
    test_ims = [3 * k + 1 for k in range(n_test)]  # 1, 4, 7, ...: gaps as in real test splits
    _write_split(w, ren, ids, "test", {test_scene: test_ims}, rng, "png", 1.0, True, 1e-2, out)
    w.write_targets(out.targets)
    out.keyframe.write_text("".join(f"{test_scene:04d}/{im:06d}\n" for im in test_ims[:-1]))
    return out
