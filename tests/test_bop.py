"""BOP reader/writer: round trip of every file kind, and one test per kind of bad file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sempose.data.bop import BopDataset, BopWriter, compute_model_info
from sempose.errors import DatasetError, InvalidInputError
from support.bop_data import HEIGHT, K_DEFAULT, WIDTH, make_dataset


def test_round_trip_annotations(tiny_bop):
    ds = BopDataset(tiny_bop.root)
    sp = ds.split("test")
    assert len(sp) == 6
    assert sp.image_ids == sorted(tiny_bop.gt)
    assert sp.scene_ids == [1, 2]
    for key, gts in tiny_bop.gt.items():
        cam = sp.camera(*key)
        np.testing.assert_allclose(cam["K"], tiny_bop.camera[key]["K"])
        assert cam["K"].shape == (3, 3) and cam["K"].dtype == np.float64
        assert cam["depth_scale"] == pytest.approx(0.1)
        recs = sp.gts(*key)
        assert len(recs) == len(gts)
        for j, (r, g) in enumerate(zip(recs, gts, strict=True)):
            assert r["obj_id"] == g["obj_id"] and r["gt_idx"] == j
            np.testing.assert_allclose(r["R"], g["R"], atol=1e-12)
            np.testing.assert_allclose(r["t"], g["t"], atol=1e-12)
            assert r["R"].shape == (3, 3) and r["t"].shape == (3,)
            np.testing.assert_array_equal(r["bbox_obj"], g["bbox_obj"])
            np.testing.assert_array_equal(r["bbox_visib"], g["bbox_visib"])
            assert r["visib_fract"] == pytest.approx(g["visib_fract"])
            assert r["px_count_visib"] == g["px_count_visib"]
        assert len(sp.gts(*key, info=False)[0]) == 4


def test_scene_json_is_bop_style(tiny_bop):
    raw = json.loads((tiny_bop.root / "test" / "000001" / "scene_gt.json").read_text())
    assert set(raw) == {"0", "2", "4"}
    g0 = tiny_bop.gt[(1, 0)][0]
    np.testing.assert_allclose(raw["0"][0]["cam_R_m2c"], g0["R"].reshape(-1))  # row-major
    cam = json.loads((tiny_bop.root / "camera.json").read_text())
    assert cam == {
        "cx": 31.5,
        "cy": 23.5,
        "depth_scale": 0.1,
        "fx": 60.0,
        "fy": 60.0,
        "height": HEIGHT,
        "width": WIDTH,
    }


def test_round_trip_images(tiny_bop):
    sp = BopDataset(tiny_bop.root).split("test")
    for key in tiny_bop.rgb:
        rgb = sp.rgb(*key)
        assert rgb.dtype == np.uint8 and rgb.shape == (HEIGHT, WIDTH, 3)
        np.testing.assert_array_equal(rgb, tiny_bop.rgb[key])  # png: lossless, RGB order kept
        d = sp.depth(*key)
        assert d.dtype == np.float32
        np.testing.assert_allclose(d, tiny_bop.depth[key], atol=1e-3)
        for j, m in enumerate(tiny_bop.masks[key]):
            np.testing.assert_array_equal(sp.mask(*key, j), m)
            np.testing.assert_array_equal(sp.mask_visib(*key, j), tiny_bop.masks_visib[key][j])
    assert sp.scene_dir(1) == tiny_bop.root / "test" / "000001"
    assert sp.scene_gt_path(2) == tiny_bop.root / "test" / "000002" / "scene_gt.json"


def test_jpg_and_gray(tmp_path):
    t = make_dataset(tmp_path / "j", n_scenes=1, n_images=1, rgb_ext="jpg")
    sp = BopDataset(t.root).split("test")
    rgb = sp.rgb(1, 0)
    assert sp.rgb_path(1, 0).suffix == ".jpg" and rgb.shape == (HEIGHT, WIDTH, 3)
    # gray/ folder instead of rgb/: expanded to three equal channels
    w = BopWriter(tmp_path / "g")
    gray = np.arange(HEIGHT * WIDTH, dtype=np.uint8).reshape(HEIGHT, WIDTH)
    w.write_scene_json("test", 3, {5: {"K": K_DEFAULT, "depth_scale": 1.0}})
    w.write_image("test", 3, 5, gray)
    (tmp_path / "g" / "test" / "000003" / "rgb").rename(tmp_path / "g" / "test" / "000003" / "gray")
    out = BopDataset(tmp_path / "g").split("test").rgb(3, 5)
    assert out.shape == (HEIGHT, WIDTH, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], gray)


def test_models_and_info(tiny_bop):
    ds = BopDataset(tiny_bop.root)
    assert ds.obj_ids == [1, 2, 3]
    for oid, mesh in tiny_bop.meshes.items():
        m = ds.model(oid)
        assert m is ds.model(oid)  # cached
        np.testing.assert_allclose(m.vertices, mesh.vertices, atol=1e-4)  # float32 PLY
        np.testing.assert_array_equal(m.visual.vertex_colors, mesh.visual.vertex_colors)
        np.testing.assert_allclose(m.vertex_normals, mesh.vertex_normals, atol=1e-5)
        pts = ds.model_points(oid)
        assert pts.dtype == np.float64 and pts.shape == (len(mesh.vertices), 3)
        info = ds.models_info[oid]
        v = np.asarray(mesh.vertices)
        ref_d = max(np.linalg.norm(a - v, axis=1).max() for a in v)  # brute force
        assert info["diameter"] == pytest.approx(ref_d, rel=1e-9)
        assert info["min_x"] == pytest.approx(v[:, 0].min())
        assert info["size_z"] == pytest.approx(np.ptp(v[:, 2]))
    assert len(ds.models_info[1]["symmetries_discrete"][0]) == 16
    assert ds.models_info[2]["symmetries_continuous"][0]["axis"] == [0, 0, 1]
    assert "symmetries_discrete" not in ds.models_info[3]


def test_camera_and_targets(tiny_bop):
    ds = BopDataset(tiny_bop.root)
    np.testing.assert_allclose(ds.camera["K"], K_DEFAULT)
    assert ds.camera["width"] == WIDTH and ds.camera["height"] == HEIGHT
    assert ds.targets() == tiny_bop.targets
    assert ds.split_names() == ["test"]


def test_compute_model_info_box():
    import trimesh

    info = compute_model_info(trimesh.creation.box(extents=(10, 20, 40)))
    assert info["diameter"] == pytest.approx(np.sqrt(100 + 400 + 1600))
    assert info["min_y"] == pytest.approx(-10) and info["size_x"] == pytest.approx(10)


def test_large_index_is_built_from_json_only(tmp_path):
    # 200 images with no image files: the index must not look for them.
    w = BopWriter(tmp_path)
    w.write_scene_json(
        "train_pbr",
        0,
        {i: {"K": K_DEFAULT, "depth_scale": 1.0} for i in range(200)},
        {i: [] for i in range(200)},
    )
    sp = BopDataset(tmp_path).split("train_pbr")
    assert len(sp) == 200 and sp.gts(0, 199, info=False) == []


# ---- malformed datasets: one test per kind, each naming the file ------------------------------


def test_missing_root(tmp_path):
    with pytest.raises(DatasetError, match="dataset folder not found"):
        BopDataset(tmp_path / "nope")


def test_missing_split(tiny_bop):
    with pytest.raises(DatasetError, match=r"train_pbr: split folder not found"):
        BopDataset(tiny_bop.root).split("train_pbr")


def test_corrupt_scene_camera(tiny_bop_copy):
    p = tiny_bop_copy.root / "test" / "000002" / "scene_camera.json"
    p.write_text('{ "0": ')
    with pytest.raises(DatasetError, match=r"000002/scene_camera.json: invalid JSON at line 1"):
        BopDataset(tiny_bop_copy.root).split("test")


def test_bad_cam_k(tiny_bop_copy):
    p = tiny_bop_copy.root / "test" / "000001" / "scene_camera.json"
    p.write_text(json.dumps({"0": {"cam_K": [1, 2, 3], "depth_scale": 1}}))
    with pytest.raises(DatasetError, match=r"scene_camera.json: image 0 cam_K has 3 values, expected 9"):
        BopDataset(tiny_bop_copy.root).split("test")


def test_missing_scene_gt(tiny_bop_copy):
    (tiny_bop_copy.root / "test" / "000001" / "scene_gt.json").unlink()
    sp = BopDataset(tiny_bop_copy.root).split("test")
    with pytest.raises(DatasetError, match=r"000001/scene_gt.json: file not found"):
        sp.gts(1, 0)


def test_gt_info_count_mismatch(tiny_bop_copy):
    p = tiny_bop_copy.root / "test" / "000001" / "scene_gt_info.json"
    raw = json.loads(p.read_text())
    raw["2"] = raw["2"][:-1]
    p.write_text(json.dumps(raw))
    sp = BopDataset(tiny_bop_copy.root).split("test")
    with pytest.raises(DatasetError, match=r"scene_gt_info.json: image 2: 3 records, scene_gt.json has 4"):
        sp.gts(1, 2)


def test_bad_gt_field(tiny_bop_copy):
    p = tiny_bop_copy.root / "test" / "000002" / "scene_gt.json"
    raw = json.loads(p.read_text())
    del raw["4"][1]["cam_t_m2c"]
    p.write_text(json.dumps(raw))
    with pytest.raises(DatasetError, match=r"scene_gt.json: image 4 gt 1: missing or bad field 'cam_t_m2c'"):
        BopDataset(tiny_bop_copy.root).split("test").gts(2, 4, info=False)


def test_image_not_in_split(tiny_bop):
    sp = BopDataset(tiny_bop.root).split("test")
    with pytest.raises(DatasetError, match=r"scene_id=1, im_id=1\) is not in the split"):
        sp.rgb(1, 1)


def test_missing_and_corrupt_images(tiny_bop_copy):
    sp = BopDataset(tiny_bop_copy.root).split("test")
    (tiny_bop_copy.root / "test" / "000001" / "depth" / "000002.png").unlink()
    with pytest.raises(DatasetError, match=r"depth/000002.png: file not found"):
        sp.depth(1, 2)
    (tiny_bop_copy.root / "test" / "000001" / "rgb" / "000004.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=r"rgb/000004.png: cannot decode image"):
        sp.rgb(1, 4)
    (tiny_bop_copy.root / "test" / "000001" / "mask_visib" / "000000_000001.png").unlink()
    with pytest.raises(DatasetError, match=r"mask_visib/000000_000001.png: file not found"):
        sp.mask_visib(1, 0, 1)


def test_missing_model_and_bad_info(tiny_bop_copy):
    ds = BopDataset(tiny_bop_copy.root)
    (tiny_bop_copy.root / "models" / "obj_000002.ply").unlink()
    with pytest.raises(DatasetError, match=r"obj_000002.ply: model file not found"):
        ds.model(2)
    (tiny_bop_copy.root / "models" / "obj_000003.ply").write_bytes(b"ply\nformat garbage\n")
    with pytest.raises(DatasetError, match=r"obj_000003.ply: cannot read PLY"):
        ds.model_points(3)
    p = tiny_bop_copy.root / "models" / "models_info.json"
    p.write_text(json.dumps({"1": {"diameter": -3}}))
    with pytest.raises(DatasetError, match=r"models_info.json: object 1: diameter must be positive"):
        BopDataset(tiny_bop_copy.root).models_info  # noqa: B018


def test_bad_targets(tiny_bop_copy):
    p = tiny_bop_copy.root / "test_targets_bop19.json"
    p.write_text(json.dumps([{"scene_id": 1, "im_id": 0, "obj_id": 1}]))
    with pytest.raises(
        DatasetError, match=r"test_targets_bop19.json: target 0: missing or bad field 'inst_count'"
    ):
        BopDataset(tiny_bop_copy.root).targets()


def test_missing_camera(tiny_bop_copy):
    (tiny_bop_copy.root / "camera.json").unlink()
    with pytest.raises(DatasetError, match=r"camera.json: file not found"):
        BopDataset(tiny_bop_copy.root).camera  # noqa: B018


def test_writer_rejects_bad_input(tmp_path):
    w = BopWriter(tmp_path)
    with pytest.raises(InvalidInputError, match=r"rgb: expected \(H, W, 3\) uint8"):
        w.write_image("test", 0, 0, np.zeros((4, 4, 3), np.float32))
    with pytest.raises(InvalidInputError, match=r"depth: values / depth_scale must be in \[0, 65535\]"):
        w.write_image(
            "test", 0, 0, np.zeros((4, 4, 3), np.uint8), depth=np.full((4, 4), 7000.0), depth_scale=0.1
        )
    with pytest.raises(InvalidInputError, match=r"scene_gt\[0\]\[0\].R: expected 9 values"):
        w.write_scene_json(
            "test", 0, {0: {"K": K_DEFAULT}}, {0: [{"obj_id": 1, "R": np.eye(2), "t": [0, 0, 1]}]}
        )
    with pytest.raises(InvalidInputError, match=r"K: expected a finite \(3, 3\) matrix"):
        w.write_camera(np.eye(2), 4, 4)
    assert not list(tmp_path.rglob("*.tmp"))  # no temporary files left behind


def test_gt_arrays_match_records(tiny_bop):
    sp = BopDataset(tiny_bop.root).split("test")
    ga = sp.gt_arrays(2, 4)
    recs = sp.gts(2, 4)
    assert ga["R"].shape == (len(recs), 3, 3) and not ga["R"].flags.writeable
    np.testing.assert_array_equal(ga["obj_id"], [r["obj_id"] for r in recs])
    np.testing.assert_array_equal(ga["t"], [r["t"] for r in recs])
    np.testing.assert_array_equal(ga["visib_fract"], [r["visib_fract"] for r in recs])
    np.testing.assert_array_equal(ga["bbox_visib"], [r["bbox_visib"] for r in recs])


def test_split_is_picklable_for_workers(tiny_bop):
    import pickle

    sp = BopDataset(tiny_bop.root).split("test")
    sp.gts(1, 0)
    sp2 = pickle.loads(pickle.dumps(sp))
    assert sp2.image_ids == sp.image_ids
    np.testing.assert_array_equal(sp2.gts(1, 2)[1]["R"], sp.gts(1, 2)[1]["R"])
    np.testing.assert_array_equal(sp2.dataset.model_points(1), sp.dataset.model_points(1))
