#!/usr/bin/env bash
# benchmarks/gpu_check.py as a GPU machine with only a CUDA PyTorch runs it: from the built abi3
# wheel installed with `pip install --no-index --no-deps --target`, in a fresh venv that holds
# torch, torchvision, numpy, scipy, opencv, trimesh, pyyaml, tqdm, safetensors and their own
# dependencies (linked from PYTHON's environment) and nothing else: no sempose checkout on the
# path, no .venv of ours, no Rust toolchain on PATH, run from outside the source tree.
#
#   scripts/gpu_check_from_wheel.sh [PYTHON] [-- gpu_check args]   # default args: --smoke
#   WHEEL=dist/sempose-...whl scripts/gpu_check_from_wheel.sh ...    # skip the build
#
# The build (`maturin build --release`) is the only step that needs Rust; everything after it
# runs with PATH stripped of cargo/rustc/maturin.
set -euo pipefail

PY=${1:-python3}
[[ $# -gt 0 ]] && shift
[[ ${1:-} == "--" ]] && shift
ARGS=("$@")
[[ ${#ARGS[@]} -eq 0 ]] && ARGS=(--smoke)
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
WORK=$(mktemp -d "${TMPDIR:-/tmp}/sempose-gpu-check.XXXXXX")
trap 'rm -rf "$WORK"' EXIT
say() { echo "[gpu-check-from-wheel] $*"; }

# 1. the wheel
if [[ -z ${WHEEL:-} ]]; then
  say "maturin build --release"
  (cd "$ROOT" && "$PY" -m maturin build --release --quiet --out "$WORK/dist" >"$WORK/build.log" 2>&1) || {
    cat "$WORK/build.log"; exit 1; }
  WHEEL=$(ls "$WORK"/dist/sempose-*-abi3-*.whl)
fi
case "$(basename "$WHEEL")" in
  sempose-*-abi3-*.whl) say "wheel $(basename "$WHEEL")" ;;
  *) say "not an abi3 sempose wheel: $WHEEL"; exit 1 ;;
esac

# 2. a fresh venv with exactly the listed distributions and their requirements, linked
"$PY" -m venv --without-pip "$WORK/venv"
VPY="$WORK/venv/bin/python"
VSITE=$("$VPY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
mkdir -p "$WORK/base"
"$PY" - "$WORK/base" <<'EOF'
import os
import re
import sys
from importlib import metadata
from pathlib import Path

# scipy: sempose.synth renders the synthetic sets with its ConvexHull, pdist and Rotation
WANTED = ["torch", "torchvision", "numpy", "scipy", "opencv-python", "opencv-python-headless", "trimesh",
          "pyyaml", "tqdm", "safetensors"]
dst = Path(sys.argv[1])
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()  # noqa: E731
dists = {norm(d.metadata["Name"]): d for d in metadata.distributions()}
todo = [norm(n) for n in WANTED if norm(n) in dists]
if "trimesh" not in todo or "torch" not in todo:
    sys.exit(f"the environment lacks torch or trimesh: {sorted(todo)}")
seen: set[str] = set()
while todo:
    name = todo.pop()
    if name in seen or name not in dists:
        continue
    seen.add(name)
    for req in dists[name].requires or []:
        if "extra ==" in req:
            continue  # optional extras are not needed
        try:
            from packaging.requirements import Requirement
            r = Requirement(req)
            if r.marker is not None and not r.marker.evaluate():
                continue
            todo.append(norm(r.name))
        except Exception:
            todo.append(norm(re.split(r"[ ;<>=!~\[(]", req, maxsplit=1)[0]))
links = set()
for name in sorted(seen):
    d = dists[name]
    base = Path(d.locate_file(""))
    for f in d.files or []:
        top = f.parts[0]
        if top.endswith(".pth") or top in ("..", "bin") or top.startswith("__editable__"):
            continue
        links.add((base / top, top))
for src, top in sorted(links):
    if src.exists() and not (dst / top).exists():
        os.symlink(src, dst / top)
print(f"[gpu-check-from-wheel] linked {len(seen)} distributions: {', '.join(sorted(seen))}")
EOF
echo "$WORK/base" >"$VSITE/_sempose_gpu_check_base.pth"

# 3. the wheel, without its dependencies, into a --target folder
"$PY" -m pip install --quiet --no-index --no-deps --disable-pip-version-check --target "$WORK/sp" "$WHEEL"

# 4. run it from a copy of benchmarks/ and configs/, outside the tree, without Rust on PATH
mkdir -p "$WORK/check"
cp -r "$ROOT/benchmarks" "$ROOT/configs" "$WORK/check/"
CLEAN_PATH=""
IFS=: read -ra parts <<<"$PATH"
for d in "${parts[@]}"; do
  [[ -z $d || $d == *cargo* || $d == *rustup* || -x $d/rustc || -x $d/cargo || -x $d/maturin ]] && continue
  [[ $d == *.venv* ]] && continue
  CLEAN_PATH=${CLEAN_PATH:+$CLEAN_PATH:}$d
done
cd "$WORK"
env -i HOME="$WORK" PATH="$CLEAN_PATH" PYTHONPATH="$WORK/sp" SEMPOSE_GPU_CHECK_INSTALLED=1 \
  OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" MKL_NUM_THREADS="${MKL_NUM_THREADS:-1}" \
  "$VPY" - "$WORK/sp" <<'EOF'
import shutil
import sys
from pathlib import Path

for tool in ("cargo", "rustc", "maturin"):
    assert shutil.which(tool) is None, f"{tool} is on PATH: {shutil.which(tool)}"
import sempose
from sempose import _geom

sp = Path(sys.argv[1]).resolve()
for mod in (sempose, _geom):
    assert sp in Path(mod.__file__).resolve().parents, f"{mod.__name__} from {mod.__file__}, not the wheel"
print(f"[gpu-check-from-wheel] sempose {sempose.__version__} from {Path(sempose.__file__).parent}, no Rust on PATH")
EOF
env -i HOME="$WORK" PATH="$CLEAN_PATH" PYTHONPATH="$WORK/sp" SEMPOSE_GPU_CHECK_INSTALLED=1 \
  OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" MKL_NUM_THREADS="${MKL_NUM_THREADS:-1}" \
  "$VPY" "$WORK/check/benchmarks/gpu_check.py" --out "${GPU_CHECK_OUT:-$WORK/out}" "${ARGS[@]}" >"$WORK/run.log" 2>&1 || {
  tail -n 60 "$WORK/run.log"; say "gpu_check failed"; exit 1; }
OUTDIR=${GPU_CHECK_OUT:-$WORK/out}
grep -q "\"sempose\": \".* from $WORK/sp/sempose\"" "$OUTDIR/gpu_check.json" || {
  say "gpu_check.json does not name the wheel's sempose"; exit 1; }
say "ok: $(head -n 3 "$OUTDIR/gpu_check.md" | tail -n 1 | cut -c1-160)"
