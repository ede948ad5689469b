"""Batch runs of the predictor over a BOP split or image files (``sempose predict``); what
:func:`run_prediction` writes is listed in :mod:`sempose.predict`."""

from __future__ import annotations

import glob
import json
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch

from sempose import atomic
from sempose.data.results import Results, write_results
from sempose.errors import DatasetError
from sempose.predict.overlays import draw_overlay, overlay_selection
from sempose.predict.predictor import Detection, SEMPose, check_K

F64 = npt.NDArray[np.float64]


def load_camera_json(path: str | Path) -> F64:
    """K from a JSON file: BOP ``camera.json`` (``fx, fy, cx, cy``), ``{"K": [9 or 3x3]}`` or
    ``{"cam_K": [9]}``."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"camera file not found: {path}")
    from sempose.data.bop.files import load_json

    data = load_json(path)  # bad bytes, bad JSON: DatasetError naming the file
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object with fx/fy/cx/cy, K or cam_K")
    try:
        if "K" in data or "cam_K" in data:
            K = np.asarray(data.get("K", data.get("cam_K")), np.float64).reshape(3, 3)
        else:
            K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], np.float64)
    except (KeyError, ValueError, TypeError) as exc:
        raise DatasetError(f"{path}: expected fx/fy/cx/cy, K or cam_K: {exc}") from exc
    return check_K(K, str(path))


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as uint8 RGB; DatasetError names the file when it cannot be decoded."""
    from sempose.data.bop.files import read_image

    img = read_image(path, cv2.IMREAD_COLOR)  # bytes + imdecode: any file name
    return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


@dataclass
class ImageItem:
    key: str  # file stem for json/overlay names
    scene_id: int
    im_id: int
    load: Any  # () -> (rgb, K)


def _batched(items: Sequence[ImageItem], n: int) -> Iterator[list[ImageItem]]:
    for i in range(0, len(items), n):
        yield list(items[i : i + n])


def predict_items(
    net: SEMPose,
    items: Sequence[ImageItem],
    batch_size: int = 8,
    progress: bool = True,
    raw: bool = False,
) -> Iterator[tuple[ImageItem, np.ndarray, F64, list[Detection], float]]:
    """Runs batches; yields ``(item, rgb, K, detections, seconds per image)``: the final
    detections, or with ``raw`` the network's top-k candidates."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), desc="predict", unit="img", dynamic_ncols=True)
    try:
        for chunk in _batched(items, max(1, batch_size)):
            t0 = time.perf_counter()
            loaded = [it.load() for it in chunk]
            images, Ks = [a for a, _ in loaded], [k for _, k in loaded]
            # raw passed only when asked: predictors written against predict_batch(images, Ks) still fit
            dets = net.predict_batch(images, Ks, raw=True) if raw else net.predict_batch(images, Ks)
            if net.device.type == "cuda":
                torch.cuda.synchronize(net.device)
            per_image = (time.perf_counter() - t0) / len(chunk)
            for it, (rgb, K), d in zip(chunk, loaded, dets, strict=True):
                yield it, rgb, K, d, per_image
            if bar is not None:
                bar.update(len(chunk))
    finally:
        if bar is not None:
            bar.close()


def split_items(split: Any, image_ids: Sequence[tuple[int, int]] | None = None) -> list[ImageItem]:
    ids = list(image_ids) if image_ids is not None else split.image_ids
    return [
        ImageItem(f"{s:06d}_{i:06d}", s, i, (lambda s=s, i=i: (split.rgb(s, i), split.camera(s, i)["K"])))
        for s, i in ids
    ]


def glob_items(pattern: str, K: F64) -> list[ImageItem]:
    files = sorted(glob.glob(pattern, recursive=True))
    if not files:
        raise DatasetError(f"no image matches {pattern!r}")
    return [
        ImageItem(key, 0, n, (lambda f=f: (read_rgb(f), K)))
        for n, (f, key) in enumerate(zip(files, _keys(files), strict=True))
    ]


def _keys(files: Sequence[str]) -> list[str]:
    """Output names of ``files``: the file stem, or ``<stem>_<n:06d>`` (``n`` = the position in
    ``files``, the CSV's ``im_id``) for stems that repeat (``a/x.png``, ``b/x.png``, ``x.jpg``).
    Compared case-insensitively (case-insensitive file systems), so no two outputs share a file."""
    stems = [Path(f).stem for f in files]
    counts: dict[str, int] = {}
    for st in stems:
        counts[st.casefold()] = counts.get(st.casefold(), 0) + 1
    keys = [st if counts[st.casefold()] == 1 else f"{st}_{n:06d}" for n, st in enumerate(stems)]
    taken: set[str] = set()
    for n, k in enumerate(keys):  # a suffixed name may equal another file's stem ("x_000001.png")
        while k.casefold() in taken:
            k = f"{k}_{n:06d}"
        taken.add(k.casefold())
        keys[n] = k
    return keys


def run_prediction(
    net: SEMPose,
    items: Sequence[ImageItem],
    out_dir: str | Path,
    csv_name: str | None,
    batch_size: int = 8,
    overlays: bool = True,
    model_points: Mapping[int, Any] | None = None,
    models_info: Mapping[int, Mapping[str, Any]] | None = None,
    progress: bool = True,
    raw: bool = False,
) -> dict[str, Any]:
    """Predicts ``items`` (final detections, or with ``raw`` the top-k candidates) and writes the
    CSV (when ``csv_name``), JSONs and overlays (see the module docstring). ``model_points``:
    per obj_id a :class:`sempose.overlay.Model` or model points, for the overlays' contours.
    Returns ``{"csv": path | None, "images": n, "detections": n, "mean_time_s": t}``."""
    out = Path(out_dir)
    (out / "json").mkdir(parents=True, exist_ok=True)
    if overlays:
        (out / "overlays").mkdir(parents=True, exist_ok=True)
    records: list[dict[str, Any]] = []
    times: list[float] = []
    n_det = 0
    for it, rgb, K, dets, dt in predict_items(net, items, batch_size, progress, raw):
        times.append(dt)
        n_det += len(dets)
        for d in dets:
            records.append(
                {
                    "scene_id": it.scene_id,
                    "im_id": it.im_id,
                    "obj_id": d.obj_id,
                    "score": d.score,
                    "R": d.R,
                    "t": d.t,
                    "time": dt,
                }
            )
        atomic.write(
            out / "json" / f"{it.key}.json",
            json.dumps(
                {
                    "scene_id": it.scene_id,
                    "im_id": it.im_id,
                    "time_s": dt,
                    "K": K.tolist(),
                    "detections": [d.to_dict() for d in dets],
                },
                indent=1,
            )
            + "\n",
            fsync=False,  # one file per image: the run is rerun rather than resumed
        )
        if overlays:
            img = draw_overlay(rgb, K, overlay_selection(dets), model_points, models_info)
            ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            if ok:
                atomic.write(out / "overlays" / f"{it.key}.png", buf.tobytes(), fsync=False)
    csv_path = None
    if csv_name is not None:
        csv_path = write_results(out / csv_name, Results.from_records(records))
    return {
        "csv": csv_path,
        "images": len(times),
        "detections": n_det,
        "mean_time_s": float(np.mean(times)) if times else float("nan"),
        "records": records,
    }


__all__ = [
    "ImageItem",
    "glob_items",
    "load_camera_json",
    "predict_items",
    "read_rgb",
    "run_prediction",
    "split_items",
]
