"""A hostile user's inputs: the process never dies or hangs, nonsense is refused, and every error
is one line naming the file, key or argument (never a traceback, a crash or a misleading name)."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from sempose.cli import main
from sempose.errors import ConfigError, DatasetError, InvalidInputError
from support.tiny import make_tiny_synth
from support.tiny import tiny_train_config as tiny_cfg

HEADER = "scene_id,im_id,obj_id,score,R,t,time\n"
ROW = "1,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,0.1\n"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return make_tiny_synth(tmp_path_factory.mktemp("hostile") / "tiny", train_images=2, test_images=2)


@pytest.fixture(scope="module")
def run(tmp_path_factory, tiny) -> Path:
    """A 2-step `sempose train` run on ``tiny`` (its folder)."""
    base = tmp_path_factory.mktemp("hostile_run")
    (base / "c.yaml").write_text(yaml.safe_dump(tiny_cfg(tiny)))
    assert main(["train", "--config", str(base / "c.yaml"), "--out", str(base / "run"), "--no-progress"]) == 0
    return base / "run"


def _python(code: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Runs ``code`` in a fresh interpreter (a crash there is a return code, not a dead test run)."""
    import sempose

    package = Path(sempose.__file__).resolve().parents[1]  # the sempose this test run imports
    env = {**os.environ, "PYTHONPATH": str(package) + os.pathsep + str(Path(__file__).parent)}
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        errors="backslashreplace",
        timeout=timeout,
        env=env,
    )


def _copy_dataset(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _split(root: Path, name: str = "test"):
    from sempose.data.bop import BopDataset

    return BopDataset(root).split(name)


def _edit_json(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


# -- the process dies or hangs ---------------------------------------------------------------------


def test_image_paths_that_are_not_utf8_are_read(tiny, tmp_path) -> None:
    """cv2.imread crashes on such a name: the reader, the predictor's image files and preprocess
    read bytes and decode them."""
    code = f"""
import os, shutil, sys
from pathlib import Path
base = os.fsdecode(os.fsencode({str(tmp_path)!r}) + b"/\\xff\\xfe")
root = Path(base) / "data"
shutil.copytree({str(tiny)!r}, root)
from sempose.data.bop import BopDataset
sp = BopDataset(root).split("test")
assert sp.rgb(*sp.image_ids[0]).shape[2] == 3 and sp.depth(*sp.image_ids[0]).ndim == 2
from sempose.predict import read_rgb
assert read_rgb(sp.rgb_path(*sp.image_ids[0])).ndim == 3
from sempose.cli import main
argv = ["preprocess", "--dataset-root", str(root), "--split", "test", "--workers", "1"]
sys.exit(main([*argv, "--no-progress"]))
"""
    res = _python(code, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]


def test_count_arguments_are_capped(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["preprocess", "--dataset-root", "x", "--split", "test", "--workers", "100000"])
    assert "at most 256 workers" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("key", "value", "limit"),
    [("schedule.threads", 100000, "1..1024"), ("data.num_workers", 100000, "0..256")],
)
def test_thread_and_worker_counts_of_the_config_are_capped(key, value, limit) -> None:
    from sempose.train.config import load_config

    with pytest.raises(ConfigError, match=rf"'{key}' must be in {limit}"):
        load_config(None, [f"{key}={value}"])


@pytest.mark.parametrize(
    ("call", "name"),
    [
        ("g.anchor_points(100000, 100000, 1)", "height"),
        ("g.anchor_points(2**62, 2**62, 1)", "height"),
        ("g.visibility_maps(img, box, short_edge=10**6)", "short_edge"),
        ("g.visibility_maps(img, box, num_threads=100000)", "num_threads"),
        ("g.visibility_maps(img, box, blur_ksize=10**7 + 1)", "blur_ksize"),
        ("g.assign_targets(10**6, 10**6, box, np.zeros(1, np.int64), np.eye(3)[None], "
         "np.array([[0, 0, 500.0]]), np.eye(3), strategy='center')", "height"),
    ],
)  # fmt: skip
def test_binding_sizes_have_limits(call, name) -> None:
    """Huge sizes aborted the interpreter (a failed allocation) or raised PanicException."""
    code = f"""
import numpy as np
import sempose._geom as g
img = np.zeros((8, 8, 3), np.uint8)
box = np.array([[0.0, 0.0, 4.0, 4.0]])
try:
    {call}
except g.InvalidInputError as exc:
    print(exc)
"""
    res = _python(code)
    assert res.returncode == 0 and res.stdout.startswith(f"{name}: must be an integer in"), (
        res.returncode,
        res.stdout,
        res.stderr[-500:],
    )


def test_mbd_hooks_have_size_limits() -> None:
    code = """
import numpy as np
from sempose._geom import InvalidInputError, _testing as t
img = np.zeros((4, 4, 3), np.uint8)
m = img[..., 0].astype(np.float32)
for f, args in ((t.mbd_resize_u8, (img, 10**6, 10**6)), (t.mbd_resize_f32, (m, 10**6, 10**6)),
                (t.mbd_gaussian_blur, (img, 10**7 + 1)), (t.mbd_border_seeds, (10**9, 10**9))):
    try:
        f(*args)
    except InvalidInputError as exc:
        print(exc)
"""
    res = _python(code)
    if "_testing" in res.stderr and "No module" in res.stderr:
        pytest.skip("extension built without the testing feature")
    lines = res.stdout.splitlines()
    assert res.returncode == 0 and len(lines) == 4, (res.returncode, res.stdout, res.stderr[-500:])
    assert all("must be an integer in" in ln for ln in lines)


def test_negative_sizes_name_the_argument() -> None:
    import sempose._geom as g

    with pytest.raises(InvalidInputError, match=r"anchor_points: .* got \(10, 10, -8\)"):
        g.anchor_points(10, 10, -8)
    with pytest.raises(InvalidInputError, match="num_threads: must be an integer in 0"):
        g.visibility_maps(np.zeros((8, 8, 3), np.uint8), np.zeros((0, 4)), num_threads=-1)
    with pytest.raises(InvalidInputError, match="height: must be an integer in 0"):
        g.assign_targets(-1, 10, np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros((0, 3, 3)),
                         np.zeros((0, 3)), np.eye(3), strategy="center")  # fmt: skip


def test_results_from_a_fifo_are_refused_without_blocking(tmp_path) -> None:
    from sempose.data.results import read_results

    fifo = tmp_path / "r_x-test.csv"
    os.mkfifo(fifo)
    got: list[BaseException] = []

    def read() -> None:
        try:
            read_results(fifo)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            got.append(exc)

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(20)
    if t.is_alive():  # unblock the reader, then fail
        with open(fifo, "w"):
            pass
        pytest.fail("read_results blocked on a FIFO")
    assert isinstance(got[0], DatasetError) and "not a regular file" in str(got[0])


def test_results_from_a_device_are_refused(capsys) -> None:
    from sempose.data.results import read_results

    with pytest.raises(DatasetError, match="/dev/zero: results file is not a regular file"):
        read_results("/dev/zero")


def test_results_reader_holds_about_the_file_not_13_times_it(tmp_path) -> None:
    from sempose.data.results import read_results

    p = tmp_path / "r_x-test.csv"
    from scipy.spatial.transform import Rotation

    # rows as a method writes them: full-precision numbers (repr), about 300 bytes a row
    R = Rotation.random(2000, random_state=0).as_matrix().reshape(-1, 9).tolist()
    rows = [
        f"1,{i},1,{0.1 + i * 1e-7!r},{' '.join(map(repr, R[i % 2000]))},{-12.3456789 + i!r} "
        f"{45.678901234!r} {812.3456789012!r},0.0312\n"
        for i in range(40000)
    ]
    p.write_text(HEADER + "".join(rows))
    size = p.stat().st_size
    tracemalloc.start()
    res = read_results(p)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert len(res) == 40000
    assert peak < 3 * size, f"peak {peak / size:.1f}x the file size"


# -- nonsense accepted ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("data.min_visib_fract=2", "data.min_visib_fract"),
        ("data.num_workers=-1", "data.num_workers"),
        ("schedule.threads=0", "schedule.threads"),
        ("optim.clip_grad_norm=-1", "optim.clip_grad_norm"),
        ("schedule.time_limit_min=-1", "schedule.time_limit_min"),
        ("data.augment.color_prob=2", "data.augment.color_prob"),
        ("data.augment.background_prob=-0.5", "data.augment.background_prob"),
        ("data.val.max_images=0", "data.val.max_images"),
        ("schedule.seed=-1", "schedule.seed"),
        ("data.visibility_cache=/nonexistent/cache", "data.visibility_cache"),
        ("data.epoch_size=1", "data.epoch_size"),
    ],
)
def test_nonsense_config_values_are_refused_naming_the_key(override, key) -> None:
    from sempose.train.config import load_config

    with pytest.raises(ConfigError, match=rf"config key '{key}'"):
        load_config(None, [override])


@pytest.mark.parametrize("size", [[63, 48], [64, 47], [8, 8], [2, 2]])
def test_odd_or_tiny_input_sizes_are_refused(size) -> None:
    from sempose.model.config import load_config

    with pytest.raises(ConfigError, match="config key 'input_size' must be even sides of 16"):
        load_config("sempose-r18-cpu", {"input_size": size})


def test_resume_with_another_data_root_or_config_is_refused(run, tiny, tmp_path, capsys) -> None:
    cfg = tiny_cfg(tiny)
    other = tmp_path / "other_root"
    _copy_dataset(tiny, other)
    for change in (
        {"data": {**cfg["data"], "root": str(other)}},
        {"data": {**cfg["data"], "min_visib_fract": 0.5}},
    ):
        (tmp_path / "c.yaml").write_text(yaml.safe_dump({**cfg, **change}))
        before = (run / "latest.pt").read_bytes()
        argv = ["train", "--config", str(tmp_path / "c.yaml"), "--out", str(run), "--resume", "--no-progress"]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "--resume" in err and "data." in err and err.count("\n") == 1, err
        assert (run / "latest.pt").read_bytes() == before


def test_non_ascii_digits_in_results_floats_are_refused(tmp_path) -> None:
    from sempose.data.results import read_results

    p = tmp_path / "r_x-test.csv"
    p.write_text(HEADER + ROW.replace("0.5", "\u0660.\u0665"))
    with pytest.raises(DatasetError, match=r"r_x-test.csv:2: score has the non-ASCII character"):
        read_results(p)


def test_non_ascii_digits_in_json_keys_are_refused(tiny, tmp_path) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    cam = root / "test" / "000000" / "scene_camera.json"
    data = json.loads(cam.read_text())
    data["\u0661\u0662"] = data.pop(next(iter(data)))
    cam.write_text(json.dumps(data))
    with pytest.raises(DatasetError, match="is not an integer id"):
        _split(root)


def test_non_ascii_digit_scene_folders_are_refused(tiny, tmp_path) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    (root / "test" / "000000").rename(root / "test" / "\u0660\u0660\u0660\u0660\u0660\u0660")
    with pytest.raises(DatasetError, match="scene folders are named with 6 ASCII digits"):
        _split(root)


def test_non_ascii_digits_in_viz_labels_image_are_refused(tiny, tmp_path, capsys) -> None:
    argv = ["viz-labels", "--dataset-root", str(tiny), "--split", "test", "--image", "\u0660/\u0660"]
    assert main([*argv, "--out", str(tmp_path / "x.png")]) == 2
    assert "--image: expected SCENE/IM (two integers of ASCII digits)" in capsys.readouterr().err


@pytest.mark.parametrize("value", [["1"] * 9, ["1.5", 0, 0, 0, 1, 0, 0, 0, 1]])
def test_cam_k_must_be_numbers_not_strings(tiny, tmp_path, value) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    _edit_json(root / "test" / "000000" / "scene_camera.json", lambda d: d["0"].update(cam_K=value))
    with pytest.raises(DatasetError, match="cam_K is not a list of numbers"):
        _split(root)


@pytest.mark.parametrize("value", ["2", 1.7, True])
def test_inst_count_must_be_an_integer(tiny, tmp_path, value) -> None:
    from sempose.data.bop import BopDataset

    root = _copy_dataset(tiny, tmp_path / "d")
    _edit_json(root / "test_targets_bop19.json", lambda d: d[0].update(inst_count=value))
    with pytest.raises(DatasetError, match="target 0: inst_count must be an integer"):
        BopDataset(root).targets()


def test_visib_fract_must_be_a_fraction(tiny, tmp_path) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    _edit_json(root / "test" / "000000" / "scene_gt_info.json", lambda d: d["0"][0].update(visib_fract=7.5))
    sp = _split(root)
    with pytest.raises(DatasetError, match="visib_fract must be in \\[0, 1\\], got 7.5"):
        sp.gt_arrays(*sp.image_ids[0])


def test_scene_folders_0_and_000000_are_not_read_as_one_scene(tiny, tmp_path) -> None:
    import shutil

    root = _copy_dataset(tiny, tmp_path / "d")
    shutil.copytree(root / "test" / "000000", root / "test" / "0")
    with pytest.raises(
        DatasetError, match=r"test/0: scene folders are named with 6 ASCII digits \(expected 000000\)"
    ):
        _split(root)


def test_a_checkpoint_with_nan_weights_is_refused_at_load(run, tmp_path) -> None:
    from sempose.predict import SEMPose

    ck = torch.load(run / "latest.pt", weights_only=True)
    name = next(k for k, v in ck["model"].items() if v.is_floating_point())
    ck["model"][name] = torch.full_like(ck["model"][name], float("nan"))
    torch.save(ck, tmp_path / "nan.pt")
    with pytest.raises(DatasetError, match=rf"nan.pt: model weight '{name}' holds NaN"):
        SEMPose.from_checkpoint(tmp_path / "nan.pt", device="cpu")


def test_demo_minutes_too_small_are_refused(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit):
        main(["demo", "--minutes", "0.01", "--out", str(tmp_path / "d")])
    assert "expected at least 2 minutes" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_synth_with_no_object_in_any_image_fails(tmp_path, capsys) -> None:
    argv = [
        "synth",
        "--out",
        str(tmp_path / "d"),
        "--train-images",
        "0",
        "--test-images",
        "1",
        "--objects",
        "2",
    ]
    argv += ["--width", "96", "--height", "72", "--workers", "1", "--no-progress", "--depth", "1-2"]
    assert main(argv) == 2
    assert "--depth 1-2: no object could be placed" in capsys.readouterr().err


# -- one line naming the file instead of a traceback ------------------------------------------------


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (b'{"0": {"cam_K": [1, 2, \xff]}}', "not UTF-8"),
        (b"[" * 100000 + b"]" * 100000, "nested too deeply"),
        (b'{"0": {"cam_K": [' + b"1" * 5000 + b"]}}", "invalid JSON"),
    ],
)
def test_bad_json_files_give_one_line_naming_the_file(tiny, tmp_path, content, why) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    (root / "test" / "000000" / "scene_camera.json").write_bytes(content)
    with pytest.raises(DatasetError, match=rf"000000/scene_camera.json: .*{why}"):
        _split(root)


@pytest.mark.parametrize("value", ["0.1", None, -1])
def test_depth_scale_must_be_a_positive_number(tiny, tmp_path, value) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    _edit_json(root / "test" / "000000" / "scene_camera.json", lambda d: d["0"].update(depth_scale=value))
    with pytest.raises(DatasetError, match="image 0 depth_scale must be a finite number > 0"):
        _split(root)
    _edit_json(root / "camera.json", lambda d: d.update(depth_scale=value))
    from sempose.data.bop import BopDataset

    with pytest.raises(DatasetError, match="camera.json: depth_scale must be a finite number > 0"):
        BopDataset(root).camera  # noqa: B018 - the property reads the file


def test_a_5000_digit_id_in_results_names_the_line(tmp_path) -> None:
    from sempose.data.results import read_results

    p = tmp_path / "r_x-test.csv"
    p.write_text(HEADER + ROW.replace("1,0,1,", "1,0," + "9" * 5000 + ",", 1))
    with pytest.raises(DatasetError, match=r"r_x-test.csv:2: obj_id 9{40}\.\.\. is out of range"):
        read_results(p)


def test_a_camera_file_with_a_bad_byte_names_the_file(tmp_path) -> None:
    from sempose.predict import load_camera_json

    cam = tmp_path / "camera.json"
    cam.write_bytes(b'{"fx": 500, "fy": 500, "cx": 3\xff20, "cy": 240}')
    with pytest.raises(DatasetError, match=r"camera.json: invalid JSON at line 1: not UTF-8"):
        load_camera_json(cam)


def test_a_binary_config_names_the_file(tmp_path, capsys) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe")
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "c.yaml" in err and err.count("\n") == 1, err


def test_a_full_disk_during_a_checkpoint_save_names_the_file_and_keeps_the_old_one(tmp_path) -> None:
    import contextlib

    from sempose import atomic, checkpoint

    path = tmp_path / "latest.pt"
    checkpoint.save_atomic({"format": checkpoint.FORMAT, "step": 1}, path)
    before = path.read_bytes()
    real = atomic.open_atomic

    @contextlib.contextmanager
    def full_disk(p, fsync=True):
        with real(p, fsync) as f:

            class Full:
                def write(self, data):
                    raise OSError(errno.ENOSPC, "No space left on device")

                def __getattr__(self, name):
                    return getattr(f, name)

            yield Full()

    from unittest import mock

    with mock.patch.object(atomic, "open_atomic", full_disk), pytest.raises(OSError) as info:
        checkpoint.save_atomic({"format": checkpoint.FORMAT, "step": 2, "x": torch.zeros(10000)}, path)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert path.read_bytes() == before


def test_a_checkpoint_without_model_names_the_file(run, tmp_path) -> None:
    from sempose.predict import SEMPose

    ck = torch.load(run / "latest.pt", weights_only=True)
    del ck["model"]
    torch.save(ck, tmp_path / "nomodel.pt")
    with pytest.raises(DatasetError, match="nomodel.pt: checkpoint has no 'model'"):
        SEMPose.from_checkpoint(tmp_path / "nomodel.pt", device="cpu")


def test_info_on_string_obj_ids_is_one_line(run, tmp_path, capsys) -> None:
    ck = torch.load(run / "latest.pt", weights_only=True)
    ck["obj_ids"] = ["one", "two", "three"]
    torch.save(ck, tmp_path / "s.pt")
    assert main(["info", str(tmp_path / "s.pt")]) == 2
    err = capsys.readouterr().err
    assert "s.pt: checkpoint 'obj_ids' must be a list of integers" in err and err.count("\n") == 1


def _ply(path: Path, faces: list[tuple[int, int, int]]) -> None:
    head = ["ply", "format ascii 1.0", "element vertex 3", "property float x", "property float y",
            "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices",
            "end_header"]  # fmt: skip
    body = ["0 0 0", "10 0 0", "0 10 0", *[f"3 {a} {b} {c}" for a, b, c in faces]]
    path.write_text("\n".join(head + body) + "\n")


def test_a_ply_face_index_out_of_range_names_the_file(tiny, tmp_path) -> None:
    from sempose.data.bop import BopDataset

    root = _copy_dataset(tiny, tmp_path / "d")
    _ply(root / "models" / "obj_000001.ply", [(0, 1, 7)])
    with pytest.raises(DatasetError, match="obj_000001.ply: a face refers to vertex 7, the model has 3"):
        BopDataset(root).model(1)


def test_a_mesh_without_faces_names_the_file(tiny, tmp_path) -> None:
    from sempose.data.bop import BopDataset

    root = _copy_dataset(tiny, tmp_path / "d")
    _ply(root / "models" / "obj_000001.ply", [])
    with pytest.raises(DatasetError, match="obj_000001.ply: the model has no faces"):
        BopDataset(root).mesh(1)


@pytest.mark.parametrize("content", [b"e", b"", b"\x80\x02e"])
def test_checkpoint_errors_give_a_reason(tmp_path, content) -> None:
    from sempose import checkpoint

    (tmp_path / "c.pt").write_bytes(content)
    with pytest.raises(DatasetError) as info:
        checkpoint.load(tmp_path / "c.pt")
    msg = str(info.value)
    assert "the file is damaged or not a PyTorch checkpoint (" in msg and not msg.endswith(": "), msg
    assert msg.split("(")[-1].split(":")[0].rstrip(")").endswith("Error"), msg  # the type at least


def test_a_malicious_pickle_is_refused_without_the_unsafe_advice(tmp_path) -> None:
    from sempose import checkpoint

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    torch.save({"format": checkpoint.FORMAT, "x": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(DatasetError) as info:
        checkpoint.load(tmp_path / "evil.pt")
    msg = str(info.value)
    assert "weights_only" not in msg and "trust" not in msg and "GLOBAL" in msg and "system" in msg, msg


def test_a_seven_digit_scene_folder_is_reported_as_named(tiny, tmp_path) -> None:
    root = _copy_dataset(tiny, tmp_path / "d")
    (root / "test" / "000000").rename(root / "test" / "0000005")
    with pytest.raises(DatasetError, match=r"test/0000005: scene folders are named with 6 ASCII digits"):
        _split(root)


def test_the_epoch_size_error_names_epoch_size(tiny) -> None:
    from sempose.train.config import load_config

    with pytest.raises(ConfigError, match="'data.epoch_size' must be at least schedule.batch_size"):
        load_config(None, ["data.epoch_size=2", "schedule.batch_size=4"])


def test_synth_width_error_quotes_the_width_given(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit):
        main(["synth", "--out", str(tmp_path / "d"), "--width", "100000"])
    err = capsys.readouterr().err
    assert "'100000'" in err and "300000" not in err


def test_from_checkpoint_on_a_broken_file_raises_invalid_input_naming_it(run, tmp_path) -> None:
    from sempose.predict import SEMPose

    ck = torch.load(run / "latest.pt", weights_only=True)
    ck["model_config"] = {**ck["model_config"], "neck": "not a mapping"}
    torch.save(ck, tmp_path / "broken.pt")
    with pytest.raises(InvalidInputError, match="broken.pt"):
        SEMPose.from_checkpoint(tmp_path / "broken.pt", device="cpu")
