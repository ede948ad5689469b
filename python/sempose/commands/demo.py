"""``sempose demo``: the whole chain on the embedded synthetic default within a time budget.

synthetic dataset (reused if present) → visibility cache → training of ``sempose-r18-cpu`` within
the budget → prediction on the held-out test split → BOP evaluation → ``report.md`` and
``report.html``; the results table is printed at the end. A rerun reuses every finished stage.
See :mod:`sempose.demo` for the stages and the budget rule.

Examples::

    sempose demo                                   # 15 minutes, outputs in runs/demo
    sempose demo --minutes 30 --out runs/demo30    # a longer training
    sempose demo --set optim.lr=2e-3 --retrain     # another training setting on the same data
    sempose demo --object-ids 1-8 --dataset-root data/demo8   # all eight objects, data elsewhere
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sempose.commands._args import (
    DeprecatedAlias,
    count_or_all,
    float_range,
    int_range,
    nonneg_float,
    nonneg_int,
    object_ids,
    output_path,
    positive_float,
    positive_int,
    worker_count,
)

#: Smallest ``--minutes``: below it the timing probe and the evaluation alone take the budget.
MIN_MINUTES = 2.0

#: What the demo writes at the top of ``--out``.
DEMO_OUTPUTS = (
    "data", "train", "train_probe", "predict", "eval", "report_overlays", "report.md", "report.html",
    "demo_state.json",
)  # fmt: skip


def minutes(text: str) -> float:
    """A time budget of at least :data:`MIN_MINUTES`."""
    x = positive_float(text)
    if x < MIN_MINUTES:
        raise argparse.ArgumentTypeError(
            f"expected at least {MIN_MINUTES:g} minutes (data, timing probe, prediction and evaluation "
            f"need them before any training), got {text!r}"
        )
    return x


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sempose.demo import DEMO_OBJECTS, DemoConfig

    d = DemoConfig()
    parser.add_argument("--minutes", type=minutes, default=d.minutes, help="time budget of the whole run")
    parser.add_argument("--out", type=output_path, default=Path(str(d.out)), help="output folder")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start anew in a non-empty --out: the files an earlier sempose demo wrote there are deleted, "
        "other files stay; without it an --out the demo did not write is refused (a rerun into the "
        "demo's own --out reuses its finished stages)",
    )
    parser.add_argument(
        "--dataset-root", type=output_path, default=None, help="dataset folder (default: <out>/data)"
    )
    parser.add_argument(
        "--data", dest="dataset_root", type=output_path, action=DeprecatedAlias, new="--dataset-root"
    )
    parser.add_argument("--train-images", type=positive_int, default=d.train_images, help="training images")
    parser.add_argument("--test-images", type=positive_int, default=d.test_images, help="test images")
    parser.add_argument("--seed", type=nonneg_int, default=d.seed, help="dataset seed")
    ids_help = f"obj_ids of the synthetic set, e.g. 1,2,6-8 (default: {','.join(map(str, DEMO_OBJECTS))})"
    parser.add_argument("--object-ids", type=object_ids, default=d.objects, metavar="IDS", help=ids_help)
    parser.add_argument(
        "--objects", dest="object_ids", type=object_ids, action=DeprecatedAlias, new="--object-ids"
    )
    parser.add_argument(
        "--objects-per-image", type=int_range, default=d.objects_per_image, metavar="MIN-MAX",
        help=f"objects per image (default: {d.objects_per_image[0]}-{d.objects_per_image[1]})",
    )  # fmt: skip
    parser.add_argument(
        "--depth", type=float_range, default=d.depth_mm, metavar="MIN-MAX",
        help=f"object distances from the camera, mm (default: {d.depth_mm[0]:g}-{d.depth_mm[1]:g})",
    )  # fmt: skip
    parser.add_argument(
        "--rotations", choices=("uniform", "tabletop"), default=d.rotations,
        help="object orientations of the dataset",
    )  # fmt: skip
    parser.add_argument(
        "--rest-poses", type=count_or_all, default=d.rest_poses, metavar="N",
        help="tabletop: each object's N most probable rest poses, 0 or all: all "
        f"(default: {d.rest_poses or 'all'})",
    )  # fmt: skip
    parser.add_argument(
        "--border-margin", type=nonneg_float, default=d.border_margin, metavar="M",
        help="projected object centres at least M projected bounding radii inside the image border",
    )  # fmt: skip
    parser.add_argument(
        "--workers",
        type=worker_count,
        default=None,
        help="generation/preprocessing workers (default: all cores)",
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
    from sempose.outputs import claim

    cfg = DemoConfig(
        out=args.out,
        minutes=args.minutes,
        data_root=args.dataset_root,
        train_images=args.train_images,
        test_images=args.test_images,
        seed=args.seed,
        objects=args.object_ids,
        objects_per_image=args.objects_per_image,
        depth_mm=args.depth,
        rotations=args.rotations,
        rest_poses=args.rest_poses,
        border_margin=args.border_margin,
        workers=args.workers,
        overrides=list(args.overrides),
        retrain=args.retrain,
        progress=not args.no_progress,
    )
    with claim(args.out, "demo", overwrite=args.overwrite, reuse=not args.overwrite, names=DEMO_OUTPUTS,
               legacy=("demo_state.json",)):  # fmt: skip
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
