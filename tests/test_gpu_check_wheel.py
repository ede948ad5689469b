"""benchmarks/gpu_check.py --smoke from the built wheel, as on a GPU machine with only a CUDA
PyTorch: a fresh venv that holds the wheel (``pip install --no-deps --target``) and the check's
few dependencies, no checkout on the path, no .venv of ours, no Rust toolchain on PATH
(scripts/gpu_check_from_wheel.sh; it builds the wheel unless ``WHEEL`` names one: ``make py-test``
passes the wheel it has built for wheel-check as ``SEMPOSE_TEST_WHEEL``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_gpu_check_smoke_runs_from_the_wheel_without_rust(tmp_path) -> None:
    out = tmp_path / "gc"
    env = {**os.environ, "GPU_CHECK_OUT": str(out)}
    if os.environ.get("SEMPOSE_TEST_WHEEL"):
        env["WHEEL"] = os.environ["SEMPOSE_TEST_WHEEL"]
    proc = subprocess.run(
        ["bash", str(REPO / "scripts" / "gpu_check_from_wheel.sh"), sys.executable],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "no Rust on PATH" in proc.stdout and "ok:" in proc.stdout
    res = json.loads((out / "gpu_check.json").read_text())
    assert res["errors"] == [] and res["train"]["rc"] == 0
    assert "/sp/sempose" in res["machine"]["sempose"] and str(REPO) not in res["machine"]["sempose"]
