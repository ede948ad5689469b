"""``sempose preprocess``: compute and cache the visibility maps of every GT of a BOP split.

Examples::

    sempose preprocess --dataset-root data/synth --split train_pbr
    sempose preprocess --dataset-root /data/bop/ycbv --split train_real --workers 8

The cache goes to <root>/cache/visibility/<split>/<strategy> (or --cache-dir), where the training
config's data.visibility_cache: default finds it. Scenes whose cache is valid are skipped.
"""

from __future__ import annotations

import argparse
import json
import os

from sempose.commands._args import nonneg_int, output_path, split_name, worker_count
from sempose.labels.cache import CACHED_STRATEGIES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset-root", required=True, help="BOP dataset folder (holds the split folders)")
    parser.add_argument("--split", required=True, type=split_name, help="split name, e.g. train_pbr or test")
    parser.add_argument(
        "--strategy",
        default="visible_mbd",
        choices=(*CACHED_STRATEGIES, "center"),
        help="visible_mbd: minimum-barrier maps from RGB; visible_mask: mask_visib crops; "
        "center needs no cache",
    )
    parser.add_argument(
        "--workers", type=worker_count, default=os.cpu_count() or 1, help="threads (default: all cores)"
    )
    parser.add_argument(
        "--cache-dir",
        type=output_path,
        default=None,
        help="cache folder (default: <root>/cache/visibility/<split>/<strategy>)",
    )
    parser.add_argument(
        "--scenes", type=nonneg_int, nargs="*", default=None, help="only these scene ids (default: all)"
    )
    parser.add_argument("--force", action="store_true", help="recompute scenes whose cache is valid")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON line")


def run(args: argparse.Namespace) -> int:
    if args.strategy == "center":
        print("sempose preprocess: strategy 'center' uses no visibility maps; nothing to do")
        return 0
    from sempose.data.bop import BopDataset
    from sempose.labels.cache import preprocess_split

    split = BopDataset(args.dataset_root).split(args.split)
    stats = preprocess_split(
        split,
        strategy=args.strategy,
        cache_dir=args.cache_dir,
        workers=args.workers,
        scenes=args.scenes,
        force=args.force,
        progress=not args.no_progress,
    )
    rate = stats["images"] / stats["seconds"] if stats["seconds"] > 0 and stats["images"] else 0.0
    stats["images_per_s"] = round(rate, 2)
    if args.json:
        print(json.dumps(stats))
    else:
        print(
            f"sempose preprocess: {stats['images']} images of {stats['scenes_done']} scenes in "
            f"{stats['seconds']:.1f} s ({rate:.1f} images/s), {stats['scenes_skipped']} scenes already "
            f"cached; cache {stats['cache_dir']}"
        )
    return 0
