"""Inference: ``SEMPose.from_checkpoint(path).predict(image, K)`` and ``sempose predict``.

Quick use::

    from sempose.predict import SEMPose
    net = SEMPose.from_checkpoint("runs/synth/best.pt")
    for det in net.predict(rgb, K):          # rgb (H, W, 3) uint8 RGB, K (3, 3) px
        print(det.obj_id, det.score, det.box, det.R, det.t)   # box x1y1x2y2 px, t in mm

Images of any size are resized to the network input (K follows through
:func:`sempose.geometry.scale_intrinsics`); boxes come back in the original image, R and t in the
original camera (they do not change under a change of intrinsics).

:func:`run_prediction` (``sempose predict``) runs batches over a BOP split or image files and
writes into ``out_dir``:

- ``{method}_{dataset}-{split}.csv``: BOP results (:func:`sempose.data.results.write_results`);
  ``time`` = the batch's wall time (decode + resize + network + post-processing) divided by the
  number of images in the batch, identical on every row of an image;
- ``json/{scene_id:06d}_{im_id:06d}.json`` (or ``json/<image stem>.json``, with images from
  :func:`glob_items`; ``<stem>_<im_id:06d>`` for stems that repeat): the detections;
- ``overlays/...png``: the image with, per detection, the projected model points (when the models
  are known) or the projected 3D bounding box from ``models_info.json``, and the 2D box, coloured
  per object id (as the paper's qualitative figure).
"""

from __future__ import annotations

import glob
import json
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from sempose.errors import ConfigError, DatasetError, InvalidInputError
from sempose.geometry import scale_intrinsics

F64 = npt.NDArray[np.float64]


@dataclass
class Detection:
    """One detected object: BOP ``obj_id``, ``score`` in [0, 1], ``box`` ``(4,)`` x1, y1, x2, y2 px
    in the input image, ``R (3, 3)`` model→camera, ``t (3,)`` mm."""

    obj_id: int
    score: float
    box: F64
    R: F64
    t: F64

    def to_dict(self) -> dict[str, Any]:
        return {
            "obj_id": int(self.obj_id),
            "score": float(self.score),
            "box": [float(v) for v in self.box],
            "R": [float(v) for v in self.R.reshape(9)],
            "t": [float(v) for v in self.t],
        }


def _check_image(image: Any, name: str = "image") -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise InvalidInputError(
            f"{name}: expected uint8 (H, W, 3) RGB, got {getattr(image, 'dtype', type(image))} {shape}"
        )
    return image


def _check_K(K: Any, name: str = "K") -> F64:
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (9,):
        K = K.reshape(3, 3)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidInputError(
            f"{name}: expected a (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}"
        )
    return K


class SEMPose:
    """A trained SEMPose network ready for inference (batched, any image size).

    Args:
        model: a :class:`sempose.model.SEMPoseNet` network.
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or a ``torch.device``.
        score_threshold: detections below it are dropped (None: the model config's threshold).
        amp: ``torch.bfloat16`` / ``torch.float16`` runs the network (not the decoding) under
            autocast on CUDA, with channels_last; None: float32.
    """

    def __init__(
        self,
        model: nn.Module,
        device: str | torch.device = "auto",
        score_threshold: float | None = None,
        amp: torch.dtype | None = None,
    ):
        if isinstance(device, str):
            device = torch.device(
                "cuda"
                if (device == "auto" and torch.cuda.is_available())
                else ("cpu" if device == "auto" else device)
            )
        self.device = device
        self.model = model.to(device).eval()
        cfg = getattr(model, "cfg", None)
        if cfg is None:
            raise InvalidInputError("model: expected a sempose.model.SEMPoseNet network (with .cfg)")
        self.width, self.height = (int(v) for v in cfg.input_size)
        self.objects = list(cfg.objects)
        self.score_threshold = score_threshold
        self.amp = amp
        if amp is not None and self.device.type == "cuda":
            self.model = self.model.to(memory_format=torch.channels_last)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "auto",
        score_threshold: float | None = None,
        amp: torch.dtype | None = None,
    ) -> SEMPose:
        """Loads ``latest.pt``/``best.pt`` from ``sempose train`` (``weights_only=True``).

        Raises DatasetError for a missing/corrupt file and ConfigError when the weights do not fit
        the model config stored in the checkpoint."""
        from sempose import checkpoint as ckpt_io
        from sempose.model import build_model

        ck = ckpt_io.load(path)
        mcfg = ck.get("model_config")
        if not isinstance(mcfg, dict) or not mcfg:
            raise ConfigError(f"checkpoint {path} has no model config")
        model = build_model(mcfg)
        try:
            model.load_state_dict(ck["model"])
        except RuntimeError as exc:
            raise ConfigError(f"checkpoint {path}: the weights do not fit its model config: {exc}") from exc
        return cls(model, device, score_threshold, amp)

    # -- inference ----------------------------------------------------------------------------

    def _prepare(
        self, images: Sequence[np.ndarray], Ks: Sequence[Any]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch, k_in, k_orig = [], [], []
        for i, (img, K) in enumerate(zip(images, Ks, strict=True)):
            img = _check_image(img, f"images[{i}]")
            K = _check_K(K, f"K[{i}]")
            h, w = img.shape[:2]
            if (h, w) != (self.height, self.width):
                interp = cv2.INTER_AREA if self.width < w else cv2.INTER_LINEAR
                img = cv2.resize(img, (self.width, self.height), interpolation=interp)
            batch.append(torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))))
            k_in.append(scale_intrinsics(K, self.width / w, self.height / h))
            k_orig.append(K)
        x = torch.stack(batch).to(self.device).float().div_(255.0)
        return x, torch.as_tensor(np.stack(k_in)), torch.as_tensor(np.stack(k_orig))

    @torch.no_grad()
    def predict_batch(self, images: Sequence[np.ndarray], Ks: Sequence[Any]) -> list[list[Detection]]:
        """Detections of several images (one forward pass): list per image, by descending score."""
        if len(images) != len(Ks):
            raise InvalidInputError(f"images ({len(images)}) and K ({len(Ks)}) must have the same length")
        if not images:
            return []
        x, k_in, k_orig = self._prepare(images, Ks)
        sizes = [tuple(int(v) for v in img.shape[:2]) for img in images]
        if self.amp is not None and self.device.type == "cuda":
            with torch.autocast(device_type="cuda", dtype=self.amp):
                raw = self.model(x.contiguous(memory_format=torch.channels_last))
        else:
            raw = self.model(x)
        # decoding in float32 (bf16 would cost millimetres on t)
        raw = {k: (v.float() if torch.is_floating_point(v) else v) for k, v in raw.items()}
        outs = self.model.postprocess(raw, k_in.float(), orig_K=k_orig.float(), orig_sizes=sizes)
        result = []
        for o in outs:
            o = {
                k: v.detach().float().cpu().numpy() if torch.is_floating_point(v) else v.cpu().numpy()
                for k, v in o.items()
            }
            dets = [
                Detection(
                    int(o["obj_ids"][j]),
                    float(o["scores"][j]),
                    o["boxes"][j].astype(np.float64),
                    o["R"][j].astype(np.float64),
                    o["t"][j].astype(np.float64),
                )
                for j in range(len(o["scores"]))
                if self.score_threshold is None or o["scores"][j] >= self.score_threshold
            ]
            result.append(dets)
        return result

    def predict(self, image: np.ndarray, K: Any) -> list[Detection]:
        """Detections in one RGB image ``(H, W, 3)`` uint8 with intrinsics ``K (3, 3)`` px."""
        return self.predict_batch([image], [K])[0]


# ---------------------------------------------------------------------------------------------
# drawing


def object_color(obj_id: int) -> tuple[int, int, int]:
    """A fixed RGB colour per object id (matplotlib tab20, then a golden-ratio hue walk)."""
    tab20 = [
        (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
        (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120),
        (152, 223, 138), (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210),
        (199, 199, 199), (219, 219, 141), (158, 218, 229),
    ]  # fmt: skip
    if 1 <= obj_id <= len(tab20):
        return tab20[obj_id - 1]
    hue = int((obj_id * 0.618033988749895 % 1.0) * 179)
    bgr = cv2.cvtColor(np.uint8([[[hue, 200, 230]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[2]), int(bgr[1]), int(bgr[0])


def box_corners(info: Mapping[str, Any]) -> F64:
    """The 8 corners ``(8, 3)`` mm of a models_info bounding box (min_x/y/z, size_x/y/z)."""
    mn = np.array([info["min_x"], info["min_y"], info["min_z"]], np.float64)
    sz = np.array([info["size_x"], info["size_y"], info["size_z"]], np.float64)
    return mn + sz * np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], np.float64)


_BOX_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7)]


def project(points: F64, R: F64, t: F64, K: F64) -> tuple[F64, npt.NDArray[np.bool_]]:
    """Pixel coordinates ``(N, 2)`` of model points and whether each is in front of the camera."""
    cam = points @ R.T + t
    z = cam[:, 2]
    ok = z > 1e-6
    uv = (cam @ K.T)[:, :2] / np.where(ok, z, 1.0)[:, None]
    return uv, ok


def overlay_selection(detections: Iterable[Detection], min_score: float = 0.5) -> list[Detection]:
    """The detections worth drawing: per ``obj_id`` the best-scoring one, plus any other of the same
    object scoring at least ``min_score`` (predictions are written at a low threshold because BOP
    matching keeps the best per object; drawing all of them would hide the image)."""
    best: dict[int, Detection] = {}
    for d in detections:
        if d.obj_id not in best or d.score > best[d.obj_id].score:
            best[d.obj_id] = d
    keep = {id(d) for d in best.values()}
    return [d for d in detections if id(d) in keep or d.score >= min_score]


def draw_overlay(
    image: np.ndarray,
    K: F64,
    detections: Iterable[Detection],
    model_points: Mapping[int, F64] | None = None,
    models_info: Mapping[int, Mapping[str, Any]] | None = None,
) -> np.ndarray:
    """RGB overlay: projected model points (when given for the object) or 3D box, plus the 2D box,
    coloured per object, and a label ``name score`` (models_info ``name``, else ``obj <id>``) in
    white on a dark box (:func:`sempose.overlay.draw_label`)."""
    from sempose.overlay import draw_label, object_name

    out = np.ascontiguousarray(image.copy())
    h, w = out.shape[:2]
    labels: list[tuple[str, tuple[int, int], tuple[int, int, int]]] = []
    for d in detections:
        color = object_color(d.obj_id)
        pts = (model_points or {}).get(d.obj_id)
        if pts is not None:
            uv, ok = project(pts, d.R, d.t, K)
            uv = np.round(uv[ok]).astype(np.int64)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            uv = uv[inside]
            out[uv[:, 1], uv[:, 0]] = color
        elif models_info is not None and d.obj_id in models_info:
            uv, ok = project(box_corners(models_info[d.obj_id]), d.R, d.t, K)
            if ok.all():
                for a, b in _BOX_EDGES:
                    p, q = uv[a], uv[b]
                    cv2.line(
                        out,
                        (int(round(p[0])), int(round(p[1]))),
                        (int(round(q[0])), int(round(q[1]))),
                        color,
                        1,
                        cv2.LINE_AA,
                    )
        x1, y1, x2, y2 = (int(round(v)) for v in d.box)
        cv2.rectangle(out, (x1, y1), (x2, y2), color, 1)
        name = object_name(d.obj_id, (models_info or {}).get(d.obj_id))
        labels.append((f"{name} {d.score:.2f}", (x1, y1 - 1), color))
    for text, anchor, color in labels:  # on top of every drawing
        draw_label(out, text, anchor, color)
    return out


# ---------------------------------------------------------------------------------------------
# batch runs over a BOP split or image files


def load_camera_json(path: str | Path) -> F64:
    """K from a JSON file: BOP ``camera.json`` (``fx, fy, cx, cy``), ``{"K": [9 or 3x3]}`` or
    ``{"cam_K": [9]}``."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"camera file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: invalid JSON: {exc}") from exc
    try:
        if "K" in data or "cam_K" in data:
            K = np.asarray(data.get("K", data.get("cam_K")), np.float64).reshape(3, 3)
        else:
            K = np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]], np.float64)
    except (KeyError, ValueError, TypeError) as exc:
        raise DatasetError(f"{path}: expected fx/fy/cx/cy, K or cam_K: {exc}") from exc
    return _check_K(K, str(path))


def read_rgb(path: str | Path) -> np.ndarray:
    """An image file as uint8 RGB; DatasetError names the file when it cannot be decoded."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"{path}: cannot decode image")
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
    net: SEMPose, items: Sequence[ImageItem], batch_size: int = 8, progress: bool = True
) -> Iterator[tuple[ImageItem, np.ndarray, F64, list[Detection], float]]:
    """Runs batches; yields ``(item, rgb, K, detections, seconds per image)``."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), desc="predict", unit="img", dynamic_ncols=True)
    try:
        for chunk in _batched(items, max(1, batch_size)):
            t0 = time.perf_counter()
            loaded = [it.load() for it in chunk]
            dets = net.predict_batch([a for a, _ in loaded], [k for _, k in loaded])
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
    model_points: Mapping[int, F64] | None = None,
    models_info: Mapping[int, Mapping[str, Any]] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Predicts ``items`` and writes the CSV (when ``csv_name``), JSONs and overlays (see the module
    docstring). Returns ``{"csv": path | None, "images": n, "detections": n, "mean_time_s": t}``."""
    from sempose.data.bop import atomic_write_text
    from sempose.data.results import Results, write_results

    out = Path(out_dir)
    (out / "json").mkdir(parents=True, exist_ok=True)
    if overlays:
        (out / "overlays").mkdir(parents=True, exist_ok=True)
    records: list[dict[str, Any]] = []
    times: list[float] = []
    n_det = 0
    for it, rgb, K, dets, dt in predict_items(net, items, batch_size, progress):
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
        atomic_write_text(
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
        )
        if overlays:
            img = draw_overlay(rgb, K, overlay_selection(dets), model_points, models_info)
            ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            if ok:
                from sempose.data.bop import atomic_write_bytes

                atomic_write_bytes(out / "overlays" / f"{it.key}.png", buf.tobytes())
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
    "Detection",
    "ImageItem",
    "SEMPose",
    "box_corners",
    "draw_overlay",
    "glob_items",
    "load_camera_json",
    "object_color",
    "predict_items",
    "project",
    "read_rgb",
    "run_prediction",
    "split_items",
]
