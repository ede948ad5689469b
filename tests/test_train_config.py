"""Training config: YAML loading, --set overrides, strict keys and types."""

from __future__ import annotations

import json

import pytest

from sempose.config_loader import apply_overrides
from sempose.errors import ConfigError
from sempose.train.config import config_from_dict, config_to_dict, load_config


def test_yaml_and_overrides(tmp_path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(
        "model: sempose-r18-cpu\n"
        "data:\n  root: /x\n  train:\n"
        "    - {split: train_pbr, ratio: 0.5}\n    - {split: train_real, ratio: 0.5}\n"
        "schedule: {epochs: 3}\n"
    )
    cfg = load_config(
        p,
        [
            "optim.lr=1e-3",
            "data.train.1.ratio=0.25",
            "schedule.iterations=7",
            "model_overrides.objects=[1, 2]",
            "data.val.split=test",
        ],
    )
    assert cfg.optim.lr == 1e-3 and cfg.schedule.iterations == 7 and cfg.schedule.epochs == 3
    assert [s.ratio for s in cfg.data.train] == [0.5, 0.25]
    assert cfg.model_overrides == {"objects": [1, 2]} and cfg.data.val.split == "test"
    d = config_to_dict(cfg)
    assert config_from_dict(json.loads(json.dumps(d))) == cfg  # JSON round trip


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (["optim.lrr=1"], "optim.lrr"),
        (["data.augment.colr=1"], "data.augment.colr"),
        (["bogus=1"], "'bogus'"),
        (["schedule.epochs=many"], "schedule.epochs"),
        (["schedule.amp=fp8"], "schedule.amp"),
        (["data.train.0.ratio=-1"], r"data.train\[0\].ratio"),
        (["novalue"], "key=value"),
    ],
)
def test_bad_keys_and_values_are_named(overrides, match) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config(None, overrides)


def test_unknown_key_in_file_names_file_and_key(tmp_path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("optim:\n  lr: 1e-3\n  momentum: 0.9\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.*optim.momentum"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    (tmp_path / "broken.yaml").write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="line"):
        load_config(tmp_path / "broken.yaml")


def test_apply_overrides_rejects_path_through_scalar() -> None:
    with pytest.raises(ConfigError, match="not a mapping"):
        apply_overrides({"a": 1}, ["a.b=2"])


@pytest.mark.parametrize("name", ["ycbv", "lmo", "synth-cpu"])
def test_shipped_configs_load(name) -> None:
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs" / f"{name}.yaml"
    cfg = load_config(path, ["data.root=/somewhere"])
    assert cfg.data.root == "/somewhere"
    # the network the config names, with its overrides, must build: an override key that the model
    # config does not have fails here, not minutes into `sempose train`
    from sempose.train.run import load_model_config

    mcfg = load_model_config(cfg)
    assert mcfg.name == cfg.model and len(mcfg.input_size) == 2
    if name == "synth-cpu":  # the CPU recipe its header describes (and sempose synth writes)
        assert cfg.model == "sempose-r18-cpu" and cfg.schedule.device == "cpu"
        assert mcfg.objects == [1, 2, 6, 7, 8] and mcfg.input_size == [160, 120]
        assert mcfg.loss.symmetric_rotation and cfg.data.train[0].split == "train_pbr"
        assert cfg.data.val.split == "train_pbr" and list(cfg.data.val.scenes) == [7]  # held out, not test
        assert cfg.data.num_workers >= 1
        assert cfg.data.val.metric == "add_or_adds_recall_0.1d"
        assert cfg.schedule.time_limit_min is not None and cfg.schedule.time_limit_min <= 30
    if name != "synth-cpu":  # the paper's training recipe
        assert cfg.optim.lr == 4e-4 and cfg.optim.weight_decay == 5e-4 and cfg.optim.clip_grad_norm == 35
        assert cfg.schedule.batch_size == 16 and cfg.schedule.epochs == 150
        assert cfg.model == "sempose-r50"
