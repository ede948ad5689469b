"""Model selection without the test split (choosing a checkpoint on it would leak it): held-out
training scenes, no best.pt on a test split, the shipped configs, and the --print-config summary
(the README's commands under "Training on YCB-V / LM-O"; the GPU check there:
tests/test_gpu_check.py)."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from sempose.errors import ConfigError
from sempose.train.config import config_from_dict, is_test_split, load_config
from support.bop_data import make_dataset
from support.tiny import BASE_CONFIG, tiny_model
from support.toy_training import toy_trainer

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_validation_rules_are_config_errors() -> None:
    base = {"data": {"root": "/r", "train": [{"split": "train_pbr"}]}}
    with pytest.raises(ConfigError, match="data.val.scenes"):  # a training split needs held-out scenes
        config_from_dict({**base, "data": {**base["data"], "val": {"split": "train_pbr"}}})
    with pytest.raises(ConfigError, match="select_best"):
        config_from_dict({**base, "data": {**base["data"], "val": {"split": "test", "select_best": True}}})
    ok = config_from_dict({**base, "data": {**base["data"], "val": {"split": "train_pbr", "scenes": [3]}}})
    assert ok.data.val.scenes == [3]


@pytest.mark.parametrize("name", ["ycbv", "lmo", "synth-cpu"])
def test_shipped_configs_never_touch_the_test_split(name) -> None:
    cfg = load_config(CONFIGS / f"{name}.yaml", ["data.root=/somewhere"])
    assert not any(is_test_split(s.split) for s in cfg.data.train)
    v = cfg.data.val
    assert v.split and not is_test_split(v.split) and v.scenes
    assert v.split in [s.split for s in cfg.data.train]  # held out from a training split


def _config(val: dict) -> dict:
    return {
        "data": {"num_workers": 0, "val": val},
        "optim": {"lr": 1e-2},
        "schedule": {"batch_size": 4, "iterations": 4, "val_every": 2, "ckpt_every": 0, "log_every": 1},
    }


@pytest.mark.parametrize(("val", "best"), [({"split": "test"}, False), ({"split": "val"}, True)])
def test_best_checkpoint_never_selected_on_a_test_split(tmp_path, val, best) -> None:
    tr = toy_trainer(config_from_dict(_config(val)), tmp_path)
    values = iter([0.2, 0.5])
    tr.validate_fn = lambda model, step: {"add_or_adds_recall_0.1d": next(values)}
    tr.fit()
    assert (tmp_path / "best.pt").exists() is best
    assert (tmp_path / "latest.pt").exists()


def test_held_out_scenes_leave_training_and_are_the_validation_set(tmp_path) -> None:
    from sempose.train.run import build_trainer

    root = tmp_path / "ds"
    make_dataset(root, split="train_pbr", n_scenes=3, n_images=2)
    cfg = config_from_dict(
        {
            "model": BASE_CONFIG,
            "model_overrides": tiny_model(),
            "data": {
                "root": str(root),
                "train": [{"split": "train_pbr"}],
                "val": {"split": "train_pbr", "scenes": [2], "max_images": 10},
                "num_workers": 0,
            },
            "schedule": {"batch_size": 2, "iterations": 1, "device": "cpu"},
        }
    )
    tr = build_trainer(cfg, tmp_path / "out", progress=False)
    train_scenes = {s for _, s, _ in tr.dataset.keys}
    assert train_scenes == {1, 3} and len(tr.dataset) == 4
    assert {s for s, _ in tr.validate_fn.image_ids} == {2} and len(tr.validate_fn.image_ids) == 2
    assert tr.select_best
    bad = copy.deepcopy(cfg)
    bad.data.val.scenes = [9]
    with pytest.raises(ConfigError, match=r"scenes \[9\]"):
        build_trainer(bad, tmp_path / "out2", progress=False)


def test_print_config_summarises_the_recipe(capsys) -> None:
    from sempose.cli import main

    assert main(["train", "--config", str(CONFIGS / "ycbv.yaml"), "--print-config"]) == 0
    err = capsys.readouterr().err
    assert "pretrained weights: torchvision resnet50 IMAGENET1K_V1" in err
    assert "resnet50-0676ba61.pth" in err
    assert "FrozenBatchNorm2d" in err and "frozen stages: 2 (stem + layer1)" in err
    assert "visib_fract < 0.1" in err
    assert "validation: train_pbr scenes [49] (held-out training scenes)" in err
    assert "total steps: 1,520,550 = 150 epochs x 10,137 steps (epoch = 162,198 images" in err
    assert "passes: 150.0 over the training images if they number 162,198" in err
