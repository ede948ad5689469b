"""Every ``sempose`` command in the README's bash blocks runs, in order, with tiny sizes.

The commands are taken from the README itself, so none can drift from the CLI. Sizes, steps and
the demo's paths are substituted (:data:`SUBSTITUTIONS`, :func:`tiny`); everything else runs as
written. Commands under the headings of :data:`ELSEWHERE` need real BOP data or long runs: they
are exercised by other test files, which must name the heading.
"""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

from sempose.cli import main
from support.tiny import NARROW, set_args

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: README heading -> the test file that exercises the commands under it (named there).
ELSEWHERE = {
    "## Evaluating on YCB-V / LM-O": "tests/test_protocols.py",
    "## Training on YCB-V / LM-O": "tests/test_val_split.py",
    "## Ablations and run time": "tests/test_ablation_bench.py",
}

#: (pattern, replacement) on the joined command line: the demo's outputs are replaced by the
#: small chain's (the README's "by hand" block writes datasets/synth and runs/synth).
SUBSTITUTIONS = (
    ("runs/demo/train/latest.pt", "runs/synth/latest.pt"),
    ("runs/demo/data", "datasets/synth"),
    ("configs/", f"{REPO}/configs/"),
)

#: Extra training settings: a tiny network and two steps (the README's command is otherwise run
#: as written).
TINY_TRAIN = [
    "schedule.iterations=2",
    "schedule.val_every=2",
    "schedule.ckpt_every=2",
    "schedule.batch_size=2",
    "schedule.log_every=1",
    "schedule.time_limit_min=null",
    "data.num_workers=0",
    "data.val.max_images=2",
    "data.val.batch_size=2",
    *set_args(NARROW),
]


def readme_blocks(text: str) -> list[tuple[str, list[str]]]:
    """``(heading, commands)`` per bash block: lines joined at trailing backslashes, comments
    dropped."""
    out: list[tuple[str, list[str]]] = []
    heading = ""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## "):
            heading = line.strip()
        if line.strip() == "```bash":
            body: list[str] = []
            i += 1
            while lines[i].strip() != "```":
                body.append(lines[i])
                i += 1
            joined = re.sub(r"\\\n\s*", " ", "\n".join(body))
            cmds = [re.sub(r"\s+#.*$", "", c).strip() for c in joined.splitlines()]
            out.append((heading, [c for c in cmds if c and not c.startswith("#")]))
        i += 1
    return out


def python_blocks(text: str, heading: str) -> list[str]:
    """The ``python`` blocks under ``heading``."""
    part = text.split(heading + "\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", part, flags=re.S)


def tiny(argv: list[str]) -> list[str]:
    """The command with tiny sizes: few images, a tiny two-step training, few objects drawn."""
    out = list(argv)
    # 8 training scenes of one image: the config validates on held-out scene 7
    sizes = (("--train-images", "8"), ("--test-images", "2"), ("--images-per-scene", "1"), ("--minutes", "1"))
    for flag, value in sizes:
        if flag in out:
            out[out.index(flag) + 1] = value
    if out[:2] == ["sempose", "export"] and "--verify" in out:
        # a 2-step network's scores are near ties, so ONNX and PyTorch may keep different
        # detections; tests/test_export.py checks --verify on a fixed model
        out.remove("--verify")
    if out[:2] == ["sempose", "train"]:
        for kv in TINY_TRAIN:
            out += ["--set", kv]
    return out


def sempose_commands() -> list[tuple[str, str]]:
    return [
        (h, c) for h, cmds in readme_blocks(README.read_text()) for c in cmds if h not in ELSEWHERE
    ]


def test_readme_has_commands_and_stays_short():
    text = README.read_text()
    cmds = [c for _, c in sempose_commands() if c.startswith("sempose ")]
    # the chain by hand, images + camera, export
    subs = {shlex.split(c)[1] for c in cmds}
    assert {"synth", "preprocess", "train", "predict", "eval", "export", "info"} <= subs
    # short: about 220 lines besides the sections other helpers fill
    own, heading = 0, ""
    for line in text.splitlines():
        heading = line.strip() if line.startswith("## ") else heading
        own += heading not in ELSEWHERE
    assert own <= 230
    for heading in ELSEWHERE:
        assert heading in text.splitlines(), heading


def test_commands_under_other_headings_have_their_test():
    """The sections other helpers fill: each command there must be exercised by a test file that
    names the heading (the mapped one, or another test file; placeholders need none)."""
    for heading, cmds in readme_blocks(README.read_text()):
        if heading in ELSEWHERE and any(c.startswith(("sempose ", "torchrun ")) for c in cmds):
            name = heading.removeprefix("## ")
            files = [REPO / ELSEWHERE[heading]] + sorted((REPO / "tests").glob("test_*.py"))
            naming = [f for f in files if f.is_file() and f.name != Path(__file__).name
                      and name in f.read_text()]  # fmt: skip
            assert naming, f"{heading}: no test file names it (expected {ELSEWHERE[heading]})"


# slow: the README's whole chain: synth, preprocess, train, predict twice, eval, export
@pytest.mark.slow
def test_every_readme_command_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    ran = []
    for heading, cmd in sempose_commands():
        for pat, rep in SUBSTITUTIONS:
            cmd = cmd.replace(pat, rep)
        if cmd.startswith("make "):
            continue  # the two top-level commands: CI runs them
        if not cmd.startswith("sempose "):
            # shell helpers of the README (writing the camera JSON)
            assert cmd.startswith("echo "), f"{heading}: unexpected command {cmd!r}"
            subprocess.run(cmd, shell=True, check=True, cwd=tmp_path)
            continue
        argv = tiny(shlex.split(cmd))
        capsys.readouterr()
        rc = main(argv[1:])
        out = capsys.readouterr()
        assert rc == 0, f"{heading}: {' '.join(argv)} -> {rc}\n{out.err[-2000:]}"
        ran.append((argv[1], out.out))
    names = [n for n, _ in ran]
    assert names.count("predict") == 2 and "export" in names
    # what the commands promise, checked on their outputs
    assert (tmp_path / "eval" / "metrics.json").is_file()
    assert sorted((tmp_path / "pred_images" / "json").glob("*.json"))
    assert (tmp_path / "model.onnx").is_file()
    info_out = dict(ran)["info"]
    assert "classes" in info_out and "can" in info_out and "steps" in info_out
    # the Python API block, on the same outputs (an image and K of the test split)
    import numpy as np

    from sempose.data.bop import BopDataset

    sp = BopDataset(tmp_path / "datasets" / "synth").split("test")
    key = sp.image_ids[0]
    env = {"rgb": sp.rgb(*key), "K": np.asarray(sp.camera(*key)["K"])}
    (code,) = python_blocks(README.read_text(), "## Python API")
    for pat, rep in SUBSTITUTIONS:
        code = code.replace(pat, rep)
    capsys.readouterr()
    exec(compile(code, "README.md (Python API)", "exec"), env)
    assert "ADD(-S)" in capsys.readouterr().out  # the evaluation table was printed
