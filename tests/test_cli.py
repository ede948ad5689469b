"""The ``sempose`` command line as a user meets it: no silent
overwrite, no path outside ``--out``, bad values refused at parse time, one-line errors,
and one style of help (defaults, examples, the pipeline order, no markup)."""

from __future__ import annotations

import argparse
import importlib
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from sempose.cli import COMMANDS, main
from support.tiny import BASE_CONFIG, tiny_model, tiny_train_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _parser(command: str) -> argparse.ArgumentParser:
    """The subcommand's parser as ``sempose.cli.main`` builds it (module ``add_arguments``)."""
    module = importlib.import_module(COMMANDS[command][0])
    p = argparse.ArgumentParser(prog=f"sempose {command}")
    module.add_arguments(p)
    return p


def _usage_error(argv: list[str], capsys) -> str:
    """Runs ``sempose argv``; asserts an argparse usage error (exit 2); returns stderr."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def _synth(out: Path, *extra: str) -> int:
    args = ["synth", "--out", str(out), "--train-images", "1", "--test-images", "3", "--workers", "1"]
    args += ["--width", "96", "--height", "72", "--images-per-scene", "1", "--no-progress", *extra]
    return main(args)


# -- no silent overwrite -----------------------------------------------------------------------------


def test_train_refuses_an_existing_run_unless_resume_or_overwrite(tiny_synth, tmp_path, capsys) -> None:
    cfg = tiny_train_config(tiny_synth, iterations=1)
    cfg["data"]["val"]["max_images"] = 1
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    out.mkdir()
    old = {"latest.pt": b"old weights", "best.pt": b"old best", "metrics.jsonl": b'{"kind": "train"}\n'}
    for name, data in old.items():  # what a previous run left
        (out / name).write_bytes(data)
    argv = ["train", "--config", str(tmp_path / "c.yaml"), "--out", str(out), "--no-progress"]
    assert main(argv) == 2  # a second run into the same --out
    err = capsys.readouterr().err
    assert "--overwrite" in err and "--resume" in err and "latest.pt" in err
    assert {n: (out / n).read_bytes() for n in old} == old  # untouched
    # a run without validation writes no best.pt: the old one must not stay
    assert main([*argv, "--overwrite", "--set", "data.val.split=null"]) == 0
    assert (out / "latest.pt").read_bytes() != old["latest.pt"] and not (out / "best.pt").exists()
    assert [json.loads(x)["kind"] for x in (out / "metrics.jsonl").read_text().splitlines()] == ["train"]
    assert (
        main(["train", "--config", str(tmp_path / "c.yaml"), "--out", str(out), "--resume", "--overwrite"])
        == 2
    )
    assert "--resume and --overwrite" in capsys.readouterr().err


def test_synth_refuses_an_existing_dataset_and_overwrite_leaves_nothing_stale(tmp_path, capsys) -> None:
    from sempose.data.bop import BopDataset

    out = tmp_path / "d"
    assert _synth(out, "--object-ids", "1-3") == 0
    assert len(BopDataset(out).split("test").image_ids) == 3
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert _synth(out, "--object-ids", "2", "--test-images", "1") == 2
    assert "--overwrite" in capsys.readouterr().err
    assert len(BopDataset(out).split("test").image_ids) == 3  # untouched
    # a bad setting with --overwrite fails before anything is deleted
    assert _synth(out, "--objects", "9", "--overwrite") == 2
    assert len(BopDataset(out).split("test").image_ids) == 3
    assert _synth(out, "--object-ids", "2", "--test-images", "1", "--overwrite") == 0
    ds = BopDataset(out)
    assert sorted(ds.models_info) == [2]
    assert sorted(p.name for p in (out / "models").glob("*.ply")) == ["obj_000002.ply"]
    assert ds.split("test").image_ids == [(0, 0)]
    assert sorted(p.name for p in (out / "test").iterdir()) == ["000000"]
    assert (out / "notes.txt").read_text() == "mine"  # not part of the dataset: kept
    targets = json.loads((out / "test_targets_bop19.json").read_text())
    assert {t["obj_id"] for t in targets} <= {2} and {t["scene_id"] for t in targets} == {0}


# -- nothing escapes --out --------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["../../evil", "a/b", "", "..", "my_method"])
def test_predict_method_must_be_one_bop_name(method, tmp_path, capsys) -> None:
    argv = ["predict", "--checkpoint", "x.pt", "--images", "*.png", "--camera", "c.json"]
    err = _usage_error([*argv, "--out", str(tmp_path / "o"), "--method", method], capsys)
    assert "--method" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "--out", "{tmp}/d", "--train-split", "../../x"],
        ["synth", "--out", "{tmp}/d", "--test-split", ""],
        ["synth", "--out", "{tmp}/d", "--test-split", "a/b"],
        ["preprocess", "--dataset-root", "{tmp}", "--split", "../x"],
        ["eval", "--dataset-root", "{tmp}", "--results", "r.csv", "--split", ".."],
        ["predict", "--checkpoint", "x.pt", "--dataset-root", "{tmp}", "--split", "../t", "--out", "{tmp}/o"],
        ["viz-labels", "--dataset-root", "{tmp}", "--split", "/t", "--image", "0/0", "--out", "{tmp}/a.png"],
    ],
)
def test_split_names_are_one_path_component(argv, tmp_path, capsys) -> None:
    err = _usage_error([a.replace("{tmp}", str(tmp_path)) for a in argv], capsys)
    assert "split" in err
    assert not (tmp_path / "d").exists() and not (tmp_path.parent / "x").exists()


# -- no silent wrong settings: bad values refused at parse time --------------------------------------


@pytest.mark.parametrize(
    "argv, option",
    [
        (["eval", "--dataset-root", ".", "--results", "r.csv", "--image-width", "-5"], "--image-width"),
        (["eval", "--dataset-root", ".", "--results", "r.csv", "--chunk-size", "0"], "--chunk-size"),
        (["eval", "--dataset-root", ".", "--results", "r.csv", "--visib-gt-min", "nan"], "--visib-gt-min"),
        (["predict", "--checkpoint", "x.pt", "--out", "o", "--max-images", "-1"], "--max-images"),
        (["predict", "--checkpoint", "x.pt", "--out", "o", "--max-images", "0"], "--max-images"),
        (["predict", "--checkpoint", "x.pt", "--out", "o", "--batch-size", "0"], "--batch-size"),
        (["predict", "--checkpoint", "x.pt", "--out", "o", "--score-threshold", "1.5"], "--score-threshold"),
        (["synth", "--out", "d", "--train-images", "-3"], "--train-images"),
        (["synth", "--out", "d", "--width", "0"], "--width"),
        (["synth", "--out", "d", "--workers", "0"], "--workers"),
        (["synth", "--out", "d", "--blur", "2"], "--blur"),
        (["synth", "--out", "d", "--objects-per-image", "5-2"], "--objects-per-image"),
        (["demo", "--minutes", "-1"], "--minutes"),
        (["demo", "--minutes", "nan"], "--minutes"),
        (["preprocess", "--dataset-root", ".", "--split", "t", "--workers", "-2"], "--workers"),
    ],
)
def test_bad_numbers_are_refused_at_parse_time(argv, option, capsys) -> None:
    assert option in _usage_error(argv, capsys)


def test_unknown_validation_metric_is_a_config_error(capsys) -> None:
    argv = ["train", "--config", str(CONFIGS / "synth-cpu.yaml"), "--print-config"]
    assert main([*argv, "--set", "data.val.metric=add_recall_0.1"]) == 2
    err = capsys.readouterr().err
    assert "data.val.metric" in err and "add_or_adds_recall_0.1d" in err
    assert main([*argv, "--set", "data.val.metric=ar_mspd"]) == 0


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A checkpoint of an untrained tiny network (no training needed to run predict)."""
    from sempose import checkpoint as ckpt_io
    from sempose.model import build_model

    model = build_model(BASE_CONFIG, **tiny_model(postprocess={"max_detections": 2}))
    path = tmp_path_factory.mktemp("ck") / "best.pt"
    ckpt_io.save_atomic(
        {"format": ckpt_io.FORMAT, "version": ckpt_io.VERSION, "model_config": model.cfg.to_dict(),
         "model": model.state_dict()},
        path,
    )  # fmt: skip
    return path


def test_predict_on_an_empty_split_is_an_error_not_nan(checkpoint, tiny_synth_copy, tmp_path, capsys) -> None:
    root = tiny_synth_copy
    (root / "empty").mkdir()
    argv = ["predict", "--checkpoint", str(checkpoint), "--dataset-root", str(root), "--split", "empty"]
    rc = main([*argv, "--out", str(tmp_path / "o"), "--device", "cpu", "--no-progress"])
    printed = capsys.readouterr()
    assert rc == 2 and "nan" not in printed.out
    assert "empty" in printed.err and "no images" in printed.err


# -- one line, not a traceback -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["synth", "--out", "{f}/d"],
        ["train", "--out", "{f}/run"],
        ["predict", "--checkpoint", "x.pt", "--images", "*.png", "--out", "{f}/o"],
        ["eval", "--dataset-root", ".", "--results", "r.csv", "--out", "{f}/e"],
        ["export", "--checkpoint", "x.pt", "--out", "{f}/m.onnx"],
        ["demo", "--out", "{f}/demo"],
        ["demo", "--dataset-root", "{f}/data"],
        ["viz-labels", "--dataset-root", ".", "--split", "t", "--image", "0/0", "--out", "{f}/a/b.png"],
        ["preprocess", "--dataset-root", ".", "--split", "t", "--cache-dir", "{f}/c"],
    ],
)
def test_out_under_a_regular_file_is_a_usage_error(argv, tmp_path, capsys) -> None:
    f = tmp_path / "file.txt"
    f.write_text("x")
    err = _usage_error([a.replace("{f}", str(f)) for a in argv], capsys)
    assert str(f) in err and "not a folder" in err


def test_device_and_opset_are_checked_at_parse_time(capsys) -> None:
    base = ["predict", "--checkpoint", "x.pt", "--images", "*.png", "--out", "o"]
    assert "--device" in _usage_error([*base, "--device", "banana"], capsys)
    assert "--device" in _usage_error([*base, "--device", "cuda:x"], capsys)
    args = _parser("predict").parse_args(["--checkpoint", "x", "--out", "o", "--device", "cuda:1"])
    assert args.device == "cuda:1"
    err = _usage_error(["export", "--checkpoint", "x.pt", "--out", "m.onnx", "--opset", "3"], capsys)
    assert "--opset" in err and "11" in err
    assert _parser("export").parse_args(["--checkpoint", "x", "--out", "m", "--opset", "13"]).opset == 13


@pytest.mark.parametrize("value", ["-1", "0", "nan", ".nan", ".inf"])
def test_bad_learning_rate_is_a_one_line_config_error(value, capsys) -> None:
    argv = ["train", "--config", str(CONFIGS / "synth-cpu.yaml"), "--set", f"optim.lr={value}"]
    assert main([*argv, "--print-config"]) == 2
    err = capsys.readouterr().err
    assert "optim.lr" in err and len(err.strip().splitlines()) == 1


def test_os_errors_are_one_line_naming_the_file_and_debug_reraises(monkeypatch, capsys) -> None:
    import sempose.commands.info as info

    def boom(_args):
        raise PermissionError(13, "Permission denied", "/data/run/latest.pt")

    monkeypatch.setattr(info, "run", boom)
    monkeypatch.delenv("SEMPOSE_DEBUG", raising=False)
    assert main(["info"]) == 2
    err = capsys.readouterr().err
    assert err == "sempose info: error: /data/run/latest.pt: Permission denied\n"
    monkeypatch.setenv("SEMPOSE_DEBUG", "1")
    with pytest.raises(PermissionError):
        main(["info"])


def test_corrupt_rgb_in_a_training_worker_is_one_line_naming_the_file(tiny_synth_copy, tmp_path, capsys):
    root = tiny_synth_copy
    bad = sorted((root / "train_pbr" / "000000" / "rgb").glob("*.png"))[1]
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not an image")
    cfg = tiny_train_config(root, iterations=2, batch_size=2)
    cfg["data"]["num_workers"] = 1
    cfg["data"]["visibility_cache"] = None
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    argv = ["train", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "run"), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("sempose train: error: ") and str(bad) in err


# -- repeated stems, defaults in --help --------------------------------------------------------------


def test_images_with_the_same_stem_get_distinct_outputs(tmp_path) -> None:
    import torch

    from sempose.predict import glob_items, run_prediction

    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        cv2.imwrite(str(tmp_path / sub / "x.png"), np.full((8, 8, 3), 40 if sub == "a" else 200, np.uint8))
    cv2.imwrite(str(tmp_path / "a" / "x.jpg"), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "a" / "x_000001.png"), np.zeros((8, 8, 3), np.uint8))  # the would-be rename
    cv2.imwrite(str(tmp_path / "b" / "y.png"), np.zeros((8, 8, 3), np.uint8))
    items = glob_items(str(tmp_path / "*" / "*.*"), np.eye(3))
    keys = [it.key for it in items]
    assert len({k.casefold() for k in keys}) == len(keys) == 5
    assert "y" in keys and "x_000001" in keys  # unique stems keep their name

    class Net:  # the least run_prediction needs: one fake detection-free pass
        device = torch.device("cpu")

        def predict_batch(self, images, Ks):
            return [[] for _ in images]

    out = tmp_path / "pred"
    run_prediction(Net(), items, out, None, overlays=True, progress=False)  # type: ignore[arg-type]
    assert len(list((out / "json").glob("*.json"))) == len(list((out / "overlays").glob("*.png"))) == 5
    seen = {json.loads((out / "json" / f"{it.key}.json").read_text())["im_id"] for it in items}
    assert seen == set(range(5))


def _full_parser(command: str) -> argparse.ArgumentParser:
    """The parser ``sempose COMMAND --help`` prints (formatter included)."""
    import sempose.cli as cli

    if hasattr(cli, "command_parser"):
        return cli.command_parser(command)
    return _parser(command)  # how main() built it before command_parser existed


def _options(command: str) -> list[argparse.Action]:
    return [
        a
        for a in _full_parser(command)._actions
        if a.option_strings and a.help is not argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)
    ]


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_states_every_default(command) -> None:
    """Every option that takes a value, is not required and has a default says it in --help
    (options without one, default None, may say what happens instead)."""
    formatter = _full_parser(command)._get_formatter()
    for action in _options(command):
        if action.required or action.nargs == 0 or action.default in (None, []):
            continue
        text = formatter._expand_help(action)
        assert "default: " in text, f"{command} {action.option_strings[-1]}: no default in {text!r}"


# -- one CLI: the same option names for the same concepts in every command ---------------------------


def test_demo_uses_dataset_root_and_object_ids_with_old_spellings_hidden(tmp_path, capsys) -> None:
    from sempose.demo import DEMO_OBJECTS

    p = _parser("demo")
    default = p.parse_args([])
    assert default.dataset_root is None and tuple(default.object_ids) == tuple(DEMO_OBJECTS)
    args = p.parse_args(["--dataset-root", str(tmp_path / "d"), "--object-ids", "1,2,6-8"])
    assert args.dataset_root == tmp_path / "d" and args.object_ids == (1, 2, 6, 7, 8)
    old = p.parse_args(["--data", str(tmp_path / "d"), "--objects", "1-3"])
    assert old.dataset_root == tmp_path / "d" and old.object_ids == (1, 2, 3)
    assert "deprecated" in capsys.readouterr().err
    text = _help(["demo"], capsys)
    assert "--dataset-root" in text and "--object-ids" in text
    assert "--data " not in text and "--objects " not in text


def test_dataset_root_and_object_ids_name_the_same_concept_everywhere() -> None:
    for command in COMMANDS:
        opts = {o for a in _options(command) for o in a.option_strings}
        assert "--data" not in opts and "--root" not in opts, command
        for a in _options(command):
            if "--objects" in a.option_strings:  # a count, not a list of ids
                assert a.type is not None and a.type("3") == 3, command


def test_predict_default_score_threshold_is_documented(capsys) -> None:
    import sempose.commands.predict as cmd
    from sempose.predict.final import DEFAULT_MAX_PER_OBJECT, DEFAULT_SCORE_THRESHOLD

    assert cmd.DEFAULT_SCORE_THRESHOLD == DEFAULT_SCORE_THRESHOLD
    assert cmd.DEFAULT_MAX_PER_OBJECT == DEFAULT_MAX_PER_OBJECT
    args = _parser("predict").parse_args(["--checkpoint", "x", "--out", "o"])
    assert args.score_threshold is None and not args.raw_topk
    assert args.max_per_object == DEFAULT_MAX_PER_OBJECT
    text = " ".join(_help(["predict"], capsys).split())
    want = f"the threshold chosen on validation, stored in the checkpoint, else {DEFAULT_SCORE_THRESHOLD:g})"
    assert f"(default: {want}" in text
    assert f"(default: {DEFAULT_MAX_PER_OBJECT})" in text


@pytest.mark.parametrize("command", list(COMMANDS))
def test_defaults_are_shown_in_one_style(command, capsys) -> None:
    text = " ".join(_help([command], capsys).split())
    assert not re.search(r"\(default [^:]", text), "'(default X)' instead of '(default: X)'"
    assert not re.search(r"[ ,]\((runs/\w+|\d+(\.\d+)?)\)", text), "a bare '(value)' default"


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_subcommand_help_has_an_example(command, capsys) -> None:
    text = _help([command], capsys)
    tail = text.split("Example", 1)
    assert len(tail) == 2, f"{command}: no example"
    assert re.search(rf"^\s+sempose {command}\b", tail[1], flags=re.MULTILINE)


def test_top_level_help_gives_the_pipeline_order(capsys) -> None:
    text = _help([], capsys)
    steps = ["synth", "preprocess", "train", "predict", "eval"]
    pos = [text.find(f"sempose {s} ") for s in steps]
    assert -1 not in pos and pos == sorted(pos), pos


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_has_no_sphinx_markup(command, capsys) -> None:
    text = _help([] if command is None else [command], capsys)
    for markup in ("``", ":mod:", ":func:", ":class:", ":data:", "::"):
        assert markup not in text, f"{command}: {markup!r} in help"
