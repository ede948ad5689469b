"""What a newcomer reads first: licence, requirements, ``--help`` texts, the first errors."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from sempose.cli import main
from sempose.errors import InvalidInputError

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")


def test_licence_file_is_the_one_pyproject_names():
    licence = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["license"]["text"]
    assert licence == "Apache-2.0"
    text = (REPO / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text and "END OF TERMS" in text
    assert "Licence: Apache-2.0 ([LICENSE](LICENSE))" in README


def test_requirements_at_a_glance_and_a_cpu_torch_matching_the_constraints():
    for needle in ("Python 3.11", "rustup", "`.venv` ~6 GB", "`target/`", "a demo run ~1 GB"):
        assert needle in README, needle
    pins = dict(re.findall(r"^(torch|torchvision)==(\S+)$", (REPO / "constraints.txt").read_text(), re.M))
    cmd = re.search(r"pip install (torch==\S+ torchvision==\S+) --index-url\s+(\S+)`", README)
    assert cmd, "the CPU-only torch install is not in the README"
    assert cmd.group(1).split() == [f"torch=={pins['torch']}", f"torchvision=={pins['torchvision']}"]
    assert cmd.group(2) == "https://download.pytorch.org/whl/cpu"


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    return capsys.readouterr().out


@pytest.mark.parametrize(
    "cmd", ["synth", "preprocess", "train", "predict", "eval", "export", "info", "demo", "targets"]
)
def test_help_says_each_default_once(capsys, cmd):
    text = _help(capsys, cmd)
    opts = re.split(r"\n  (?=-)", text.split("options:", 1)[1].split("\n\n", 1)[0])
    for opt in opts:
        assert len(re.findall(r"default:", opt, re.I)) <= 1, opt


def test_export_help_names_checkpoints_that_exist():
    """The demo writes train/latest.pt only (it validates on its test split, so no best.pt); a
    best.pt comes from a run that validates on held-out training scenes (runs/synth)."""
    import sempose.commands.export as export

    doc = export.__doc__ or ""
    assert "runs/demo/train/latest.pt" in doc and "runs/demo/train/best.pt" not in doc
    assert not re.search(r"--checkpoint best\.pt", doc)


def test_missing_checkpoint_is_the_documented_error(tmp_path):
    from sempose.predict import SEMPose

    missing = tmp_path / "runs" / "latest.pt"
    with pytest.raises(InvalidInputError, match=re.escape(str(missing))):
        SEMPose.from_checkpoint(missing)
    assert "`sempose.InvalidInputError` naming the argument or file" in README


def test_validation_scenes_missing_from_a_small_dataset_say_what_to_set(tmp_path, capsys):
    from support.bop_data import make_dataset

    root = make_dataset(tmp_path / "ds", split="train_pbr").root  # scenes 1 and 2
    cfg = REPO / "configs" / "synth-cpu.yaml"
    rc = main(["train", "--config", str(cfg), "--set", f"data.root={root}", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "scenes [7] are not in" in err
    assert "(it has scenes 1, 2): hold out one of them, e.g. --set data.val.scenes=[2]" in err
