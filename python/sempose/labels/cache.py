"""The visibility cache of ``sempose preprocess`` and the loader-facing lookup.

Layout: ``<cache_dir>/{scene_id:06d}.npz``, one file per scene, where ``cache_dir`` defaults to
``<dataset root>/cache/visibility/<split>/<strategy>``. A file holds (no pickles):

- ``key``: hex SHA-256 of the cache format version, the strategy, every :class:`MbdParams`
  value, and the bytes of the scene's ``scene_gt.json`` and ``scene_gt_info.json`` (the boxes
  come from the latter). A file whose key differs is stale and is recomputed;
- ``im_sigs (N,)`` int64: per image, a hash of the size and mtime (ns) of the files its maps
  were computed from (the rgb image for ``visible_mbd``, the ``mask_visib`` files for
  ``visible_mask``); an image whose files changed since is stale (recomputed on the fly by the
  loader, and its scene file rewritten by the next ``sempose preprocess``);
- ``im_ids (N,)`` int64 and ``gt_offsets (N+1,)``: GT ``k`` of image ``i`` is entry
  ``gt_offsets[i] + k`` (``scene_gt.json`` order);
- per entry ``rects (M, 4)`` int32 ``(x0, y0, w, h)`` px (``w = h = 0``: no map, the box has no
  pixel in the image), ``scales (M,)`` float32 and ``data_offsets (M+1,)`` int64 into
  ``data (Σ w·h,)`` uint8: the map is ``data · scale / 255`` (scale = the crop's maximum).

Safety: a file is written to a temporary name in the same folder and renamed into place
(``os.replace``), so a half-written file never carries the final name; a file that cannot be
read (truncated, corrupt zip) or has the wrong key counts as missing. Resumability: finished
scenes are skipped on the next run.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose import atomic
from sempose.errors import DatasetError, InvalidInputError
from sempose.labels.visibility import (
    MbdParams,
    VisibilityMap,
    boxes_from_bop,
    mask_maps,
    pixel_box,
    visibility_maps,
    visibility_maps_batch,
)

CACHE_VERSION = 2  # 2: per-image source signatures (im_sigs)
CACHED_STRATEGIES = ("visible_mbd", "visible_mask")
_BATCH_IMAGES = 8


def default_cache_dir(split: Any, strategy: str = "visible_mbd") -> Path:
    """``<dataset root>/cache/visibility/<split name>/<strategy>``."""
    return Path(split.dataset.root) / "cache" / "visibility" / str(split.name) / strategy


def scene_cache_path(cache_dir: str | os.PathLike[str], scene_id: int) -> Path:
    """``<cache_dir>/{scene_id:06d}.npz``."""
    return Path(cache_dir) / f"{int(scene_id):06d}.npz"


def _check_strategy(strategy: str) -> None:
    if strategy not in CACHED_STRATEGIES:
        raise InvalidInputError(
            f"strategy: expected one of {CACHED_STRATEGIES} (cached maps), got {strategy!r}"
        )


def _file_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return b""


def scene_key(split: Any, scene_id: int, strategy: str, params: MbdParams | None = None) -> str:
    """The validity key of a scene's cache (see the module docstring)."""
    _check_strategy(strategy)
    h = hashlib.sha256()
    p = (params or MbdParams()).as_dict() if strategy == "visible_mbd" else {}
    h.update(
        json.dumps({"version": CACHE_VERSION, "strategy": strategy, "params": p}, sort_keys=True).encode()
    )
    for path in (split.scene_gt_path(scene_id), split.scene_gt_info_path(scene_id)):
        data = _file_bytes(Path(path))
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


def image_signature(split: Any, scene_id: int, im_id: int, strategy: str) -> int:
    """Hash (int64) of the size and mtime of the files the maps of one image are computed from:
    the rgb image (``visible_mbd``) or its ``mask_visib`` files (``visible_mask``). Missing files
    count as ``(-1, -1)``."""
    if strategy == "visible_mbd":
        paths = [split.rgb_path(scene_id, im_id)]
    else:
        n = len(split.gt_arrays(scene_id, im_id, info=False)["obj_id"])
        paths = [split.mask_path(scene_id, im_id, i, visib=True) for i in range(n)]
    stats = []
    for path in paths:
        try:
            st = os.stat(path)
            stats.append((st.st_size, st.st_mtime_ns))
        except FileNotFoundError:
            stats.append((-1, -1))
    digest = hashlib.blake2b(repr(stats).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little", signed=True)


_KEY_MEMO: dict[tuple[Any, ...], str] = {}
_KEY_LOCK = threading.Lock()


def _memo_key(split: Any, scene_id: int, strategy: str, params: MbdParams | None) -> str:
    """:func:`scene_key`, memoised on the GT files' (size, mtime) so loaders hash once per scene."""
    stats = []
    for path in (split.scene_gt_path(scene_id), split.scene_gt_info_path(scene_id)):
        try:
            st = os.stat(path)
            stats.append((st.st_size, st.st_mtime_ns))
        except FileNotFoundError:
            stats.append((-1, -1))
    memo = (str(split.path), scene_id, strategy, params or MbdParams(), tuple(stats))
    with _KEY_LOCK:
        k = _KEY_MEMO.get(memo)
    if k is None:
        k = scene_key(split, scene_id, strategy, params)
        with _KEY_LOCK:
            _KEY_MEMO[memo] = k
    return k


@dataclass
class SceneCache:
    """A loaded scene file (see the module docstring)."""

    key: str
    im_ids: npt.NDArray[np.int64]
    im_sigs: npt.NDArray[np.int64]
    gt_offsets: npt.NDArray[np.int64]
    rects: npt.NDArray[np.int32]
    scales: npt.NDArray[np.float32]
    data_offsets: npt.NDArray[np.int64]
    data: npt.NDArray[np.uint8]

    def __post_init__(self) -> None:
        self._index = {int(im): i for i, im in enumerate(self.im_ids)}

    def __contains__(self, im_id: object) -> bool:
        return im_id in self._index

    def signature(self, im_id: int) -> int:
        """The stored :func:`image_signature` of an image."""
        return int(self.im_sigs[self._index[int(im_id)]])

    def maps(self, im_id: int) -> list[VisibilityMap | None]:
        """The maps of one image, one per GT (``None``: the box has no pixel in the image)."""
        i = self._index[int(im_id)]
        out: list[VisibilityMap | None] = []
        for e in range(int(self.gt_offsets[i]), int(self.gt_offsets[i + 1])):
            x0, y0, w, h = (int(v) for v in self.rects[e])
            if w == 0 or h == 0:
                out.append(None)
                continue
            a, b = int(self.data_offsets[e]), int(self.data_offsets[e + 1])
            q = self.data[a:b].reshape(h, w).astype(np.float32)
            out.append(VisibilityMap(x0, y0, q * np.float32(self.scales[e] / 255.0)))
        return out


def encode_scene(
    key: str, per_image: dict[int, list[VisibilityMap | None]], sigs: dict[int, int] | None = None
) -> dict[str, np.ndarray]:
    """The arrays of a scene file from ``{im_id: [map or None per GT]}`` and ``{im_id:
    image_signature}`` (missing: 0, which never matches a real signature in practice)."""
    im_ids = sorted(per_image)
    gt_offsets = [0]
    rects, scales, chunks, data_offsets = [], [], [], [0]
    for im in im_ids:
        for m in per_image[im]:
            if m is None:
                rects.append((0, 0, 0, 0))
                scales.append(0.0)
                data_offsets.append(data_offsets[-1])
                continue
            v = np.asarray(m.values, dtype=np.float32)
            top = float(v.max()) if v.size else 0.0
            scale = top if top > 0 and np.isfinite(top) else 1.0
            q = np.clip(np.rint(v * (255.0 / scale)), 0, 255).astype(np.uint8)
            rects.append((m.x0, m.y0, m.width, m.height))
            scales.append(scale)
            chunks.append(q.ravel())
            data_offsets.append(data_offsets[-1] + q.size)
        gt_offsets.append(len(rects))
    return {
        "key": np.array(key),
        "version": np.array(CACHE_VERSION, np.int64),
        "im_ids": np.asarray(im_ids, np.int64),
        "im_sigs": np.asarray([(sigs or {}).get(im, 0) for im in im_ids], np.int64),
        "gt_offsets": np.asarray(gt_offsets, np.int64),
        "rects": np.asarray(rects, np.int32).reshape(-1, 4),
        "scales": np.asarray(scales, np.float32),
        "data_offsets": np.asarray(data_offsets, np.int64),
        "data": np.concatenate(chunks) if chunks else np.zeros(0, np.uint8),
    }


def write_scene_cache(
    path: str | os.PathLike[str],
    key: str,
    per_image: dict[int, list[VisibilityMap | None]],
    sigs: dict[int, int] | None = None,
) -> Path:
    """Writes a scene file atomically (temporary file in the same folder, then ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    arrays: dict[str, Any] = encode_scene(key, per_image, sigs)
    np.savez(buf, **arrays)
    atomic.write_bytes(path, buf.getvalue())
    return path


def read_scene_cache(path: str | os.PathLike[str], key: str | None = None) -> SceneCache | None:
    """Loads a scene file; ``None`` if it is missing, unreadable, of another format version or
    (when ``key`` is given) stale."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            if int(z["version"]) != CACHE_VERSION:
                return None
            k = str(z["key"])
            if key is not None and k != key:
                return None
            sc = SceneCache(
                key=k,
                im_ids=z["im_ids"],
                im_sigs=z["im_sigs"],
                gt_offsets=z["gt_offsets"],
                rects=z["rects"],
                scales=z["scales"],
                data_offsets=z["data_offsets"],
                data=z["data"],
            )
    except Exception:  # noqa: BLE001 - any damage (truncated, corrupt, wrong fields) = missing
        return None
    if (
        len(sc.gt_offsets) != len(sc.im_ids) + 1
        or len(sc.im_sigs) != len(sc.im_ids)
        or len(sc.data_offsets) != len(sc.rects) + 1
    ):
        return None
    return sc


def _gt_boxes(split: Any, scene_id: int, im_id: int) -> npt.NDArray[np.float64]:
    gt = split.gt_arrays(scene_id, im_id, info=True)
    if "bbox_obj" not in gt:
        raise InvalidInputError(
            f"{split.scene_gt_info_path(scene_id)}: needed for the boxes (bbox_obj) of the visibility maps"
        )
    return boxes_from_bop(gt["bbox_obj"])


def _valid(boxes: npt.NDArray[np.float64], h: int, w: int) -> list[int]:
    return [i for i, b in enumerate(boxes) if b[2] > b[0] and b[3] > b[1] and pixel_box(b, h, w) is not None]


def compute_image_maps(
    split: Any,
    scene_id: int,
    im_id: int,
    strategy: str = "visible_mbd",
    params: MbdParams | None = None,
    image: npt.NDArray[np.uint8] | None = None,
    num_threads: int = 0,
) -> list[VisibilityMap | None]:
    """The maps of one image computed now (no cache): MBD maps from the RGB image, or the
    ``mask_visib`` crops; ``None`` for GTs whose ``bbox_obj`` has no pixel in the image."""
    _check_strategy(strategy)
    boxes = _gt_boxes(split, scene_id, im_id)
    if strategy == "visible_mbd":
        img = split.rgb(scene_id, im_id) if image is None else image
        h, w = img.shape[:2]
        valid = _valid(boxes, h, w)
        out: list[VisibilityMap | None] = [None] * len(boxes)
        for i, m in zip(valid, visibility_maps(img, boxes[valid], params, num_threads), strict=True):
            out[i] = m
        return out
    masks = [split.mask_visib(scene_id, im_id, i) for i in range(len(boxes))]
    if not masks:
        return []
    # every mask must have the image's size: taking the size from the first mask would make all
    # maps of the image vanish when that one mask is wrong
    h, w = (split.rgb(scene_id, im_id) if image is None else image).shape[:2]
    for i, m in enumerate(masks):
        if m.shape != (h, w):
            raise DatasetError(
                f"{split.mask_path(scene_id, im_id, i, visib=True)}: mask of size {m.shape[1]}x{m.shape[0]}, "
                f"the image is {w}x{h}"
            )
    ok = set(_valid(boxes, h, w))
    return [m if i in ok else None for i, m in enumerate(mask_maps(masks, boxes))]


def _compute_scene(
    split: Any,
    scene_id: int,
    im_ids: Sequence[int],
    strategy: str,
    params: MbdParams | None,
    workers: int,
    pool: ThreadPoolExecutor,
    bar: Any,
) -> dict[int, list[VisibilityMap | None]]:
    per_image: dict[int, list[VisibilityMap | None]] = {}
    if strategy == "visible_mask":
        for im, im_maps in zip(
            im_ids,
            pool.map(lambda im: compute_image_maps(split, scene_id, im, strategy), im_ids),
            strict=True,
        ):
            per_image[im] = im_maps
            bar.update(1)
        return per_image
    for start in range(0, len(im_ids), _BATCH_IMAGES):
        chunk = list(im_ids[start : start + _BATCH_IMAGES])
        images = list(pool.map(lambda im: split.rgb(scene_id, im), chunk))
        boxes = [_gt_boxes(split, scene_id, im) for im in chunk]
        valid = [_valid(b, img.shape[0], img.shape[1]) for b, img in zip(boxes, images, strict=True)]
        maps = visibility_maps_batch(
            images, [b[v] for b, v in zip(boxes, valid, strict=True)], params, num_threads=workers
        )
        for im, b, v, ms in zip(chunk, boxes, valid, maps, strict=True):
            out: list[VisibilityMap | None] = [None] * len(b)
            for i, m in zip(v, ms, strict=True):
                out[i] = m
            per_image[im] = out
        bar.update(len(chunk))
    return per_image


def preprocess_split(
    split: Any,
    strategy: str = "visible_mbd",
    params: MbdParams | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    workers: int | None = None,
    scenes: Iterable[int] | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Computes and caches the maps of every GT of every image of ``split`` (a
    :class:`sempose.data.bop.BopSplit`), one file per scene; valid scene files are skipped
    (unless ``force``). ``workers`` threads (default: all cores) decode images and compute maps.

    Returns ``{"cache_dir", "scenes_done", "scenes_skipped", "images", "seconds"}``."""
    from tqdm import tqdm

    _check_strategy(strategy)
    workers = max(1, int(workers or os.cpu_count() or 1))
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir(split, strategy)
    by_scene: dict[int, list[int]] = {}
    for sid, im in split.image_ids:
        by_scene.setdefault(sid, []).append(im)
    wanted = sorted(by_scene) if scenes is None else [int(s) for s in scenes]
    for s in wanted:
        if s not in by_scene:
            raise InvalidInputError(f"scenes: scene {s} is not in {split.path}")
    todo: list[tuple[int, str]] = []
    skipped = 0
    sigs: dict[int, dict[int, int]] = {}
    for sid in wanted:
        key = scene_key(split, sid, strategy, params)
        # signatures before computing: a file changed while we read it is stale next time
        sigs[sid] = {im: image_signature(split, sid, im, strategy) for im in by_scene[sid]}
        sc = None if force else read_scene_cache(scene_cache_path(cdir, sid), key)
        if sc is not None and all(im in sc and sc.signature(im) == g for im, g in sigs[sid].items()):
            skipped += 1
            continue
        todo.append((sid, key))
    n_images = sum(len(by_scene[s]) for s, _ in todo)
    t0 = time.perf_counter()
    with (
        ThreadPoolExecutor(max_workers=workers) as pool,
        tqdm(total=n_images, unit="img", desc=f"preprocess {split.name}", disable=not progress) as bar,
    ):
        for sid, key in todo:
            per_image = _compute_scene(split, sid, by_scene[sid], strategy, params, workers, pool, bar)
            write_scene_cache(scene_cache_path(cdir, sid), key, per_image, sigs[sid])
    return {
        "cache_dir": str(cdir),
        "scenes_done": len(todo),
        "scenes_skipped": skipped,
        "images": n_images,
        "seconds": time.perf_counter() - t0,
    }


_LOADED: OrderedDict[tuple[str, str], SceneCache | None] = OrderedDict()
_LOADED_LOCK = threading.Lock()
_LOADED_MAX = 8


def _cached_scene(path: Path, key: str) -> SceneCache | None:
    memo = (str(path), key)
    with _LOADED_LOCK:
        if memo in _LOADED:
            _LOADED.move_to_end(memo)
            return _LOADED[memo]
    sc = read_scene_cache(path, key)
    if sc is not None:
        with _LOADED_LOCK:
            _LOADED[memo] = sc
            while len(_LOADED) > _LOADED_MAX:
                _LOADED.popitem(last=False)
    return sc


def load_or_compute_visibility(
    split: Any,
    scene_id: int,
    im_id: int,
    strategy: str = "visible_mbd",
    params: MbdParams | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    image: npt.NDArray[np.uint8] | None = None,
    num_threads: int = 1,
) -> list[VisibilityMap | None]:
    """The maps of one image, one per GT in ``scene_gt.json`` order (``None`` where the box has
    no pixel in the image): from the scene's cache file when it is valid for the current GT files
    and ``params``, computed on the fly otherwise (``image`` avoids re-reading the RGB file).
    Maps are box crops in original image pixels; a loader that resizes or crops the image must
    transform them with it. ``num_threads`` defaults to 1 for use inside data-loader workers."""
    _check_strategy(strategy)
    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir(split, strategy)
    sc = _cached_scene(scene_cache_path(cdir, scene_id), _memo_key(split, scene_id, strategy, params))
    if sc is not None and im_id in sc:
        if sc.signature(im_id) == image_signature(split, scene_id, im_id, strategy):
            return sc.maps(im_id)
    return compute_image_maps(split, scene_id, im_id, strategy, params, image, num_threads)


__all__ = [
    "CACHE_VERSION",
    "SceneCache",
    "compute_image_maps",
    "default_cache_dir",
    "encode_scene",
    "image_signature",
    "load_or_compute_visibility",
    "preprocess_split",
    "read_scene_cache",
    "scene_cache_path",
    "scene_key",
    "write_scene_cache",
]
