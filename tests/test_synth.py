"""Procedural objects, models_info and the generated BOP dataset, checked against independent
computations (brute-force diameters, nearest-vertex searches, projections, pixel counts)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from sempose.cli import main as cli_main
from sempose.data.bop import BopDataset
from sempose.synth import CameraSpec, SceneConfig, SynthConfig, generate, make_objects, models_info
from support.synth_checks import check_images

OBJECTS = make_objects()


def _colors(mesh) -> np.ndarray:
    return np.asarray(mesh.visual.vertex_colors)[:, :3].astype(float)


def _self_map_error(mesh, T: np.ndarray) -> tuple[float, float]:
    """Max nearest-vertex distance (mm) and colour difference after applying T (4x4)."""
    v = np.asarray(mesh.vertices)
    mapped = v @ T[:3, :3].T + T[:3, 3]
    dist, idx = cKDTree(v).query(mapped)
    return float(dist.max()), float(np.abs(_colors(mesh)[idx] - _colors(mesh)).max())


def test_object_set_sizes_origin_and_faces():
    assert [o.obj_id for o in OBJECTS] == list(range(1, 9))
    assert len({o.name for o in OBJECTS}) == 8
    for o in OBJECTS:
        info = models_info(o)
        v = np.asarray(o.mesh.vertices)
        assert info["diameter"] == pytest.approx(pdist(v).max(), rel=1e-12)
        assert 40.0 <= info["diameter"] <= 250.0
        lo = np.array([info["min_x"], info["min_y"], info["min_z"]])
        size = np.array([info["size_x"], info["size_y"], info["size_z"]])
        np.testing.assert_allclose(lo + size / 2, 0.0, atol=1e-9)  # origin at the bbox centre
        np.testing.assert_allclose(size, np.ptp(v, axis=0))
        assert 2000 <= len(o.mesh.faces) <= 8000
        assert o.mesh.is_winding_consistent and o.mesh.volume > 0  # outward, closed shells
        assert np.ptp(_colors(o.mesh), axis=0).max() > 60  # a visible pattern


def test_discrete_symmetries_map_the_mesh_onto_itself():
    found = 0
    for o in OBJECTS:
        for s in models_info(o).get("symmetries_discrete", []):
            T = np.asarray(s).reshape(4, 4)
            np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
            dist, dcol = _self_map_error(o.mesh, T)
            assert dist < 1e-6 and dcol <= 1.0, (o.name, dist, dcol)
            found += 1
    assert found >= 1
    # The checks can fail: flips that are not symmetries of the pattern are caught.
    crate = OBJECTS[1]
    flip_x = np.diag([1.0, -1.0, -1.0, 1.0])
    dist, dcol = _self_map_error(crate.mesh, flip_x)
    assert dist < 1e-6 and dcol > 20  # same shape, different colours


@pytest.mark.parametrize("angle", [0.31, 1.7, 4.0])
def test_continuous_symmetry_maps_the_mesh_onto_itself(angle):
    can = OBJECTS[0]
    (sym,) = models_info(can)["symmetries_continuous"]
    rot = Rotation.from_rotvec(angle * np.asarray(sym["axis"])).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, np.asarray(sym["offset"]) - rot @ np.asarray(sym["offset"])
    dist, dcol = _self_map_error(can.mesh, T)
    # 72 sections of radius 35 mm: a rotated vertex is at most half a section from a vertex.
    assert dist <= 35 * np.pi / 72 + 1e-9 and dcol <= 1.0
    for asym in OBJECTS[2:]:  # cone ... hammer: no rotational symmetry about z
        d, c = _self_map_error(asym.mesh, T)
        assert d > 1.0 or c > 20, asym.name


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "ds"
    cfg = SynthConfig(
        train_images=4,
        test_images=5,
        seed=11,
        images_per_scene=3,
        camera=CameraSpec(width=320, height=240, fx=533.4, fy=533.7, cx=156.5, cy=120.6),
        scene=SceneConfig(noise_sigma=2.0, blur_prob=0.5),
    )
    generate(root, cfg, progress=False)
    return root


def test_dataset_reads_back_and_is_consistent(dataset):
    ds = BopDataset(dataset)
    assert set(ds.split_names()) >= {"train_pbr", "test"}
    assert sorted(ds.models_info) == list(range(1, 9))
    assert 2 in ds.models_info and "symmetries_discrete" in ds.models_info[2]
    assert "symmetries_continuous" in ds.models_info[1]
    for split in ("train_pbr", "test"):
        assert ds.split(split).scene_ids == [0, 1]
    fracts = check_images(dataset, {"train_pbr": 4, "test": 5}, 320, 240)
    assert min(fracts) < 0.9 and max(fracts) == 1.0  # occlusions happen


def test_deterministic_for_a_seed_independent_of_workers(dataset, tmp_path):
    cfg = SynthConfig(
        train_images=2,
        test_images=2,
        seed=11,
        images_per_scene=3,
        workers=2,
        camera=CameraSpec(width=320, height=240, fx=533.4, fy=533.7, cx=156.5, cy=120.6),
        scene=SceneConfig(noise_sigma=2.0, blur_prob=0.5),
    )
    generate(tmp_path, cfg, progress=False)
    a, b = BopDataset(dataset), BopDataset(tmp_path)
    for split in ("train_pbr", "test"):
        for im in (0, 1):
            np.testing.assert_array_equal(a.split(split).rgb(0, im), b.split(split).rgb(0, im))
            np.testing.assert_array_equal(a.split(split).depth(0, im), b.split(split).depth(0, im))
            ga, gb = a.split(split).gts(0, im), b.split(split).gts(0, im)
            assert [g["obj_id"] for g in ga] == [g["obj_id"] for g in gb]
            np.testing.assert_array_equal(np.stack([g["t"] for g in ga]), np.stack([g["t"] for g in gb]))
    # Train and test draw from different streams.
    assert not np.array_equal(a.split("train_pbr").rgb(0, 0), a.split("test").rgb(0, 0))


def test_cli_synth_writes_a_dataset_and_rejects_bad_arguments(tmp_path, capsys):
    bg = tmp_path / "bg"
    bg.mkdir()
    cv2.imwrite(str(bg / "a.png"), np.full((50, 70, 3), 90, np.uint8))
    rc = cli_main(
        [
            "synth",
            "--out",
            str(tmp_path / "d"),
            "--train-images",
            "1",
            "--test-images",
            "1",
            "--workers",
            "1",
            "--objects",
            "3",
            "--width",
            "160",
            "--height",
            "120",
            "--backgrounds",
            str(bg),
            "--no-progress",
        ]
    )
    assert rc == 0
    ds = BopDataset(tmp_path / "d")
    assert sorted(ds.models_info) == [1, 2, 3]
    rgb = ds.split("test").rgb(0, 0)
    mask = np.zeros(rgb.shape[:2], bool)
    for g in ds.split("test").gts(0, 0):
        mask |= ds.split("test").mask_visib(0, 0, g["gt_idx"])
    assert (rgb[~mask] == 90).all()  # background from the folder
    assert cli_main(["synth", "--out", str(tmp_path / "e"), "--objects", "9"]) == 2
    assert "objects" in capsys.readouterr().err
    assert cli_main(["synth", "--out", str(tmp_path / "f"), "--backgrounds", str(tmp_path / "none")]) == 2
    # object subset, tabletop poses and a depth range from the command line
    args = ["synth", "--out", str(tmp_path / "g"), "--train-images", "0", "--test-images", "3"]
    args += ["--workers", "1", "--width", "160", "--height", "120", "--no-progress"]
    args += ["--object-ids", "2,6-7", "--rotations", "tabletop", "--rest-poses", "1", "--depth", "500-700"]
    assert cli_main(args) == 0
    ds = BopDataset(tmp_path / "g")
    assert sorted(ds.models_info) == [2, 6, 7]
    split = ds.split("test")
    tz = np.concatenate([split.gt_arrays(s, i)["t"][:, 2] for s, i in split.image_ids])
    assert tz.min() >= 500 and tz.max() <= 700
    with pytest.raises(SystemExit) as exc:  # argparse usage error
        cli_main(["synth", "--out", str(tmp_path / "h"), "--depth", "700-500"])
    assert exc.value.code == 2
    assert "--depth" in capsys.readouterr().err


def test_tabletop_rotations_rest_on_a_plane_seen_from_the_elevation_range():
    """Every tabletop rotation maps one of the object's resting 'up' directions onto the
    table normal seen by a camera at an elevation inside the configured range."""
    from sempose.synth.scenes import stable_poses, tabletop_rotations

    crate, mug = OBJECTS[1], OBJECTS[6]
    poses = [stable_poses(crate.mesh), stable_poses(mug.mesh)]
    for sp in poses:
        assert sp.rotations.shape[1:] == (3, 3) and abs(sp.probabilities.sum() - 1) < 1e-9
        np.testing.assert_allclose(
            sp.rotations @ sp.rotations.transpose(0, 2, 1),
            np.eye(3)[None].repeat(len(sp.rotations), 0),
            atol=1e-9,
        )
    # a box rests on one of its faces: each rest pose's up direction is a ± box axis
    ups = poses[0].rotations.transpose(0, 2, 1) @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(np.abs(ups).max(axis=1), 1.0, atol=1e-6)
    cfg = SceneConfig(rotations="tabletop", elevation_deg=(40.0, 60.0), roll_deg=0.0, tilt_deg=0.0)
    rng = np.random.default_rng(5)
    yaws = []
    for _ in range(40):
        R = tabletop_rotations(rng, poses, cfg)
        assert R.shape == (2, 3, 3)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
        # the table normal in the camera frame is the same for both objects (one camera per image)
        normals = []
        for k, sp in enumerate(poses):
            up_model = sp.rotations.transpose(0, 2, 1) @ np.array([0.0, 0.0, 1.0])  # (M, 3)
            cand = R[k] @ up_model.T  # candidate normals in the camera frame
            normals.append(cand.T)
        # some rest pose of each object agrees on one normal n = (0, -cos e, -sin e), e in range
        # (the opposite normal can agree too: both objects have an upside-down rest pose)
        d = np.linalg.norm(normals[0][:, None] - normals[1][None], axis=2)
        common = normals[0][np.nonzero(d < 1e-6)[0]]
        ok = (np.abs(common[:, 0]) < 1e-9) & (common[:, 1] < 0) & (common[:, 2] < 0)
        assert ok.any()
        elev = np.degrees(np.arctan2(-common[ok, 2], -common[ok, 1]))
        assert ((elev >= 40.0 - 1e-6) & (elev <= 60.0 + 1e-6)).any()
        yaws.append(Rotation.from_matrix(R[0]).as_rotvec())
    # the yaw is not constant
    assert np.ptp(np.array(yaws), axis=0).max() > 1.0
    # most_probable(n): the n largest probabilities, renormalised, with their rotations
    sp = poses[1]
    top = sp.most_probable(2)
    order = np.argsort(-sp.probabilities, kind="stable")[:2]
    np.testing.assert_allclose(top.probabilities, sp.probabilities[order] / sp.probabilities[order].sum())
    np.testing.assert_array_equal(top.rotations, sp.rotations[order])
    assert sp.most_probable(None) is sp and sp.most_probable(99) is sp
    with pytest.raises(Exception, match="rest_poses"):
        SceneConfig(rest_poses=0).check()


def test_tabletop_dataset_and_object_subset(tmp_path):
    cfg = SynthConfig(
        train_images=2,
        test_images=1,
        seed=3,
        object_ids=(2, 7),
        camera=CameraSpec(width=160, height=120, fx=266.7, fy=266.9, cx=78.2, cy=60.3),
        scene=SceneConfig(min_objects=2, max_objects=3, min_depth=400, max_depth=700, rotations="tabletop"),
    )
    generate(tmp_path, cfg, progress=False)
    ds = BopDataset(tmp_path)
    assert sorted(ds.models_info) == [2, 7]
    ids = {g["obj_id"] for im in (0, 1) for g in ds.split("train_pbr").gts(0, im)}
    assert ids <= {2, 7} and ids
    with pytest.raises(Exception, match="object_ids"):
        SynthConfig(object_ids=(2, 2)).check()
    with pytest.raises(Exception, match="rotations"):
        SceneConfig(rotations="upside-down").check()


def test_border_margin_keeps_projected_objects_inside_the_image():
    """``border_margin = m``: every projected centre is at least ``m · f · r / z`` px from the
    border (or at the image centre line where the image is too small); 0 keeps the old draws."""
    from sempose.synth.scenes import sample_poses

    camera = CameraSpec(320, 240, 533.0, 533.0, 160.0, 120.0)
    radii = np.array([70.0, 95.0, 116.0, 60.0])
    for margin in (0.0, 1.0):
        cfg = SceneConfig(min_depth=400.0, max_depth=900.0, spread=0.3, border_margin=margin)
        rng = np.random.default_rng(3)
        near_border = 0
        for _ in range(30):
            _, t, _ = sample_poses(rng, radii, camera, cfg)
            uv = (camera.K @ t.T).T
            uv = uv[:, :2] / uv[:, 2:]
            need = margin * 533.0 * radii / t[:, 2]
            room = np.minimum.reduce([uv[:, 0], 320 - uv[:, 0], uv[:, 1], 240 - uv[:, 1]])
            centred = (np.abs(uv[:, 0] - 160) < 1e-6) | (np.abs(uv[:, 1] - 120) < 1e-6)
            assert np.all((room >= need - 1e-6) | centred)
            near_border += int(np.sum((room < 533.0 * radii / t[:, 2] - 1e-3) & ~centred))
        # without a margin, objects do get closer to the border than their projected radius
        assert (near_border > 0) == (margin == 0.0)
    with pytest.raises(Exception, match="border_margin"):
        SceneConfig(border_margin=-1.0).check()


def test_spread_sets_the_std_of_the_projected_centres_around_the_cluster_centre():
    """``spread = s``: the projected centres of one image scatter around its cluster centre with
    std ``s · width`` (tiny radii: no redraw for interpenetration, no border clipping at these
    spreads); ``sempose synth --spread`` passes it on, and ``s <= 0`` is refused."""
    from sempose.synth.scenes import sample_poses

    camera = CameraSpec(320, 240, 533.0, 533.0, 160.0, 120.0)
    radii = np.full(6, 0.01)
    for spread in (0.03, 0.08):
        cfg = SceneConfig(min_depth=400.0, max_depth=900.0, spread=spread)
        rng = np.random.default_rng(11)
        dev = []
        for _ in range(150):
            _, t, _ = sample_poses(rng, radii, camera, cfg)
            uv = (camera.K @ t.T).T
            uv = uv[:, :2] / uv[:, 2:]
            # deviations from the image's own mean, rescaled to unbiased (n / (n - 1))
            dev.append((uv - uv.mean(axis=0)) * np.sqrt(len(uv) / (len(uv) - 1)))
        std = np.concatenate(dev).std()
        assert std == pytest.approx(spread * 320, rel=0.1)
    with pytest.raises(Exception, match="spread"):
        SceneConfig(spread=0.0).check()


def test_cli_synth_passes_the_spread_on(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:  # refused by argparse at parse time
        cli_main(["synth", "--out", str(tmp_path / "d"), "--train-images", "1", "--test-images", "0",
                  "--spread", "-0.5", "--no-progress"])  # fmt: skip
    assert exc.value.code == 2
    assert "spread" in capsys.readouterr().err
    assert not (tmp_path / "d" / "train_pbr").exists()
