"""Checks every synthetic BOP dataset must pass (built-in objects or a user's models): files and
sizes, masks against the instance renders, depth against the posed model surface, visib_fract and
the targets file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from sempose.data.bop import BopDataset


def first_hit_depth(
    V: np.ndarray, faces: np.ndarray, rays: np.ndarray, front_only: bool = True
) -> np.ndarray:
    """Depth ``z`` of the first hit of each unit-z ray ``(R, 3)`` from the camera centre with
    the front faces (counter-clockwise seen from the camera; all faces unless ``front_only``) of
    the camera-frame mesh ``V``, ``faces``; ``inf`` where it hits none (Möller–Trumbore, all
    faces at once)."""
    A, B, C = (V[faces[:, k]] for k in range(3))
    e1, e2 = B - A, C - A
    front = np.einsum("fi,fi->f", np.cross(e1, e2), A) < 0  # normal towards the camera
    front |= not front_only
    out = np.full(len(rays), np.inf)
    for i, d in enumerate(rays):
        p = np.cross(d, e2)
        det = np.einsum("fi,fi->f", e1, p)
        ok = front & (np.abs(det) > 1e-12)
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = -A
        u = np.einsum("fi,fi->f", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        t = np.einsum("fi,fi->f", e2, q) * inv
        ok &= (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        if ok.any():
            out[i] = t[ok].min() * d[2]
    return out


def check_images(
    root: Path, splits: dict[str, int], width: int, height: int, distractors: bool = False
) -> list[float]:
    """The checks every generated dataset passes, against independent computations: masks
    (amodal contains visible, projected model vertices inside the amodal mask), the
    ``calc_gt_info`` counts and boxes, depth on the model surface (visible pixels back-projected
    and moved to the model frame lie on the mesh) and the targets. Returns the visib_fracts.
    ``distractors``: unannotated objects may cover pixels (depth without a GT mask)."""
    ds = BopDataset(root)
    cam = ds.camera
    assert (cam["width"], cam["height"]) == (width, height)
    fracts = []
    truncated = 0
    rng = np.random.default_rng(0)
    for split, n in splits.items():
        sp = ds.split(split)
        assert len(sp) == n
        for scene_id, im_id in sp.image_ids:
            K = sp.camera(scene_id, im_id)["K"]
            depth = sp.depth(scene_id, im_id)
            assert sp.rgb(scene_id, im_id).shape == (height, width, 3)
            gts = sp.gts(scene_id, im_id)
            assert 1 <= len(gts) <= 10
            union = np.zeros_like(depth, dtype=bool)
            for g in gts:
                m = sp.mask(scene_id, im_id, g["gt_idx"])
                mv = sp.mask_visib(scene_id, im_id, g["gt_idx"])
                assert not (mv & ~m).any()
                union |= mv
                # px_count_all counts the whole silhouette (BOP calc_gt_info): >= the part in the
                # image, equal unless the box leaves the image
                bx, by, bw, bh = g["bbox_obj"]
                inside_img = bx >= 0 and by >= 0 and bx + bw < width and by + bh < height
                assert g["px_count_all"] >= m.sum() and g["px_count_visib"] == mv.sum()
                assert (g["px_count_all"] == m.sum()) or not inside_img
                assert g["px_count_valid"] == (m & (depth > 0)).sum()
                assert g["visib_fract"] == pytest.approx(mv.sum() / g["px_count_all"])
                assert g["visib_fract"] >= 0.05
                fracts.append(g["visib_fract"])
                ys, xs = np.nonzero(mv)
                np.testing.assert_array_equal(
                    g["bbox_visib"], [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
                )
                ys, xs = np.nonzero(m)
                if xs.min() > 0 and ys.min() > 0 and xs.max() < width - 1 and ys.max() < height - 1:
                    np.testing.assert_array_equal(
                        g["bbox_obj"], [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
                    )
                bo, bv = g["bbox_obj"], g["bbox_visib"]
                truncated += bool(
                    bo[0] < 0 or bo[1] < 0 or bo[0] + bo[2] > width - 1 or bo[1] + bo[3] > height - 1
                )
                assert bo[0] <= bv[0] and bo[1] <= bv[1]
                assert bo[0] + bo[2] >= bv[0] + bv[2] and bo[1] + bo[3] >= bv[1] + bv[3]
                # Model vertices projected with the GT pose land in the amodal mask: 1 px slack
                # for pixel-centre sampling at the border; acute projected corners can be
                # thinner than a pixel over a few px, so all of them within 5 px.
                pts = ds.model_points(g["obj_id"]) @ g["R"].T + g["t"]
                uv = pts @ K.T
                uv = uv[:, :2] / uv[:, 2:]
                inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
                px = np.floor(uv[inside]).astype(int)
                grown = cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                assert inside.any() and grown[px[:, 1], px[:, 0]].mean() >= 0.99
                grown = cv2.dilate(m.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
                assert grown[px[:, 1], px[:, 0]].all()
                # Depth against the model surface: at visible pixels the stored depth (0.1 mm
                # steps) is the first hit of the pixel ray with the posed model's front faces
                # (any face of an open mesh, which is drawn double-sided).
                ys, xs = np.nonzero(mv)
                pick = rng.choice(len(xs), min(len(xs), 40), replace=False)
                rays = np.c_[xs[pick] + 0.5, ys[pick] + 0.5, np.ones(len(pick))] @ np.linalg.inv(K).T
                mesh = ds.model(g["obj_id"])
                Vc = np.asarray(mesh.vertices) @ g["R"].T + g["t"]
                z = first_hit_depth(Vc, mesh.faces, rays, front_only=mesh.is_watertight)
                d = depth[ys[pick], xs[pick]]
                hit = np.isfinite(z)  # rays through a pixel centre on an edge may miss by 1/256 px
                assert hit.mean() >= 0.9 and np.abs(z[hit] - d[hit]).max() <= 0.1
            if distractors:
                assert not (union & ~(depth > 0)).any()
            else:
                np.testing.assert_array_equal(union, depth > 0)  # depth only where objects are
    assert truncated > 0  # truncated objects keep their full amodal box
    test = [s for s in splits if s == "test"]
    if test:
        targets = ds.targets()
        sp = ds.split("test")
        want = []
        for scene_id, im_id in sp.image_ids:
            counts: dict[int, int] = {}
            for g in sp.gts(scene_id, im_id):
                if g["visib_fract"] >= 0.1:
                    counts[g["obj_id"]] = counts.get(g["obj_id"], 0) + 1
            want += [(scene_id, im_id, o, c) for o, c in sorted(counts.items())]
        got = sorted((t["scene_id"], t["im_id"], t["obj_id"], t["inst_count"]) for t in targets)
        assert got == sorted(want) and len(got) > 0
    return fracts
