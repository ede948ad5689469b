"""The README's real-data commands ("## Evaluating on YCB-V / LM-O"), extracted from README.md and
run as written on generated datasets with the real files' quirks (:mod:`real_layout`):
preprocess -> train a few steps -> (targets) -> predict -> eval under each protocol. Only the
training is shrunk, by ``--set`` (TRAIN_SET). Bad files name the file."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest

from sempose.cli import main
from support.real_layout import make_real_layout
from support.tiny import narrow, set_args

REPO = Path(__file__).resolve().parents[1]
HEADING = "## Evaluating on YCB-V / LM-O"
# Sizes, steps and the device only (as the README says): augmentation, validation scene and the
# rest of configs/lmo.yaml and configs/ycbv.yaml run as written.
TRAIN_SET = [
    "model=sempose-r18-cpu",
    "model_overrides.input_size=[128,96]",
    "model_overrides.backbone.weights=null",
    "model_overrides.backbone.width=0.25",
    *set_args(narrow(neck={"levels": 3})),
    "schedule.iterations=2",
    "schedule.batch_size=2",
    "schedule.device=cpu",
    "schedule.threads=1",
    "schedule.amp=none",
    "schedule.log_every=1",
    "schedule.val_every=0",
    "schedule.ckpt_every=0",
    "data.num_workers=0",
    "data.epoch_size=4",
    "data.val.max_images=2",
    "data.val.batch_size=2",
]


def readme_commands(dataset: str) -> list[list[str]]:
    """The ``sempose ...`` commands of the README section that name ``/data/bop/<dataset>``."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    sections = []
    for mt in re.finditer(re.escape(HEADING) + r"\n", text):  # every section of that heading
        end = text.find("\n## ", mt.end())
        sections.append(text[mt.end() : end if end > 0 else None])
    cmds = []
    for block in re.findall(r"```bash\n(.*?)```", "\n".join(sections), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("sempose ") and f"/data/bop/{dataset}" in line:
                cmds.append(shlex.split(line)[1:])
    return cmds


def _run(argv: list[str], root: Path, tmp: Path) -> int:
    def fix(a: str) -> str:
        a = a.replace("/data/bop/", f"{root.parent}/").replace("/data/VOCdevkit/", f"{tmp}/VOCdevkit/")
        if a.startswith("runs/"):
            a = str(tmp / a)
        if a.startswith("configs/"):
            a = str(REPO / a)
        return a

    argv = [fix(a) for a in argv]
    if argv[0] == "train":
        for kv in TRAIN_SET:
            argv += ["--set", kv]
    if argv[0] in ("preprocess", "train", "predict", "eval"):
        argv.append("--no-progress")
    if argv[0] == "predict":
        argv.append("--no-overlays")
    return main(argv)


# slow: preprocess -> train -> predict -> eval under each protocol, per dataset
@pytest.mark.slow
@pytest.mark.parametrize("dataset", ["lmo", "ycbv"])
def test_readme_commands_run_on_a_real_layout(tmp_path, dataset, capsys):
    cmds = readme_commands(dataset)
    names = [c[0] for c in cmds]
    assert names.count("eval") >= 2 and "train" in names and "predict" in names, names
    data = tmp_path / "data"
    rl = make_real_layout(data / dataset, dataset)
    if dataset == "ycbv":
        (data / dataset / "keyframe.txt").write_text(rl.keyframe.read_text())
    voc = tmp_path / "VOCdevkit" / "VOC2012" / "JPEGImages"  # the README's background photos
    voc.mkdir(parents=True)
    for k in range(3):
        photo = np.random.default_rng(k).integers(0, 255, (60 + 10 * k, 80, 3), dtype=np.uint8)
        assert cv2.imwrite(str(voc / f"2008_00000{k}.jpg"), photo)
    for argv in cmds:
        rc = _run(argv, rl.root, tmp_path)
        assert rc == 0, (argv, capsys.readouterr().err[-2000:])
    runs = tmp_path / "runs" / dataset
    assert (runs / "latest.pt").is_file()
    csv = runs / "pred" / f"sempose_{dataset}-test.csv"
    assert csv.is_file()
    protocols = {"lmo": ("lmo", "bop19"), "ycbv": ("posecnn", "bop19")}[dataset]
    for p in protocols:
        m = json.loads((runs / f"eval-{p}" / "metrics.json").read_text())
        assert m["protocol_summary"]["protocol"] in ("lmo", "bop19", "ycbv-posecnn")
        assert m["counts"]["targets"] > 0 and m["rotation_tolerance"] == 0.1
        if p == "bop19":
            assert m["protocol_summary"]["ar_vsd"] is not None  # depth present: VSD computed
            assert any(
                t["inst_count"] > 1 for t in json.loads((rl.root / "test_targets_bop19.json").read_text())
            )
        if p == "posecnn":
            assert m["symmetric_obj_ids"] == [13, 16, 19, 20, 21]
            assert m["targets_source"].endswith("test_targets_keyframe.json")
            n_kf = len(rl.keyframe.read_text().split())
            assert len({(t[0], t[1]) for t in _targets(rl.root / "test_targets_keyframe.json")}) == n_kf
    if dataset == "lmo":
        # a truncated PNG names the file
        bad = rl.root / "test" / "000002" / "rgb" / "000004.png"
        bad.write_bytes(bad.read_bytes()[:120])
        rc = main(
            ["predict", "--checkpoint", str(runs / "latest.pt"), "--dataset-root", str(rl.root),
             "--split", "test", "--out", str(tmp_path / "p2"), "--no-progress", "--no-overlays"]
        )  # fmt: skip
        assert rc != 0 and "000004.png" in capsys.readouterr().err


def _targets(path: Path) -> list[tuple[int, int, int]]:
    return [(t["scene_id"], t["im_id"], t["obj_id"]) for t in json.loads(path.read_text())]


def test_bad_files_name_the_file(tmp_path, capsys):
    csv = tmp_path / "m_lmo-test.csv"
    csv.write_text("scene_id,im_id,obj_id,score,R,t,time\n")
    args = ["eval", "--results", str(csv), "--no-progress", "--no-plots", "--out", str(tmp_path / "e")]
    rl = make_real_layout(tmp_path / "a" / "lmo", "lmo", n_test=2)
    gt = rl.root / "test" / "000002" / "scene_gt.json"
    raw = json.loads(gt.read_text())
    raw["1"][0]["obj_id"] = 3  # not an LM-O object
    gt.write_text(json.dumps(raw))
    assert main([*args, "--dataset-root", str(rl.root), "--protocol", "lmo"]) == 2
    assert f"{gt}: image 1 gt 0: obj_id 3 is not in" in capsys.readouterr().err
    rl = make_real_layout(tmp_path / "b" / "lmo", "lmo", n_test=2)
    cam = rl.root / "test" / "000002" / "scene_camera.json"
    cam.unlink()
    assert main([*args, "--dataset-root", str(rl.root)]) == 2
    assert f"{cam}: file not found" in capsys.readouterr().err
    jpg = rl.root / "train_pbr" / "000000" / "rgb" / "000001.jpg"
    jpg.write_bytes(jpg.read_bytes()[:200])
    assert main(["preprocess", "--dataset-root", str(rl.root), "--split", "train_pbr", "--no-progress"]) == 2
    assert f"{jpg}: cannot decode image" in capsys.readouterr().err
