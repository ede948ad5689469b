"""Reading a BOP dataset: :class:`BopDataset` (root, models, cameras) and :class:`BopSplit`
(one split's images and ground truth); the layout is in :mod:`sempose.data.bop`.

A split's index of ``(scene_id, im_id)`` is built from each scene's ``scene_camera.json`` once;
``scene_gt.json``/``scene_gt_info.json`` are parsed once per scene on first use into compact numpy
arrays. No per-image directory scans. Every missing or malformed file raises
:class:`sempose.DatasetError` naming the file.
"""

from __future__ import annotations

import os
import re
import threading
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import numpy.typing as npt

from sempose.data.bop.files import floats, int_keys, load_json, number, read_image, scene_name
from sempose.data.bop.models_info import check_depth_scale, read_models_info
from sempose.errors import DatasetError

__all__ = ["BopDataset", "BopSplit", "GtRecord"]

RGB_DIRS = ("rgb", "gray")
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
DEPTH_EXTS = (".png", ".tif", ".tiff")


class GtRecord(TypedDict, total=False):
    """One ground-truth instance of an image (index ``gt_idx`` in ``scene_gt.json``).

    ``obj_id`` int; ``R`` (3, 3) float64 model→camera; ``t`` (3,) float64 mm;
    ``gt_idx`` int. With gt_info: ``bbox_obj``/``bbox_visib`` (4,) int64 ``(x, y, w, h)`` px
    (``-1`` entries where BOP writes them for invisible objects), ``px_count_all``,
    ``px_count_valid``, ``px_count_visib`` int, ``visib_fract`` float in [0, 1].
    """

    obj_id: int
    gt_idx: int
    R: npt.NDArray[np.float64]
    t: npt.NDArray[np.float64]
    bbox_obj: npt.NDArray[np.int64]
    bbox_visib: npt.NDArray[np.int64]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float


def _stack(values: list[Any], n: int, path: Path, where: Any) -> npt.NDArray[np.float64]:
    """``(len(values), n)`` float64 from lists of ``n`` finite numbers; on any defect, the first bad
    item is reported through :func:`floats` (``where(i)`` names item ``i``)."""
    if not values:
        return np.zeros((0, n), np.float64)
    arr: np.ndarray | None
    try:
        arr = np.asarray(values)
        # numbers only: numpy would also parse strings ("1.5") into floats
        arr = arr.astype(np.float64) if arr.dtype.kind in "iuf" else None
    except (TypeError, ValueError, OverflowError):
        arr = None
    if arr is None or arr.shape != (len(values), n) or not np.isfinite(arr).all():
        for i, v in enumerate(values):
            floats(v, n, path, where(i))
        raise DatasetError(f"{path}: malformed numeric values")  # not reached: _floats raised
    return arr


def _field(records: list[Any], key: str, path: Path, where: Any) -> list[Any]:
    """``[r[key] for r in records]`` with a message naming the first record that lacks it."""
    try:
        return [r[key] for r in records]
    except (KeyError, TypeError):
        for i, r in enumerate(records):
            if not isinstance(r, dict) or key not in r:
                raise DatasetError(f"{path}: {where(i)}: missing or bad field {key!r}") from None
        raise


def _strict_int(v: Any) -> int:
    """``int(v)`` for JSON integers (and integral floats such as ``2.0``); anything else, e.g.
    ``2.7`` (which ``int`` would truncate to 2), a bool or a string, raises ValueError."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(v)
    if isinstance(v, float) and not v.is_integer():
        raise ValueError(v)
    if abs(v) >= 2**63:
        raise OverflowError(v)
    return int(v)


def _ints(values: list[Any], path: Path, key: str, where: Any) -> npt.NDArray[np.int64]:
    try:
        return np.asarray([_strict_int(v) for v in values], dtype=np.int64)
    except (TypeError, ValueError, OverflowError):
        for i, v in enumerate(values):
            try:
                _strict_int(v)
            except (TypeError, ValueError, OverflowError):
                raise DatasetError(
                    f"{path}: {where(i)}: missing or bad field {key!r} (expected an integer, got {v!r})"
                ) from None
        raise


_SCENE_DIR = re.compile(r"[0-9]{6}")


def scene_folders(split_dir: Path) -> list[int]:
    """Scene ids of a split folder: its sub-folders named with exactly 6 ASCII digits (BOP's
    ``{scene_id:06d}``). Another all-digit name (``0``, ``0000005``, non-ASCII digits) raises
    DatasetError: read as a number it would name another folder, or two folders one scene."""
    out = []
    for p in sorted(split_dir.iterdir()):
        if not p.is_dir():
            continue
        if _SCENE_DIR.fullmatch(p.name):
            out.append(int(p.name))
        elif p.name.isdigit():
            hint = f" (expected {int(p.name):06d})" if p.name.isascii() and len(p.name) < 20 else ""
            raise DatasetError(
                f"{p}: scene folders are named with 6 ASCII digits{hint}; rename it or move it out"
            )
    return out


class _SceneGt:
    """Compact per-scene GT: records of image ``im_ids[k]`` are rows ``offsets[k]:offsets[k+1]``."""

    __slots__ = ("im_index", "offsets", "obj_id", "R", "t", "info")

    def __init__(
        self, scene_gt: dict[int, Any], scene_gt_info: dict[int, Any] | None, gt_path: Path, info_path: Path
    ) -> None:
        im_ids = sorted(scene_gt)
        self.im_index = {im: k for k, im in enumerate(im_ids)}
        counts = []
        recs: list[Any] = []
        for im in im_ids:
            lst = scene_gt[im]
            if not isinstance(lst, list):
                raise DatasetError(f"{gt_path}: image {im}: expected a list of GT records")
            counts.append(len(lst))
            recs.extend(lst)
        self.offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64)
        img_of = np.repeat(np.asarray(im_ids, np.int64), counts)

        def where(i: int) -> str:
            return f"image {img_of[i]} gt {i - self.offsets[self.im_index[int(img_of[i])]]}"

        n = len(recs)
        self.obj_id = _ints(_field(recs, "obj_id", gt_path, where), gt_path, "obj_id", where)
        self.R = _stack(
            _field(recs, "cam_R_m2c", gt_path, where), 9, gt_path, lambda i: f"{where(i)} cam_R_m2c"
        ).reshape(n, 3, 3)
        self.t = _stack(
            _field(recs, "cam_t_m2c", gt_path, where), 3, gt_path, lambda i: f"{where(i)} cam_t_m2c"
        )
        self.info: dict[str, np.ndarray] | None = None
        if scene_gt_info is not None:
            infos: list[Any] = []
            for k, im in enumerate(im_ids):
                lst = scene_gt_info.get(im)
                if not isinstance(lst, list) or len(lst) != counts[k]:
                    got = "missing" if lst is None else f"{len(lst) if isinstance(lst, list) else 'bad'}"
                    raise DatasetError(
                        f"{info_path}: image {im}: {got} records, scene_gt.json has {counts[k]}"
                    )
                infos.extend(lst)
            self.info = {
                key: _stack(
                    _field(infos, key, info_path, where), 4, info_path, lambda i, key=key: f"{where(i)} {key}"
                ).astype(np.int64)
                for key in ("bbox_obj", "bbox_visib")
            }
            for key in ("px_count_all", "px_count_valid", "px_count_visib"):
                self.info[key] = _ints(_field(infos, key, info_path, where), info_path, key, where)
            self.info["visib_fract"] = _stack(
                [[v] for v in _field(infos, "visib_fract", info_path, where)],
                1,
                info_path,
                lambda i: f"{where(i)} visib_fract",
            ).reshape(n)
            vf = self.info["visib_fract"]
            bad = np.flatnonzero(~((vf >= 0) & (vf <= 1)))
            if len(bad):
                raise DatasetError(
                    f"{info_path}: {where(int(bad[0]))}: visib_fract must be in [0, 1], got {vf[bad[0]]:g}"
                )
        for arr in (self.obj_id, self.R, self.t, *(self.info or {}).values()):
            arr.setflags(write=False)


class BopSplit:
    """One split (``test``, ``train_pbr``, ...) of a :class:`BopDataset`.

    The index of images comes from every scene's ``scene_camera.json`` (parsed once, at
    construction); GT files are parsed once per scene on first use. Thread-safe for reading;
    each data-loader worker process builds its own caches lazily.
    """

    def __init__(self, dataset: BopDataset, name: str) -> None:
        self.dataset = dataset
        self.name = name
        self.path = dataset.root / name
        if not self.path.is_dir():
            raise DatasetError(f"{self.path}: split folder not found")
        scenes = scene_folders(self.path)
        self._cameras: dict[int, dict[int, dict[str, Any]]] = {}
        self._image_ids: list[tuple[int, int]] = []
        for sid in scenes:
            cam_path = self.scene_dir(sid) / "scene_camera.json"
            cams = int_keys(load_json(cam_path), cam_path)
            parsed: dict[int, dict[str, Any]] = {}
            ims = sorted(cams)
            entries = [cams[im] for im in ims]
            for im, c in zip(ims, entries, strict=True):
                if not isinstance(c, dict) or "cam_K" not in c:
                    raise DatasetError(f"{cam_path}: image {im}: missing cam_K")
            Ks = _stack(
                [c["cam_K"] for c in entries], 9, cam_path, lambda i, ims=ims: f"image {ims[i]} cam_K"
            )
            for k, (im, c) in enumerate(zip(ims, entries, strict=True)):
                entry = dict(c)
                entry["K"] = Ks[k].reshape(3, 3)
                entry["depth_scale"] = check_depth_scale(c.get("depth_scale", 1.0), cam_path, f"image {im}")
                if "cam_R_w2c" in c:
                    entry["cam_R_w2c"] = floats(c["cam_R_w2c"], 9, cam_path, f"image {im} cam_R_w2c").reshape(
                        3, 3
                    )
                if "cam_t_w2c" in c:
                    entry["cam_t_w2c"] = floats(c["cam_t_w2c"], 3, cam_path, f"image {im} cam_t_w2c")
                parsed[im] = entry
            self._cameras[sid] = parsed
            self._image_ids.extend((sid, im) for im in sorted(parsed))
        self._image_set = set(self._image_ids)
        self._gt: dict[int, _SceneGt] = {}
        self._gt_noinfo: dict[int, _SceneGt] = {}
        self._rgb_pattern: dict[int, tuple[str, str]] = {}
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        # Picklable for spawn-started data-loader workers: the index travels, caches and the
        # lock do not (each process re-parses GT lazily).
        state = self.__dict__.copy()
        state.update(_lock=None, _gt={}, _gt_noinfo={})
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    # -- index -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._image_ids)

    def __repr__(self) -> str:
        return f"BopSplit({str(self.path)!r}, scenes={len(self._cameras)}, images={len(self)})"

    @property
    def image_ids(self) -> list[tuple[int, int]]:
        """All images as ``(scene_id, im_id)``, sorted by scene then image."""
        return list(self._image_ids)

    @property
    def scene_ids(self) -> list[int]:
        """Scene ids of the split, sorted."""
        return sorted(self._cameras)

    def __contains__(self, key: object) -> bool:
        return key in self._image_set

    def _check(self, scene_id: int, im_id: int) -> None:
        if (scene_id, im_id) not in self._image_set:
            raise DatasetError(
                f"{self.path}: image (scene_id={scene_id}, im_id={im_id}) is not in the split "
                f"(not listed in {self.scene_dir(scene_id) / 'scene_camera.json'})"
            )

    # -- paths -------------------------------------------------------------------------------
    def scene_dir(self, scene_id: int) -> Path:
        """Folder of one scene: ``<root>/<split>/{scene_id:06d}``."""
        return self.path / scene_name(scene_id)

    def scene_gt_path(self, scene_id: int) -> Path:
        """``scene_gt.json`` of a scene."""
        return self.scene_dir(scene_id) / "scene_gt.json"

    def scene_gt_info_path(self, scene_id: int) -> Path:
        """``scene_gt_info.json`` of a scene."""
        return self.scene_dir(scene_id) / "scene_gt_info.json"

    def rgb_path(self, scene_id: int, im_id: int) -> Path:
        """Path of the colour (or ``gray/``) image; the folder and extension are detected once
        per scene from its first image."""
        self._check(scene_id, im_id)
        pat = self._rgb_pattern.get(scene_id)
        if pat is None:
            scene = self.scene_dir(scene_id)
            first = min(im for im in self._cameras[scene_id])
            for d in RGB_DIRS:
                for ext in IMAGE_EXTS:
                    if (scene / d / f"{first:06d}{ext}").is_file():
                        pat = (d, ext)
                        break
                if pat is not None:
                    break
            if pat is None:
                raise DatasetError(
                    f"{scene / 'rgb' / f'{first:06d}.png'}: file not found (also tried gray/ and "
                    f"extensions {', '.join(IMAGE_EXTS)})"
                )
            self._rgb_pattern[scene_id] = pat
        return self.scene_dir(scene_id) / pat[0] / f"{im_id:06d}{pat[1]}"

    def depth_path(self, scene_id: int, im_id: int) -> Path:
        """Path of the depth image (``depth/{im_id:06d}.png``, or ``.tif``)."""
        self._check(scene_id, im_id)
        base = self.scene_dir(scene_id) / "depth"
        for ext in DEPTH_EXTS:
            p = base / f"{im_id:06d}{ext}"
            if p.is_file():
                return p
        return base / f"{im_id:06d}.png"

    def mask_path(self, scene_id: int, im_id: int, gt_idx: int, visib: bool = False) -> Path:
        """Path of ``mask/`` (amodal) or ``mask_visib/`` (visible part) of GT ``gt_idx``."""
        d = "mask_visib" if visib else "mask"
        return self.scene_dir(scene_id) / d / f"{im_id:06d}_{gt_idx:06d}.png"

    # -- annotations -------------------------------------------------------------------------
    def camera(self, scene_id: int, im_id: int) -> dict[str, Any]:
        """Camera of one image: ``K`` (3, 3) float64 px, ``depth_scale`` float (depth png value ·
        depth_scale = mm), the raw ``cam_K`` and, where present, ``cam_R_w2c`` (3, 3),
        ``cam_t_w2c`` (3,) mm."""
        self._check(scene_id, im_id)
        return self._cameras[scene_id][im_id]

    def _scene_gt(self, scene_id: int, info: bool) -> _SceneGt:
        cache = self._gt if info else self._gt_noinfo
        sg = cache.get(scene_id)
        if sg is None:
            with self._lock:
                sg = self._gt.get(scene_id) or cache.get(scene_id)
                if sg is None:
                    gt_path = self.scene_gt_path(scene_id)
                    info_path = self.scene_gt_info_path(scene_id)
                    gt = int_keys(load_json(gt_path), gt_path)
                    gt_info = int_keys(load_json(info_path), info_path) if info else None
                    sg = _SceneGt(gt, gt_info, gt_path, info_path)
                    cache[scene_id] = sg
        return sg

    def gts(self, scene_id: int, im_id: int, info: bool = True) -> list[GtRecord]:
        """GT instances of one image in ``scene_gt.json`` order (see :class:`GtRecord`).

        With ``info=True`` (default) the ``scene_gt_info.json`` fields are included and that file
        is required; ``info=False`` reads only ``scene_gt.json``. An image listed in
        ``scene_camera.json`` but absent from ``scene_gt.json`` raises :class:`DatasetError`."""
        self._check(scene_id, im_id)
        sg = self._scene_gt(scene_id, info)
        k = sg.im_index.get(im_id)
        if k is None:
            raise DatasetError(f"{self.scene_gt_path(scene_id)}: image {im_id} has no entry")
        a, b = int(sg.offsets[k]), int(sg.offsets[k + 1])
        out: list[GtRecord] = []
        for i in range(a, b):
            rec: GtRecord = {
                "obj_id": int(sg.obj_id[i]),
                "gt_idx": i - a,
                "R": sg.R[i].copy(),
                "t": sg.t[i].copy(),
            }
            if info and sg.info is not None:
                rec["bbox_obj"] = sg.info["bbox_obj"][i].copy()
                rec["bbox_visib"] = sg.info["bbox_visib"][i].copy()
                rec["px_count_all"] = int(sg.info["px_count_all"][i])
                rec["px_count_valid"] = int(sg.info["px_count_valid"][i])
                rec["px_count_visib"] = int(sg.info["px_count_visib"][i])
                rec["visib_fract"] = float(sg.info["visib_fract"][i])
            out.append(rec)
        return out

    def gt_arrays(self, scene_id: int, im_id: int, info: bool = True) -> dict[str, np.ndarray]:
        """The GT of one image as read-only arrays (fast path for loaders and evaluation):
        ``obj_id`` (N,) int64, ``R`` (N, 3, 3) float64, ``t`` (N, 3) float64 mm and, with
        ``info``, ``bbox_obj``/``bbox_visib`` (N, 4) int64, ``px_count_all/valid/visib`` (N,)
        int64, ``visib_fract`` (N,) float64. Row ``i`` is gt_idx ``i``."""
        self._check(scene_id, im_id)
        sg = self._scene_gt(scene_id, info)
        k = sg.im_index.get(im_id)
        if k is None:
            raise DatasetError(f"{self.scene_gt_path(scene_id)}: image {im_id} has no entry")
        a, b = int(sg.offsets[k]), int(sg.offsets[k + 1])
        out = {"obj_id": sg.obj_id[a:b], "R": sg.R[a:b], "t": sg.t[a:b]}
        if info and sg.info is not None:
            out.update({key: v[a:b] for key, v in sg.info.items()})
        return out

    def has_gt_info(self, scene_id: int) -> bool:
        """Whether the scene has a ``scene_gt_info.json``."""
        return self.scene_gt_info_path(scene_id).is_file()

    # -- images ------------------------------------------------------------------------------
    def rgb(self, scene_id: int, im_id: int) -> npt.NDArray[np.uint8]:
        """Colour image ``(H, W, 3)`` uint8 in **RGB** order; gray images are expanded to 3
        channels, 16-bit images scaled to 8 bit."""
        import cv2

        path = self.rgb_path(scene_id, im_id)
        img = read_image(path, cv2.IMREAD_UNCHANGED)
        if img.dtype == np.uint16:
            img = (img // 257).astype(np.uint8)
        elif img.dtype != np.uint8:
            raise DatasetError(f"{path}: unsupported image dtype {img.dtype}")
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            raise DatasetError(f"{path}: unsupported channel count {img.shape[2]}")
        size = self.dataset.image_size
        if size is not None and (img.shape[1], img.shape[0]) != size:
            raise DatasetError(
                f"{path}: image of size {img.shape[1]}x{img.shape[0]}, the dataset camera "
                f"({', '.join(p.name for p in self.dataset.camera_paths())}) is {size[0]}x{size[1]}"
            )
        return np.ascontiguousarray(img)

    def depth(self, scene_id: int, im_id: int) -> npt.NDArray[np.float32]:
        """Depth ``(H, W)`` float32 in **mm** (stored value · ``depth_scale``); 0 = no data."""
        import cv2

        path = self.depth_path(scene_id, im_id)
        img = read_image(path, cv2.IMREAD_ANYDEPTH)
        if img.ndim != 2:
            raise DatasetError(f"{path}: depth must have one channel, got shape {img.shape}")
        scale = self.camera(scene_id, im_id)["depth_scale"]
        return img.astype(np.float32) * np.float32(scale)

    def _mask(self, scene_id: int, im_id: int, gt_idx: int, visib: bool) -> npt.NDArray[np.bool_]:
        import cv2

        self._check(scene_id, im_id)
        path = self.mask_path(scene_id, im_id, gt_idx, visib)
        img = read_image(path, cv2.IMREAD_GRAYSCALE)
        return img > 0

    def mask(self, scene_id: int, im_id: int, gt_idx: int) -> npt.NDArray[np.bool_]:
        """Amodal mask ``(H, W)`` bool of GT ``gt_idx`` (index in ``scene_gt.json``)."""
        return self._mask(scene_id, im_id, gt_idx, False)

    def mask_visib(self, scene_id: int, im_id: int, gt_idx: int) -> npt.NDArray[np.bool_]:
        """Visible-part mask ``(H, W)`` bool of GT ``gt_idx``."""
        return self._mask(scene_id, im_id, gt_idx, True)


class BopDataset:
    """A BOP dataset folder (layout: :mod:`sempose.data.bop`).

    ``models_dir`` is the model folder used by :meth:`model`, :meth:`model_points` and
    :attr:`models_info` (``"models"``; evaluation uses ``"models_eval"`` where it exists).
    """

    def __init__(self, root: str | os.PathLike[str], models_dir: str = "models") -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset folder not found")
        self.models_dir = self.root / models_dir
        self._models_info: dict[int, dict[str, Any]] | None = None
        self._camera: dict[str, Any] | None = None
        self._image_size: tuple[int, int] | None = None
        self._image_size_read = False
        self._meshes: dict[int, Any] = {}
        self._points: dict[int, npt.NDArray[np.float64]] = {}
        self._splits: dict[str, BopSplit] = {}
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"BopDataset({str(self.root)!r})"

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.update(_lock=None, _meshes={}, _points={})
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @property
    def models_info_path(self) -> Path:
        return self.models_dir / "models_info.json"

    @property
    def models_info(self) -> dict[int, dict[str, Any]]:
        """``obj_id -> info``: ``diameter`` (mm), ``min_x/y/z``, ``size_x/y/z`` (mm) and, where
        present, ``symmetries_discrete`` (list of 16 floats: row-major 4×4, t in mm) and
        ``symmetries_continuous`` (list of ``{axis: [3], offset: [3] mm}``), as in the file."""
        if self._models_info is None:
            self._models_info = read_models_info(self.models_info_path)
        return self._models_info

    @property
    def obj_ids(self) -> list[int]:
        """Object ids listed in ``models_info.json``, sorted."""
        return sorted(self.models_info)

    def model_path(self, obj_id: int) -> Path:
        """``<models_dir>/obj_{obj_id:06d}.ply``."""
        return self.models_dir / f"obj_{int(obj_id):06d}.ply"

    def model(self, obj_id: int) -> Any:
        """The model of ``obj_id`` as a ``trimesh.Trimesh`` (or ``PointCloud`` for a point-only PLY),
        in mm, loaded without processing so vertex colours, normals and order are kept. Cached."""
        obj_id = int(obj_id)
        mesh = self._meshes.get(obj_id)
        if mesh is None:
            import trimesh

            path = self.model_path(obj_id)
            if not path.is_file():
                raise DatasetError(f"{path}: model file not found (obj_id {obj_id})")
            try:
                mesh = trimesh.load(str(path), process=False, force=None)
            except Exception as exc:  # trimesh raises many types on corrupt files
                raise DatasetError(f"{path}: cannot read PLY: {exc}") from None
            if not hasattr(mesh, "vertices") or len(mesh.vertices) == 0:
                raise DatasetError(f"{path}: model has no vertices")
            faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
            nv = len(mesh.vertices)
            if faces.size and (faces.min() < 0 or faces.max() >= nv):
                bad = int(faces.max() if faces.max() >= nv else faces.min())
                raise DatasetError(f"{path}: a face refers to vertex {bad}, the model has {nv} (0..{nv - 1})")
            with self._lock:
                self._meshes[obj_id] = mesh
        return mesh

    def mesh(self, obj_id: int) -> Any:
        """:meth:`model` as a triangle mesh: a model without faces (a point cloud) raises
        DatasetError naming the file, for what needs surfaces (rendering, VSD)."""
        mesh = self.model(obj_id)
        if len(getattr(mesh, "faces", ())) == 0:
            raise DatasetError(
                f"{self.model_path(obj_id)}: the model has no faces (a point cloud); rendering needs a mesh"
            )
        return mesh

    def model_points(self, obj_id: int) -> npt.NDArray[np.float64]:
        """Model vertices ``(P, 3)`` float64 mm, C-contiguous (read-only, cached)."""
        obj_id = int(obj_id)
        pts = self._points.get(obj_id)
        if pts is None:
            pts = np.ascontiguousarray(np.asarray(self.model(obj_id).vertices, dtype=np.float64))
            pts.setflags(write=False)
            self._points[obj_id] = pts
        return pts

    def camera_paths(self) -> list[Path]:
        """``camera.json`` and ``camera_*.json`` files of the root, sorted."""
        return sorted(self.root.glob("camera*.json"))

    def load_camera(self, path: str | os.PathLike[str]) -> dict[str, Any]:
        """Parses one camera file: the file's fields plus ``K`` (3, 3) float64."""
        path = Path(path)
        cam = load_json(path)
        if not isinstance(cam, dict):
            raise DatasetError(f"{path}: expected a JSON object")
        try:
            K = np.array(
                [[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]],
                dtype=np.float64,
            )
            width, height = int(cam["width"]), int(cam["height"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{path}: missing or bad field {exc}") from None
        for key in ("fx", "fy", "cx", "cy"):
            number(cam[key], path, key)
        for key, v in (("width", cam["width"]), ("height", cam["height"])):
            try:
                if _strict_int(v) <= 0:
                    raise ValueError(v)
            except (ValueError, OverflowError):
                raise DatasetError(f"{path}: {key} must be an integer > 0, got {str(v)[:40]!r}") from None
        out = dict(cam)
        out.update(
            K=K, width=width, height=height, depth_scale=check_depth_scale(cam.get("depth_scale", 1.0), path)
        )
        return out

    @property
    def image_size(self) -> tuple[int, int] | None:
        """``(width, height)`` px that every image must have: the size of the camera files of the
        root when they all agree; ``None`` (no check) when there is none, they differ (several
        sensors) or one cannot be read."""
        if not self._image_size_read:
            sizes = set()
            try:
                for p in self.camera_paths():
                    cam = self.load_camera(p)
                    sizes.add((int(cam["width"]), int(cam["height"])))
            except DatasetError:
                sizes = set()
            self._image_size = sizes.pop() if len(sizes) == 1 else None
            self._image_size_read = True
        return self._image_size

    @property
    def camera(self) -> dict[str, Any]:
        """The dataset camera: ``camera.json`` or, if absent, the only ``camera_*.json``. Keys:
        ``fx, fy, cx, cy`` px, ``width, height`` px, ``depth_scale``, ``K`` (3, 3) float64."""
        if self._camera is None:
            path = self.root / "camera.json"
            if not path.is_file():
                others = self.camera_paths()
                if len(others) != 1:
                    names = ", ".join(p.name for p in others) or "none"
                    raise DatasetError(f"{path}: file not found (camera files present: {names})")
                path = others[0]
            self._camera = self.load_camera(path)
        return self._camera

    def split(self, name: str) -> BopSplit:
        """The split ``name`` (a folder of the root), opened once and cached."""
        sp = self._splits.get(name)
        if sp is None:
            sp = BopSplit(self, name)
            self._splits[name] = sp
        return sp

    def split_names(self) -> list[str]:
        """Folders of the root that look like splits (contain a 6-digit scene folder)."""
        out = []
        for p in sorted(self.root.iterdir()):
            if p.is_dir() and p.name not in ("models", "models_eval", "models_cad", "models_fine"):
                if any(c.is_dir() and c.name.isdigit() for c in p.iterdir()):
                    out.append(p.name)
        return out

    @property
    def targets_path(self) -> Path:
        return self.root / "test_targets_bop19.json"

    def targets(self, path: str | os.PathLike[str] | None = None) -> list[dict[str, int]]:
        """Evaluation targets ``[{scene_id, im_id, obj_id, inst_count}, ...]`` (ints) from
        ``path`` or ``<root>/test_targets_bop19.json``."""
        p = Path(path) if path is not None else self.targets_path
        data = load_json(p)
        if not isinstance(data, list):
            raise DatasetError(f"{p}: expected a JSON list of targets")
        out = []
        for i, t in enumerate(data):
            if not isinstance(t, dict):
                raise DatasetError(f"{p}: target {i}: expected an object, got {str(t)[:40]!r}")
            rec = {}
            for k in ("scene_id", "im_id", "obj_id", "inst_count"):
                if k not in t:
                    raise DatasetError(f"{p}: target {i}: missing or bad field {k!r}")
                try:
                    rec[k] = _strict_int(t[k])  # 1.7 or "2" is not a count
                except (ValueError, OverflowError):
                    raise DatasetError(
                        f"{p}: target {i}: {k} must be an integer, got {str(t[k])[:40]!r}"
                    ) from None
            if rec["inst_count"] < 1:
                raise DatasetError(f"{p}: target {i}: inst_count must be >= 1")
            out.append(rec)
        return out
