"""A prepared GPU check: run it once on a GPU machine; it fits in 8 minutes on one H100.

    python benchmarks/gpu_check.py --out runs/gpu_check             # on the GPU machine
    python benchmarks/gpu_check.py --smoke --out /tmp/gpu_check     # tiny sizes on the CPU (tests)

It needs only the installed ``sempose`` wheel and torch, torchvision, numpy, scipy, opencv, trimesh,
pyyaml, tqdm, safetensors: no Rust toolchain, no checkout ``.venv`` (the README, "Training on
YCB-V / LM-O", says how to install the wheel beside an existing CUDA torch;
``scripts/gpu_check_from_wheel.sh`` does it in a fresh venv). ``configs/`` is read from beside this
file.

Writes ``gpu_check.json`` (every number, the machine, the settings) and ``gpu_check.md`` (the
tables) to ``--out`` when each section ends, so a run cut short keeps what it measured. Each
section has its own time budget (``SECTION_BUDGET_S``; a timing loop stops at its budget and
records how many runs it made).

Sections:

1. **machine**: GPU, driver, CUDA, cuDNN, torch, TF32 settings, CPU.
2. **latency** at 640x480, batch 1, of sempose-r50 end to end (uint8 image and K in, poses out:
   copy, forward, post-processing with top-k/NMS, decoding, copy back), CUDA events, median and
   p90 of ``--runs`` calls: fp32 (TF32 convolutions and matmuls, named so), bf16 (contiguous
   weights), bf16 + channels_last; beside it torchvision's ``fcos_resnet50_fpn`` (``weights=None``,
   same input, its own post-processing) in fp32 and bf16 + channels_last. ``torch.compile`` comes
   last (section **compile**), as its compilation takes the longest.
3. **objects**: latency with exactly 1, 4, 16 and 64 objects rendered in the image, every
   candidate kept (score threshold 0), to show the time does not grow with the objects.
4. **train**: 100 steps of the real ``sempose train --config configs/ycbv.yaml`` (a subprocess;
   weights off) on a synthetic 640x480 set rendered here, with ``--workers`` loader workers,
   pinned memory, AMP, a checkpoint, a validation and the wall time projected for the paper's
   schedule (``configs/ycbv.yaml``, ``configs/lmo.yaml``) and the short one.
5. **steps**: the step alone on one batch of that set, fp32 / bf16 / bf16 + channels_last (and
   compiled, in **compile**), with the peak memory.
6. **loader**: the configs/ycbv.yaml pipeline's images/s of one worker (one torch, OpenCV and
   core thread), the rate of ``--workers`` workers, and the workers a measured step needs.
7. **convergence**: a 3-minute ``sempose demo`` on the GPU (the demo's recipe, device cuda), scored
   on its test split beside the demo's targets (the CPU demo's numbers: docs/performance.md).

``--smoke``: the same code with tiny sizes on the CPU (a 64x48 input, a small network, 4 steps of
``sempose train``; about a minute on 2 shared cores; the convergence run is left to the demo's own
tests), run by ``tests/test_gpu_check.py`` so the script cannot rot. Its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
if (ROOT / "python" / "sempose").is_dir() and os.environ.get("SEMPOSE_GPU_CHECK_INSTALLED") != "1":
    sys.path.insert(0, str(ROOT / "python"))  # a checkout; an installed wheel otherwise
CONFIGS = ROOT / "configs"

#: Seconds each section may take on one H100 (the sum stays under 8 minutes).
SECTION_BUDGET_S = {
    "machine": 5.0,
    "latency": 45.0,
    "objects": 25.0,
    "dataset": 25.0,
    "train": 100.0,
    "steps": 35.0,
    "loader": 20.0,
    "compile": 35.0,
    "convergence": 190.0,  # the demo's own 3-minute budget, plus its start
}
assert sum(SECTION_BUDGET_S.values()) <= 480.0
SMOKE_BUDGET_S = 60.0

#: YCB-V's camera (BOP camera_uw.json) at 640x480.
YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)

SMOKE_MODEL = {
    "input_size": [64, 48],
    "neck": {"channels": 16},
    "head": {"gn_groups": 4, "num_convs": 1},
}


# ---------------------------------------------------------------------------------------------
# timing


def timed(
    fn: Callable[[], Any], device: torch.device, warmup: int, runs: int, budget_s: float = math.inf
) -> dict[str, Any]:
    """Median/p90/min milliseconds of ``runs`` calls of ``fn`` after ``warmup`` calls: CUDA events
    around each call on a GPU (the event pair brackets everything the call queued), otherwise
    ``perf_counter``. Stops after ``budget_s`` seconds (at least one timed call; ``runs`` says
    how many were made)."""
    t_end = time.perf_counter() + budget_s
    for _ in range(warmup):
        fn()
    ms: list[float] = []
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        for _ in range(runs):
            if ms and time.perf_counter() > t_end:
                break
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            fn()
            end.record()
            end.synchronize()
            ms.append(start.elapsed_time(end))
    else:
        for _ in range(runs):
            if ms and time.perf_counter() > t_end:
                break
            t0 = time.perf_counter()
            fn()
            ms.append((time.perf_counter() - t0) * 1e3)
    ms.sort()
    return {
        "median_ms": statistics.median(ms),
        "p90_ms": ms[min(len(ms) - 1, int(0.9 * len(ms)))],
        "min_ms": ms[0],
        "runs": len(ms),
        "warmup": warmup,
    }


def amp_dtype(device: torch.device) -> torch.dtype | None:
    if device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def machine(device: torch.device) -> dict[str, Any]:
    from sempose.device import device_name

    info: dict[str, Any] = {
        "device": device_name(device),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cpu": device_name(torch.device("cpu")),
        "cpu_count": os.cpu_count(),
    }
    if device.type == "cuda":
        import subprocess

        p = torch.cuda.get_device_properties(device)
        try:
            driver = (
                subprocess.run(
                    ["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                    capture_output=True,
                    text=True,
                    timeout=10,
                )
                .stdout.split("\n")[0]
                .strip()
            )
        except (OSError, subprocess.SubprocessError):
            driver = "unknown (no nvidia-smi)"
        info.update(
            driver=driver,
            cuda=torch.version.cuda,
            cudnn=torch.backends.cudnn.version(),
            gpu_memory_gib=round(p.total_memory / 2**30, 1),
            compute_capability=f"{p.major}.{p.minor}",
            bf16=torch.cuda.is_bf16_supported(),
            tf32_matmul=torch.backends.cuda.matmul.allow_tf32,
            tf32_cudnn=torch.backends.cudnn.allow_tf32,
            cudnn_benchmark=torch.backends.cudnn.benchmark,
        )
    import sempose

    info["sempose"] = f"{sempose.__version__} from {Path(sempose.__file__).parent}"
    return info


# ---------------------------------------------------------------------------------------------
# sections


def _model_config(smoke: bool) -> Any:
    from sempose.model import load_config

    if smoke:
        return load_config("sempose-r18-cpu", {**SMOKE_MODEL, "objects": list(range(1, 9))})
    # the recipe's architecture (frozen BN, frozen stem + layer1) without needing the weights file
    return load_config(
        "sempose-r50", {"objects": list(range(1, 22)), "backbone": {"norm": "frozen_bn", "frozen_stages": 2}}
    )


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3)).astype(np.uint8), (0, 0), 2)


def _K(w: int, h: int) -> np.ndarray:
    fx, fy, cx, cy = YCBV_K
    s = w / 640.0
    return np.array([[fx * s, 0, cx * s], [0, fy * h / 480.0, cy * h / 480.0], [0, 0, 1]])


def latency(
    args: argparse.Namespace, device: torch.device, res: dict[str, Any], compiled: bool = False
) -> None:
    """Section 1; ``compiled``: only the ``torch.compile`` variant (run last: its compilation
    takes minutes, and the other sections must not wait for it)."""
    import torchvision

    from sempose.model import build_model
    from sempose.predict import SEMPose as Predictor

    mcfg = _model_config(args.smoke)
    w, h = mcfg.input_size
    img, K = _image(h, w), _K(w, h)
    out: dict[str, Any] = res.setdefault("latency", {"input": f"{w}x{h}", "batch": 1})
    torch.manual_seed(0)
    model = build_model(mcfg).eval()
    amp = amp_dtype(device)
    half = str(amp).split(".")[-1] if amp is not None else None
    fp32 = "fp32 (TF32)" if device.type == "cuda" and torch.backends.cudnn.allow_tf32 else "fp32"
    # (name, autocast dtype, channels_last, compiled)
    variants: list[tuple[str, torch.dtype | None, bool, bool]] = [(fp32, None, False, False)]
    if amp is not None:
        variants += [(f"{half}", amp, False, False), (f"{half}+channels_last", amp, True, False)]
    if compiled:
        variants = [(f"{half + '+channels_last' if half else 'fp32'}+compile", amp, amp is not None, True)]
    budget = args.budget["compile" if compiled else "latency"] / (len(variants) + (0 if compiled else 2))
    prefix = "sempose-tiny" if args.smoke else "sempose-r50"
    for name, dt, cl, comp in variants:
        try:
            net = Predictor(model, device=device, amp=dt)
            if dt is not None and not cl:  # the predictor's default under AMP is channels_last
                net.model = net.model.to(memory_format=torch.contiguous_format)
            if comp:
                net.model = torch.compile(net.model, dynamic=False)  # attributes stay reachable
            t0 = time.time()
            net.predict(img, K)  # first call (compilation)
            first_s = time.time() - t0
            r = timed(lambda net=net: net.predict(img, K), device, args.warmup, args.runs, budget)
            out[f"{prefix} {name}"] = {**r, "first_call_s": first_s}
        except Exception as exc:  # a variant that does not work here is a result, not a crash
            out[f"{prefix} {name}"] = {"error": f"{type(exc).__name__}: {exc}"}
        finally:
            model = model.to(memory_format=torch.contiguous_format)
        write(args, res)
    if compiled:
        return
    # torchvision FCOS on the same input, its own transform and post-processing included
    torch.manual_seed(0)
    fcos = torchvision.models.detection.fcos_resnet50_fpn(
        weights=None, weights_backbone=None, num_classes=len(mcfg.objects) + 1, min_size=h, max_size=w
    )
    fcos = fcos.eval().to(device)
    for name, dt in [(fp32, None)] + ([(f"{half}+channels_last", amp)] if amp else []):
        m = fcos.to(memory_format=torch.channels_last) if dt is not None else fcos

        @torch.no_grad()
        def run(m: Any = m, dt: torch.dtype | None = dt) -> Any:
            x = torch.from_numpy(img).to(device).permute(2, 0, 1).float().div_(255.0)
            if dt is None:
                o = m([x])
            else:
                with torch.autocast(device_type="cuda", dtype=dt):
                    o = m([x])
            return [{k: v.float().cpu() for k, v in d.items()} for d in o]

        try:
            out[f"fcos_resnet50_fpn {name}"] = timed(run, device, args.warmup, args.runs, budget)
        except Exception as exc:
            out[f"fcos_resnet50_fpn {name}"] = {"error": f"{type(exc).__name__}: {exc}"}
        write(args, res)


def render_images(
    counts: list[int], w: int, h: int, out: Path, faces: int
) -> dict[int, tuple[np.ndarray, np.ndarray, int]]:
    """One image per object count, rendered by ``sempose.synth`` (far, spread-out objects)."""
    from sempose.data.bop import BopDataset
    from sempose.synth import CameraSpec, SynthConfig, generate
    from sempose.synth.scenes import SceneConfig

    s = w / 640.0
    cam = CameraSpec(
        width=w, height=h, fx=YCBV_K[0] * s, fy=YCBV_K[1] * s, cx=YCBV_K[2] * s, cy=YCBV_K[3] * s
    )
    images = {}
    for n in counts:
        far = n > 4
        scene = SceneConfig(
            min_objects=n,  # exactly n objects placed
            max_objects=n,
            min_depth=1500.0 if far else 600.0,
            max_depth=3500.0 if far else 1200.0,
            spread=0.35 if far else 0.14,
            min_visib_fract=0.0,
        )
        root = generate(
            out / f"objects{n}",
            SynthConfig(train_images=0, test_images=1, seed=n, target_faces=faces, camera=cam, scene=scene),
            progress=False,
        ).root
        split = BopDataset(root).split("test")
        (sid, im) = split.image_ids[0]
        K = np.array(split.camera(sid, im)["K"], dtype=np.float64)
        images[n] = (split.rgb(sid, im), K, len(split.gts(sid, im)))
    return images


def objects_sweep(args: argparse.Namespace, device: torch.device, res: dict[str, Any], work: Path) -> None:
    from sempose.model import build_model
    from sempose.predict import SEMPose as Predictor

    mcfg = _model_config(args.smoke)
    mcfg.postprocess.score_thresh = 0.0  # every candidate through NMS and decoding: the worst case
    w, h = (160, 120) if args.smoke else tuple(mcfg.input_size)
    counts = [1, 2] if args.smoke else [1, 4, 16, 64]  # smoke: two tiny renders
    images = render_images(counts, w, h, work, 300 if args.smoke else 2000)
    torch.manual_seed(0)
    net = Predictor(build_model(mcfg), device=device, amp=amp_dtype(device))
    out: dict[str, Any] = {}
    res["objects"] = out
    for n, (img, K, n_gt) in images.items():
        budget = args.budget["objects"] / len(images)
        # raw: every top-k candidate decoded (the final-detection filter would hide the worst case)
        r = timed(lambda img=img, K=K: net.predict(img, K, raw=True), device, args.warmup, args.runs, budget)
        out[str(n)] = {**r, "objects_in_image": n_gt, "detections": len(net.predict(img, K, raw=True))}
        write(args, res)


def loader_dataset(args: argparse.Namespace, work: Path) -> tuple[Any, Any, Any]:
    """``(dataset, train config, model config)``: the YCB-V config's pipeline on ``--dataset-root``
    or on a synthetic 640x480 split with YCB-V's camera."""
    from sempose.data.bop import BopDataset
    from sempose.data.dataset import BopTrainDataset
    from sempose.model import load_config as load_model
    from sempose.train.config import load_config

    cfg = load_config(CONFIGS / "ycbv.yaml", ["data.root=unused"])
    if args.dataset_root:
        root, split_name = Path(args.dataset_root), args.split
        objects = None
    else:
        from sempose.synth import CameraSpec, SynthConfig, generate
        from sempose.synth.scenes import SceneConfig

        w, h = (160, 120) if args.smoke else (640, 480)
        s = w / 640.0
        cam = CameraSpec(
            width=w, height=h, fx=YCBV_K[0] * s, fy=YCBV_K[1] * s, cx=YCBV_K[2] * s, cy=YCBV_K[3] * s
        )
        n = 4 if args.smoke else args.loader_images
        root = generate(
            work / "loader",
            SynthConfig(
                train_images=n,
                test_images=0,
                images_per_scene=n // 2,  # two scenes: the second validates `sempose train`
                target_faces=300 if args.smoke else 3000,
                workers=max(1, min(8, os.cpu_count() or 1)),
                camera=cam,
                scene=SceneConfig(min_objects=3, max_objects=8),
            ),
            progress=False,
        ).root
        split_name = "train_pbr"
        objects = list(range(1, 9))
    overrides: dict[str, Any] = {"backbone": {"weights": None, "norm": "frozen_bn", "frozen_stages": 2}}
    if objects is not None:
        overrides["objects"] = objects
    if args.smoke:
        overrides.update(SMOKE_MODEL)
    mcfg = load_model(cfg.model, {**cfg.model_overrides, **overrides})
    args.dataset = (Path(root), split_name, objects)
    split = BopDataset(root).split(split_name)
    ds = BopTrainDataset(
        [(split, 1.0)],
        objects=mcfg.objects,
        input_size=mcfg.input_size,
        augment=cfg.data.augment,
        strategy=mcfg.assigner,
        min_visib_fract=cfg.data.min_visib_fract,
        assign_kwargs=mcfg.assign_kwargs(),
    )
    return ds, cfg, mcfg


def loader(args: argparse.Namespace, res: dict[str, Any], ds: Any) -> None:
    """Images/s of one worker as the trainer's workers run (one torch, OpenCV and core thread
    each), then of ``--workers`` workers."""
    import cv2
    from torch.utils.data import DataLoader

    from sempose.data.dataset import collate
    from sempose.train.trainer import _worker_init

    n = len(ds)
    t_end = time.perf_counter() + args.budget["loader"] / 2
    threads, cv_threads = torch.get_num_threads(), cv2.getNumThreads()
    kwargs = ds.assign_kwargs
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    ds.assign_kwargs = {**(kwargs or {}), "num_threads": 1}  # the visibility maps' core threads too
    try:
        ds[(0, 1)]
        t0 = time.perf_counter()
        m = 0
        while m < (2 if args.smoke else 48) and (m == 0 or time.perf_counter() < t_end):
            ds[(m % n, m + 7)]
            m += 1
        per_worker = m / (time.perf_counter() - t0)
    finally:
        torch.set_num_threads(threads)
        cv2.setNumThreads(cv_threads)
        ds.assign_kwargs = kwargs
    out: dict[str, Any] = {
        "images_per_s_per_worker": per_worker,
        "threads_per_worker": 1,
        "images": m,
        "image_size": [ds.width, ds.height],
    }
    res["loader"] = out
    write(args, res)
    if args.smoke:
        return  # no worker processes in the test suite (their start-up alone takes seconds)
    workers = args.workers
    keys = [(i % n, 1000 + i) for i in range(max(4 * workers, 32))]
    dl = DataLoader(
        ds,
        batch_size=2,
        sampler=keys,
        num_workers=workers,
        collate_fn=collate,
        worker_init_fn=_worker_init,
        multiprocessing_context="spawn",
    )
    it = iter(dl)
    next(it)  # worker start-up excluded
    t0 = time.perf_counter()
    seen = 0
    for b in it:
        seen += len(b["images"])
    out[f"images_per_s_{workers}_workers"] = seen / max(time.perf_counter() - t0, 1e-9)
    out["workers"] = workers
    write(args, res)


def paper_steps() -> dict[str, int]:
    """Total steps of the shipped GPU recipes (one process), from their files."""
    from sempose.train.config import load_config

    out = {}
    for name in ("ycbv", "lmo", "ycbv-short"):
        cfg = load_config(CONFIGS / f"{name}.yaml", ["data.root=unused"])
        sc = cfg.schedule
        epoch = cfg.data.epoch_size or 0
        out[name] = sc.iterations if sc.iterations is not None else sc.epochs * (epoch // sc.batch_size)
    return out


def train_cli(args: argparse.Namespace, device: torch.device, res: dict[str, Any]) -> None:
    """100 steps of the real ``sempose train --config configs/ycbv.yaml`` in a subprocess."""
    import subprocess

    root, split, objects = args.dataset
    out_dir = Path(args.out) / "train_run"
    steps = 4 if args.smoke else 100
    sets = [
        f"data.root={root}",
        f"data.train=[{{split: {split}, ratio: 1.0}}]",
        "data.epoch_size=null",
        f"data.val.split={split}",
        "data.val.scenes=[1]",
        f"data.val.max_images={2 if args.smoke else 20}",
        f"data.num_workers={0 if args.smoke else args.workers}",
        "model_overrides.backbone.weights=null",
        "model_overrides.backbone.norm=frozen_bn",  # the recipe's architecture without the file
        "model_overrides.backbone.frozen_stages=2",
        f"schedule.iterations={steps}",
        f"schedule.val_every={steps}",
        f"schedule.ckpt_every={steps // 2}",
        f"schedule.log_every={max(1, steps // 4)}",
        f"schedule.device={device.type}",
    ]
    if objects is not None:
        sets.append(f"model_overrides.objects=[{','.join(map(str, objects))}]")
    if args.smoke:
        sets += [f"model_overrides.{k}={json.dumps(v)}" for k, v in _flat(SMOKE_MODEL).items()]
        sets += ["schedule.batch_size=2", "data.val.batch_size=2", "schedule.threads=1"]
    cmd = [
        sys.executable,
        "-m",
        "sempose.cli",
        "train",
        "--config",
        str(CONFIGS / "ycbv.yaml"),
        "--out",
        str(out_dir),
    ]
    cmd += [a for kv in sets for a in ("--set", kv)]
    t0 = time.time()
    out: dict[str, Any] = {"command": " ".join(cmd[1:]), "steps": steps}
    res["train"] = out
    try:
        proc = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=args.budget["train"],
            env={**os.environ, "PYTHONPATH": _pythonpath()},
        )
        out["rc"] = proc.returncode
        out["stderr_tail"] = proc.stderr[-1500:]
    except subprocess.TimeoutExpired as exc:
        out["rc"] = None
        out["error"] = f"past its budget of {args.budget['train']:g} s"
        out["stderr_tail"] = (
            (exc.stderr or b"")[-1500:].decode(errors="replace")
            if isinstance(exc.stderr, bytes)
            else str(exc.stderr)[-1500:]
        )
    out["wall_s"] = time.time() - t0
    recs = []
    log = out_dir / "metrics.jsonl"
    if log.is_file():
        recs = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    train = [r for r in recs if r.get("kind") == "train"]
    val = [r for r in recs if r.get("kind") == "val"]
    out["checkpoint"] = (out_dir / "latest.pt").is_file()
    out["validations"] = len(val)
    if val:
        out["val_time_s"] = val[-1].get("val_time_s")
    if train:
        out["images_per_s"] = train[-1].get("images_per_s")
        out["final_loss"] = train[-1].get("loss")
    proj = next((r["projected_total_h"] for r in reversed(train) if "projected_total_h" in r), None)
    if proj is not None:
        s_step = proj * 3600.0 / steps  # the trainer's own projection: its measured s/step
        out["s_per_step"] = s_step
        out["projected_h"] = {name: n * s_step / 3600.0 for name, n in paper_steps().items()}
    if out.get("rc") not in (0, None):
        res["errors"].append(f"train: sempose train exited with {out['rc']}")


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _pythonpath() -> str:
    """The subprocesses import the same sempose as this process."""
    import sempose

    here = str(Path(sempose.__file__).resolve().parents[1])
    return os.pathsep.join([here, *(p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p)])


def convergence(args: argparse.Namespace, device: torch.device, res: dict[str, Any]) -> None:
    """A short ``sempose demo`` on this device, scored on its test split."""
    import subprocess

    out_dir = Path(args.out) / "demo_run"
    minutes = 3.0
    if args.smoke:  # the demo's own tests run it on the CPU; minutes, not seconds
        res["convergence"] = {"skipped": "--smoke", "minutes": minutes}
        return
    cmd = [sys.executable, "-m", "sempose.cli", "demo", "--minutes", str(minutes), "--out", str(out_dir)]
    cmd += ["--no-progress", "--set", f"schedule.device={device.type}"]
    out: dict[str, Any] = {"command": " ".join(cmd[1:]), "minutes": minutes}
    res["convergence"] = out
    t0 = time.time()
    try:
        proc = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=args.budget["convergence"],
            env={**os.environ, "PYTHONPATH": _pythonpath()},
        )
        out["rc"] = proc.returncode
        out["stdout_tail"] = proc.stdout[-2500:]
        if proc.returncode != 0:
            out["stderr_tail"] = proc.stderr[-1500:]
            res["errors"].append(f"convergence: sempose demo exited with {proc.returncode}")
    except subprocess.TimeoutExpired:
        out["error"] = f"past its budget of {args.budget['convergence']:g} s"
    out["wall_s"] = time.time() - t0
    metrics = out_dir / "eval" / "metrics.json"
    if metrics.is_file():
        m = json.loads(metrics.read_text())
        out["overall"] = {k: v for k, v in m.get("overall", {}).items() if isinstance(v, int | float)}
    out["cpu_reference"] = (
        "docs/performance.md (the CPU demo's numbers) and the demo's targets in stdout_tail"
    )


def train_step(
    args: argparse.Namespace,
    device: torch.device,
    res: dict[str, Any],
    ds: Any,
    mcfg: Any,
    compiled: bool = False,
) -> None:
    """The step alone on one batch: fp32 / bf16 / bf16 + channels_last (``compiled``: only the
    ``torch.compile`` variant), fused AdamW, clipping; median time and peak memory."""
    from sempose.data.dataset import collate
    from sempose.model import build_model
    from sempose.train.batch import pack_batch
    from sempose.train.trainer import sempose_step

    bs = 2 if args.smoke else 16
    n = len(ds)
    pin = device.type == "cuda"
    batch = pack_batch(collate([ds[(i % n, 100 + i)] for i in range(bs)]), pin=pin)
    out: dict[str, Any] = res.setdefault(
        "train_step", {"batch": bs, "input": f"{mcfg.input_size[0]}x{mcfg.input_size[1]}"}
    )
    amp = amp_dtype(device)
    half = str(amp).split(".")[-1] if amp is not None else None
    # (name, autocast dtype, channels_last, compiled)
    modes: list[tuple[str, torch.dtype | None, bool, bool]] = [
        ("fp32 (TF32)" if pin else "fp32", None, False, False)
    ]
    if amp is not None:
        modes += [(half or "", amp, False, False), (f"{half}+channels_last", amp, True, False)]
    if compiled:
        modes = [(f"{half + '+channels_last' if half else 'fp32'}+compile", amp, amp is not None, True)]
    budget = args.budget["compile" if compiled else "steps"] / len(modes)
    for name, dt, cl, comp in modes:
        try:
            torch.manual_seed(0)
            model = build_model(mcfg).to(device).train()
            if cl:
                model = model.to(memory_format=torch.channels_last)
            model._sempose_channels_last = cl  # type: ignore[assignment]
            params = [p for p in model.parameters() if p.requires_grad]
            opt = torch.optim.AdamW(params, lr=1e-4, weight_decay=5e-4, fused=device.type in ("cpu", "cuda"))
            scaler = torch.amp.GradScaler(device.type, enabled=dt == torch.float16)
            run_model: Any = torch.compile(model) if comp else model
            if comp:
                run_model._sempose_channels_last = cl

            def step(
                run_model: Any = run_model,
                opt: Any = opt,
                scaler: Any = scaler,
                dt: Any = dt,
                params: Any = params,
            ) -> torch.Tensor:
                opt.zero_grad(set_to_none=True)
                with torch.autocast(
                    device_type=device.type, dtype=dt or torch.float32, enabled=dt is not None
                ):
                    losses = sempose_step(run_model, batch, device)
                scaler.scale(losses["loss"]).backward()
                scaler.unscale_(opt)
                torch.nn.utils.clip_grad_norm_(params, 35.0)
                scaler.step(opt)
                scaler.update()
                return losses["loss"].detach()

            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            t0 = time.time()
            step()  # first step (cuDNN autotuning, compilation)
            first_s = time.time() - t0
            r = timed(step, device, 0 if args.smoke else 2, args.train_steps, budget)
            r["first_step_s"] = first_s
            r["s_per_step"] = r["median_ms"] / 1e3
            r["images_per_s"] = bs / r["s_per_step"]
            r["loss_finite"] = math.isfinite(float(step()))
            if device.type == "cuda":
                r["peak_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
            out[name] = r
            del model, opt, run_model
            if device.type == "cuda":
                torch.cuda.empty_cache()
        except Exception as exc:
            out[name] = {"error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc(limit=3)}
        write(args, res)


def projections(res: dict[str, Any]) -> None:
    """Wall time of the shipped recipes at the measured step time (``sempose train``'s own where
    it ran, else the fastest step variant), and the workers one such step needs."""
    ts = res.get("train_step", {})
    steps = [v["s_per_step"] for v in ts.values() if isinstance(v, dict) and "s_per_step" in v]
    s = res.get("train", {}).get("s_per_step")
    source = "sempose train (loader, logging and checkpoint included)"
    if s is None and steps:
        s, source = min(steps), "fastest step variant (one batch, no loader)"
    if s is None:
        return
    p: dict[str, Any] = {"s_per_step": s, "from": source}
    p.update({f"{name}_steps": n for name, n in paper_steps().items()})
    p.update({f"{name}_hours": n * s / 3600.0 for name, n in paper_steps().items()})
    per_worker = res.get("loader", {}).get("images_per_s_per_worker")
    if per_worker:
        p["workers_needed"] = math.ceil(ts.get("batch", 16) / s / per_worker)
    res["projection"] = p


# ---------------------------------------------------------------------------------------------
# output


def markdown(res: dict[str, Any]) -> str:
    m = res.get("machine", {})
    lines = [
        f"# GPU check ({'smoke, numbers meaningless' if res.get('smoke') else 'full'})",
        "",
        f"Machine: {m.get('device')}; driver {m.get('driver')}; CPU {m.get('cpu')} ({m.get('cpu_count')} "
        f"cores); torch {m.get('torch')}, CUDA {m.get('cuda')}, cuDNN {m.get('cudnn')}; TF32 matmul "
        f"{m.get('tf32_matmul')}, cuDNN {m.get('tf32_cudnn')}; sempose {m.get('sempose')}. "
        f"Command: `{res.get('command')}`. Wall time {res.get('wall_s', 0):.0f} s.",
        "",
    ]

    def cell(v: Any) -> str:
        if not isinstance(v, dict):
            return str(v)
        if "error" in v:
            return f"error: {v['error'][:80]}"
        return f"{v['median_ms']:.2f} (p90 {v['p90_ms']:.2f})"

    lat = res.get("latency", {})
    if lat:
        lines += [
            f"## Latency, batch 1, {lat.get('input')} (ms, median of runs, end to end)",
            "",
            "| model / precision | ms |",
            "|---|---|",
        ]
        lines += [f"| {k} | {cell(v)} |" for k, v in lat.items() if isinstance(v, dict)]
        lines.append("")
    obj = res.get("objects", {})
    if obj:
        lines += [
            "## Latency vs objects in the image (score threshold 0)",
            "",
            "| objects asked | in image | detections | ms |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {k} | {v.get('objects_in_image')} | {v.get('detections')} | {cell(v)} |"
            for k, v in obj.items()
        ]
        lines.append("")
    ts = res.get("train_step", {})
    if ts:
        lines += [
            f"## Training step, batch {ts.get('batch')}, {ts.get('input')}",
            "",
            "| precision | s/step | images/s | peak GiB |",
            "|---|---|---|---|",
        ]
        for k, v in ts.items():
            if isinstance(v, dict):
                if "error" in v:
                    lines.append(f"| {k} | error: {v['error'][:80]} | | |")
                else:
                    gib = v.get("peak_memory_gib", float("nan"))
                    lines.append(f"| {k} | {v['s_per_step']:.3f} | {v['images_per_s']:.1f} | {gib:.1f} |")
        lines.append("")
    tr = res.get("train", {})
    if tr:
        lines += [f"## `sempose train`, {tr.get('steps')} steps of configs/ycbv.yaml (synthetic set)", ""]
        for k in (
            "rc",
            "wall_s",
            "s_per_step",
            "images_per_s",
            "validations",
            "val_time_s",
            "checkpoint",
            "error",
        ):
            if k in tr:
                v = tr[k]
                lines.append(f"- {k}: {v:.3f}" if isinstance(v, float) else f"- {k}: {v}")
        for name, h in tr.get("projected_h", {}).items():
            lines.append(f"- projected wall time of configs/{name}.yaml: {h:.1f} h")
        lines.append("")
    ld = res.get("loader", {})
    if ld:
        lines += ["## Data loader (configs/ycbv.yaml pipeline)", ""]
        lines += [f"- {k}: {v:.1f}" if isinstance(v, float) else f"- {k}: {v}" for k, v in ld.items()]
        lines.append("")
    pr = res.get("projection", {})
    if pr:
        lines += ["## Projection", ""]
        lines += [f"- {k}: {v:.3f}" if isinstance(v, float) else f"- {k}: {v}" for k, v in pr.items()]
        lines.append("")
    cv = res.get("convergence", {})
    if cv:
        lines += [f"## Convergence: `sempose demo` for {cv.get('minutes')} min on this device", ""]
        for k in ("rc", "wall_s", "error"):
            if k in cv:
                lines.append(f"- {k}: {cv[k]:.1f}" if isinstance(cv[k], float) else f"- {k}: {cv[k]}")
        for k, v in cv.get("overall", {}).items():
            lines.append(f"- {k}: {v:.2f}" if isinstance(v, float) else f"- {k}: {v}")
        lines += [f"- CPU reference: {cv.get('cpu_reference')}", ""]
        if cv.get("stdout_tail"):
            lines += ["```", cv["stdout_tail"].strip()[-1500:], "```", ""]
    if res.get("errors"):
        lines += ["## Errors", ""] + [f"- {e}" for e in res["errors"]]
    if res.get("skipped"):
        lines += ["", "## Skipped", ""] + [f"- {e}" for e in res["skipped"]]
    return "\n".join(lines) + "\n"


def write(args: argparse.Namespace, res: dict[str, Any]) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res["wall_s"] = time.time() - res["_t0"]
    for name, text in (
        (
            "gpu_check.json",
            json.dumps({k: v for k, v in res.items() if not k.startswith("_")}, indent=2, default=str),
        ),
        ("gpu_check.md", markdown(res)),
    ):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        os.replace(tmp, out / name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, default=Path("runs/gpu_check"), help="output folder (runs/gpu_check)")
    ap.add_argument("--smoke", action="store_true", help="tiny sizes on the CPU (the test suite)")
    ap.add_argument("--device", default="auto", help="auto | cuda | cpu (default auto; --smoke: cpu)")
    ap.add_argument("--runs", type=int, default=None, help="timed calls per latency (default 200; smoke 2)")
    ap.add_argument("--warmup", type=int, default=None, help="untimed calls first (default 20; smoke 1)")
    ap.add_argument(
        "--train-steps", type=int, default=None, help="timed training steps (default 10; smoke 2)"
    )
    ap.add_argument("--workers", type=int, default=8, help="DataLoader workers for the loader check (8)")
    ap.add_argument("--loader-images", type=int, default=48, help="synthetic 640x480 images rendered (48)")
    ap.add_argument("--no-compile", dest="compile", action="store_false", help="skip torch.compile")
    ap.add_argument(
        "--dataset-root", default=None, help="a real BOP dataset for the loader (default: synthetic)"
    )
    ap.add_argument("--split", default="train_pbr", help="its split (train_pbr)")
    ap.add_argument(
        "--budget-scale",
        type=float,
        default=1.0,
        help="multiply every section's time budget (SECTION_BUDGET_S) by this (1)",
    )
    ap.add_argument(
        "--sections",
        default="latency,objects,train,steps,loader,compile,convergence",
        help="comma-separated subset (all by default)",
    )
    args = ap.parse_args(argv)
    if args.runs is None:
        args.runs = 1 if args.smoke else 200
    if args.warmup is None:
        args.warmup = 0 if args.smoke else 20
    if args.train_steps is None:
        args.train_steps = 1 if args.smoke else 10
    if args.runs < 1 or args.warmup < 0 or args.train_steps < 1:
        ap.error("--runs and --train-steps must be >= 1, --warmup >= 0")
    if not args.smoke and args.runs < 100:
        print("gpu_check: fewer than 100 runs per latency; medians need >= 100", file=sys.stderr)
    if args.smoke:
        args.device, args.compile = "cpu", False  # compiling takes minutes on the CPU
        torch.set_num_threads(1)  # tiny tensors; the test machine's cores are shared
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: no CUDA device here")
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    args.budget = {
        k: (SMOKE_BUDGET_S if args.smoke else v * args.budget_scale) for k, v in SECTION_BUDGET_S.items()
    }
    res: dict[str, Any] = {
        "_t0": time.time(),
        "smoke": args.smoke,
        "command": " ".join(
            ["python", "benchmarks/gpu_check.py", *(argv if argv is not None else sys.argv[1:])]
        ),
        "machine": machine(device),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "budget_s": args.budget,
        "section_s": {},
        "errors": [],
    }
    write(args, res)
    with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp:
        work = Path(tmp)
        ds = mcfg = None
        steps: list[tuple[str, Callable[[], None]]] = []
        if "latency" in sections:
            steps.append(("latency", lambda: latency(args, device, res)))
        if "objects" in sections:
            steps.append(("objects", lambda: objects_sweep(args, device, res, work)))
        if sections & {"loader", "train", "steps", "compile"}:

            def dataset() -> None:
                nonlocal ds, mcfg
                ds, _cfg, mcfg = loader_dataset(args, work)

            steps.append(("dataset", dataset))
        if "train" in sections:
            steps.append(("train", lambda: train_cli(args, device, res)))
        if "steps" in sections:
            steps.append(("steps", lambda: train_step(args, device, res, ds, mcfg)))
        if "loader" in sections:
            steps.append(("loader", lambda: loader(args, res, ds)))
        if "compile" in sections and args.compile:
            steps.append(("compile", lambda: latency(args, device, res, compiled=True)))
            steps.append(("compile", lambda: train_step(args, device, res, ds, mcfg, compiled=True)))
        if "convergence" in sections:
            steps.append(("convergence", lambda: convergence(args, device, res)))
        for name, fn in steps:
            if name in ("train", "steps", "loader") and ds is None:
                continue  # the dataset failed (its error is recorded)
            t0 = time.time()
            try:
                fn()
            except Exception as exc:
                res["errors"].append(f"{name}: {type(exc).__name__}: {exc}")
            res["section_s"][name] = res["section_s"].get(name, 0.0) + time.time() - t0
            projections(res)
            write(args, res)
    print(markdown(res))
    print(f"gpu_check: wrote {args.out / 'gpu_check.json'} and {args.out / 'gpu_check.md'}")
    return 1 if res["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
