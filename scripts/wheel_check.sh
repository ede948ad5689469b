#!/usr/bin/env bash
# `make wheel-check`: the package as a user gets it. Builds one abi3 wheel with
# `maturin build --release`, installs it into a fresh venv that sees the already-installed
# dependencies of PYTHON's environment (torch included) without reinstalling any of them, and runs
# `sempose info` and a metrics call there.
#
#   scripts/wheel_check.sh [PYTHON]     # PYTHON: interpreter of the environment with torch & co
#                                       # (default: python3; `make wheel-check` passes .venv's)
#   WHEEL=target/wheel/sempose-...whl scripts/wheel_check.sh ...   # skip the build (`make wheel-check`
#                                       # passes the one `make wheel` built)
#
# Offline: pip runs with --no-index (nothing is downloaded; a dependency that the environment
# lacks or holds outside pyproject.toml's ranges fails the check). The fresh venv sees the
# environment's packages through a folder of links that leaves out sempose itself (an editable
# install there must neither shadow the wheel nor be touched by pip).
set -euo pipefail

PY=${1:-python3}
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
WORK=$(mktemp -d "${TMPDIR:-/tmp}/sempose-wheel-check.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
say() { echo "[wheel-check] $*"; }
# The fresh venv must import sempose from the wheel: a PYTHONPATH (to a checkout's python/, say)
# would shadow it and fail the checks below for a wheel that is fine.
unset PYTHONPATH

# 1. one abi3 wheel
if [[ -z ${WHEEL:-} ]]; then
  say "maturin build --release"
  (cd "$ROOT" && "$PY" -m maturin build --release --quiet --out "$WORK/dist" >"$WORK/build.log" 2>&1) || {
    cat "$WORK/build.log"; exit 1; }
  shopt -s nullglob
  wheels=("$WORK"/dist/*.whl)
  if [[ ${#wheels[@]} -ne 1 ]]; then say "expected one wheel, got: ${wheels[*]:-none}"; exit 1; fi
  WHEEL=${wheels[0]}
fi
if [[ ! -f $WHEEL ]]; then say "no wheel at WHEEL=$WHEEL"; exit 1; fi
WHEEL=$(cd "$(dirname "$WHEEL")" && pwd)/$(basename "$WHEEL")
case "$(basename "$WHEEL")" in
  sempose-*-abi3-*.whl) say "wheel $(basename "$WHEEL")" ;;
  *) say "not an abi3 wheel: $(basename "$WHEEL")"; exit 1 ;;
esac

# 2. a fresh venv beside the environment's packages (minus sempose)
# (without pip or setuptools of its own: the environment's pip installs into it, and its own
# setuptools would shadow the environment's and count as a requirement to upgrade)
"$PY" -m venv --without-pip "$WORK/venv"
VPY="$WORK/venv/bin/python"
VSITE=$("$VPY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
mkdir -p "$WORK/base"
"$PY" - "$WORK/base" <<'EOF'
import os, sys, sysconfig
from pathlib import Path
dst = Path(sys.argv[1])
sites = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
for site in sites:
    for entry in sorted(Path(site).iterdir()):
        n = entry.name.lower()
        if n.startswith(("sempose", "__editable__", "_sempose")) or n.endswith(".pth"):
            continue
        if not (dst / entry.name).exists():
            os.symlink(entry, dst / entry.name)
EOF
echo "$WORK/base" >"$VSITE/_sempose_wheel_check_base.pth"

# 3. install the wheel; pip may not fetch or reinstall anything
say "pip install --no-index $(basename "$WHEEL")"
"$PY" -m pip --python "$VPY" install --quiet --no-index --disable-pip-version-check "$WHEEL" 2>&1 | tee "$WORK/pip.log"
for pkg in torch numpy scipy torchvision; do
  if [[ -e "$VSITE/$pkg" ]]; then say "pip installed $pkg into the fresh venv"; exit 1; fi
done
if grep -qiE "collecting|downloading|uninstalling" "$WORK/pip.log"; then say "pip fetched or replaced packages"; exit 1; fi

# 4. run it, from outside the source tree
cd "$WORK"
"$WORK/venv/bin/sempose" info --config sempose-r18-cpu >"$WORK/info.txt"
say "sempose info: $(head -n 1 "$WORK/info.txt")"
"$VPY" - "$VSITE" <<'EOF'
import sys
from pathlib import Path

import numpy as np
import torch

import sempose
from sempose import _geom, metrics

# The test scaffolding (visibility baseline, step-by-step MBD hooks) is built only with the cargo
# feature `testing` (`make build`); the wheel users get must not ship it.
assert not hasattr(_geom, "_testing"), "the wheel ships the test scaffolding sempose._geom._testing"
try:
    import sempose._geom._testing  # noqa: F401
except ImportError:
    pass
else:
    raise AssertionError("the wheel ships the test scaffolding sempose._geom._testing")

site = Path(sys.argv[1]).resolve()
for mod in (sempose, _geom):
    assert site in Path(mod.__file__).resolve().parents, f"{mod.__name__} from {mod.__file__}, not the wheel"
assert site not in Path(torch.__file__).resolve().parents, "torch was installed into the venv"
rng = np.random.default_rng(0)
pts = rng.normal(size=(500, 3)) * 40.0
R = np.eye(3)[None]
t_e, t_g = np.array([[1.0, 2.0, 3.0]]), np.zeros((1, 3))
got = metrics.add(pts, R, t_e, R, t_g)[0]
assert abs(got - np.sqrt(14.0)) < 1e-9, got
d = np.linalg.norm(pts[:, None] - (pts + t_e)[None], axis=2).min(axis=1).mean()
got_s = metrics.add_s(pts, R, t_e, R, t_g)[0]
assert abs(got_s - d) < 1e-9, (got_s, d)
print(f"[wheel-check] sempose {sempose.__version__} from the wheel, torch {torch.__version__} "
      f"from {Path(torch.__file__).parent.parent}: add = {got:.6f}, add_s = {got_s:.6f} (numpy {d:.6f})")
EOF
say "ok"
