"""A bad sample in a DataLoader worker ends the run with a message naming the scene, image and
object: it used to hang forever, because the Rust core's exception (module
``_geom``) could not be pickled back to the main process. Also a hung worker ends the run after
``data.loader_timeout_s``.

Everything runs in one subprocess under a timeout, so a regression fails instead of hanging."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from sempose.errors import DatasetError, InvalidInputError
from support.tiny import tiny_train_config

# far above the ~20 s CPU this takes; only a hang gets here (SEMPOSE_TEST_GUARD_S: to prove the test
# on a build that hangs without waiting 5 minutes)
GUARD_S = float(os.environ.get("SEMPOSE_TEST_GUARD_S", "900"))


def test_rust_errors_pickle_as_the_package_error() -> None:
    from sempose import _geom
    from sempose.labels import assign_targets

    assert InvalidInputError is _geom.InvalidInputError and InvalidInputError.__module__ == "sempose._geom"
    eye = np.eye(3)[None]
    K0 = np.zeros((3, 3))  # a camera matrix of zeros, as in a broken scene_camera.json
    with pytest.raises(InvalidInputError) as info:
        assign_targets(
            (48, 64), [[10.0, 10.0, 30.0, 30.0]], [0], eye, [[0.0, 0.0, 500.0]], K0, strategy="center"
        )
    back = pickle.loads(pickle.dumps(info.value))
    assert type(back) is InvalidInputError and str(back) == str(info.value)
    assert type(pickle.loads(pickle.dumps(DatasetError("x")))) is DatasetError


def _corrupt(root: Path, case: str) -> None:
    scene = root / "train_pbr" / "000000"
    if case == "negative_box":
        p = scene / "scene_gt_info.json"
        d = json.loads(p.read_text())
        for recs in d.values():
            recs[0]["bbox_obj"] = [40, 30, -12, -9]
    elif case == "zero_K":
        p = scene / "scene_camera.json"
        d = json.loads(p.read_text())
        for cam in d.values():
            cam["cam_K"] = [0.0] * 9
    elif case == "behind_camera":
        p = scene / "scene_gt.json"
        d = json.loads(p.read_text())
        for recs in d.values():
            recs[0]["cam_t_m2c"][2] = -abs(recs[0]["cam_t_m2c"][2])
    else:
        raise AssertionError(case)
    p.write_text(json.dumps(d))


SCRIPT = textwrap.dedent(
    """
    import json, sys
    import torch
    from sempose.cli import main
    from support.toy_training import HangingData, toy_config, toy_trainer

    for name, cfg in json.loads(sys.argv[1]):
        rc = main(["train", "--config", cfg, "--out", cfg + ".run", "--no-progress"])
        print("RESULT", json.dumps([name, rc]), flush=True)
    cfg = toy_config(threads=1)
    cfg.data.num_workers = 1
    cfg.data.loader_timeout_s = 3.0
    try:
        toy_trainer(cfg, sys.argv[2], data=HangingData()).fit()
        print("RESULT", json.dumps(["hang", "finished"]), flush=True)
    except Exception as exc:
        print("RESULT", json.dumps(["hang", type(exc).__name__ + ": " + str(exc)]), flush=True)
    """
)


# slow: a subprocess that starts four spawned loader workers (each imports torch)
@pytest.mark.slow
def test_bad_sample_in_a_worker_ends_the_run_naming_scene_image_object(tiny_synth, tmp_path) -> None:
    base = tiny_synth
    cases = ["negative_box", "zero_K", "behind_camera"]
    runs = []
    for case in cases:
        root = tmp_path / case
        shutil.copytree(base, root)
        _corrupt(root, case)
        d = tiny_train_config(root, iterations=1, batch_size=1, threads=1)
        d["data"]["num_workers"] = 1  # the shipped configs use workers: the error must cross
        d["data"]["val"]["split"] = None
        cfg = tmp_path / f"{case}.yaml"
        cfg.write_text(yaml.safe_dump(d))
        runs.append([case, str(cfg)])
    tests_dir = Path(__file__).resolve().parent
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, json.dumps(runs), str(tmp_path / "hang")],
        capture_output=True,
        text=True,
        timeout=GUARD_S,  # a regression hangs here and fails with TimeoutExpired
        cwd=tests_dir,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(tests_dir), os.environ.get("PYTHONPATH", "")])},
    )
    results = dict(
        json.loads(ln[len("RESULT ") :]) for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")
    )
    assert set(results) == {*cases, "hang"}, proc.stdout + proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("sempose train: error:")]
    assert len(errors) == 3 and all(results[c] == 2 for c in cases), proc.stderr
    assert "PicklingError" not in proc.stderr and "Traceback" not in proc.stderr
    by_case = dict(zip(cases, errors, strict=True))
    for err in errors:
        assert "train_pbr: scene 0 image " in err, err  # the scene and the image
    assert "cam_K" in by_case["zero_K"] and "scene_camera.json" in by_case["zero_K"]
    assert "bbox_obj" in by_case["negative_box"] and "negative size" in by_case["negative_box"]
    assert "z = -" in by_case["behind_camera"] and "scene_gt.json" in by_case["behind_camera"]
    for case in ("negative_box", "behind_camera"):
        assert "object " in by_case[case] and "(gt 0)" in by_case[case]  # ... and the object
    assert results["hang"].startswith("DatasetError: no batch from the data loader workers within")
    assert "loader_timeout_s = 3 s" in results["hang"]
