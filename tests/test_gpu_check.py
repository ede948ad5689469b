"""benchmarks/gpu_check.py --smoke: the prepared GPU check runs end to end on the CPU (tiny sizes),
so the script cannot rot before a GPU is lent. Its numbers are not checked (no timings in tests)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import torch

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.py"


def test_gpu_check_smoke_writes_every_section(tmp_path) -> None:
    spec = importlib.util.spec_from_file_location("gpu_check", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    threads = torch.get_num_threads()
    try:
        rc = mod.main(["--smoke", "--out", str(tmp_path)])
    finally:
        torch.set_num_threads(threads)
    res = json.loads((tmp_path / "gpu_check.json").read_text())
    assert rc == 0 and res["errors"] == [] and res["smoke"] is True
    assert set(res["section_s"]) >= {"latency", "objects", "dataset", "train", "steps", "loader"}
    lat = res["latency"]
    assert lat["sempose-tiny fp32"]["runs"] == 1 and lat["fcos_resnet50_fpn fp32"]["median_ms"] > 0
    assert set(res["objects"]) == {"1", "2"}
    # exactly the asked number of objects is in each image
    assert all(v["detections"] == 100 and v["objects_in_image"] == int(k) for k, v in res["objects"].items())
    step = res["train_step"]["fp32"]
    assert step["loss_finite"] is True and math.isfinite(step["s_per_step"])
    # the real `sempose train` ran: its steps, a validation and a checkpoint
    train = res["train"]
    assert train["rc"] == 0 and train["validations"] == 1 and train["checkpoint"] is True
    assert (tmp_path / "train_run" / "metrics.jsonl").is_file()
    assert res["loader"]["images_per_s_per_worker"] > 0 and res["loader"]["threads_per_worker"] == 1
    proj = res["projection"]
    assert proj["workers_needed"] >= 1 and proj["ycbv_steps"] == 1_520_550 and proj["lmo_steps"] == 459_300
    assert res["convergence"] == {"skipped": "--smoke", "minutes": 3.0}
    md = (tmp_path / "gpu_check.md").read_text()
    for heading in (
        "## Latency, batch 1",
        "## Latency vs objects",
        "## Training step",
        "## `sempose train`",
        "## Data loader",
        "## Projection",
    ):
        assert heading in md
