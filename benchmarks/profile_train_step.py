"""Where a CPU training step of the demo recipe goes: ``torch.profiler`` over a few steps, split by
component (loader, batch transfer, backbone, TS-FPN, each head, loss, backward per component,
gradient clipping, optimiser).

    python benchmarks/profile_train_step.py [--threads 1 2] [--amp none bf16] [--steps 6]
        [--data DIR] [--compile]

The recipe is ``sempose demo``'s (``benchmarks/train_step_setup.py``: ``sempose-r18-cpu`` at
160x120, batch 8, 5 objects, chordal symmetric rotation loss, AdamW + clipping) on a small
dataset made with the demo's generator settings (``--data``: reused when there; default a
temporary folder). The loader runs in this process (``num_workers: 0``) so that its share is
measured: in the demo it runs in one loader worker process, beside the step.

The step is the trainer's (:meth:`sempose.train.trainer.Trainer.fit`'s body, replayed here with
profiler scopes around its parts). Forward time is attributed to the module whose ``forward``
an op runs in; backward time to the module whose forward op created the autograd node (the
profiler's sequence numbers), so "backbone" is the backbone's forward plus its share of the
backward. Times are the profiler's (wall time of the main thread, profiler overhead included),
per step, averaged over ``--steps`` steps after 3 warm-up steps. ``--compile`` profiles the
compiled step (``schedule.compile: true``); inside the compiled graph the scopes are coarse.

Prints one markdown table per (threads, precision) and a summary table (the figures of
docs/performance.md, "Where a CPU training step goes").
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch.profiler import ProfilerActivity, profile, record_function

from train_step_setup import build_demo_trainer, cpu_line, demo_train_dict, load_average, log, make_demo_data

#: Step-level scopes (the trainer loop's parts), in table order.
STEP_SCOPES = (
    "loader",
    "batch: checks + copy",
    "zero_grad",
    "forward + loss",
    "backward",
    "grad clip",
    "optimizer",
    "scheduler + logging",
)
#: Module scopes: label -> attribute of the SEMPose network.
MODULE_SCOPES = {
    "backbone": "backbone",
    "TS-FPN neck": "neck",
    "class head": "cls_head",
    "box head": "box_head",
    "rotation head": "rot_head",
    "translation head": "trans_head",
}
#: The fused head branches (the default path; the module scopes above are the reference path's).
FUSED_SCOPES = {"fused_towers": "class + box towers (fused)", "fused_iterative": "iterative branches (fused)"}
HEADS = "heads: glue"
LOSS_TARGETS = "loss: target tensors"
LOSS = "loss"
#: Loader parts (in the demo: the loader worker's work).
LOADER_SCOPES = (
    "loader: read image",
    "loader: visibility maps (cache)",
    "loader: resize",
    "loader: label assignment",
    "loader: colour augmentation",
    "loader: collate + pack",
)
ALL_SCOPES = (*STEP_SCOPES, *MODULE_SCOPES, *FUSED_SCOPES.values(), HEADS, LOSS_TARGETS, LOSS, *LOADER_SCOPES)


def scoped(label: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(fn)
    def inner(*args: Any, **kwargs: Any) -> Any:
        with record_function(label):
            return fn(*args, **kwargs)

    return inner


def instrument(trainer: Any, detailed: bool) -> None:
    """Profiler scopes around the network's parts, the loss and the loader's parts (instance
    attributes and module functions; nothing of the package is changed on disk)."""
    import sempose.data.augment as aug
    import sempose.model.losses as losses
    import sempose.model.sempose as sem
    import sempose.train.trainer as tr

    net = trainer.model
    if detailed:
        for label, attr in MODULE_SCOPES.items():
            mod = getattr(net, attr)
            mod.forward = scoped(label, mod.forward)
        net.head_outputs = scoped(HEADS, net.head_outputs)
        for name, label in FUSED_SCOPES.items():
            setattr(sem, name, scoped(label, getattr(sem, name)))
        net.compute_loss = scoped(LOSS, net.compute_loss)
        for name in ("stack_targets", "check_anchors", "ignore_mask"):
            setattr(losses, name, scoped(LOSS_TARGETS, getattr(losses, name)))
    for name in ("check_targets", "to_device"):
        setattr(tr, name, scoped("batch: checks + copy", getattr(tr, name)))
    ds = trainer.dataset
    for split in ds.splits:
        split.rgb = scoped("loader: read image", split.rgb)
    ds._visibility = scoped("loader: visibility maps (cache)", ds._visibility)
    ds.assign = scoped("loader: label assignment", ds.assign)
    aug.resize = scoped("loader: resize", aug.resize)
    aug.color_augment = scoped("loader: colour augmentation", aug.color_augment)
    trainer.collate_fn = scoped("loader: collate + pack", trainer.collate_fn)


def trainer_step(trainer: Any, batches: Iterator[Any], params: list[torch.Tensor]) -> None:
    """One step of :meth:`Trainer.fit` (same calls in the same order), with profiler scopes."""
    clip = trainer.cfg.optim.clip_grad_norm
    with record_function("loader"):
        batch = next(batches)
    with record_function("zero_grad"):
        trainer.optimizer.zero_grad(set_to_none=True)
    with record_function("forward + loss"), trainer._autocast():
        out = trainer.step_fn(trainer.train_model, batch, trainer.device)
    loss = out["loss"]
    with record_function("backward"):
        finite = torch.isfinite(loss.detach())
        trainer.scaler.scale(loss).backward()
    with record_function("grad clip"):
        trainer.scaler.unscale_(trainer.optimizer)
        gnorm = torch.nn.utils.clip_grad_norm_(params, clip)
    with record_function("optimizer"):
        trainer.optimizer.found_inf = (~finite).to(torch.float32)
        trainer.scaler.step(trainer.optimizer)
        del trainer.optimizer.found_inf
        trainer.scaler.update()
    with record_function("scheduler + logging"):
        trainer.scheduler.step()
        scalars = {k: v.detach() for k, v in out.items() if torch.is_tensor(v) and v.numel() == 1}
        torch.stack([*(v.reshape(()).float() for v in scalars.values()), gnorm.reshape(()).float()])


def _scope_of(ev: Any) -> Any:
    """The nearest enclosing event that is one of our scopes (or None)."""
    p = ev.cpu_parent
    while p is not None and p.name not in ALL_SCOPES:
        p = p.cpu_parent
    return p


def attribute(events: list[Any], steps: int) -> dict[str, dict[str, float]]:
    """Per scope ``{"fwd": ms, "bwd": ms}`` per step (exclusive of nested scopes)."""
    fwd: dict[str, float] = defaultdict(float)
    bwd: dict[str, float] = defaultdict(float)
    seq_scope: dict[int, str] = {}
    for ev in events:
        if ev.name in ALL_SCOPES:
            own = ev.cpu_time_total
            for ch in ev.cpu_children:  # nested scopes are counted on their own
                stack = [ch]
                while stack:
                    c = stack.pop()
                    if c.name in ALL_SCOPES:
                        own -= c.cpu_time_total
                    else:
                        stack.extend(c.cpu_children)
            fwd[ev.name] += own
        elif ev.sequence_nr >= 0 and not ev.name.startswith("autograd::engine"):
            sc = _scope_of(ev)
            if sc is not None and sc.name != "backward":
                seq_scope.setdefault(ev.sequence_nr, sc.name)
    for ev in events:
        if not ev.name.startswith("autograd::engine::evaluate_function"):
            continue
        p = ev.cpu_parent
        while p is not None and not p.name.startswith("autograd::engine::evaluate_function"):
            p = p.cpu_parent
        if p is not None:  # nested in another node's evaluation: counted there
            continue
        owner = seq_scope.get(ev.sequence_nr)
        if owner is None:
            continue  # AccumulateGrad and unattributed nodes stay in "backward"
        bwd[owner] += ev.cpu_time_total
        fwd["backward"] -= ev.cpu_time_total
    scopes = set(fwd) | set(bwd)
    return {s: {"fwd": fwd.get(s, 0.0) / 1000 / steps, "bwd": bwd.get(s, 0.0) / 1000 / steps} for s in scopes}


#: Table rows: (label, scopes whose forward + backward it sums).
ROWS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("loader (in the demo: the worker process)", ("loader", *LOADER_SCOPES)),
    ("batch: host checks + copy", ("batch: checks + copy",)),
    ("backbone (ResNet-18)", ("backbone",)),
    ("TS-FPN neck", ("TS-FPN neck",)),
    ("class + box heads (towers)", ("class head", "box head", "class + box towers (fused)")),
    (
        "rotation + translation heads (3 iterative branches)",
        ("rotation head", "translation head", "iterative branches (fused)"),
    ),
    ("heads: glue (output concatenation)", (HEADS,)),
    ("loss: target tensors (stack, checks)", (LOSS_TARGETS,)),
    ("loss terms (focal, GIoU, chordal sym., translation)", (LOSS,)),
    ("step glue (fp32 casts of the outputs, autocast)", ("forward + loss",)),
    ("backward: the rest (grad accumulation, engine)", ("backward",)),
    ("gradient clipping", ("grad clip",)),
    ("optimizer (fused AdamW)", ("optimizer",)),
    ("zero_grad, scheduler, logging", ("zero_grad", "scheduler + logging")),
)


def table(parts: dict[str, dict[str, float]]) -> tuple[str, dict[str, float]]:
    total = sum(v["fwd"] + v["bwd"] for v in parts.values())
    lines = ["| component | forward ms | backward ms | total ms | % of step |", "|---|---:|---:|---:|---:|"]
    shares = {}
    for label, scopes in ROWS:
        f = sum(parts.get(s, {}).get("fwd", 0.0) for s in scopes)
        b = sum(parts.get(s, {}).get("bwd", 0.0) for s in scopes)
        shares[label] = f + b
        bs = f"{b:.1f}" if b else ""
        lines.append(f"| {label} | {f:.1f} | {bs} | {f + b:.1f} | {100 * (f + b) / total:.1f} |")
    lines.append(f"| **step** | | | **{total:.1f}** | 100 |")
    shares["step"] = total
    return "\n".join(lines), shares


def loader_table(parts: dict[str, dict[str, float]]) -> str:
    total = sum(parts.get(s, {}).get("fwd", 0.0) for s in ("loader", *LOADER_SCOPES))
    lines = ["| loader part | ms per batch | % of loader |", "|---|---:|---:|"]
    for s in LOADER_SCOPES:
        v = parts.get(s, {}).get("fwd", 0.0)
        lines.append(f"| {s.removeprefix('loader: ')} | {v:.1f} | {100 * v / max(total, 1e-9):.0f} |")
    other = parts.get("loader", {}).get("fwd", 0.0)
    lines.append(
        f"| other (GT records, crop checks, sampler) | {other:.1f} | {100 * other / max(total, 1e-9):.0f} |"
    )
    return "\n".join(lines)


def profile_config(
    root: Path, amp: str, threads: int, steps: int, compiled: bool, path: str
) -> dict[str, Any]:
    d = demo_train_dict(root, amp, threads, compile_mode=compiled)
    with tempfile.TemporaryDirectory() as out:
        trainer = build_demo_trainer(d, Path(out))
        trainer.model.fused_heads = path == "new"
        trainer.model.backbone.cpu_channels_last_early = path == "new"
        instrument(trainer, detailed=not compiled)
        trainer.model.train()
        params = [p for p in trainer.model.parameters() if p.requires_grad]
        batches = trainer._batches()
        for _ in range(3):  # warm-up (and compilation)
            trainer_step(trainer, batches, params)
        c0, w0 = time.process_time(), time.perf_counter()
        for _ in range(steps):  # the same steps without the profiler: CPU and wall time
            trainer_step(trainer, batches, params)
        cpu_s, wall_s = (time.process_time() - c0) / steps, (time.perf_counter() - w0) / steps
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(steps):
                trainer_step(trainer, batches, params)
        parts = attribute(list(prof.events()), steps)
        ops = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)
        batches.close()
    return {"parts": parts, "cpu_s": cpu_s, "wall_s": wall_s, "ops": ops}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--amp", nargs="+", default=["none", "bf16"], choices=["none", "bf16"])
    ap.add_argument("--steps", type=int, default=6, help="profiled steps per configuration (6)")
    ap.add_argument("--data", type=Path, default=None, help="dataset folder (made there when missing)")
    ap.add_argument("--compile", action="store_true", help="profile the compiled step")
    ap.add_argument("--ops", action="store_true", help="also the 15 costliest aten ops (self CPU time)")
    ap.add_argument(
        "--path", choices=["new", "eager"], default="new",
        help="new: the defaults (the heads' branches fused); eager: the reference path (per branch)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    from sempose.device import cpu_has_native_bf16

    with contextlib.ExitStack() as stack:
        root = args.data or Path(stack.enter_context(tempfile.TemporaryDirectory())) / "data"
        log(f"data: {root}")
        make_demo_data(root)
        print(f"CPU: {cpu_line()}; torch {torch.__version__}; load average before: {load_average()}")
        summary: dict[tuple[int, str], dict[str, float]] = {}
        for threads in args.threads:
            for amp in args.amp:
                if amp == "bf16" and not cpu_has_native_bf16():
                    log("bf16: skipped (no native bf16 on this CPU)")
                    continue
                log(f"profiling {threads} thread(s), {amp}")
                r = profile_config(root, amp, threads, args.steps, args.compile, args.path)
                text, shares = table(r["parts"])
                name = "bf16 autocast" if amp == "bf16" else "fp32"
                name += f", {args.path} path" + (", compiled" if args.compile else "")
                print(
                    f"\n### {threads} thread(s), {name}\n\n"
                    f"Without the profiler: {r['cpu_s']:.3f} CPU-s and {r['wall_s']:.3f} s wall per "
                    f"step (load average {load_average()}).\n\n{text}\n"
                )
                print(loader_table(r["parts"]) + "\n")
                if args.ops:
                    print("```\n" + r["ops"] + "\n```\n")
                summary[(threads, amp)] = {**shares, "cpu_s": r["cpu_s"]}
        if summary:
            keys = list(summary)
            head = " | ".join(f"{t} thr {'bf16' if a == 'bf16' else 'fp32'}" for t, a in keys)
            lines = [f"| component (% of step) | {head} |", "|---|" + "---:|" * len(keys)]
            for label, _ in ROWS:
                cells = " | ".join(f"{100 * summary[k][label] / summary[k]['step']:.1f}" for k in keys)
                lines.append(f"| {label} | {cells} |")
            lines.append(
                "| step, profiler ms | " + " | ".join(f"{summary[k]['step']:.0f}" for k in keys) + " |"
            )
            lines.append(
                "| step, CPU-s (no profiler) | "
                + " | ".join(f"{summary[k]['cpu_s']:.3f}" for k in keys)
                + " |"
            )
            print("\n### Summary\n\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
