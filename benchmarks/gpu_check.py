"""A prepared GPU check: run it once on a GPU machine; it fits in 8 minutes.

    python benchmarks/gpu_check.py --out runs/gpu_check             # on the GPU machine
    python benchmarks/gpu_check.py --smoke --out /tmp/gpu_check     # tiny sizes on the CPU (tests)

Writes ``gpu_check.json`` (every number, the machine, the settings) and ``gpu_check.md`` (the
tables) to ``--out``, after every section, so a run cut short keeps what it measured.

Sections:

1. **Inference latency** at 640x480, batch 1, of sempose-r50 end to end: a uint8 image and K in,
   :class:`sempose.predict.Detection` objects out (host-to-device copy, forward, post-processing
   with top-k/NMS, pose decoding, device-to-host copy), timed with CUDA events around the whole
   call after ``--warmup`` calls, median (and p90) of ``--runs`` (>= 100) calls. Variants: fp32;
   bf16 (fp16 where the GPU has no bf16) autocast + channels_last; ``torch.compile`` of the network
   with that precision where it compiles. Beside it, in the same run, torchvision's
   ``fcos_resnet50_fpn`` (same 640x480 input: ``min_size=480, max_size=640``; its own
   post-processing included) in fp32 and bf16 + channels_last. The paper: 31 ms on an RTX 3090.
2. **Latency against the number of objects**: images rendered by :mod:`sempose.synth` with 1, 4,
   16 and 64 objects (as many as stay visible; the JSON has the count), with every candidate kept
   (score threshold 0: an untrained network must not skip the NMS/decoding work), to show the time
   is flat (fixed candidate count).
3. **One training step** at batch 16, 640x480 (the recipe's frozen BN + frozen stem/layer1
   architecture; random weights, as the file may be missing), with AMP bf16 and fp16 + GradScaler,
   channels_last, fused AdamW, clipping: median time of ``--train-steps`` steps and peak memory.
   Targets come from the real data pipeline (section 4's samples).
4. **Data loader**: :class:`sempose.data.dataset.BopTrainDataset` with the YCB-V config's
   pipeline (``configs/ycbv.yaml``: visible_mbd on the fly, colour chain, ``min_visib_fract``) on a
   synthetic 640x480 BOP split with YCB-V's camera, images/s of one process (= one worker), then a
   DataLoader with ``--workers`` workers; the workers one measured step needs at batch 16.
   ``--dataset-root ROOT --split S`` uses a real dataset instead.

``--smoke``: the same code with tiny sizes on the CPU (a 64x48 input, a small network, 2 runs), run
by ``tests/test_gpu_check.py`` so the script cannot rot. Its numbers mean nothing.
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
sys.path.insert(0, str(ROOT / "python"))

#: YCB-V's camera (BOP camera_uw.json) at 640x480.
YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)

SMOKE_MODEL = {
    "input_size": [64, 48],
    "neck": {"channels": 16},
    "head": {"gn_groups": 4, "num_convs": 1},
}


# ---------------------------------------------------------------------------------------------
# timing


def timed(fn: Callable[[], Any], device: torch.device, warmup: int, runs: int) -> dict[str, Any]:
    """Median/p90/min milliseconds of ``runs`` calls of ``fn`` after ``warmup`` calls: CUDA events
    around each call on a GPU (the event pair brackets everything the call queued), otherwise
    ``perf_counter``."""
    for _ in range(warmup):
        fn()
    ms: list[float] = []
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        for _ in range(runs):
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            fn()
            end.record()
            end.synchronize()
            ms.append(start.elapsed_time(end))
    else:
        for _ in range(runs):
            t0 = time.perf_counter()
            fn()
            ms.append((time.perf_counter() - t0) * 1e3)
    ms.sort()
    return {
        "median_ms": statistics.median(ms),
        "p90_ms": ms[min(len(ms) - 1, int(0.9 * len(ms)))],
        "min_ms": ms[0],
        "runs": runs,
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
        p = torch.cuda.get_device_properties(device)
        info.update(
            cuda=torch.version.cuda,
            cudnn=torch.backends.cudnn.version(),
            gpu_memory_gib=round(p.total_memory / 2**30, 1),
            bf16=torch.cuda.is_bf16_supported(),
        )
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
    variants: list[tuple[str, torch.dtype | None, bool]] = [("fp32", None, False)]
    if amp is not None:
        variants.append((f"{str(amp).split('.')[-1]}+channels_last", amp, False))
    if compiled:
        variants = [(f"{str(amp).split('.')[-1] if amp else 'fp32'}+compile", amp, True)]
    for name, dt, comp in variants:
        try:
            net = Predictor(model, device=device, amp=dt)
            if comp:
                net.model = torch.compile(net.model, dynamic=False)  # attributes stay reachable
            t0 = time.time()
            net.predict(img, K)  # first call (compilation)
            first_s = time.time() - t0
            r = timed(lambda net=net: net.predict(img, K), device, args.warmup, args.runs)
            out[f"sempose-r50 {name}" if not args.smoke else f"sempose-tiny {name}"] = {
                **r,
                "first_call_s": first_s,
            }
        except Exception as exc:  # a variant that does not work here is a result, not a crash
            out[f"sempose {name}"] = {"error": f"{type(exc).__name__}: {exc}"}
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
    for name, dt in [("fp32", None)] + ([(f"{str(amp).split('.')[-1]}+channels_last", amp)] if amp else []):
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
            out[f"fcos_resnet50_fpn {name}"] = timed(run, device, args.warmup, args.runs)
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
            min_objects=1 if n > 1 else n,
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
        r = timed(lambda img=img, K=K: net.predict(img, K), device, args.warmup, args.runs)
        out[str(n)] = {**r, "objects_in_image": n_gt, "detections": len(net.predict(img, K))}
        write(args, res)


def loader_dataset(args: argparse.Namespace, work: Path) -> tuple[Any, Any, Any]:
    """``(dataset, train config, model config)``: the YCB-V config's pipeline on ``--dataset-root``
    or on a synthetic 640x480 split with YCB-V's camera."""
    from sempose.data.bop import BopDataset
    from sempose.data.dataset import BopTrainDataset
    from sempose.model import load_config as load_model
    from sempose.train.config import load_config

    cfg = load_config(ROOT / "configs" / "ycbv.yaml", ["data.root=unused"])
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
        n = 2 if args.smoke else args.loader_images
        root = generate(
            work / "loader",
            SynthConfig(
                train_images=n,
                test_images=0,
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
    from torch.utils.data import DataLoader

    from sempose.data.dataset import collate
    from sempose.train.trainer import _worker_init

    n = len(ds)
    m = min(n, 2 if args.smoke else 48)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as one worker
    ds[(0, 1)]
    t0 = time.perf_counter()
    for i in range(m):
        ds[(i % n, i + 7)]
    per_worker = m / (time.perf_counter() - t0)
    torch.set_num_threads(threads)
    out: dict[str, Any] = {
        "images_per_s_per_worker": per_worker,
        "images": m,
        "image_size": [ds.width, ds.height],
    }
    res["loader"] = out
    write(args, res)
    workers = 0 if args.smoke else args.workers  # smoke: in-process (no worker start-up in the tests)
    keys = [(i % n, 1000 + i) for i in range(4 * m)]
    dl = DataLoader(
        ds,
        batch_size=2,
        sampler=keys,
        num_workers=workers,
        collate_fn=collate,
        worker_init_fn=_worker_init if workers > 0 else None,
        multiprocessing_context="spawn" if workers > 0 else None,
    )
    it = iter(dl)
    next(it)  # worker start-up excluded
    t0 = time.perf_counter()
    seen = 0
    for b in it:
        seen += len(b["images"])
    out[f"images_per_s_{max(workers, 1)}_workers"] = seen / max(time.perf_counter() - t0, 1e-9)
    out["workers"] = workers
    write(args, res)


def train_step(
    args: argparse.Namespace, device: torch.device, res: dict[str, Any], ds: Any, mcfg: Any
) -> None:
    from sempose.data.dataset import collate
    from sempose.model import build_model
    from sempose.train.trainer import sempose_step

    bs = 2 if args.smoke else 16
    n = len(ds)
    batch = collate([ds[(i % n, 100 + i)] for i in range(bs)])
    out: dict[str, Any] = {"batch": bs, "input": f"{mcfg.input_size[0]}x{mcfg.input_size[1]}"}
    res["train_step"] = out
    modes: list[tuple[str, torch.dtype | None]] = [("fp32", None)]
    if device.type == "cuda":
        modes = [("bf16", torch.bfloat16)] if torch.cuda.is_bf16_supported() else []
        modes.append(("fp16+GradScaler", torch.float16))
    for name, dt in modes:
        try:
            torch.manual_seed(0)
            model = build_model(mcfg).to(device).train()
            cl = device.type == "cuda"
            if cl:
                model = model.to(memory_format=torch.channels_last)
            model._sempose_channels_last = cl  # type: ignore[assignment]
            params = [p for p in model.parameters() if p.requires_grad]
            opt = torch.optim.AdamW(params, lr=1e-4, weight_decay=5e-4, fused=device.type in ("cpu", "cuda"))
            scaler = torch.amp.GradScaler(device.type, enabled=dt == torch.float16)

            def step(
                model: Any = model, opt: Any = opt, scaler: Any = scaler, dt: Any = dt, params: Any = params
            ) -> float:
                opt.zero_grad(set_to_none=True)
                if dt is None:
                    losses = sempose_step(model, batch, device)
                else:
                    with torch.autocast(device_type=device.type, dtype=dt):
                        losses = sempose_step(model, batch, device)
                scaler.scale(losses["loss"]).backward()
                scaler.unscale_(opt)
                torch.nn.utils.clip_grad_norm_(params, 35.0)
                scaler.step(opt)
                scaler.update()
                return float(losses["loss"].detach())

            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            r = timed(step, device, 0 if args.smoke else 3, args.train_steps)
            r["s_per_step"] = r["median_ms"] / 1e3
            r["images_per_s"] = bs / r["s_per_step"]
            r["loss_finite"] = math.isfinite(step())
            if device.type == "cuda":
                r["peak_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
                r["grad_scale"] = scaler.get_scale() if scaler.is_enabled() else None
            out[name] = r
            del model, opt
            if device.type == "cuda":
                torch.cuda.empty_cache()
        except Exception as exc:
            out[name] = {"error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc(limit=3)}
        write(args, res)


def projections(res: dict[str, Any]) -> None:
    """Workers one measured step needs, and the recipe's 150,000 steps at the measured step time."""
    ts = res.get("train_step", {})
    steps = [v["s_per_step"] for v in ts.values() if isinstance(v, dict) and "s_per_step" in v]
    per_worker = res.get("loader", {}).get("images_per_s_per_worker")
    if not steps:
        return
    s = min(steps)
    p: dict[str, Any] = {"s_per_step": s, "recipe_steps": 150_000, "recipe_hours": 150_000 * s / 3600.0}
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
        f"Machine: {m.get('device')}; CPU {m.get('cpu')} ({m.get('cpu_count')} cores); "
        f"torch {m.get('torch')}, CUDA {m.get('cuda')}. Command: `{res.get('command')}`. "
        f"Wall time {res.get('wall_s', 0):.0f} s.",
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
        "--budget-s",
        type=float,
        default=420.0,
        help="start no section after this many seconds (420: the check fits 8 minutes)",
    )
    ap.add_argument("--sections", default="latency,objects,loader,train", help="comma-separated subset")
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
        args.device, args.compile = "cpu", False
        torch.set_num_threads(1)  # tiny tensors; the test machine's cores are shared
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.device == "cuda" and not torch.cuda.is_available():
        ap.error("--device cuda: no CUDA device here")
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    res: dict[str, Any] = {
        "_t0": time.time(),
        "smoke": args.smoke,
        "command": " ".join(
            ["python", "benchmarks/gpu_check.py", *(argv if argv is not None else sys.argv[1:])]
        ),
        "machine": machine(device),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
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
        if sections & {"loader", "train"}:

            def dataset() -> None:
                nonlocal ds, mcfg
                ds, _cfg, mcfg = loader_dataset(args, work)

            steps.append(("dataset", dataset))
        if "train" in sections:
            steps.append(("train", lambda: train_step(args, device, res, ds, mcfg)))
        if "loader" in sections:
            steps.append(("loader", lambda: loader(args, res, ds)))
        if "latency" in sections and args.compile:
            steps.append(("compile", lambda: latency(args, device, res, compiled=True)))
        for name, fn in steps:
            if name in ("train", "loader") and ds is None:
                continue  # the dataset failed (its error is recorded)
            if time.time() - res["_t0"] > args.budget_s:
                res["skipped"] = [*res.get("skipped", []), f"{name} (past --budget-s {args.budget_s:g})"]
                continue
            try:
                fn()
            except Exception as exc:
                res["errors"].append(f"{name}: {type(exc).__name__}: {exc}")
            write(args, res)
        projections(res)
        write(args, res)
    print(markdown(res))
    print(f"gpu_check: wrote {args.out / 'gpu_check.json'} and {args.out / 'gpu_check.md'}")
    return 1 if res["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
