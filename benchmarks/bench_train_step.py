"""Training-step benchmark (``make bench``): steps per CPU-second of the demo recipe, the current
execution path against the eager reference path, measured in the same run.

    python benchmarks/bench_train_step.py [--quick] [--threads N] [--amp bf16|none|auto]
        [--compile] [--rounds R] [--steps N] [--data DIR]

The recipe is ``sempose demo``'s (``benchmarks/train_step_setup.py``: ``sempose-r18-cpu`` at
160x120, batch 8, 5 objects, chordal symmetric rotation loss, AdamW + clipping; ``--amp auto``:
bf16 autocast where the CPU has native bf16, as the demo chooses) on a small dataset made with
the demo's generator settings. Each variant is a real :class:`sempose.train.trainer.Trainer`
running :meth:`~sempose.train.trainer.Trainer.fit` (step, backward, clipping, AdamW, scheduler,
logging); the **loader is excluded**: a few batches are loaded first and replayed, so that the
figure is the step itself (the demo's loader runs in a worker process beside it).

Variants:

- ``eager``: the reference path: each head branch on its own (``fused_heads = False``), the
  backbone on contiguous activations throughout (``cpu_channels_last_early = False``), no
  ``torch.compile``;
- ``new``: the defaults: the heads' branches fused (:func:`sempose.model.heads.fused_towers`,
  :func:`~sempose.model.heads.fused_iterative`), the backbone's stem, layer1 and layer2 on
  channels_last activations, ``schedule.compile: auto`` (off);
- ``fused`` (``--parts`` only): ``new`` with the backbone contiguous throughout: the heads'
  fusion alone;
- ``compiled`` (``--compile`` only): ``new`` with ``schedule.compile: true``, compiled from an
  empty inductor cache (as on a fresh machine); its compilation time (wall, and CPU with the
  compiler processes) is printed.

Timing: in each of ``--rounds`` rounds every variant gets a fresh trainer, and their ``fit()``
run in threads that take **one step each in turn** (the others wait), so that the load of a
shared machine falls on all variants alike. A step's cost is the CPU time of this process
(``time.process_time``, all its threads) from the start of the step to the start of the next
(forward, loss, backward, clipping, AdamW, scheduler, logging), after ``--warmup`` steps; per
round the median step, over the rounds the median and the spread. Default 1 torch thread: on
a shared 2-core machine two OpenMP threads spin-wait for each other; ``--threads 2`` on a
quiet machine.

Last stdout line: the JSON object of ``benchmarks/run_all.py`` (target: new / eager >= 1.5).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import tempfile
import threading
import time
from collections.abc import Generator
from pathlib import Path
from typing import Any

import torch

from train_step_setup import build_demo_trainer, cpu_line, demo_train_dict, load_average, log, make_demo_data

TARGET = 1.5


def _cpu_with_children() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class LockStep:
    """Lets the variants' training threads take one step each in turn: every step runs alone,
    and the variants' steps alternate, so that whatever else the machine runs slows them alike."""

    def __init__(self, names: list[str]) -> None:
        self.cv = threading.Condition()
        self.active = list(names)
        self.turn = names[0]

    def _advance(self, name: str) -> None:
        if self.turn == name and self.active:
            i = self.active.index(name) if name in self.active else -1
            self.turn = self.active[(i + 1) % len(self.active)]
        self.cv.notify_all()

    def step(self, name: str) -> None:
        """Called at the start of every step of ``name``: hands the turn on and waits for it."""
        with self.cv:
            self._advance(name)
            while self.turn != name:
                self.cv.wait()

    def finish(self, name: str) -> None:
        with self.cv:
            i = self.active.index(name)
            self.active.remove(name)
            if self.turn == name and self.active:
                self.turn = self.active[i % len(self.active)]
            self.cv.notify_all()


def variant_trainer(root: Path, variant: str, amp: str, threads: int, iterations: int, out: Path) -> Any:
    """The demo's trainer for ``variant`` (see the module docstring), its loader replaced by 4
    preloaded batches replayed in turn."""
    d = demo_train_dict(root, amp, threads, compile_mode=variant == "compiled")
    d["schedule"]["iterations"] = iterations
    trainer = build_demo_trainer(d, out)
    if variant == "eager":
        trainer.model.fused_heads = False
    if variant in ("eager", "fused"):
        trainer.model.backbone.cpu_channels_last_early = False
    loader = trainer._batches()
    cached = [next(loader) for _ in range(4)]
    loader.close()

    def replay() -> Generator[Any, None, None]:
        i = 0
        while True:
            yield cached[i % len(cached)]
            i += 1

    trainer._batches = replay
    return trainer


def run_round(
    root: Path, variants: list[str], amp: str, threads: int, warmup: int, steps: int
) -> dict[str, Any]:
    """One round: a fresh trainer per variant, their ``fit()`` in threads taking steps in turn
    (:class:`LockStep`). Per variant: CPU seconds (``time.process_time``, from taking the turn
    to the next step's start: the step, its backward, clipping, AdamW, scheduler and logging)
    and wall seconds of each step after ``warmup``, and the first step's wall and CPU seconds
    (compiler processes included: the compilation, for the compiled variant)."""
    lock = LockStep(variants)
    res: dict[str, Any] = {v: {"cpu": [], "wall": []} for v in variants}
    errors: list[BaseException] = []
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {
            v: variant_trainer(root, v, amp, threads, warmup + steps + 1, Path(tmp) / v) for v in variants
        }

        def work(v: str) -> None:
            trainer, inner = trainers[v], trainers[v].step_fn
            start: list[float] = []

            def timed(model: Any, batch: Any, device: torch.device) -> Any:
                now = (time.process_time(), time.perf_counter(), _cpu_with_children())
                if start:
                    k = len(res[v]["cpu"]) + len(res[v].get("skipped", []))
                    if k == 0:
                        res[v]["first_wall_s"] = now[1] - start[1]
                        res[v]["first_cpu_all_s"] = now[2] - start[2]
                    bucket = "cpu" if k >= warmup else "skipped"
                    res[v].setdefault(bucket, []).append(now[0] - start[0])
                    if bucket == "cpu":
                        res[v]["wall"].append(now[1] - start[1])
                lock.step(v)
                start[:] = [time.process_time(), time.perf_counter(), _cpu_with_children()]
                return inner(model, batch, device)

            trainer.step_fn = timed
            try:
                torch.set_num_threads(threads)
                trainer.fit()
            except BaseException as exc:  # reported by the main thread
                errors.append(exc)
            finally:
                lock.finish(v)

        threads_ = [threading.Thread(target=work, args=(v,), name=v) for v in variants]
        for t in threads_:
            t.start()
        for t in threads_:
            t.join()
    if errors:
        raise errors[0]
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 rounds of 6 steps (make bench)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    ap.add_argument("--amp", choices=["auto", "bf16", "none"], default="auto")
    ap.add_argument("--compile", action="store_true", help="also the compiled variant (minutes)")
    ap.add_argument("--parts", action="store_true", help="also `fused`: each change's share")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (3; quick 2)")
    ap.add_argument("--steps", type=int, default=None, help="timed steps per round (10; quick 6)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--data", type=Path, default=None, help="dataset folder (made there when missing)")
    args = ap.parse_args(argv)
    from sempose.device import cpu_has_native_bf16

    torch.set_num_threads(args.threads)
    amp = ("bf16" if cpu_has_native_bf16() else "none") if args.amp == "auto" else args.amp
    rounds = args.rounds or (2 if args.quick else 3)
    steps = args.steps or (6 if args.quick else 10)
    variants = (
        ["eager"] + (["fused"] if args.parts else []) + ["new"] + (["compiled"] if args.compile else [])
    )
    res: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    with contextlib.ExitStack() as stack:
        root = args.data or Path(stack.enter_context(tempfile.TemporaryDirectory())) / "data"
        if args.compile:  # a cold compilation, as a fresh machine's first run
            os.environ["TORCHINDUCTOR_CACHE_DIR"] = stack.enter_context(tempfile.TemporaryDirectory())
        make_demo_data(root, train_images=32, test_images=4)
        cpu = cpu_line()
        prec = "bf16 autocast" if amp == "bf16" else "fp32"
        print(f"CPU: {cpu}; torch {torch.__version__}; {args.threads} torch thread(s), {prec}")
        print(f"load average at the start: {load_average()}")
        for r in range(rounds):
            out = run_round(root, variants, amp, args.threads, args.warmup, steps)
            for v in variants:
                o = out[v]
                res[v].append(
                    {
                        "cpu_s": statistics.median(o["cpu"]),
                        "wall_s": statistics.median(o["wall"]),
                        "first_wall_s": o["first_wall_s"],
                        "first_cpu_all_s": o["first_cpu_all_s"],
                    }
                )
                log(
                    f"round {r + 1}/{rounds} {v}: median {res[v][-1]['cpu_s']:.3f} CPU-s/step "
                    f"(steps {min(o['cpu']):.3f}-{max(o['cpu']):.3f}), {res[v][-1]['wall_s']:.3f} s "
                    f"wall/step, first step {o['first_wall_s']:.1f} s wall"
                )
    print(f"load average at the end: {load_average()}")

    def rate(v: str) -> list[float]:
        return [1.0 / o["cpu_s"] for o in res[v]]

    for v in variants:
        rs = rate(v)
        walls = [o["wall_s"] for o in res[v]]
        print(
            f"{v:8s}: {statistics.median(rs):.3f} steps per CPU-second (rounds {min(rs):.3f}-{max(rs):.3f}); "
            f"{statistics.median(walls):.3f} s wall per step"
        )
    if "compiled" in res:
        first = [(o["first_wall_s"], o["first_cpu_all_s"]) for o in res["compiled"]]
        print(
            "compilation (first step of the compiled variant, per round): "
            + ", ".join(f"{w:.0f} s wall / {c:.0f} CPU-s" for w, c in first)
            + " (CPU incl. the compiler processes; rounds after the first reuse inductor's cache)"
        )
    new, eager = statistics.median(rate("new")), statistics.median(rate("eager"))
    ratios = [n / e for n, e in zip(rate("new"), rate("eager"), strict=True)]
    ratio = new / eager
    print(f"new / eager: {ratio:.3f} (per round {', '.join(f'{x:.3f}' for x in ratios)}); target >= {TARGET}")
    figures = [
        {
            "name": f"demo training step (loader excluded), {args.threads} thread(s), {prec}",
            "value": round(new, 4),
            "unit": "steps/CPU-s",
            "baseline": round(eager, 4),
            "baseline_name": "eager reference path, same run",
            "ratio": round(ratio, 4),
            "target": f">= {TARGET}",
            "pass": bool(ratio >= TARGET),
            "note": f"{cpu}; rounds {min(ratios):.3f}-{max(ratios):.3f}",
        }
    ]
    if "compiled" in res:
        comp = statistics.median(rate("compiled"))
        figures.append(
            {
                "name": "the same with torch.compile (schedule.compile: true)",
                "value": round(comp, 4),
                "unit": "steps/CPU-s",
                "baseline": round(new, 4),
                "baseline_name": "new path without compile, same run",
                "ratio": round(comp / new, 4),
                "target": "",
                "pass": None,
            }
        )
    print(json.dumps({"benchmark": "train_step", "figures": figures}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
