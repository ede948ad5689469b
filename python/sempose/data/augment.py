"""Training augmentations: colour, background replacement, scale/shift. No flips.

Choices (documented once here; all parameters live in :class:`sempose.train.config.AugmentConfig`):

- **Colour chain** (applied with probability ``color_prob``, each step in this order, each with a
  random strength): brightness (multiply), linear contrast around the image mean, saturation and
  hue in HSV, per-channel add, Gaussian blur (probability ``blur_prob``), Gaussian noise
  (``noise_prob``), coarse dropout rectangles (``dropout_prob``), invert (``invert_prob``, off by
  default). This is GDR-Net's list (coarse dropout, blur, add, invert, multiply, linear contrast)
  plus saturation/hue and noise, as PBR-trained peers use. Colour never changes labels.
- **Background replacement** (probability ``background_prob``): pixels outside the union of the
  objects' masks are replaced by a random crop of a random image from ``background_dir``.
- **Scale/shift** (``scale``, ``shift``): the image is zoomed by ``s`` about the origin and shifted
  by ``(dx, dy)`` px. This is exactly a change of intrinsics, so poses ``(R, t)`` stay the same and
  only K, boxes and masks change: ``K' = crop(scale(K, s), -dx, -dy)`` through
  :func:`sempose.geometry.scale_intrinsics` / :func:`~sempose.geometry.crop_intrinsics`.
- **No horizontal flip**: it mirrors the object and breaks rotation labels.

Every function takes an explicit ``numpy.random.Generator`` so that a sample's augmentation is a
function of its seed only (exact resume, independent of the number of loader workers).
Images are ``uint8 (H, W, 3)`` RGB; masks ``bool``/``uint8 (H, W)`` (nearest neighbour, returned
as uint8) or ``float32 (H, W)`` maps such as visibility maps (bilinear, float32); boxes ``(G, 4)`` float
``x1, y1, x2, y2`` in pixel-**edge** coordinates (pixel ``i`` covers ``[i, i+1)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from sempose.data.bop.files import read_image
from sempose.errors import DatasetError, InvalidInputError
from sempose.geometry import crop_intrinsics, scale_intrinsics

U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _check_image(image: np.ndarray, name: str = "image") -> None:
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise InvalidInputError(f"{name} must be uint8 (H, W, 3), got {image.dtype} {image.shape}")


def color_augment(image: U8, rng: np.random.Generator, cfg: ColorParams | None = None) -> U8:
    """The colour chain described in the module docstring. Returns a new uint8 image."""
    _check_image(image)
    p = cfg or ColorParams()
    if rng.random() >= p.color_prob:
        return image.copy()
    img = image.astype(np.float32)
    # brightness (multiply)
    if p.brightness > 0:
        img *= rng.uniform(1 - p.brightness, 1 + p.brightness)
    # linear contrast around the mean grey level
    if p.contrast > 0:
        mean = img.mean()
        img = (img - mean) * rng.uniform(1 - p.contrast, 1 + p.contrast) + mean
    # saturation / hue in HSV (OpenCV float HSV: H in [0, 360), S in [0, 1])
    if p.saturation > 0 or p.hue > 0:
        hsv = cv2.cvtColor(np.clip(img, 0, 255) / 255.0, cv2.COLOR_RGB2HSV)
        if p.saturation > 0:
            hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(1 - p.saturation, 1 + p.saturation), 0, 1)
        if p.hue > 0:
            hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * rng.uniform(-p.hue, p.hue), 360.0)
        img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0
    # per-channel add
    if p.add > 0:
        img += rng.uniform(-p.add, p.add, size=3).astype(np.float32)
    img = np.clip(img, 0, 255)
    if p.blur_prob > 0 and rng.random() < p.blur_prob:
        sigma = rng.uniform(0.3, max(p.blur_sigma, 0.3))
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), sigmaX=sigma), dtype=np.float32)
    if p.noise_prob > 0 and rng.random() < p.noise_prob:
        std = rng.uniform(0, p.noise_std)
        img = img + rng.normal(0.0, std, size=img.shape).astype(np.float32)
    out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    if p.dropout_prob > 0 and rng.random() < p.dropout_prob:
        h, w = out.shape[:2]
        side = max(1, round(p.dropout_size * min(h, w)))
        for _ in range(int(rng.integers(1, max(p.dropout_holes, 1) + 1))):
            sh, sw = int(rng.integers(1, side + 1)), int(rng.integers(1, side + 1))
            y0, x0 = int(rng.integers(0, max(h - sh, 0) + 1)), int(rng.integers(0, max(w - sw, 0) + 1))
            out[y0 : y0 + sh, x0 : x0 + sw] = rng.integers(0, 256, size=3, dtype=np.uint8)
    if p.invert_prob > 0 and rng.random() < p.invert_prob:
        out = 255 - out
    return out


@dataclass
class ColorParams:
    """Colour-chain parameters (the ``AugmentConfig`` fields of the same names)."""

    color_prob: float = 0.8
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.03
    add: float = 20.0
    blur_prob: float = 0.2
    blur_sigma: float = 1.5
    noise_prob: float = 0.2
    noise_std: float = 8.0
    dropout_prob: float = 0.2
    dropout_holes: int = 4
    dropout_size: float = 0.1
    invert_prob: float = 0.0

    @classmethod
    def from_config(cls, cfg: object) -> ColorParams:
        """Picks the colour fields from an ``AugmentConfig`` (or any object with them)."""
        names = cls.__dataclass_fields__.keys()
        return cls(**{n: getattr(cfg, n) for n in names if hasattr(cfg, n)})


def replace_background(image: U8, foreground: np.ndarray, background: U8) -> U8:
    """Pixels where ``foreground (H, W)`` is false take the value of ``background (H, W, 3)``."""
    _check_image(image)
    _check_image(background, "background")
    if foreground.shape != image.shape[:2] or background.shape != image.shape:
        raise InvalidInputError(
            f"foreground {foreground.shape} and background {background.shape} must match image {image.shape}"
        )
    fg = foreground.astype(bool)[..., None]
    return np.where(fg, image, background)


class BackgroundPool:
    """Random background images from a folder (any of :data:`IMAGE_SUFFIXES`, recursively).

    Images are decoded on demand (workers stay light); ``sample`` returns a random crop, resized
    to ``(height, width)``, covering at least half of the source's short edge."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DatasetError(f"background folder not found: {self.folder}")
        self.files = sorted(p for p in self.folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise DatasetError(f"background folder {self.folder} contains no images")

    def __len__(self) -> int:
        return len(self.files)

    def sample(self, rng: np.random.Generator, height: int, width: int) -> U8:
        path = self.files[int(rng.integers(len(self.files)))]
        bgr = read_image(path, cv2.IMREAD_COLOR)  # bytes + imdecode: any file name
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        h, w = img.shape[:2]
        aspect = width / height
        frac = rng.uniform(0.5, 1.0)
        ch = max(1, int(min(h, w / aspect) * frac))
        cw = max(1, min(w, int(round(ch * aspect))))
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        crop = img[y0 : y0 + ch, x0 : x0 + cw]
        return np.ascontiguousarray(cv2.resize(crop, (width, height), interpolation=cv2.INTER_LINEAR))


def _layer(m: np.ndarray) -> np.ndarray:
    """float32 maps stay float32 (bilinear); masks become uint8 (nearest)."""
    if m.dtype == np.float32:
        return np.ascontiguousarray(m)
    return np.ascontiguousarray(m, dtype=np.uint8)


def _interp(m: np.ndarray) -> int:
    return cv2.INTER_LINEAR if m.dtype == np.float32 else cv2.INTER_NEAREST


def scale_shift(
    image: U8,
    K: F64,
    boxes: F64,
    masks: list[np.ndarray] | None,
    scale: float,
    dx: float,
    dy: float,
) -> tuple[U8, F64, F64, list[np.ndarray] | None]:
    """Zooms the image by ``scale`` and shifts it by ``(dx, dy)`` px, keeping its size.

    Pixel centres map as ``u' = scale·(u + 0.5) − 0.5 + dx`` (edges: ``x' = scale·x + dx``). Returns
    the new image (border: zeros), ``K'`` (3, 3), boxes ``(G, 4)`` (edge coordinates, clipped to
    the image; fully outside boxes get zero area) and masks (nearest-neighbour). Poses are
    unchanged: the warp is exactly the intrinsics change ``K → K'``."""
    _check_image(image)
    if scale <= 0:
        raise InvalidInputError(f"scale must be positive, got {scale}")
    h, w = image.shape[:2]
    M = np.array(
        [[scale, 0.0, 0.5 * scale - 0.5 + dx], [0.0, scale, 0.5 * scale - 0.5 + dy]], dtype=np.float64
    )
    out: U8 = np.asarray(
        cv2.warpAffine(image, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT), np.uint8
    )
    K2 = crop_intrinsics(scale_intrinsics(K, scale), -dx, -dy)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) * scale
    b[:, [0, 2]] += dx
    b[:, [1, 3]] += dy
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, w)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, h)
    new_masks: list[np.ndarray] | None = None
    if masks is not None:
        new_masks = [
            cv2.warpAffine(_layer(m), M, (w, h), flags=_interp(m), borderMode=cv2.BORDER_CONSTANT)
            for m in masks
        ]
    return out, K2, b, new_masks


def resize(
    image: U8, K: F64, boxes: F64, masks: list[np.ndarray] | None, height: int, width: int
) -> tuple[U8, F64, F64, list[np.ndarray] | None]:
    """Resizes to ``(height, width)`` and transforms K (``scale_intrinsics``), boxes and masks."""
    _check_image(image)
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return (
            image,
            np.asarray(K, dtype=np.float64),
            np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
            masks,
        )
    sx, sy = width / w, height / h
    out = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR)
    K2 = scale_intrinsics(K, sx, sy)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) * np.array([sx, sy, sx, sy])
    new_masks = None
    if masks is not None:
        new_masks = [cv2.resize(_layer(m), (width, height), interpolation=_interp(m)) for m in masks]
    return np.ascontiguousarray(out), K2, b, new_masks


def crop(
    image: U8, K: F64, boxes: F64, masks: list[np.ndarray] | None, x0: int, y0: int, width: int, height: int
) -> tuple[U8, F64, F64, list[np.ndarray] | None]:
    """The ``width × height`` window at top-left ``(x0, y0)`` px of the image: K through
    ``crop_intrinsics``, boxes shifted and clipped to the window (a box outside it gets zero
    area), masks cut the same way. Poses do not change."""
    _check_image(image)
    h, w = image.shape[:2]
    if not (0 <= x0 and 0 <= y0 and x0 + width <= w and y0 + height <= h):
        raise InvalidInputError(
            f"crop: window {width}x{height} at ({x0}, {y0}) does not fit in the {w}x{h} image"
        )
    out = np.ascontiguousarray(image[y0 : y0 + height, x0 : x0 + width])
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) - np.array([x0, y0, x0, y0], dtype=np.float64)
    b = np.clip(b, 0.0, np.array([width, height, width, height], dtype=np.float64))
    new_masks = None
    if masks is not None:
        new_masks = [np.ascontiguousarray(m[y0 : y0 + height, x0 : x0 + width]) for m in masks]
    return out, crop_intrinsics(K, x0, y0), b, new_masks


__all__ = [
    "BackgroundPool",
    "ColorParams",
    "color_augment",
    "crop",
    "replace_background",
    "resize",
    "scale_shift",
]
