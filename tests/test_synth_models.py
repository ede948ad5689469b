"""Own objects (``sempose synth --models``): textured, vertex-coloured and plain models written as
BOP PLY files here, rendered and compared pixel by pixel with numpy projections; the checks of bad
models; the generated dataset against the built-in set's checks; the README's own-objects chain."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from sempose.cli import main
from sempose.data.bop import BopDataset, compute_model_info
from sempose.errors import DatasetError
from sempose.render import Renderer
from sempose.synth.models import load_model, load_models, write_ply
from support.synth_checks import check_images

REPO = Path(__file__).resolve().parents[1]
K = np.array([[600.0, 0.0, 80.3], [0.0, 610.0, 59.7], [0.0, 0.0, 1.0]])
W, H = 160, 120
HALF = 300.0
#: Quad in z = 0 (front side towards −z), wound as in tests/test_render.py.
QUAD_V = np.array([[-HALF, -HALF, 0], [HALF, -HALF, 0], [HALF, HALF, 0], [-HALF, HALF, 0]], float)
QUAD_F = np.array([[0, 2, 1], [0, 3, 2]])


def _model_points(R: np.ndarray, t: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Model-frame hit points of the pixel rays of a plane ``z = 0`` posed by ``R, t``: the exact
    ray–plane intersection, independent of the renderer's depth (which is only used as mask)."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    n = R[:, 2]
    X = rays * ((n @ t) / (rays @ n))[..., None]
    return (X - t) @ R  # R^T (X - t), row-wise


def _bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup, texel centres at ((i + 0.5) / W, 1 − (j + 0.5) / H), clamped at the
    edges: the OpenGL / BOP convention (v up, image row 0 at the top)."""
    h, w = tex.shape[:2]
    x, y = u * w - 0.5, (1 - v) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    xi = [np.clip(x0, 0, w - 1).astype(int), np.clip(x0 + 1, 0, w - 1).astype(int)]
    yi = [np.clip(y0, 0, h - 1).astype(int), np.clip(y0 + 1, 0, h - 1).astype(int)]
    t = tex.astype(float)
    top = t[yi[0], xi[0]] * (1 - fx) + t[yi[0], xi[1]] * fx
    bot = t[yi[1], xi[0]] * (1 - fx) + t[yi[1], xi[1]] * fx
    return top * (1 - fy) + bot * fy


def test_uv_texture_is_sampled_perspective_correct_and_bilinear(tmp_path):
    # A checkerboard of 4-texel squares in random colours (a flip or transpose of u, v changes
    # the colours), on a quad tilted by 55°/20°: a screen-space (affine) UV interpolation is off
    # by many texels at the far side, nearest-texel sampling by up to half a colour step.
    rng = np.random.default_rng(5)
    tex = np.kron(rng.integers(0, 256, (12, 16, 3)), np.ones((4, 4, 1))).astype(np.uint8)  # 48 x 64
    uv = (QUAD_V[:, :2] + HALF) / (2 * HALF)
    cv2.imwrite(str(tmp_path / "checker.png"), tex[:, :, ::-1])
    ply = write_ply(tmp_path / "obj_000001.ply", QUAD_V, QUAD_F, uvs=uv, texture_file="checker.png")
    m = load_model(ply, 1)
    assert m.appearance == "texture" and m.texture is not None
    np.testing.assert_array_equal(m.texture, tex)  # read as RGB, row 0 at the top
    ren = Renderer.from_arrays(*([a] for a in m.arrays))
    R = Rotation.from_euler("yx", [55, 20], degrees=True).as_matrix()
    t = np.array([20.0, -10.0, 900.0])
    out = ren.render(K, W, H, [0], R[None], t[None], ambient=1.0)
    hit = out.instance == 0
    x = _model_points(R, t, out.depth)
    want = _bilinear(tex, (x[..., 0] + HALF) / (2 * HALF), (x[..., 1] + HALF) / (2 * HALF))
    err = np.abs(out.rgb.astype(float) - want)[hit]
    # tolerance: 1 grey level (rounding to uint8 plus float32 rounding of the inputs)
    assert hit.sum() > 0.6 * W * H and err.max() <= 1.0, err.max()
    # the texture replaces the colours and shading still applies: half the light, half the value
    out2 = ren.render(K, W, H, [0], R[None], t[None], ambient=0.5, light_dir=-R[:, 2] * -1.0)
    assert np.abs(out2.rgb.astype(float) - want * 0.5)[hit].max() <= 1.0


def test_vertex_colours_come_from_the_ply_and_interpolate_perspective_correct(tmp_path):
    # Colours linear in x (red), y (green) and constant blue: exact under barycentric
    # interpolation of the 3D hit point; a channel swap or a grey fallback is caught.
    colors = np.c_[
        (QUAD_V[:, 0] + HALF) / (2 * HALF) * 255, (QUAD_V[:, 1] + HALF) / (2 * HALF) * 200, np.full(4, 40)
    ].round()
    ply = write_ply(tmp_path / "obj_000002.ply", QUAD_V, QUAD_F, colors=colors)
    m = load_model(ply, 2)
    assert m.appearance == "vertex"
    ren = Renderer.from_arrays(*([a] for a in m.arrays))
    R = Rotation.from_euler("xy", [-50, 15], degrees=True).as_matrix()
    t = np.array([0.0, 15.0, 1000.0])
    out = ren.render(K, W, H, [0], R[None], t[None], ambient=1.0)
    hit = out.instance == 0
    x = _model_points(R, t, out.depth)
    s, r = (x[..., 0] + HALF) / (2 * HALF), (x[..., 1] + HALF) / (2 * HALF)
    want = np.stack([s * 255, r * 200, np.full_like(s, 40)], -1)
    err = np.abs(out.rgb.astype(float) - want)[hit]
    assert hit.sum() > 0.5 * W * H and err.max() <= 1.0, err.max()


def test_plain_model_is_grey_with_material_light_colour_and_specular(tmp_path):
    ply = write_ply(tmp_path / "obj_000003.ply", QUAD_V, QUAD_F)
    m = load_model(ply, 3)
    assert m.appearance == "plain" and np.all(m.colors == 0.7)
    ren = Renderer.from_arrays(*([a] for a in m.arrays))
    light = np.array([0.3, -0.2, -1.0])
    light /= np.linalg.norm(light)
    light_color = np.array([1.0, 0.9, 0.75])
    tint, spec, shininess = np.array([0.9, 0.8, 1.1]), 0.6, 12.0
    t = np.array([0.0, 0.0, 800.0])
    out = ren.render(
        K, W, H, [0], np.eye(3)[None], t[None], light_dir=light, ambient=0.3,
        light_color=light_color, materials=np.r_[tint, spec, shininess][None],
    )  # fmt: skip
    assert (out.instance == 0).all()
    # numpy: n = −z (the quad faces the camera), Blinn–Phong half vector per pixel ray
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    view = -rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    half = light + view
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    n = np.array([0.0, 0.0, -1.0])
    diffuse = 0.3 + 0.7 * max(0.0, n @ light)
    specular = spec * np.clip(half @ n, 0, None) ** shininess
    want = (0.7 * tint * diffuse + specular[..., None]) * light_color * 255
    err = np.abs(out.rgb.astype(float) - np.clip(want, 0, 255))
    assert err.max() <= 1.0, err.max()
    assert np.ptp(specular) * 255 > 20  # the highlight is visible in the image, not a constant


def test_unshaded_pass_gives_the_shaded_pass_instances(tmp_path):
    # compose_image decides visibility on the cheap unshaded pass and shades the kept set once
    d = own_models(tmp_path / "mine")
    user = load_models(d)
    ren = Renderer.from_arrays(*zip(*(m.arrays for m in user.models), strict=True))
    R = Rotation.from_euler("xyz", [[20, 30, 0], [-40, 10, 70], [90, 0, 15]], degrees=True).as_matrix()
    t = np.array([[-30.0, 0.0, 500.0], [20.0, 10.0, 560.0], [0.0, -25.0, 620.0]])
    full = ren.render(K, W, H, [0, 1, 2], R, t)
    fast = ren.render(K, W, H, [0, 1, 2], R, t, shade=False)
    assert len(np.unique(full.instance)) == 4  # all three and background
    np.testing.assert_array_equal(fast.instance, full.instance)
    assert not fast.rgb.any() and np.abs(fast.depth - full.depth).max() < 0.05


def _box_model(d: Path, obj_id: int, size: float = 80.0) -> trimesh.Trimesh:
    box = trimesh.creation.box((size, 0.75 * size, 0.5 * size))
    write_ply(d / f"obj_{obj_id:06d}.ply", box.vertices, box.faces)
    return box


def _write_info(d: Path, meshes: dict[int, trimesh.Trimesh]) -> None:
    info = {str(k): compute_model_info(m) for k, m in meshes.items()}
    (d / "models_info.json").write_text(json.dumps(info))


def test_bad_models_are_refused_naming_the_file(tmp_path, capsys):
    def folder(name: str) -> Path:
        d = tmp_path / name / "models"
        d.mkdir(parents=True)
        return d

    d = folder("metres")
    _write_info(d, {1: _box_model(d, 1, size=0.08)})
    with pytest.raises(DatasetError, match=r"obj_000001\.ply: .*looks like metres"):
        load_models(d)
    d = folder("huge")
    _box_model(d, 1, size=5e4)
    _write_info(d, {1: trimesh.creation.box((80, 60, 40))})  # models_info.json itself is plausible
    with pytest.raises(DatasetError, match=r"obj_000001\.ply: .*more than 10000 mm"):
        load_models(d)
    _write_info(d, {1: trimesh.creation.box((5e4, 10, 10))})  # and when it is not, it is named
    with pytest.raises(DatasetError, match=r"models_info\.json: object 1: diameter must be"):
        load_models(d)
    d = folder("texture")
    box = trimesh.creation.box((80, 60, 40))
    write_ply(
        d / "obj_000001.ply", box.vertices, box.faces, uvs=box.vertices[:, :2] / 80, texture_file="gone.png"
    )
    _write_info(d, {1: box})
    with pytest.raises(DatasetError, match=r"obj_000001\.ply: texture file gone\.png not found"):
        load_models(d)
    d = folder("points")
    write_ply(d / "obj_000001.ply", box.vertices, np.zeros((0, 3), int))
    _write_info(d, {1: box})
    with pytest.raises(DatasetError, match=r"obj_000001\.ply: the model has no faces"):
        load_models(d)
    d = folder("ids")
    _write_info(d, {1: _box_model(d, 1)})
    _box_model(d, 2)
    with pytest.raises(DatasetError, match=r"obj_000002\.ply: obj_id 2 is missing from .*models_info\.json"):
        load_models(d)
    # through the CLI: exit code 2, the message on stderr, nothing written
    out = tmp_path / "out"
    rc = main(["synth", "--models", str(d), "--out", str(out), "--no-progress", "--train-images", "1"])
    assert rc == 2 and "obj_000002.ply: obj_id 2 is missing" in capsys.readouterr().err
    assert not out.exists()
    (d / "obj_000002.ply").unlink()
    rc = main(["synth", "--models", str(d), "--out", str(out), "--object-ids", "1,7", "--no-progress"])
    assert rc == 2 and "--object-ids: [7] are missing from" in capsys.readouterr().err


def own_models(root: Path) -> Path:
    """A BOP models/ folder of three objects, one per appearance: a textured box (UV atlas of its
    faces, vertices split at the seams), a vertex-coloured cylinder and an open (non-watertight)
    plain sphere; plus models_eval/ with a coarser sphere."""
    d = root / "models"
    d.mkdir(parents=True)
    box = trimesh.creation.box((90, 60, 45))
    box.unmerge_vertices()
    v = np.asarray(box.vertices)
    uv = np.c_[(v[:, 0] + v[:, 2]) / 270 + 0.5, (v[:, 1] + v[:, 2]) / 210 + 0.5]
    tex = np.kron(np.random.default_rng(1).integers(0, 256, (8, 8, 3)), np.ones((8, 8, 1))).astype(np.uint8)
    cv2.imwrite(str(d / "obj_000001.png"), tex[:, :, ::-1])
    write_ply(d / "obj_000001.ply", v, box.faces, uvs=uv, texture_file="obj_000001.png")
    cyl = trimesh.creation.cylinder(30, 110, sections=40)
    c = np.c_[(cyl.vertices[:, 2] > 0) * 255, np.abs(cyl.vertices[:, 0]) * 4, np.full(len(cyl.vertices), 90)]
    write_ply(d / "obj_000004.ply", cyl.vertices, cyl.faces, colors=np.clip(c, 0, 255))
    ball = trimesh.creation.icosphere(3, 45)
    keep = ball.face_normals[:, 2] < 0.9  # a hole at the top: not watertight
    opened = trimesh.Trimesh(ball.vertices, ball.faces[keep], process=False)
    assert not opened.is_watertight
    write_ply(d / "obj_000007.ply", opened.vertices, opened.faces)
    _write_info(d, {1: box, 4: cyl, 7: opened})
    ev = root / "models_eval"
    ev.mkdir()
    coarse = trimesh.creation.icosphere(1, 45)
    box.merge_vertices()
    for i, mesh in ((1, box), (4, cyl), (7, coarse)):
        write_ply(ev / f"obj_{i:06d}.ply", mesh.vertices, mesh.faces)
    _write_info(ev, {1: box, 4: cyl, 7: coarse})
    return d


def test_synth_models_writes_a_dataset_that_passes_the_built_in_checks(tmp_path, capsys):
    models = own_models(tmp_path / "mine")
    out = tmp_path / "ds"
    argv = [
        "synth", "--models", str(models), "--out", str(out), "--train-images", "4", "--test-images", "4",
        "--images-per-scene", "2", "--width", "320", "--height", "240",
        "--K", "533.4", "533.7", "156.5", "120.6", "--distractors", "2", "--rotations", "tabletop",
        "--workers", "1", "--no-progress", "--seed", "3", "--noise", "2",
    ]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    ds = BopDataset(out)
    assert sorted(ds.models_info) == [1, 4, 7]
    for name in ("obj_000001.ply", "obj_000001.png", "obj_000004.ply", "obj_000007.ply"):
        assert (out / "models" / name).read_bytes() == (models / name).read_bytes()
    assert (out / "models_eval" / "obj_000007.ply").read_bytes() == (
        models.parent / "models_eval" / "obj_000007.ply"
    ).read_bytes()
    assert sorted(BopDataset(out, "models_eval").models_info) == [1, 4, 7]
    check_images(out, {"train_pbr": 4, "test": 4}, 320, 240, distractors=True)
    seen, clutter = set(), 0
    for split in ("train_pbr", "test"):
        sp = ds.split(split)
        for key in sp.image_ids:
            gts = sp.gts(*key)
            seen |= {g["obj_id"] for g in gts}
            union = np.zeros((240, 320), bool)
            for g in gts:
                union |= sp.mask_visib(*key, g["gt_idx"])
            clutter += int(((sp.depth(*key) > 0) & ~union).sum())
    assert seen == {1, 4, 7}  # every appearance is placed and annotated
    assert clutter > 0  # distractors are drawn but carry no GT


def _readme_chain() -> list[list[str]]:
    """The commands of the README's "Your own objects" block."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    part = text.split("**Your own objects**", 1)[1]
    block = re.search(r"```(?:sh|bash)\n(.*?)```", part, flags=re.S)
    assert block is not None
    lines = block.group(1).replace("\\\n", " ").splitlines()
    return [
        shlex.split(c)[1:] for c in (ln.split("#", 1)[0].strip() for ln in lines) if c.startswith("sempose ")
    ]


#: Tiny sizes for the chain: images and the network (objects come from models_info.json).
TINY = {
    "synth": ["--train-images", "4", "--test-images", "2", "--width", "160", "--height", "120",
              "--K", "266.7", "266.9", "78.2", "60.3", "--workers", "1", "--depth", "600-900"],
    "train": [f"--set={kv}" for kv in (
        "model_overrides.input_size=[96,64]", "model_overrides.backbone.weights=null",
        "model_overrides.backbone.width=0.25", "model_overrides.neck.channels=16",
        "model_overrides.neck.levels=3", "model_overrides.head.gn_groups=4",
        "schedule.iterations=2", "schedule.batch_size=2", "schedule.device=cpu", "schedule.threads=1",
        "schedule.amp=none", "schedule.log_every=1", "schedule.val_every=0", "schedule.ckpt_every=0",
        "schedule.time_limit_min=null", "data.num_workers=0", "data.augment.enabled=false",
    )],
}  # fmt: skip


def test_readme_own_objects_chain_runs(tmp_path, monkeypatch, capsys):
    cmds = _readme_chain()
    assert [c[0] for c in cmds] == ["synth", "preprocess", "train", "predict", "eval"]
    monkeypatch.chdir(tmp_path)
    own_models(tmp_path / "my_objects")
    for argv in cmds:
        argv = argv + TINY.get(argv[0], [])
        if argv[0] in ("synth", "preprocess", "train", "predict", "eval"):
            argv.append("--no-progress")
        if argv[0] == "predict":
            argv.append("--no-overlays")
        capsys.readouterr()
        assert main(argv) == 0, (argv, capsys.readouterr().err[-2000:])
    ckpt = tmp_path / "runs" / "mine" / "latest.pt"
    import torch

    saved = torch.load(ckpt, map_location="cpu", weights_only=False)
    assert saved["obj_ids"] == saved["model_config"]["objects"] == [1, 4, 7]  # from models_info.json
    metrics = json.loads((tmp_path / "eval_mine" / "metrics.json").read_text())
    assert metrics["counts"]["targets"] > 0
