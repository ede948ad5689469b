"""The one output policy of every command (sempose.outputs): inputs are never replaced, a non-empty
folder that is not the command's is refused unless --overwrite, --overwrite deletes only what the
command wrote there (its manifest), nothing is written through a symlink, and two commands never
write into one folder at once."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from sempose.cli import main
from sempose.errors import InvalidInputError
from support.tiny import make_tiny_synth
from support.tiny import tiny_train_config as tiny_cfg


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return make_tiny_synth(tmp_path_factory.mktemp("outputs") / "tiny", train_images=2, test_images=2)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, tiny) -> Path:
    """A checkpoint of a 2-step `sempose train` run on ``tiny``."""
    base = tmp_path_factory.mktemp("outputs_run")
    (base / "c.yaml").write_text(yaml.safe_dump(tiny_cfg(tiny)))
    assert main(["train", "--config", str(base / "c.yaml"), "--out", str(base / "run"), "--no-progress"]) == 0
    return base / "run" / "latest.pt"


def _synth(out: Path, *extra: str) -> int:
    args = ["synth", "--out", str(out), "--train-images", "1", "--test-images", "2", "--workers", "1"]
    args += ["--width", "96", "--height", "72", "--images-per-scene", "1", "--objects", "2", "--no-progress"]
    return main([*args, *extra])


# -- files: never an input, never an existing file without --overwrite ------------------------------


def test_export_out_equal_to_its_checkpoint_is_refused(checkpoint, tmp_path, capsys) -> None:
    ck = tmp_path / "model.pt"
    ck.write_bytes(checkpoint.read_bytes())
    for extra in ([], ["--overwrite"]):
        assert main(["export", "--checkpoint", str(ck), "--out", str(ck), *extra]) == 2
        assert "is the input --checkpoint" in capsys.readouterr().err
    assert ck.read_bytes() == checkpoint.read_bytes()


def test_targets_out_never_replaces_its_image_list_nor_the_dataset_targets(tiny, tmp_path, capsys) -> None:
    images = tmp_path / "keyframes.txt"
    images.write_text("0/0\n")
    base = ["targets", "--dataset-root", str(tiny), "--split", "test", "--images", str(images)]
    assert main([*base, "--out", str(images), "--overwrite"]) == 2
    assert "is the input --images" in capsys.readouterr().err
    assert images.read_text() == "0/0\n"
    bop19 = tiny / "test_targets_bop19.json"
    before = bop19.read_bytes()
    assert main([*base, "--out", str(bop19)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert bop19.read_bytes() == before
    out = tmp_path / "t.json"
    assert main([*base, "--out", str(out)]) == 0 and json.loads(out.read_text())


def test_viz_labels_out_onto_a_dataset_image_is_refused(tiny, capsys) -> None:
    image = tiny / "test" / "000000" / "rgb" / "000000.png"
    before = image.read_bytes()
    argv = [
        "viz-labels",
        "--dataset-root",
        str(tiny),
        "--split",
        "test",
        "--image",
        "0/0",
        "--out",
        str(image),
    ]
    for extra in ([], ["--overwrite"]):
        assert main([*argv, *extra]) == 2
        assert "inside the input --split" in capsys.readouterr().err
    assert image.read_bytes() == before


def test_check_output_file_refuses_a_symlink_and_a_folder(tmp_path) -> None:
    from sempose.outputs import check_output_file

    (tmp_path / "real.png").write_bytes(b"x")
    os.symlink(tmp_path / "real.png", tmp_path / "link.png")
    with pytest.raises(InvalidInputError, match="symlink"):
        check_output_file(tmp_path / "link.png", overwrite=True)
    with pytest.raises(InvalidInputError, match="is a folder"):
        check_output_file(tmp_path, overwrite=True)


# -- folders: the manifest --------------------------------------------------------------------------


def test_overwrite_deletes_only_what_the_command_wrote(tmp_path) -> None:
    from sempose.outputs import LOCK, MANIFEST, claim

    out = tmp_path / "out"
    with claim(out, "predict"):
        (out / "json").mkdir()
        (out / "json" / "a.json").write_text("{}")
        (out / "r.csv").write_text("x")
    listed = json.loads((out / MANIFEST).read_text())
    assert listed["files"] == ["json/a.json", "r.csv"] and listed["dirs"] == ["json"]
    (out / "json" / "mine.txt").write_text("user")
    (out / "notes.txt").write_text("user")
    with pytest.raises(InvalidInputError, match="--overwrite"):
        with claim(out, "predict"):
            pass
    with claim(out, "predict", overwrite=True):
        assert sorted(p.name for p in out.rglob("*") if p.name not in (MANIFEST, LOCK)) == [
            "json",
            "mine.txt",
            "notes.txt",
        ]


def test_a_folder_that_is_not_ours_keeps_its_entries_even_with_overwrite(tmp_path) -> None:
    from sempose.outputs import claim

    out = tmp_path / "out"
    (out / "json").mkdir(parents=True)
    (out / "json" / "x.json").write_text("user")
    with pytest.raises(InvalidInputError, match="is not empty"):
        with claim(out, "predict", names=("json",)):
            pass
    with pytest.raises(InvalidInputError, match="was not written by sempose predict"):
        with claim(out, "predict", overwrite=True, names=("json",)):
            pass
    assert (out / "json" / "x.json").read_text() == "user"


def test_a_second_writer_is_refused_while_the_first_holds_the_folder(tmp_path) -> None:
    from sempose.outputs import claim

    out = tmp_path / "out"
    with claim(out, "train"):
        with pytest.raises(InvalidInputError, match="another sempose command writes there now"):
            with claim(out, "train", reuse=True):
                pass
    with claim(out, "train", reuse=True):  # free again
        pass


# -- the commands ---------------------------------------------------------------------------------


def test_two_trainings_into_one_out_are_refused_while_one_runs(tiny, tmp_path, capsys) -> None:
    from sempose.outputs import claim

    (tmp_path / "c.yaml").write_text(yaml.safe_dump(tiny_cfg(tiny, iterations=1)))
    out = tmp_path / "run"
    argv = ["train", "--config", str(tmp_path / "c.yaml"), "--out", str(out), "--no-progress"]
    with claim(out, "train"):  # a run in progress there
        assert main(argv) == 2
        assert "another sempose command writes there now" in capsys.readouterr().err
    assert not (out / "metrics.jsonl").exists()


def test_synth_overwrite_keeps_user_files_in_the_datasets_folders(tmp_path, capsys) -> None:
    out = tmp_path / "d"
    assert _synth(out) == 0
    user = [
        out / "models" / "notes.txt",
        out / "test" / "README",
        out / "cache" / "mine.bin",
        out / "val" / "x",
    ]
    for p in user:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("user")
    old_scene = out / "test" / "000001"
    assert old_scene.is_dir()
    assert _synth(out, "--test-images", "1", "--overwrite") == 0
    assert all(p.read_text() == "user" for p in user)
    assert not old_scene.exists()  # the old dataset's scene is gone: nothing stale


def test_synth_split_names_of_dataset_entries_are_refused(tmp_path, capsys) -> None:
    for name in ("models", "cache", "models_eval"):
        assert _synth(tmp_path / name, "--train-split", name) == 2
        assert "the name of a dataset entry" in capsys.readouterr().err
        assert not (tmp_path / name).exists()


def test_demo_refuses_a_folder_it_did_not_write_and_symlinks(tmp_path, capsys) -> None:
    d = tmp_path / "D"
    (d / "train").mkdir(parents=True)
    (d / "train" / "mine.txt").write_text("user")
    assert main(["demo", "--out", str(d), "--no-progress"]) == 2
    assert "is not empty" in capsys.readouterr().err
    assert main(["demo", "--out", str(d), "--no-progress", "--overwrite"]) == 2
    assert "was not written by sempose demo" in capsys.readouterr().err
    assert (d / "train" / "mine.txt").read_text() == "user"
    e = tmp_path / "E"
    e.mkdir()
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", e / "train")
    assert main(["demo", "--out", str(e), "--no-progress", "--overwrite"]) == 2
    assert "symlink" in capsys.readouterr().err
    assert list((tmp_path / "elsewhere").iterdir()) == []


def test_predict_refuses_an_old_out_and_overwrite_leaves_nothing_stale(
    tiny, checkpoint, tmp_path, capsys
) -> None:
    out = tmp_path / "p"
    argv = ["predict", "--checkpoint", str(checkpoint), "--dataset-root", str(tiny), "--split", "test"]
    argv += ["--out", str(out), "--no-progress"]
    assert main(argv) == 0
    assert len(list((out / "json").iterdir())) == 2
    (out / "notes.txt").write_text("user")
    assert main([*argv, "--max-images", "1"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main([*argv, "--max-images", "1", "--overwrite"]) == 0
    assert len(list((out / "json").iterdir())) == 1  # the other image's JSON is gone
    assert len(list((out / "overlays").iterdir())) == 1
    assert (out / "notes.txt").read_text() == "user"


def test_predict_does_not_write_through_a_symlinked_json_folder(tiny, checkpoint, tmp_path, capsys) -> None:
    out = tmp_path / "p"
    out.mkdir()
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", out / "json")
    argv = ["predict", "--checkpoint", str(checkpoint), "--dataset-root", str(tiny), "--split", "test"]
    assert main([*argv, "--out", str(out), "--no-progress", "--overwrite"]) == 2
    assert "symlink" in capsys.readouterr().err
    assert list((tmp_path / "elsewhere").iterdir()) == []
