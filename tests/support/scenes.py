"""Synthetic images with a known truth, shared by the visibility, label, preprocess and learning
tests: an occlusion scene (a textured object box, an occluder that covers its right part and
reaches beyond the box, and a second, unoccluded object) and coloured cuboids with known poses
(painter's algorithm with cv2.fillConvexPoly)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation


@dataclass
class Scene:
    image: np.ndarray  # (H, W, 3) uint8
    boxes: np.ndarray  # (G, 4) x1, y1, x2, y2 px (amodal)
    visible: np.ndarray  # (G, H, W) bool, visible object pixels
    occluder: np.ndarray  # (H, W) bool


def textured_background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Low-contrast dark texture: smooth blobs plus pixel noise (colours 20..90)."""
    coarse = rng.uniform(25, 80, (h // 16 + 2, w // 16 + 2, 3))
    ys = np.linspace(0, coarse.shape[0] - 1.001, h)
    xs = np.linspace(0, coarse.shape[1] - 1.001, w)
    y0, x0 = ys.astype(int), xs.astype(int)
    fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    c = coarse
    smooth = (
        c[y0][:, x0] * (1 - fy) * (1 - fx)
        + c[y0 + 1][:, x0] * fy * (1 - fx)
        + c[y0][:, x0 + 1] * (1 - fy) * fx
        + c[y0 + 1][:, x0 + 1] * fy * fx
    )
    return np.clip(smooth + rng.normal(0, 6, (h, w, 3)), 0, 255).astype(np.uint8)


def occlusion_scene(seed: int = 0, h: int = 240, w: int = 320) -> Scene:
    """One object (box 60..220 × 50..190, bright textured orange) whose right 45 % is covered by
    a grey-blue occluder that extends beyond the box to the right and bottom, plus a second,
    unoccluded object (textured green ellipse in its box)."""
    rng = np.random.default_rng(seed)
    img = textured_background(rng, h, w).astype(np.float64)
    vis = np.zeros((2, h, w), bool)
    # object 0: rectangle with stripes
    x1, y1, x2, y2 = 60, 50, 220, 190
    yy, xx = np.mgrid[0:h, 0:w]
    obj0 = (xx >= x1 + 6) & (xx < x2 - 6) & (yy >= y1 + 6) & (yy < y2 - 6)
    stripes = 25 * np.sin(xx / 5.0)[..., None]
    img[obj0] = (np.array([230.0, 150.0, 40.0]) + stripes + rng.normal(0, 5, (h, w, 3)))[obj0]
    # occluder: covers x >= 148, y >= 30, down to the image bottom-right region
    occ = (xx >= 148) & (xx < 300) & (yy >= 30) & (yy < 230)
    img[occ] = (np.array([120.0, 130.0, 175.0]) + rng.normal(0, 4, (h, w, 3)))[occ]
    vis[0] = obj0 & ~occ
    # object 1: ellipse, fully visible, at the top-left corner region (not overlapping)
    cx, cy, ax, ay = 30.0, 205.0, 24.0, 28.0
    obj1 = ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1.0
    img[obj1] = (np.array([60.0, 220.0, 90.0]) + rng.normal(0, 5, (h, w, 3)))[obj1]
    vis[1] = obj1
    boxes = np.array([[x1, y1, x2, y2], [cx - ax - 3, cy - ay - 3, cx + ax + 3, cy + ay + 3]], float)
    return Scene(np.clip(img, 0, 255).astype(np.uint8), boxes, vis, occ)


CUBOID_FACES = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
FACE_COLOURS = ((230, 40, 40), (40, 200, 60), (40, 80, 230), (230, 220, 40), (220, 60, 220), (40, 220, 220))


def render_cuboids(
    size: tuple[int, int],
    K: np.ndarray,
    objects: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Renders cuboids ``(half_extents (3,) mm, R, t mm)`` with one colour per face (painter's
    algorithm) on a noisy grey background. Returns ``(rgb uint8 (H,W,3), boxes (N,4) x1y1x2y2)``."""
    h, w = size
    rng = np.random.default_rng(seed)
    img = np.clip(rng.normal(110, 12, (h, w, 3)), 0, 255).astype(np.uint8)
    faces = []
    boxes = []
    for ext, R, t in objects:
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * ext
        cam = corners @ R.T + t
        uv = cam[:, :2] / cam[:, 2:] * np.diag(K)[:2] + K[:2, 2]
        boxes.append([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
        for fi, f in enumerate(CUBOID_FACES):
            n = np.cross(cam[f[1]] - cam[f[0]], cam[f[2]] - cam[f[0]])
            centre = cam[list(f)].mean(0)
            if np.dot(n, centre) < 0:  # facing the camera (outward normals)
                faces.append((centre[2], uv[list(f)], FACE_COLOURS[fi]))
    for _, poly, colour in sorted(faces, key=lambda x: -x[0]):
        cv2.fillConvexPoly(img, np.round(poly * 16).astype(np.int32), colour, lineType=cv2.LINE_AA, shift=4)
    return img, np.array(boxes, float)


def random_pose(rng: np.random.Generator, depth: float) -> tuple[np.ndarray, np.ndarray]:
    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    return R, np.array([rng.uniform(-80, 80), rng.uniform(-80, 80), depth])
