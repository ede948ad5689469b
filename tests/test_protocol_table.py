"""The dataset and protocol tables of ``sempose.evaluation.protocols``: the configs agree with the
dataset table, every protocol row is consistent, the old protocol names still work, the help is
generated from the tables, and the rotation rule and its tolerances live in one place."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from sempose import metrics
from sempose.cli import command_parser, main
from sempose.data.results import (
    MAX_ROT_TOL,
    Results,
    check_rot_tol,
    first_non_rotation,
    read_results,
    write_results,
)
from sempose.errors import InvalidInputError
from sempose.evaluation import EvalConfig, evaluate
from sempose.evaluation.protocols import (
    DATASETS,
    DEFAULT_PROTOCOL,
    POSECNN_YCBV_SYMMETRIC,
    PROTOCOL_ALIASES,
    PROTOCOLS,
    help_text,
    resolve_protocol,
)

ROOT = Path(__file__).resolve().parents[1]
MODEL_CONFIGS = ROOT / "python" / "sempose" / "configs" / "model"


def _yaml(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


# ---- the dataset table and configs/ ------------------------------------------------------------


@pytest.mark.parametrize("name", list(DATASETS))
def test_training_config_of_each_dataset_agrees_with_the_table(name):
    d = DATASETS[name]
    cfg = _yaml(ROOT / "configs" / f"{name}.yaml")
    model = cfg["model_overrides"]
    assert tuple(model["objects"]) == d.obj_ids, f"configs/{name}.yaml objects"
    assert tuple(model["input_size"]) == d.image_size, f"configs/{name}.yaml input_size"
    assert set(d.symmetric_ids) <= set(d.obj_ids) and set(d.posecnn_symmetric_ids) <= set(d.obj_ids)


def test_every_bop_config_is_in_the_table():
    """A config for a BOP dataset is named after its row, or is a variant of it (``ycbv-short``)
    with the same objects; any other config (configs/synth-cpu.yaml) trains no BOP object set."""
    names = {p.stem for p in (ROOT / "configs").glob("*.yaml")}
    assert set(DATASETS) <= names
    for stem in names - set(DATASETS):
        objs = _yaml(ROOT / "configs" / f"{stem}.yaml").get("model_overrides", {}).get("objects")
        base = stem.split("-")[0]
        if base in DATASETS:
            assert objs is None or objs == list(DATASETS[base].obj_ids), stem
        else:
            assert not any(objs == list(d.obj_ids) for d in DATASETS.values()), stem


def test_the_paper_model_defaults_to_the_ycbv_objects():
    cfg = _yaml(MODEL_CONFIGS / "sempose-r50.yaml")
    assert tuple(cfg["objects"]) == DATASETS["ycbv"].obj_ids
    assert tuple(cfg["input_size"]) == DATASETS["ycbv"].image_size


# ---- the protocol table ------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(PROTOCOLS))
def test_protocol_rows_are_consistent(name):
    p = PROTOCOLS[name]
    assert p.name == name and p.symmetric_set in ("models_info", "posecnn")
    assert p.dataset is None or p.dataset in DATASETS
    cfg = EvalConfig.preset(name)
    assert cfg.protocol == name and cfg.vsd_enabled == p.vsd
    if p.is_preset:  # a published table: it sets the visibility rule
        assert p.visib_gt_min is not None and cfg.visib_gt_min == p.visib_gt_min
    else:
        assert not p.vsd and not p.require_targets_file and cfg.visib_gt_min == EvalConfig().visib_gt_min
    if p.dataset is not None:  # its texts name the dataset's numbers from the table
        d = DATASETS[p.dataset]
        ids = d.posecnn_symmetric_ids if p.symmetric_set == "posecnn" else d.symmetric_ids
        assert ", ".join(map(str, ids)) in p.help


def test_posecnn_set_comes_from_the_table():
    ycbv = DATASETS["ycbv"]
    assert POSECNN_YCBV_SYMMETRIC == ycbv.posecnn_symmetric_ids == (13, 16, 19, 20, 21)
    s = PROTOCOLS["ycbv-posecnn"].summary
    assert "{13,16,19,20,21}" in s and f"{ycbv.posecnn_keyframes:,} keyframes" in s


def test_old_names_are_aliases():
    for old, new in PROTOCOL_ALIASES.items():
        assert old not in PROTOCOLS and new in PROTOCOLS and resolve_protocol(old) == new
        assert EvalConfig(protocol=old).protocol == new
        assert EvalConfig.preset(old).protocol == new
    assert EvalConfig().protocol == DEFAULT_PROTOCOL == "bop-symmetries"
    with pytest.raises(InvalidInputError, match="expected one of .*bop-symmetries.*'linemod'"):
        EvalConfig(protocol="linemod")
    parser = command_parser("eval")
    args = parser.parse_args(["--dataset-root", ".", "--results", "r.csv", "--protocol", "posecnn"])
    assert args.protocol == "posecnn-symmetries"
    with pytest.raises(SystemExit):
        parser.parse_args(["--dataset-root", ".", "--results", "r.csv", "--protocol", "linemod"])


def test_an_old_name_scores_as_the_new_one(tiny_bop, tmp_path):
    recs = [
        {"scene_id": s, "im_id": im, "obj_id": g["obj_id"], "score": 0.5, "R": g["R"], "t": g["t"] + 2.0}
        for (s, im), gts in sorted(tiny_bop.gt.items())
        for g in gts
    ]
    path = write_results(tmp_path / "m_tiny-test.csv", Results.from_records(recs))
    old = evaluate(tiny_bop.root, path, protocol="posecnn").metrics
    new = evaluate(tiny_bop.root, path, protocol="posecnn-symmetries").metrics
    assert old["protocol"] == new["protocol"] == "posecnn-symmetries"
    assert old["symmetric_obj_ids"] == list(POSECNN_YCBV_SYMMETRIC)
    for m in (old, new):
        m.pop("timing_s")
    assert json.dumps(old) == json.dumps(new)
    default = evaluate(tiny_bop.root, path).metrics
    assert default["protocol"] == "bop-symmetries" and default["symmetric_source"] == "models_info symmetries"


def test_eval_help_lists_the_tables(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = capsys.readouterr().out
    epilog = text[text.index("Protocols (--protocol):") :]
    assert epilog.strip() == help_text().strip()
    for name in (*PROTOCOLS, *PROTOCOL_ALIASES, *DATASETS):
        assert f"  {name} " in epilog or f" {name} = " in epilog or f"{name}:" in epilog, name
    assert "symmetric in models_info 1, 13, 14, 16, 18, 19, 20, 21" in " ".join(epilog.split())
    assert max(map(len, epilog.splitlines())) <= 100
    assert "(default: the protocol's, 0.1; bop19 -1, ycbv-posecnn 0)" in " ".join(text.split())


# ---- one rotation rule, one set of tolerances ---------------------------------------------------


def test_tolerances_come_from_the_core():
    assert EvalConfig().rot_tol == metrics.EVAL_ROTATION_TOL == 0.1
    assert inspect.signature(read_results).parameters["rot_tol"].default == metrics.EVAL_ROTATION_TOL
    assert inspect.signature(write_results).parameters["rot_tol"].default == metrics.ROTATION_TOL == 1e-4
    parser = command_parser("eval")
    assert parser.parse_args(["--dataset-root", ".", "--results", "r.csv"]).rot_tol is None  # = the core's


def test_first_non_rotation_is_the_rule():
    R = np.stack([np.eye(3)] * 4)
    assert first_non_rotation(R, 0.0) is None
    assert first_non_rotation(np.zeros((0, 3, 3)), 0.1) is None
    R[1] = np.diag([1.0, 1.0, 1.06])  # |det - 1| = 0.06, max|R^T R - I| = 0.1236
    R[3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    i, why = first_non_rotation(R, 0.1)
    assert i == 1 and why.startswith(" (max|R^T R - I| = 0.124, det R = 1.06; tolerance 0.1;")
    assert first_non_rotation(R[[0, 1, 2]], 0.13) is None  # within a looser tolerance
    i, why = first_non_rotation(R, 0.13)
    assert i == 3 and why.startswith(": det R = -1 <= 0")
    assert first_non_rotation(R[[3]], MAX_ROT_TOL)[0] == 0  # never accepted, whatever the tolerance
    assert check_rot_tol(0.25) == 0.25
    for bad in (-0.1, MAX_ROT_TOL + 0.01, float("nan"), "0.1"):
        with pytest.raises(InvalidInputError, match="--rot-tol: must be a number in"):
            check_rot_tol(bad, "--rot-tol")
