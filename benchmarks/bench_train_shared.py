"""The demo recipe's training step on a shared machine: its step time with one single-threaded
busy process competing, as a multiple of its step time on the idle machine (target <= 1.6x).

Each measurement is a fresh process (OpenMP reads its settings when torch loads) that builds the
real :class:`sempose.train.trainer.Trainer` of ``sempose demo`` (``sempose-r18-cpu`` at 160x120,
batch 8, one loader worker, the visibility cache) on a small generated synthetic dataset and
times ``--steps`` steps (data wait included: a starved loader worker is part of the problem);
the figure is the mean step time after the first :data:`MEASURE_FROM` steps (the thread trial's
steps), so single stalled steps count as they do in a run. Two behaviours, in the same run:

- **before**: the old thread behaviour: torch with all threads (``schedule.threads`` = cores),
  loader workers spawned without bounds on their threads, OpenMP's default (spinning) wait;
- **after**: ``schedule.threads: null`` (chosen by measurement, :mod:`sempose.train.threads`),
  workers bounded to one thread each, passive OpenMP waiting in the trainer too (as ``sempose
  train`` / ``sempose demo`` set it).

``--variants`` adds behaviours that take the two apart (``all+bounds``: all threads, bounded
workers; ``all+passive``: the same with passive waiting; ``auto-spin``: the measured count without
passive waiting; ``one``: one thread): e.g. whether passive waiting costs anything on an idle
machine (``all+bounds`` against ``all+passive`` idle).

Each is timed idle and against the competitor (``python -c 'while True: pass'``, started and
stopped here), ``--rounds`` times interleaved; the medians over rounds are reported. The
machine's load average before each measurement is printed: on a machine that others load the
"idle" figures are not idle, so run it on a quiet machine for the record.

Last stdout line: the JSON object of ``benchmarks/run_all.py``. ``--quick``: fewer steps, one round.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Steps not measured: warm-up and the thread trial of ``schedule.threads: null``.
MEASURE_FROM = 12
COMPETITOR = "while True: pass"
#: name -> (torch threads: "all" | "auto" | a count, workers bounded, passive OpenMP wait in the
#: trainer process). ``before`` and ``after`` make the figures; the others (``--variants``) take
#: the behaviours apart.
VARIANTS: dict[str, tuple[str | int, bool, bool]] = {
    "before": ("all", False, False),
    "after": ("auto", True, True),
    "all+bounds": ("all", True, False),
    "all+passive": ("all", True, True),
    "auto-spin": ("auto", True, False),
    "one": (1, True, False),
}


def make_data(root: Path, images: int) -> None:
    """A small demo dataset (the demo's camera, objects and scene recipe) and its visibility cache."""
    sys.path.insert(0, str(ROOT / "python"))
    from sempose.data.bop import BopDataset
    from sempose.demo import DemoConfig
    from sempose.demo.stages import make_data as demo_data
    from sempose.labels.cache import preprocess_split

    cfg = DemoConfig(out=root.parent, train_images=images, test_images=2, progress=False)
    demo_data(cfg, root, workers=2)
    preprocess_split(BopDataset(root).split("train_pbr"), "visible_mbd", workers=2, progress=False)


def child(args: argparse.Namespace) -> int:
    """One measurement (in its own process): ``--variant before|after`` on ``--data``."""
    threads, bounds, passive = VARIANTS[args.variant]
    sys.path.insert(0, str(ROOT / "python"))
    if passive:
        from sempose.train.threads import passive_openmp

        passive_openmp()  # as sempose train / demo do, before torch loads
    import torch

    import sempose.train.threads as th
    from sempose.demo import DemoConfig, train_config_dict
    from sempose.train.config import config_from_dict
    from sempose.train.run import build_trainer

    cfg = DemoConfig(out=args.data.parent, train_images=args.images, test_images=2, progress=False)
    d = train_config_dict(cfg, args.data)
    d["data"]["val"]["split"] = None  # steps only
    d["data"]["val"]["scenes"] = None
    d["schedule"].update(
        iterations=args.steps, log_every=1, val_every=0, ckpt_every=0, time_limit_min=None, device="cpu"
    )
    d["schedule"]["threads"] = {"all": th.max_threads(), "auto": None}.get(str(threads), threads)
    if not bounds:
        th.WORKER_ENV = {}  # the workers inherit this process's settings, as before
    with tempfile.TemporaryDirectory() as tmp:
        trainer = build_trainer(config_from_dict(d), Path(tmp) / "run", progress=False)
        times: list[float] = []
        threads: list[int] = []

        def hook(_t: object, s: float) -> None:
            times.append(s)
            threads.append(torch.get_num_threads())

        trainer.step_hooks.append(hook)
        c0 = time.process_time()
        trainer.fit()
        cpu = time.process_time() - c0
        decisions = trainer.thread_chooser.decisions if trainer.thread_chooser is not None else []
    print(json.dumps({"step_s": times, "threads": threads, "decisions": decisions, "cpu_s": cpu}))
    return 0


def measure(data: Path, images: int, variant: str, steps: int) -> dict:
    from sempose.train.threads import usable_cpus

    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "KMP_BLOCKTIME")}
    env["OMP_NUM_THREADS"] = str(usable_cpus())  # all cores, whatever the caller's setting
    load = os.getloadavg()[0]
    proc = subprocess.run(
        [sys.executable, __file__, "--child", "--variant", variant, "--data", str(data),
         "--images", str(images), "--steps", str(steps)],
        capture_output=True, text=True, env=env, timeout=1800,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"{variant}: exit {proc.returncode}\n{proc.stderr[-3000:]}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    ts = r["step_s"][MEASURE_FROM:]
    r.update(mean_s=statistics.mean(ts), median_s=statistics.median(ts), max_s=max(ts), load_before=load)
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--variant", choices=tuple(VARIANTS), default="after", help=argparse.SUPPRESS)
    ap.add_argument(
        "--variants",
        default="before,after",
        help=f"comma-separated behaviours to time (before,after; also: {', '.join(list(VARIANTS)[2:])})",
    )
    ap.add_argument(
        "--data", type=Path, default=None, help="a dataset made by an earlier run (default: generated)"
    )
    ap.add_argument("--images", type=int, default=64, help="training images generated (64)")
    ap.add_argument(
        "--steps", type=int, default=40, help="steps per measurement (40; the first 12 not timed)"
    )
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds (2)")
    ap.add_argument("--quick", action="store_true", help="24 steps, 1 round")
    args = ap.parse_args()
    if args.child:
        return child(args)
    unknown = set(args.variants.split(",")) - set(VARIANTS)
    if unknown or not {"before", "after"} <= set(args.variants.split(",")):
        ap.error(f"--variants: needs before and after; known: {', '.join(VARIANTS)}; got {args.variants}")
    if args.quick:
        args.steps, args.rounds = 24, 1
    args.steps = max(args.steps, MEASURE_FROM + 4)
    sys.path.insert(0, str(ROOT / "python"))
    from sempose.device import cpu_model
    from sempose.train.threads import usable_cpus

    tmp = None
    data = args.data
    if data is None:
        tmp = tempfile.TemporaryDirectory()
        data = Path(tmp.name) / "data"
        t0 = time.perf_counter()
        make_data(data, args.images)
        print(f"dataset: {args.images} images in {time.perf_counter() - t0:.0f} s", flush=True)
    cpu = cpu_model()
    print(
        f"CPU: {cpu}, {os.cpu_count()} logical CPUs; torch threads tried: {usable_cpus()} and 1", flush=True
    )
    runs: dict[str, list[dict]] = {}
    for r in range(args.rounds):
        for loaded in (False, True):
            comp = None
            if loaded:
                comp = subprocess.Popen([sys.executable, "-c", COMPETITOR])
                time.sleep(2.0)  # the competitor is on a core before the trainer starts
            try:
                names = [v for v in args.variants.split(",") if v]
                for variant in names if r % 2 == 0 else names[::-1]:
                    key = f"{variant} {'loaded' if loaded else 'idle'}"
                    m = measure(data, args.images, variant, args.steps)
                    runs.setdefault(key, []).append(m)
                    chosen = [d["threads"] for d in m["decisions"]]
                    print(
                        f"round {r + 1} {key:>14}: mean {m['mean_s']:.3f} s/step, "
                        f"median {m['median_s']:.3f}, "
                        f"max {m['max_s']:.2f}; threads {sorted(set(m['threads'][MEASURE_FROM:]))}"
                        + (f" (chosen {chosen})" if chosen else "")
                        + f"; CPU {m['cpu_s']:.0f} s; load average before {m['load_before']:.2f}",
                        flush=True,
                    )
            finally:
                if comp is not None:
                    comp.kill()
                    comp.wait()
    if tmp is not None:
        tmp.cleanup()
    step = {k: statistics.median(m["mean_s"] for m in v) for k, v in runs.items()}
    for k in sorted(step):
        print(f"{k:>20}: {step[k]:.3f} s/step (median over rounds of the mean step)")
    before = step["before loaded"] / step["before idle"]
    after = step["after loaded"] / step["after idle"]
    print(
        f"before: loaded {step['before loaded']:.3f} / idle {step['before idle']:.3f} s/step = {before:.2f}x"
    )
    print(
        f"after:  loaded {step['after loaded']:.3f} / idle {step['after idle']:.3f} s/step = "
        f"{after:.2f}x (target <= 1.6)"
    )
    note = f"{cpu}; 1 busy competitor; mean s/step after the first {MEASURE_FROM}; {args.rounds} round(s)"
    print(
        json.dumps(
            {
                "benchmark": "train_shared",
                "figures": [
                    {"name": "demo step, loaded / idle (after)", "value": round(step["after loaded"], 4),
                     "unit": "s", "baseline": round(step["after idle"], 4), "baseline_name": "idle step",
                     "ratio": round(after, 3), "target": "<= 1.6", "pass": bool(after <= 1.6), "note": note},
                    {"name": "demo step, loaded / idle (before)", "value": round(step["before loaded"], 4),
                     "unit": "s", "baseline": round(step["before idle"], 4), "baseline_name": "idle step",
                     "ratio": round(before, 3), "target": "(old behaviour)", "note": note},
                    {"name": "loaded step, after / before", "value": round(step["after loaded"], 4),
                     "unit": "s", "baseline": round(step["before loaded"], 4),
                     "baseline_name": "before, loaded",
                     "ratio": round(step["after loaded"] / step["before loaded"], 3),
                     "target": "< 1", "pass": bool(step["after loaded"] < step["before loaded"]),
                     "note": note},
                ],
            }
        )
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
