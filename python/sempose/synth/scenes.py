"""One synthetic image: camera, pose sampling with occlusions, background, rendering, noise and
the BOP ground truth of every object in it.

Pose sampling (all in mm, camera frame): an image has ``min_objects..max_objects`` objects
(without repetition while the object set lasts, then with). A cluster centre is drawn in the
central part of the image; each object's projected centre is drawn around it (Gaussian,
``spread`` × image width) and its depth uniformly in ``[min_depth, max_depth]``. Rotations
(``SceneConfig.rotations``): ``"uniform"`` on SO(3), or ``"tabletop"``: every object rests in one
of its stable poses on a horizontal support (trimesh's ``compute_stable_poses``, drawn with their
probabilities), turned by a uniform yaw about the vertical, tilted by a few degrees, and seen by
a camera looking down at an elevation drawn per image in ``elevation_deg`` (90° = top-down)
with a small roll: the pose distribution of tabletop datasets such as YCB-V and LM-O. An object
whose convex hull would overlap one already placed (exact test by parry3d in the Rust core,
:class:`sempose._geom.HullSet`) is redrawn, up to 60 times, then left out of the image, so the
arrangement is physically possible but crowded: objects overlap in the image and many are
partly occluded. After rendering, the least visible object is removed while
one has ``visib_fract < min_visib_fract`` (or no pixel in the image) and the image is rendered
again; GTs between ``min_visib_fract`` and 0.1 stay and are recorded honestly (BOP's
``inst_count`` skips them).

Ground truth per object follows bop_toolkit's ``calc_gt_info``: ``mask`` is the amodal silhouette
(the object rendered alone), ``mask_visib`` the pixels where it is the nearest surface;
``px_count_all`` = the **whole** silhouette, counted on a canvas enlarged by the image width /
height on every side (so an object cut by the border has ``visib_fract`` below 1, as in BOP),
``px_count_valid`` = |mask ∧ depth > 0| (inside the image), ``px_count_visib`` = |mask_visib|,
``visib_fract`` = visib / all; ``bbox_obj`` is the box of the silhouette on that enlarged canvas
(truncated objects keep their full box) and ``bbox_visib`` the box of ``mask_visib``, both
``[x, y, w, h]`` with ``w = x_max − x_min`` as bop_toolkit's ``calc_2d_bbox`` computes them.

The depth map is the exact rendered depth (no noise); sensor noise and blur apply to RGB only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sempose.errors import InvalidInputError
from sempose.render import Renderer

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
ROTATION_MODES = ("uniform", "tabletop")


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole camera; the default is YCB-V's (640 × 480, f ≈ 1067 px)."""

    width: int = 640
    height: int = 480
    fx: float = 1066.778
    fy: float = 1067.487
    cx: float = 312.9869
    cy: float = 241.3109

    @property
    def K(self) -> F64:
        """``(3, 3)`` intrinsics, px."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def check(self) -> None:
        if self.width < 16 or self.height < 16:
            raise InvalidInputError(f"camera: width and height must be >= 16, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise InvalidInputError(f"camera: fx and fy must be > 0, got {self.fx}, {self.fy}")


@dataclass(frozen=True)
class SceneConfig:
    """How one image is composed (distances in mm, noise in 8-bit grey levels)."""

    min_objects: int = 3
    max_objects: int = 10
    min_depth: float = 400.0
    max_depth: float = 1600.0
    #: Std of the projected object centres around the cluster centre, × image width.
    spread: float = 0.14
    #: Projected object centres stay at least this many projected bounding radii (f·r/z px)
    #: inside the image border (centred where the image is too small for that); 0: anywhere in
    #: the central 90 % of the image, so that near objects are often cut by the border.
    border_margin: float = 0.0
    #: Objects less visible than this are removed from the image (and the image re-rendered).
    min_visib_fract: float = 0.05
    #: Ambient light range; the light direction is random, from the camera side.
    ambient: tuple[float, float] = (0.25, 0.45)
    #: Std of additive Gaussian RGB noise (0 = off).
    noise_sigma: float = 0.0
    #: Probability of a Gaussian blur of the RGB image, and its maximal sigma (px).
    blur_prob: float = 0.0
    blur_sigma: float = 1.2
    #: Folder of background images (random crops); procedural backgrounds when ``None``.
    backgrounds: str | None = None
    #: Rotation distribution: ``"uniform"`` on SO(3) or ``"tabletop"`` (module docstring).
    rotations: str = "uniform"
    #: ``tabletop``: camera elevation range over the support plane (deg, 90 = top-down), camera
    #: roll about its optical axis (± deg) and the objects' tilt out of their rest pose (± deg).
    elevation_deg: tuple[float, float] = (30.0, 80.0)
    roll_deg: float = 10.0
    tilt_deg: float = 5.0
    #: ``tabletop``: keep only this many of each object's most probable rest poses
    #: (probabilities renormalised); ``None`` keeps all.
    rest_poses: int | None = None
    #: Unannotated distractors per image, drawn from the meshes whose obj_id is 0.
    distractors: int = 0
    #: Per-image light colour jitter, a specular term and per-object material jitter (tint;
    #: strong for meshes without colours of their own, mild for textured or coloured ones).
    varied_lighting: bool = False
    #: ``varied_lighting``: light colour factors in ``1 ± light_color_jitter`` per channel, the
    #: specular weight range, and the grey-level range of plain (uncoloured) meshes.
    light_color_jitter: float = 0.15
    specular: tuple[float, float] = (0.0, 0.4)
    plain_grey: tuple[float, float] = (0.45, 1.3)

    def check(self) -> None:
        if not 1 <= self.min_objects <= self.max_objects:
            raise InvalidInputError(
                f"objects per image: need 1 <= min ({self.min_objects}) <= max ({self.max_objects})"
            )
        if not 0 < self.min_depth < self.max_depth:
            raise InvalidInputError(
                f"depth range: need 0 < min < max, got {self.min_depth}, {self.max_depth}"
            )
        if not self.border_margin >= 0:
            raise InvalidInputError(f"border_margin: must be >= 0, got {self.border_margin}")
        if not self.spread > 0:
            raise InvalidInputError(f"spread: must be > 0, got {self.spread}")
        if not 0 <= self.min_visib_fract < 1:
            raise InvalidInputError(f"min_visib_fract: must be in [0, 1), got {self.min_visib_fract}")
        if self.rotations not in ROTATION_MODES:
            raise InvalidInputError(
                f"rotations: expected one of {', '.join(ROTATION_MODES)}, got {self.rotations!r}"
            )
        lo, hi = self.elevation_deg
        if not 0 < lo <= hi <= 90 or self.roll_deg < 0 or self.tilt_deg < 0:
            raise InvalidInputError(
                f"tabletop: need 0 < elevation min <= max <= 90 and roll, tilt >= 0, got "
                f"elevation {self.elevation_deg}, roll {self.roll_deg}, tilt {self.tilt_deg}"
            )
        if self.rest_poses is not None and self.rest_poses < 1:
            raise InvalidInputError(f"rest_poses: must be >= 1 or None, got {self.rest_poses}")
        if self.distractors < 0:
            raise InvalidInputError(f"distractors: must be >= 0, got {self.distractors}")
        if not (0 <= self.light_color_jitter < 1 and 0 <= self.specular[0] <= self.specular[1]):
            raise InvalidInputError(
                f"lighting: need light_color_jitter in [0, 1) and 0 <= specular min <= max, got "
                f"{self.light_color_jitter}, {self.specular}"
            )
        if not 0 < self.plain_grey[0] <= self.plain_grey[1]:
            raise InvalidInputError(f"plain_grey: need 0 < min <= max, got {self.plain_grey}")
        if self.noise_sigma < 0 or not 0 <= self.blur_prob <= 1:
            raise InvalidInputError(
                f"noise: need noise_sigma >= 0 and blur_prob in [0, 1], got "
                f"{self.noise_sigma}, {self.blur_prob}"
            )


@dataclass
class SceneImage:
    """A rendered image and its ground truth (``gt``/``gt_info`` in BOP field names)."""

    rgb: U8
    depth: npt.NDArray[np.float32]
    masks: npt.NDArray[np.bool_]
    masks_visib: npt.NDArray[np.bool_]
    gt: list[dict[str, Any]] = field(default_factory=list)
    gt_info: list[dict[str, Any]] = field(default_factory=list)


def list_backgrounds(folder: str | Path) -> list[Path]:
    """Image files of ``folder`` (sorted, for determinism); raises if there is none."""
    d = Path(folder)
    if not d.is_dir():
        raise InvalidInputError(f"backgrounds: {d} is not a folder")
    files = sorted(p for p in d.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InvalidInputError(f"backgrounds: no images ({', '.join(IMAGE_SUFFIXES)}) in {d}")
    return files


def procedural_background(rng: np.random.Generator, height: int, width: int) -> U8:
    """Random clutter: smooth colour noise plus random rectangles, circles and lines."""
    import cv2

    small = rng.uniform(0, 255, (int(rng.integers(3, 12)), int(rng.integers(3, 12)), 3)).astype(np.float32)
    fine = rng.normal(0, rng.uniform(3, 18), (height // 4 + 1, width // 4 + 1, 3)).astype(np.float32)
    sat = np.float32(rng.uniform(0.3, 0.9))  # desaturate towards the grey level (before the
    for a in (small, fine):  # linear upsampling, where it is cheap)
        a *= sat
        a += a.mean(axis=2, keepdims=True) * ((1 - sat) / sat)
    smooth = np.asarray(cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC), np.float32)
    smooth += np.asarray(cv2.resize(fine, (width, height), interpolation=cv2.INTER_LINEAR), np.float32)
    img: U8 = np.clip(smooth, 0, 255).astype(np.uint8)
    for _ in range(int(rng.integers(4, 14))):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        kind = rng.integers(0, 3)
        p1 = (int(rng.integers(-50, width)), int(rng.integers(-50, height)))
        if kind == 0:
            p2 = (p1[0] + int(rng.integers(10, 250)), p1[1] + int(rng.integers(10, 200)))
            cv2.rectangle(img, p1, p2, color, -1 if rng.random() < 0.6 else int(rng.integers(1, 6)))
        elif kind == 1:
            cv2.circle(
                img,
                p1,
                int(rng.integers(5, 90)),
                color,
                -1 if rng.random() < 0.6 else int(rng.integers(1, 6)),
            )
        else:
            p2 = (int(rng.integers(0, width)), int(rng.integers(0, height)))
            cv2.line(img, p1, p2, color, int(rng.integers(1, 8)))
    return img


def image_background(rng: np.random.Generator, files: Sequence[Path], height: int, width: int) -> U8:
    """A random crop of a random image of ``files``, resized to ``height × width`` (RGB)."""
    import cv2

    path = files[int(rng.integers(0, len(files)))]
    from sempose.data.bop.files import read_image

    bgr = read_image(path, cv2.IMREAD_COLOR)  # bytes + imdecode: any file name
    h, w = bgr.shape[:2]
    scale = rng.uniform(0.5, 1.0)
    ch, cw = max(1, int(h * scale)), max(1, int(w * scale))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    crop = cv2.resize(bgr[y0 : y0 + ch, x0 : x0 + cw], (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(crop[:, :, ::-1])


def random_rotations(rng: np.random.Generator, n: int) -> F64:
    """``(n, 3, 3)`` rotations uniform on SO(3) (normalised Gaussian quaternions)."""
    from scipy.spatial.transform import Rotation

    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.ascontiguousarray(Rotation.from_quat(q).as_matrix())


@dataclass(frozen=True)
class StablePoses:
    """Rest poses of one object on a horizontal plane: ``rotations (M, 3, 3)`` (model frame →
    a frame whose z axis points up) and their ``probabilities (M,)`` (sum 1)."""

    rotations: F64
    probabilities: F64

    def most_probable(self, n: int | None) -> StablePoses:
        """The ``n`` most probable rest poses (renormalised); all when ``n`` is ``None``."""
        if n is None or n >= len(self.probabilities):
            return self
        keep = np.argsort(-self.probabilities, kind="stable")[:n]
        p = self.probabilities[keep]
        return StablePoses(self.rotations[keep], p / p.sum())


def stable_poses(mesh: Any) -> StablePoses:
    """:func:`trimesh.poses.compute_stable_poses` of a mesh (deterministic: no sampling)."""
    import trimesh

    T, p = trimesh.poses.compute_stable_poses(mesh, n_samples=1)
    p = np.asarray(p, dtype=np.float64)
    if len(p) == 0 or not np.isfinite(p).all() or p.sum() <= 0:
        return StablePoses(np.eye(3)[None], np.ones(1))
    return StablePoses(np.ascontiguousarray(np.asarray(T)[:, :3, :3]), p / p.sum())


def _axis_rotation(axis: int, angle: float) -> F64:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def camera_from_table(elevation: float, roll: float) -> F64:
    """Rotation from a support-plane frame (z up) to a camera (x right, y down, z forward) that
    looks down at ``elevation`` rad over the plane, rolled by ``roll`` rad about its axis."""
    c, s = np.cos(elevation), np.sin(elevation)
    up = np.array([0.0, -c, -s])
    x = np.array([1.0, 0.0, 0.0])
    R = np.stack([x, np.cross(up, x), up], axis=1)
    return _axis_rotation(2, roll) @ R


def tabletop_rotations(rng: np.random.Generator, poses: Sequence[StablePoses], cfg: SceneConfig) -> F64:
    """``(N, 3, 3)`` camera-frame rotations of ``len(poses)`` objects resting on one support
    plane seen by one camera (see the module docstring)."""
    lo, hi = np.radians(cfg.elevation_deg)
    cam = camera_from_table(rng.uniform(lo, hi), np.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg)))
    out = np.empty((len(poses), 3, 3))
    tilt = np.radians(cfg.tilt_deg)
    for i, sp in enumerate(poses):
        rest = sp.rotations[rng.choice(len(sp.probabilities), p=sp.probabilities)]
        jitter = _axis_rotation(0, rng.uniform(-tilt, tilt)) @ _axis_rotation(1, rng.uniform(-tilt, tilt))
        out[i] = cam @ jitter @ _axis_rotation(2, rng.uniform(0.0, 2.0 * np.pi)) @ rest
    return out


def sample_poses(
    rng: np.random.Generator,
    radii: F64,
    camera: CameraSpec,
    cfg: SceneConfig,
    max_tries: int = 60,
    poses: Sequence[StablePoses] | None = None,
    hulls: Any = None,
    mesh_ids: npt.ArrayLike | None = None,
) -> tuple[F64, F64, npt.NDArray[np.int64]]:
    """Rotations ``(M,3,3)``, translations ``(M,3)`` mm and the indices ``(M,)`` into the input
    of the objects placed, for objects of bounding radius ``radii (N,)`` mm, crowded around a
    random cluster centre without interpenetration: with ``hulls`` (a
    :class:`sempose._geom.HullSet`; object ``i`` is hull ``mesh_ids[i]``) no two convex hulls
    overlap (exact), otherwise (no meshes) bounding spheres are kept apart. An object that finds
    no free place in ``max_tries`` draws is left out. ``poses[i]``: the stable poses of object
    ``i`` (needed for ``cfg.rotations == "tabletop"``)."""
    n = len(radii)
    K_inv = np.linalg.inv(camera.K)
    w, h = camera.width, camera.height
    centre = np.array([rng.uniform(0.3, 0.7) * w, rng.uniform(0.3, 0.7) * h])
    if cfg.rotations == "tabletop":
        if poses is None or len(poses) != n:
            raise InvalidInputError("tabletop rotations need the stable poses of every object")
        R = tabletop_rotations(rng, poses, cfg)
    else:
        R = random_rotations(rng, n)
    t = np.zeros((n, 3))
    ids = None if hulls is None else np.asarray(mesh_ids, np.int64).reshape(n)
    placed: list[int] = []
    for i in range(n):
        free = False
        for _ in range(max_tries):
            uv = centre + rng.normal(0.0, cfg.spread * w, 2)
            z = rng.uniform(cfg.min_depth, cfg.max_depth)
            margin = cfg.border_margin * np.array([camera.fx, camera.fy]) * radii[i] / z
            lo = np.maximum([0.05 * w, 0.05 * h], margin)
            hi = np.minimum([0.95 * w, 0.95 * h], [w, h] - margin)
            mid = np.array([0.5 * w, 0.5 * h])
            uv = np.where(lo <= hi, np.clip(uv, lo, hi), mid)
            cand = z * (K_inv @ np.array([uv[0], uv[1], 1.0]))
            if ids is None:
                free = all(np.linalg.norm(cand - t[j]) > radii[i] + radii[j] for j in placed)
            else:
                t[i] = cand
                idx = [*placed, i]
                free = len(hulls.intersecting_pairs(ids[idx], R[idx], t[idx], only=len(placed))) == 0
            if free:
                break
        if free:
            t[i] = cand
            placed.append(i)
    keep = np.asarray(placed, np.int64)
    return R[keep], t[keep], keep


def _bbox(mask_rows: npt.NDArray[np.bool_], mask_cols: npt.NDArray[np.bool_]) -> list[int]:
    ys, xs = np.flatnonzero(mask_rows), np.flatnonzero(mask_cols)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs[0]), int(ys[0]), int(xs[-1] - xs[0]), int(ys[-1] - ys[0])]


def whole_silhouettes(
    renderer: Renderer,
    K: F64,
    width: int,
    height: int,
    mesh_idx: npt.NDArray[np.int64],
    R: F64,
    t: F64,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Amodal silhouettes as bop_toolkit's ``calc_gt_info`` sees them: each object rendered alone
    on a canvas of ``3·width × 3·height`` with the image in its centre (principal point shifted
    by ``(width, height)``). Returns the image part ``masks (N, H, W) bool``, ``bbox (N, 4)``
    inclusive ``(x_min, y_min, x_max, y_max)`` in image coordinates (may lie outside the image)
    and ``px_count_all (N,)``, the pixel count of the whole silhouette on the canvas."""
    Kl = np.array(K, dtype=np.float64, copy=True)
    Kl[0, 2] += width
    Kl[1, 2] += height
    big, bbox = renderer.silhouettes(Kl, 3 * width, 3 * height, mesh_idx, R, t)
    px_all = big.sum(axis=(1, 2)).astype(np.int64)
    masks = np.ascontiguousarray(big[:, height : 2 * height, width : 2 * width])
    return masks, bbox - np.array([width, height, width, height], np.int64), px_all


def draw_materials(rng: np.random.Generator, plain: npt.NDArray[np.bool_], cfg: SceneConfig) -> F64:
    """``(N, 5)`` material rows ``(tint_r, tint_g, tint_b, specular, shininess)`` for ``N``
    instances, ``plain[i]``: instance ``i`` has no colours of its own (a strong grey-level and
    slight hue jitter stands in for its unknown material), else a mild brightness jitter."""
    n = len(plain)
    grey = np.where(plain, rng.uniform(*cfg.plain_grey, n), rng.uniform(0.85, 1.15, n))
    hue = 1.0 + rng.uniform(-1.0, 1.0, (n, 3)) * np.where(plain, 0.06, 0.03)[:, None]
    spec = rng.uniform(*cfg.specular, n)
    shininess = rng.uniform(4.0, 64.0, n)
    return np.ascontiguousarray(np.c_[grey[:, None] * hue, spec, shininess])


def compose_image(
    renderer: Renderer,
    rng: np.random.Generator,
    obj_ids: Sequence[int],
    radii: F64,
    camera: CameraSpec,
    cfg: SceneConfig,
    background_files: Sequence[Path] | None = None,
    max_scene_tries: int = 10,
    poses: Sequence[StablePoses] | None = None,
    hulls: Any = None,
    plain: Sequence[bool] | None = None,
) -> SceneImage:
    """Samples, renders and annotates one image. ``obj_ids[k]`` is the BOP id of renderer mesh
    ``k`` (0: an unannotated distractor, ``cfg.distractors`` of them per image), ``radii[k]`` its
    bounding radius (mm), ``poses[k]`` its stable poses (tabletop rotations only), hull ``k`` of
    ``hulls`` (:class:`sempose._geom.HullSet`) its convex hull (exact non-interpenetration;
    bounding spheres without it) and ``plain[k]`` whether it has no colours of its own (material
    jitter with ``cfg.varied_lighting``)."""
    import cv2

    K, w, h = camera.K, camera.width, camera.height
    ids_arr = np.asarray(obj_ids, np.int64)
    annotated = np.flatnonzero(ids_arr != 0)
    distractor_meshes = np.flatnonzero(ids_arr == 0)
    plain_arr = np.zeros(len(ids_arr), bool) if plain is None else np.asarray(plain, bool)
    n_avail = len(annotated)
    light = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.4), -1.0])
    ambient = float(rng.uniform(*cfg.ambient))
    light_color = None
    if cfg.varied_lighting:
        j = cfg.light_color_jitter
        light_color = rng.uniform(1.0 - j, 1.0 + j, 3)
    best: tuple[Any, ...] | None = None
    best_n = -1
    for _ in range(max_scene_tries):
        n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
        order = rng.permutation(n_avail)
        extra = rng.integers(0, n_avail, max(0, n - n_avail))
        mesh_idx = annotated[np.concatenate([order[:n], extra]).astype(np.int64)]
        if cfg.distractors > 0 and len(distractor_meshes):
            pick = rng.integers(0, len(distractor_meshes), cfg.distractors)
            mesh_idx = np.concatenate([mesh_idx, distractor_meshes[pick]])
        sel = None if poses is None else [poses[int(k)] for k in mesh_idx]
        R, t, placed = sample_poses(
            rng, radii[mesh_idx], camera, cfg, poses=sel, hulls=hulls, mesh_ids=mesh_idx
        )
        mesh_idx = mesh_idx[placed]
        mats = draw_materials(rng, plain_arr[mesh_idx], cfg) if cfg.varied_lighting else None
        is_ann = ids_arr[mesh_idx] != 0
        masks, bbox, px_all = whole_silhouettes(renderer, K, w, h, mesh_idx, R, t)
        keep = np.arange(len(mesh_idx))
        while True:  # visibility from the unshaded pass; the kept set is shaded once below
            ids_only = renderer.render(K, w, h, mesh_idx[keep], R[keep], t[keep], shade=False)
            visib = np.bincount(ids_only.instance.ravel() + 1, minlength=len(keep) + 1)[1:]
            fract = np.where(px_all[keep] > 0, visib / np.maximum(px_all[keep], 1), 0.0)
            # Only annotated objects are removed when barely visible; distractors stay clutter.
            fract = np.where(is_ann[keep], fract, np.inf)
            worst = int(np.argmin(fract)) if len(keep) else -1
            if len(keep) == 0 or fract[worst] >= max(cfg.min_visib_fract, 1e-12):
                break
            keep = np.delete(keep, worst)
        n_ann = int(is_ann[keep].sum())
        if n_ann >= cfg.min_objects:
            best = (mesh_idx, R, t, masks, bbox, keep, mats, px_all, is_ann)
            break
        if best is None or n_ann > best_n:
            best = (mesh_idx, R, t, masks, bbox, keep, mats, px_all, is_ann)
            best_n = n_ann
    assert best is not None
    mesh_idx, R, t, masks, bbox, keep, mats, px_all, is_ann = best
    out = renderer.render(
        K,
        w,
        h,
        mesh_idx[keep],
        R[keep],
        t[keep],
        light_dir=light,
        ambient=ambient,
        light_color=light_color,
        materials=None if mats is None else mats[keep],
    )

    if background_files:
        rgb = image_background(rng, background_files, h, w)
    else:
        rgb = procedural_background(rng, h, w)
    fg = out.instance >= 0
    rgb[fg] = out.rgb[fg]
    if cfg.blur_prob > 0 and rng.random() < cfg.blur_prob:
        rgb = np.asarray(cv2.GaussianBlur(rgb, (0, 0), float(rng.uniform(0.3, cfg.blur_sigma))), np.uint8)
    if cfg.noise_sigma > 0:
        noise = rng.normal(0.0, cfg.noise_sigma, rgb.shape)
        rgb = np.clip(rgb.astype(np.float32) + noise, 0, 255).astype(np.uint8)

    slots = np.flatnonzero(is_ann[keep])  # positions in the render of the annotated objects
    keep = keep[slots]
    amodal = masks[keep]
    visib_masks = (out.instance[None] == slots[:, None, None]) & amodal
    valid = out.depth > 0
    gt: list[dict[str, Any]] = []
    info: list[dict[str, Any]] = []
    for j, k in enumerate(keep):
        m, mv = amodal[j], visib_masks[j]
        n_all, n_vis = int(px_all[k]), int(mv.sum())
        x0, y0, x1, y1 = (int(v) for v in bbox[k])
        gt.append({"obj_id": int(obj_ids[int(mesh_idx[k])]), "cam_R_m2c": R[k], "cam_t_m2c": t[k]})
        info.append(
            {
                "bbox_obj": [x0, y0, x1 - x0, y1 - y0] if n_vis > 0 and x1 >= x0 else [-1, -1, -1, -1],
                "bbox_visib": _bbox(mv.any(axis=1), mv.any(axis=0)),
                "px_count_all": n_all,
                "px_count_valid": int((m & valid).sum()),
                "px_count_visib": n_vis,
                "visib_fract": float(n_vis / n_all) if n_all > 0 else 0.0,
            }
        )
    return SceneImage(rgb=rgb, depth=out.depth, masks=amodal, masks_visib=visib_masks, gt=gt, gt_info=info)
