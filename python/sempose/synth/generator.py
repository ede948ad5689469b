"""Writes a complete BOP dataset of synthetic images (``sempose synth``).

Output under ``out`` (``docs/design.md``, BOP formats)::

    camera.json, models/{obj_*.ply, models_info.json}, test_targets_bop19.json
    <train_split>/{scene:06d}/ and <test_split>/{scene:06d}/ with
        rgb/ (png), depth/ (uint16 png, value · depth_scale = mm), mask/, mask_visib/,
        scene_camera.json, scene_gt.json, scene_gt_info.json

With ``SynthConfig.models`` (a user's BOP ``models/`` folder, :mod:`sempose.synth.models`) its
models replace the built-in set: they are copied to ``models/`` as they are (PLY, textures,
``models_info.json`` entries; ``models_eval/`` too where present), and built-in objects may join
the images as unannotated distractors (``SceneConfig.distractors``).

The default train split is named ``train_pbr``, the name the training configs expect for
synthetic training images (these renders are not physically based; ``--train-split`` renames it).

Determinism: image ``i`` of split ``s`` draws everything from
``np.random.default_rng([seed, s, i])`` (``s`` = 0 for train, 1 for test), so a seed gives the
same dataset for any number of workers, and train and test never share a random stream.
Images are generated in parallel worker processes (``spawn``; each worker builds its own
:class:`~sempose.render.Renderer` once and writes its images' files); scene JSON files and the
targets are written by the main process in order.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sempose.errors import InvalidInputError
from sempose.synth.objects import NUM_OBJECTS, ObjectSpec, make_objects, models_info
from sempose.synth.scenes import (
    CameraSpec,
    SceneConfig,
    StablePoses,
    compose_image,
    list_backgrounds,
    stable_poses,
)

#: depth png value · DEPTH_SCALE = mm (0.1 mm steps, up to 6.5 m), as YCB-V.
DEPTH_SCALE = 0.1
#: ``inst_count`` of the BOP'19 targets counts GTs at least this visible.
TARGET_MIN_VISIB = 0.1


@dataclass(frozen=True)
class SynthConfig:
    """What to generate. Image counts per split; ``images_per_scene`` images per scene folder.
    Objects: ids ``1..num_objects`` of the built-in set, or exactly ``object_ids`` when given;
    with ``models`` (a BOP ``models/`` folder) all of its ``models_info.json`` ids, or exactly
    ``object_ids``."""

    train_images: int = 200
    test_images: int = 50
    seed: int = 0
    num_objects: int = NUM_OBJECTS
    object_ids: tuple[int, ...] | None = None
    target_faces: int = 5000
    images_per_scene: int = 500
    workers: int = 1
    train_split: str = "train_pbr"
    test_split: str = "test"
    camera: CameraSpec = field(default_factory=CameraSpec)
    scene: SceneConfig = field(default_factory=SceneConfig)
    models: str | None = None

    def check(self) -> None:
        if self.train_images < 0 or self.test_images < 0 or self.train_images + self.test_images == 0:
            raise InvalidInputError(
                f"images: need train/test counts >= 0, not both 0; got {self.train_images}, "
                f"{self.test_images}"
            )
        if self.images_per_scene < 1:
            raise InvalidInputError(f"images_per_scene: must be >= 1, got {self.images_per_scene}")
        if self.workers < 1:
            raise InvalidInputError(f"workers: must be >= 1, got {self.workers}")
        if not 1 <= self.num_objects <= NUM_OBJECTS:
            raise InvalidInputError(f"objects: must be in 1..{NUM_OBJECTS}, got {self.num_objects}")
        if self.models is not None:
            ids = list(self.object_ids or [])
            if len(set(ids)) != len(ids) or not all(int(i) >= 1 for i in ids):
                raise InvalidInputError(f"object_ids: need distinct ids >= 1, got {self.object_ids}")
        elif self.object_ids is not None:
            ids = list(self.object_ids)
            if not ids or len(set(ids)) != len(ids) or not all(1 <= int(i) <= NUM_OBJECTS for i in ids):
                raise InvalidInputError(
                    f"object_ids: need distinct ids in 1..{NUM_OBJECTS}, got {self.object_ids}"
                )
        if (self.scene.max_depth + 300.0) / DEPTH_SCALE > 65535:
            raise InvalidInputError(
                f"max_depth: {self.scene.max_depth} mm does not fit the 16-bit depth png "
                f"(depth_scale {DEPTH_SCALE} mm, at most {65535 * DEPTH_SCALE - 300:.0f} mm)"
            )
        if self.train_split == self.test_split:
            raise InvalidInputError(f"splits: train and test split names are equal ({self.train_split!r})")
        self.camera.check()
        self.scene.check()

    @property
    def ids(self) -> list[int]:
        """The obj_ids placed in the images."""
        if self.object_ids is not None:
            return sorted(int(i) for i in self.object_ids)
        return list(range(1, self.num_objects + 1))


@dataclass
class SynthSummary:
    """What :func:`generate` wrote."""

    root: Path
    images: dict[str, int]
    gts: dict[str, int]
    targets: int
    seconds: float


# ----------------------------------------------------------------------------------------------
# worker side

_STATE: dict[str, Any] = {}


def _init_worker(
    root: str,
    cfg: SynthConfig,
    meshes: list[tuple[Any, ...]],
    obj_ids: list[int],
    radii: list[float],
    single: bool,
    poses: list[Any] | None = None,
    plain: list[bool] | None = None,
) -> None:
    if single:
        # One rayon thread per worker process: the processes are the parallelism.
        os.environ.setdefault("RAYON_NUM_THREADS", "1")
    from sempose._geom import HullSet
    from sempose.data.bop import BopWriter
    from sempose.render import Renderer

    _STATE.update(
        cfg=cfg,
        writer=BopWriter(root),
        renderer=Renderer.from_arrays(*zip(*meshes, strict=True)),
        hulls=HullSet([np.asarray(m[0], np.float64) for m in meshes]),
        obj_ids=np.asarray(obj_ids),
        radii=np.asarray(radii),
        poses=poses,
        plain=plain,
        backgrounds=list_backgrounds(cfg.scene.backgrounds) if cfg.scene.backgrounds else None,
    )


def _make_image(task: tuple[int, str, int, int, int]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    split_idx, split, scene_id, im_id, index = task
    cfg: SynthConfig = _STATE["cfg"]
    rng = np.random.default_rng([cfg.seed, split_idx, index])
    img = compose_image(
        _STATE["renderer"],
        rng,
        _STATE["obj_ids"],
        _STATE["radii"],
        cfg.camera,
        cfg.scene,
        _STATE["backgrounds"],
        poses=_STATE["poses"],
        hulls=_STATE["hulls"],
        plain=_STATE["plain"],
    )
    _STATE["writer"].write_image(
        split,
        scene_id,
        im_id,
        img.rgb,
        depth=img.depth,
        masks=img.masks,
        masks_visib=img.masks_visib,
        depth_scale=DEPTH_SCALE,
    )
    return img.gt, img.gt_info


# ----------------------------------------------------------------------------------------------
# main side


def _tasks(cfg: SynthConfig) -> list[tuple[int, str, int, int, int]]:
    tasks = []
    for split_idx, (split, n) in enumerate(
        ((cfg.train_split, cfg.train_images), (cfg.test_split, cfg.test_images))
    ):
        for i in range(n):
            tasks.append((split_idx, split, i // cfg.images_per_scene, i % cfg.images_per_scene, i))
    return tasks


def _results(
    tasks: Sequence[tuple[int, str, int, int, int]], init_args: tuple[Any, ...], workers: int
) -> Iterator[tuple[list[dict[str, Any]], list[dict[str, Any]]]]:
    if workers == 1 or len(tasks) < 2:
        root, cfg, meshes, obj_ids, radii, _, poses, plain = init_args
        _init_worker(root, cfg, meshes, obj_ids, radii, False, poses, plain)
        yield from map(_make_image, tasks)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=init_args) as pool:
        yield from pool.map(_make_image, tasks, chunksize=4)


def _rest_poses(mesh: Any) -> StablePoses:
    """Stable poses of a mesh; of its convex hull when it is not watertight (the rest poses of
    a rigid body on a plane depend on its hull and centre of mass only)."""
    return stable_poses(mesh if mesh.is_watertight else mesh.convex_hull)


def _scene_meshes(
    cfg: SynthConfig, writer: Any, user: Any
) -> tuple[list[tuple[Any, ...]], list[int], list[Any], list[bool]]:
    """Writes ``models/`` and returns the renderer's mesh arrays, their obj_ids (0: distractor),
    the trimesh meshes and whether each mesh is plain (no colours of its own). ``user``: the
    :class:`~sempose.synth.models.UserModels` of ``cfg.models``, or ``None``."""
    from sempose.render import mesh_arrays

    meshes: list[tuple[Any, ...]] = []
    obj_ids: list[int] = []
    mesh_objs: list[Any] = []
    plain: list[bool] = []
    if user is not None:
        from sempose.synth.models import copy_models

        copy_models(user, writer.root)
        for m in user.models:
            meshes.append(m.arrays)
            obj_ids.append(m.obj_id)
            mesh_objs.append(m.mesh)
            plain.append(m.appearance == "plain")
        if cfg.scene.distractors > 0:
            for o in make_objects(NUM_OBJECTS, cfg.target_faces):
                meshes.append((*mesh_arrays(o.mesh), None, None, False))
                obj_ids.append(0)
                mesh_objs.append(o.mesh)
                plain.append(False)
        return meshes, obj_ids, mesh_objs, plain
    ids = cfg.ids
    objects: list[ObjectSpec] = [o for o in make_objects(max(ids), cfg.target_faces) if o.obj_id in ids]
    writer.write_models({o.obj_id: o.mesh for o in objects}, {o.obj_id: models_info(o) for o in objects})
    for o in objects:
        meshes.append((*mesh_arrays(o.mesh), None, None, False))
        obj_ids.append(o.obj_id)
        mesh_objs.append(o.mesh)
        plain.append(False)
    return meshes, obj_ids, mesh_objs, plain


def generate(
    out: str | os.PathLike[str], cfg: SynthConfig | None = None, progress: bool = True
) -> SynthSummary:
    """Generates the dataset described by ``cfg`` under ``out`` (see the module docs)."""
    from tqdm import tqdm

    from sempose.data.bop import BopWriter

    cfg = cfg or SynthConfig()
    cfg.check()
    if cfg.scene.backgrounds:
        list_backgrounds(cfg.scene.backgrounds)  # fail early, in the main process
    t0 = time.perf_counter()
    user = None
    if cfg.models is not None:
        from sempose.synth.models import load_models

        user = load_models(cfg.models, cfg.object_ids)  # bad models fail before anything is written
    root = Path(out)
    writer = BopWriter(root)
    meshes, obj_ids, mesh_objs, plain = _scene_meshes(cfg, writer, user)
    cam = cfg.camera
    writer.write_camera(cam.K, cam.width, cam.height, depth_scale=DEPTH_SCALE)
    radii = [float(np.linalg.norm(np.asarray(m[0]), axis=1).max()) for m in meshes]
    poses = None
    if cfg.scene.rotations == "tabletop":
        poses = [_rest_poses(m).most_probable(cfg.scene.rest_poses) for m in mesh_objs]
    init_args = (str(root), cfg, meshes, obj_ids, radii, True, poses, plain)
    tasks = _tasks(cfg)

    images: dict[str, int] = {cfg.train_split: 0, cfg.test_split: 0}
    gts: dict[str, int] = {cfg.train_split: 0, cfg.test_split: 0}
    targets: list[dict[str, int]] = []
    scene: dict[str, Any] = {}

    def flush() -> None:
        if scene:
            writer.write_scene_json(scene["split"], scene["id"], scene["camera"], scene["gt"], scene["info"])
            scene.clear()

    bar = tqdm(total=len(tasks), desc="synth", unit="img", disable=not progress, dynamic_ncols=True)
    for task, (gt, info) in zip(
        tasks, _results(tasks, init_args, min(cfg.workers, max(1, len(tasks)))), strict=True
    ):
        split_idx, split, scene_id, im_id, _ = task
        if scene and (scene["split"], scene["id"]) != (split, scene_id):
            flush()
        if not scene:
            scene.update(split=split, id=scene_id, camera={}, gt={}, info={})
        scene["camera"][im_id] = {"cam_K": cam.K, "depth_scale": DEPTH_SCALE}
        scene["gt"][im_id] = gt
        scene["info"][im_id] = info
        images[split] += 1
        gts[split] += len(gt)
        if split_idx == 1:
            counts: dict[int, int] = {}
            for g, i in zip(gt, info, strict=True):
                if i["visib_fract"] >= TARGET_MIN_VISIB:
                    counts[g["obj_id"]] = counts.get(g["obj_id"], 0) + 1
            targets.extend(
                {"scene_id": scene_id, "im_id": im_id, "obj_id": o, "inst_count": c}
                for o, c in sorted(counts.items())
            )
        bar.update(1)
    bar.close()
    flush()
    if cfg.test_images > 0:
        writer.write_targets(targets)
    return SynthSummary(
        root=root, images=images, gts=gts, targets=len(targets), seconds=time.perf_counter() - t0
    )
