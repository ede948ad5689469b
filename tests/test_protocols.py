"""``sempose eval --protocol bop19|ycbv-posecnn|lmo`` presets and ``sempose targets``
(docs/design.md, "Metrics and protocols"): settings of each preset, its headline numbers,
keyframe-list conversion."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sempose.cli import main
from sempose.data.results import Results, write_results
from sempose.errors import DatasetError
from sempose.evaluation import POSECNN_YCBV_SYMMETRIC, evaluate, read_image_list
from support.bop_data import make_dataset


@pytest.fixture
def tiny(tmp_path):
    ds = make_dataset(tmp_path / "ds", n_objects=3, n_scenes=2, n_images=3, write_images=False)
    recs = [
        {
            "scene_id": s,
            "im_id": im,
            "obj_id": g["obj_id"],
            "score": 0.5,
            "R": g["R"],
            "t": g["t"] + [1.0, 0, 0],
        }
        for (s, im), gts in sorted(ds.gt.items())
        for g in gts
    ]
    return ds, write_results(tmp_path / "m_tiny-test.csv", Results.from_records(recs))


def test_keyframe_list_to_targets(tiny, tmp_path, capsys):
    ds, _ = tiny
    kf = tmp_path / "keyframe.txt"
    kf.write_text("0001/000000\n# a comment\n\n0002/000004\n0001/000000\n")
    out = tmp_path / "t.json"
    assert main(["targets", "--dataset-root", str(ds.root), "--images", str(kf), "--out", str(out)]) == 0
    got = json.loads(out.read_text())
    ref = []
    for key in ((1, 0), (2, 4)):
        objs = [g["obj_id"] for g in ds.gt[key]]  # PoseCNN rule: every GT instance
        ref += [
            {"scene_id": key[0], "im_id": key[1], "obj_id": o, "inst_count": objs.count(o)}
            for o in sorted(set(objs))
        ]
    assert got == ref
    assert any(t["inst_count"] == 2 for t in got)
    assert "wrote" in capsys.readouterr().out
    # BOP's visibility rule on request
    assert (
        main(
            [
                "targets",
                "--dataset-root",
                str(ds.root),
                "--images",
                str(kf),
                "--out",
                str(out),
                "--visib-gt-min",
                "0.1",
                "--overwrite",
            ]
        )
        == 0
    )
    low = json.loads(out.read_text())
    assert sum(t["inst_count"] for t in low) == sum(
        1 for key in ((1, 0), (2, 4)) for g in ds.gt[key] if g["visib_fract"] >= 0.1
    )
    # other formats
    kf.write_text("1 2\n2,4\nds/test/000001/rgb/000000.png\n")
    assert [(s, i) for s, i, _ in read_image_list(kf)] == [(1, 2), (2, 4), (1, 0)]
    # errors name the file and line
    kf.write_text("0001/000000\n0001-000002\n")
    with pytest.raises(DatasetError, match=r"keyframe.txt:2: expected an image"):
        read_image_list(kf)
    kf.write_text("0001/000000\n0009/000002\n")
    assert main(["targets", "--dataset-root", str(ds.root), "--images", str(kf), "--out", str(out)]) == 2
    assert "keyframe.txt:2: image (scene_id=9, im_id=2) is not in split 'test'" in capsys.readouterr().err


def test_presets(tiny, tmp_path):
    ds, path = tiny
    b = evaluate(ds.root, path, protocol="bop19").metrics
    assert b["protocol_summary"]["ar_mssd"] == b["overall"]["ar_mssd"]
    assert b["protocol_summary"]["ar_vsd"] is None and b["protocol_summary"]["ar"] is None  # no depth
    assert "not computed" in b["thresholds"]["vsd"]["note"]
    assert b["thresholds"]["visib_gt_min"] == -1.0  # bop_toolkit: the targets file decides
    y = evaluate(ds.root, path, protocol="ycbv-posecnn").metrics
    assert y["symmetric_obj_ids"] == list(POSECNN_YCBV_SYMMETRIC)
    assert y["thresholds"]["visib_gt_min"] == 0.0
    ys = y["protocol_summary"]
    assert ys["mean_auc_adds_vocap"] == pytest.approx(y["mean_over_objects"]["auc_adds_vocap"])
    assert set(ys["per_object"]) == set(y["per_object"])
    m = evaluate(ds.root, path, protocol="lmo").metrics
    assert m["protocol_summary"]["mean_add_or_adds_recall_0.1d"] == pytest.approx(
        np.mean([v["add_or_adds_recall_0.1d"] for v in m["per_object"].values()])
    )
    assert m["symmetric_source"] == "models_info symmetries"
    # bop19 needs the targets file
    (ds.root / "test_targets_bop19.json").unlink()
    with pytest.raises(DatasetError, match=r"test_targets_bop19.json: file not found; protocol 'bop19'"):
        evaluate(ds.root, path, protocol="bop19")


def test_cli_protocol_and_rot_tol(tiny, tmp_path, capsys):
    ds, path = tiny
    out = tmp_path / "e"
    args = [
        "eval",
        "--dataset-root",
        str(ds.root),
        "--results",
        str(path),
        "--out",
        str(out),
        "--no-progress",
        "--no-plots",
    ]
    assert main([*args, "--protocol", "lmo"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["protocol"] == "lmo" and m["rotation_tolerance"] == 0.1
    assert main([*args, "--rot-tol", "0.9"]) == 2
    assert "--rot-tol" in capsys.readouterr().err
