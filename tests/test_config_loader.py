"""The one typed config loader (sempose.config_loader): the training config, the model config and
``--set`` overrides accept and refuse values by the same rules, with the same error style."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from sempose import config_loader
from sempose.errors import ConfigError
from sempose.model.config import load_config as load_model_config
from sempose.train.config import load_config as load_train_config


@dataclass
class Inner:
    ratio: float = 1.0


@dataclass
class Outer:
    name: str = "x"
    count: int = 1
    flag: bool = False
    span: list[int] | float | None = None
    inner: Inner = field(default_factory=Inner)


def test_floats_written_without_a_dot_parse_everywhere() -> None:
    # YAML 1.1 reads "1e-2" as a string: --set, the training file and a model override agree
    assert load_train_config(None, ["optim.lr=1e-3"]).optim.lr == pytest.approx(1e-3)
    assert load_model_config("sempose-r18-cpu", {"head": {"prior_prob": "1e-2"}}).head.prior_prob == 0.01
    assert load_train_config(None, ["model_overrides.head.prior_prob=1e-2"]).model_overrides == {
        "head": {"prior_prob": "1e-2"}
    }
    assert config_loader.build(Outer, {"inner": {"ratio": "2.5e0"}}).inner.ratio == 2.5


def test_every_union_member_is_tried() -> None:
    # list[int] refuses 0.5, float takes it; null is None
    assert config_loader.build(Outer, {"span": 0.5}).span == 0.5
    assert config_loader.build(Outer, {"span": [1, 2]}).span == [1, 2]
    assert config_loader.build(Outer, {"span": None}).span is None
    with pytest.raises(ConfigError, match=r"config key 'span' must be list\[int\] or float or null, got 'a'"):
        config_loader.build(Outer, {"span": "a"})
    # the model's `weights: str | None` and `frozen_stages: int | None` go through the same rule
    cfg = load_model_config("sempose-r18-cpu", {"backbone": {"frozen_stages": 1.0}})
    assert cfg.backbone.frozen_stages == 1


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"cont": 1}, r"unknown config key 'cont' \(valid keys here: count, flag, inner, name, span\)"),
        ({"inner": {"ratoi": 1}}, r"unknown config key 'inner.ratoi' \(valid keys here: ratio\)"),
        ({"count": "two"}, r"config key 'count' must be an integer, got 'two'"),
        ({"count": 2.5}, r"config key 'count' must be an integer, got 2.5"),
        ({"flag": "yes"}, r"config key 'flag' must be true or false, got 'yes'"),
        ({"inner": {"ratio": "fast"}}, r"config key 'inner.ratio' must be a number, got 'fast'"),
        ({"inner": 3}, r"config key 'inner' must be a mapping, got 3"),
    ],
)
def test_errors_name_the_dotted_key(data, match) -> None:
    with pytest.raises(ConfigError, match=match):
        config_loader.build(Outer, data)


def test_model_and_training_configs_share_the_error_style() -> None:
    with pytest.raises(ConfigError, match=r"unknown config key 'head.widht' \(valid keys here: "):
        load_model_config("sempose-r18-cpu", {"head": {"widht": 3}})
    with pytest.raises(ConfigError, match=r"unknown config key 'optim.lrr' \(valid keys here: "):
        load_train_config(None, ["optim.lrr=1"])
    with pytest.raises(ConfigError, match=r"config key 'head.iterations' must be an integer, got 'two'"):
        load_model_config("sempose-r18-cpu", {"head": {"iterations": "two"}})
    with pytest.raises(ConfigError, match=r"config key 'schedule.epochs' must be an integer, got 'many'"):
        load_train_config(None, ["schedule.epochs=many"])
    with pytest.raises(ConfigError, match=r"config key 'neck.type' must be one of \['tsfpn', 'fpn'\]"):
        load_model_config("sempose-r18-cpu", {"neck": {"type": "bifpn"}})


def test_numbers_become_strings_and_null_sections_keep_defaults() -> None:
    cfg = config_loader.build(Outer, {"name": 7, "inner": None})
    assert cfg.name == "7" and cfg.inner == Inner()
    assert load_model_config("sempose-r18-cpu", {"postprocess": None}).postprocess.score_thresh == 0.05


def test_yaml_errors_name_the_file_and_line(tmp_path) -> None:
    with pytest.raises(ConfigError, match=r"m.yaml line \d+: invalid YAML"):
        config_loader.read_yaml("a: 1\nb: [1, 2\n", tmp_path / "m.yaml")
    bad = tmp_path / "model.yaml"
    bad.write_text("name: x\nneck: {type: fpn\n")
    with pytest.raises(ConfigError, match=r"model.yaml line \d+: invalid YAML"):
        load_model_config(bad)
    with pytest.raises(ConfigError, match=r"a model config must be a YAML mapping"):
        config_loader.read_yaml("[1, 2]", "x.yaml", "a model config")
