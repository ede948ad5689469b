"""``sempose demo``: the whole chain on the embedded synthetic default within a time budget.

synthetic dataset (reused if present) → visibility cache → training of ``sempose-r18-cpu`` within
the budget → prediction on the held-out test split → BOP evaluation → ``report.md`` and
``report.html``; the results table is printed at the end. A rerun reuses every finished stage.
See :mod:`sempose.demo` for the stages and the budget rule.

Examples::

    sempose demo                                   # 15 minutes, outputs in runs/demo
    sempose demo --minutes 30 --out runs/demo30    # a longer training
    sempose demo --set optim.lr=2e-3 --retrain     # another training setting on the same data
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _range(text: str) -> tuple[int, int]:
    try:
        parts = [int(p) for p in text.replace(":", "-").split("-")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}") from None
    if len(parts) == 1:
        return parts[0], parts[0]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected N or MIN-MAX, got {text!r}")
    return parts[0], parts[1]


def _objects(text: str) -> tuple[int, ...]:
    """``1,2,6`` / ``1-8`` / a mix: obj_ids of the synthetic set."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            ids.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ids like 1,2,6-8, got {text!r}") from None
    if not ids or len(set(ids)) != len(ids) or not all(1 <= i <= 8 for i in ids):
        raise argparse.ArgumentTypeError(f"expected distinct ids in 1..8, got {text!r}")
    return tuple(ids)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sempose.demo import DEMO_OBJECTS, DemoConfig

    d = DemoConfig()
    parser.add_argument("--minutes", type=float, default=d.minutes, help="time budget of the whole run (15)")
    parser.add_argument("--out", type=Path, default=Path(str(d.out)), help="output folder (runs/demo)")
    parser.add_argument("--data", type=Path, default=None, help="dataset folder (default: <out>/data)")
    parser.add_argument("--train-images", type=int, default=d.train_images, help=f"({d.train_images})")
    parser.add_argument("--test-images", type=int, default=d.test_images, help=f"({d.test_images})")
    parser.add_argument("--seed", type=int, default=d.seed, help="dataset seed (0)")
    parser.add_argument(
        "--objects", type=_objects, default=d.objects, metavar="IDS",
        help=f"obj_ids of the synthetic set, e.g. 1,2,6-8 ({','.join(map(str, DEMO_OBJECTS))})",
    )  # fmt: skip
    parser.add_argument(
        "--objects-per-image", type=_range, default=d.objects_per_image, metavar="MIN-MAX",
        help=f"objects per image ({d.objects_per_image[0]}-{d.objects_per_image[1]})",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=int, default=None, help="generation/preprocessing workers (all cores)"
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a key of the demo's training config, as sempose train --set (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--retrain", action="store_true", help="train again even if a finished training exists"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from sempose.demo import DemoConfig, run_demo

    cfg = DemoConfig(
        out=args.out,
        minutes=args.minutes,
        data_root=args.data,
        train_images=args.train_images,
        test_images=args.test_images,
        seed=args.seed,
        objects=args.objects,
        objects_per_image=args.objects_per_image,
        workers=args.workers,
        overrides=list(args.overrides),
        retrain=args.retrain,
        progress=not args.no_progress,
    )
    res = run_demo(cfg)
    print()
    print(f"SEMPose demo: held-out test split, {res.metrics['counts']['targets']} targets")
    print(res.table)
    print()
    for label, value, threshold, ok in res.checks:
        v = "-" if value is None else f"{value:.1f}"
        print(f"  {label}: {v} (target >= {threshold:g}) {'PASS' if ok else 'FAIL'}")
    total = sum(res.seconds.values())
    print(f"\nreport: {res.paths['html']} and {res.paths['md']}  ({total / 60:.1f} min)")
    return 0
