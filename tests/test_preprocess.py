"""``sempose preprocess`` cache: round trip, resumability, invalidation (scene_gt, parameters),
half-written files, the loader lookup and the CLI commands (preprocess, viz-labels)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sempose.cli import main
from sempose.data.bop import BopDataset, BopWriter
from sempose.labels import MbdParams, load_or_compute_visibility, preprocess_split, scene_cache_path
from sempose.labels.cache import (
    compute_image_maps,
    default_cache_dir,
    image_signature,
    read_scene_cache,
    scene_key,
)
from support.scenes import occlusion_scene

K = np.array([[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]])


def write_split(root: Path, n_scenes: int = 2, n_images: int = 2, split: str = "train_synth") -> Path:
    """A small BOP split of occlusion scenes (two GTs per image, boxes from the drawn shapes)."""
    w = BopWriter(root)
    w.write_camera(K, 320, 240)
    rng = np.random.default_rng(0)
    for sid in range(1, n_scenes + 1):
        cams, gts, infos = {}, {}, {}
        for im in range(n_images):
            s = occlusion_scene(seed=10 * sid + im)
            masks_v = list(s.visible)
            w.write_image(split, sid, im, s.image, masks=masks_v, masks_visib=masks_v)
            cams[im] = {"K": K, "depth_scale": 1.0}
            R = Rotation.random(2, random_state=rng).as_matrix()
            gts[im] = [{"obj_id": j + 1, "R": R[j], "t": [0.0, 0.0, 700.0 + 50 * j]} for j in range(2)]
            infos[im] = []
            for j, b in enumerate(s.boxes):
                x, y = int(round(b[0])), int(round(b[1]))
                bb = [x, y, int(round(b[2])) - x, int(round(b[3])) - y]
                n = int(s.visible[j].sum())
                infos[im].append(
                    {
                        "bbox_obj": bb,
                        "bbox_visib": bb,
                        "px_count_all": n,
                        "px_count_valid": n,
                        "px_count_visib": n,
                        "visib_fract": 1.0,
                    }
                )
        w.write_scene_json(split, sid, cams, gts, infos)
    return root


@pytest.fixture
def split(tmp_path):
    return BopDataset(write_split(tmp_path / "ds")).split("train_synth")


def maps_equal(a, b, tol: float) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x is None) == (y is None)
        if x is None:
            continue
        assert x.rect == y.rect
        np.testing.assert_allclose(x.values, y.values, atol=tol * float(y.values.max()) + 1e-7)


def test_round_trip_and_loader(split, tmp_path) -> None:
    stats = preprocess_split(split, workers=2, progress=False)
    assert stats["scenes_done"] == 2 and stats["images"] == 4
    for sid in (1, 2):
        assert scene_cache_path(default_cache_dir(split), sid).is_file()
    for sid, im in split.image_ids:
        cached = load_or_compute_visibility(split, sid, im)
        fresh = compute_image_maps(split, sid, im)
        maps_equal(cached, fresh, tol=0.5 / 255 + 1e-6)  # uint8 quantisation of each crop


def test_resumable_and_half_written_files(split) -> None:
    preprocess_split(split, workers=1, progress=False)
    again = preprocess_split(split, workers=1, progress=False)
    assert again["scenes_done"] == 0 and again["scenes_skipped"] == 2
    # A truncated file (e.g. a crash mid-write without the atomic rename) is never taken as done.
    p = scene_cache_path(default_cache_dir(split), 2)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    assert read_scene_cache(p) is None
    # Leftover temporary files are ignored.
    (p.parent / f".{p.name}.abc.tmp").write_bytes(b"junk")
    third = preprocess_split(split, workers=1, progress=False)
    assert third["scenes_done"] == 1 and third["scenes_skipped"] == 1
    assert read_scene_cache(p, scene_key(split, 2, "visible_mbd")) is not None


def test_invalidation_by_scene_gt_and_params(split) -> None:
    preprocess_split(split, workers=1, progress=False)
    cdir = default_cache_dir(split)
    # Changed parameters: every scene is stale.
    other = MbdParams(alpha=0.2)
    s = preprocess_split(split, params=other, workers=1, progress=False, cache_dir=cdir / "alpha")
    assert s["scenes_done"] == 2
    assert read_scene_cache(scene_cache_path(cdir, 1), scene_key(split, 1, "visible_mbd", other)) is None
    # Changed scene_gt.json of scene 1: only that scene is recomputed.
    gt_path = split.scene_gt_path(1)
    gt = json.loads(gt_path.read_text())
    gt["0"][0]["cam_t_m2c"] = [1.0, 2.0, 750.0]
    gt_path.write_text(json.dumps(gt))
    split2 = BopDataset(split.dataset.root).split(split.name)
    s = preprocess_split(split2, workers=1, progress=False)
    assert s["scenes_done"] == 1 and s["scenes_skipped"] == 1


def test_loader_uses_cache_only_when_valid(split) -> None:
    cdir = default_cache_dir(split)
    key = scene_key(split, 1, "visible_mbd")
    # A valid-looking cache with all-zero maps proves the loader reads the cache ...
    from sempose.labels.cache import write_scene_cache

    fresh = {im: compute_image_maps(split, 1, im) for s, im in split.image_ids if s == 1}
    zeros = {im: [type(m)(m.x0, m.y0, np.zeros_like(m.values)) for m in ms] for im, ms in fresh.items()}
    sigs = {im: image_signature(split, 1, im, "visible_mbd") for im in zeros}
    write_scene_cache(scene_cache_path(cdir, 1), key, zeros, sigs)
    got = load_or_compute_visibility(split, 1, 0)
    assert all(float(m.values.max()) == 0.0 for m in got)
    # ... and, with other parameters, computes on the fly instead.
    got2 = load_or_compute_visibility(split, 1, 0, params=MbdParams(alpha=0.11))
    assert all(float(m.values.max()) > 0.0 for m in got2)
    # ... and after scene_gt_info.json changes, the stale cache is ignored.
    p = split.scene_gt_info_path(1)
    st = os.stat(p)
    p.write_text(p.read_text() + "\n")
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    got3 = load_or_compute_visibility(split, 1, 0)
    maps_equal(got3, fresh[0], tol=1e-6)


def test_regenerated_rgb_with_the_same_gt_invalidates_the_cache(split) -> None:
    """The key covers the rgb files (size, mtime), not only the GT files."""
    import cv2

    preprocess_split(split, workers=1, progress=False)
    old = load_or_compute_visibility(split, 1, 0)
    # regenerate image (1, 0) with other content, same GT files (mtime moved on, as a rewrite does)
    p = split.rgb_path(1, 0)
    st = os.stat(p)
    new_img = occlusion_scene(seed=99).image
    assert new_img.shape[:2] == (240, 320)
    cv2.imwrite(str(p), cv2.cvtColor(new_img, cv2.COLOR_RGB2BGR))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    fresh = compute_image_maps(split, 1, 0)  # the maps of the new image, computed now
    assert any(not np.allclose(a.values, b.values, atol=1e-3) for a, b in zip(old, fresh, strict=True))
    maps_equal(load_or_compute_visibility(split, 1, 0), fresh, tol=1e-6)  # loader: not the stale maps
    s = preprocess_split(split, workers=1, progress=False)  # preprocess: the scene is redone
    assert s["scenes_done"] == 1 and s["scenes_skipped"] == 1
    sc = read_scene_cache(scene_cache_path(default_cache_dir(split), 1))
    assert sc is not None and sc.signature(0) == image_signature(split, 1, 0, "visible_mbd")
    maps_equal(sc.maps(0), fresh, tol=2.0 / 255)


def test_visible_mask_cache_is_exact(split) -> None:
    preprocess_split(split, strategy="visible_mask", workers=2, progress=False)
    for sid, im in split.image_ids:
        got = load_or_compute_visibility(split, sid, im, strategy="visible_mask")
        for gi, m in enumerate(got):
            full = split.mask_visib(sid, im, gi)
            x0, y0, x1, y1 = m.rect
            np.testing.assert_array_equal(m.values > 0.5, full[y0:y1, x0:x1])


def test_cli_preprocess_and_viz_labels(split, tmp_path, capsys) -> None:
    root = str(split.dataset.root)
    assert (
        main(["preprocess", "--dataset-root", root, "--split", split.name, "--workers", "2", "--no-progress",
              "--json", "--force"])
        == 0
    )
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["scenes_done"] == 2 and out["images"] == 4
    assert main(["preprocess", "--dataset-root", root, "--split", split.name, "--no-progress"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]  # a sentence, not raw JSON
    assert line.startswith("sempose preprocess: 0 images of 0 scenes") and "2 scenes already cached" in line
    png = tmp_path / "labels.png"
    assert (
        main(
            ["viz-labels", "--dataset-root", root, "--split", split.name, "--image", "1/0", "--out", str(png)]
        )
        == 0
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert (
        main(
            ["viz-labels", "--dataset-root", root, "--split", split.name, "--image", "1-0", "--out", str(png)]
        )
        == 2
    )
    assert "--image" in capsys.readouterr().err
