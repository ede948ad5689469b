"""``sempose targets``: build a BOP targets JSON from a list of images.

Example (PoseCNN's YCB-V keyframes)::

    sempose targets --dataset-root data/ycbv --split test --images keyframe.txt \\
        --out data/ycbv/test_targets_keyframe.json

``--images``: one image a line, ``0048/000001`` (PoseCNN ``keyframe.txt``), ``48 1`` or ``48,1``.
Every object in a listed image becomes a target; ``inst_count`` counts its GT instances with
``visib_fract >= --visib-gt-min`` (default: 0, all, as PoseCNN; BOP uses 0.1).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sempose.evaluation.protocols import PROTOCOLS

# PoseCNN counts every GT instance of a keyframe (the ycbv-posecnn row of the protocol table).
_POSECNN_VISIB = float(PROTOCOLS["ycbv-posecnn"].visib_gt_min or 0.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset-root", required=True, type=Path, help="BOP dataset folder")
    parser.add_argument("--split", default="test", help="split folder (default: test)")
    parser.add_argument(
        "--images",
        required=True,
        type=Path,
        help="image list: PoseCNN keyframe.txt ('0048/000001' a line) or '<scene> <image>' lines",
    )
    parser.add_argument("--out", required=True, type=Path, help="targets JSON to write")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing --out file (never an input)"
    )
    parser.add_argument(
        "--visib-gt-min",
        type=float,
        default=_POSECNN_VISIB,
        help="count only GT instances with visib_fract >= this "
        f"(default: {_POSECNN_VISIB:g}, PoseCNN's rule)",
    )


def run(args: argparse.Namespace) -> int:
    from sempose import atomic
    from sempose.data.bop import BopDataset
    from sempose.errors import InvalidInputError
    from sempose.evaluation.targets import read_image_list, targets_from_images
    from sempose.outputs import check_output_file

    if not 0.0 <= args.visib_gt_min <= 1.0:
        raise InvalidInputError(f"--visib-gt-min: must be in [0, 1], got {args.visib_gt_min}")
    split = BopDataset(args.dataset_root).split(args.split)
    images = read_image_list(args.images)
    targets = targets_from_images(split, images, args.visib_gt_min, source=str(args.images))
    check_output_file(args.out, args.overwrite, [("--images", args.images), ("--split", split.path)])
    atomic.write_text(args.out, json.dumps(targets, indent=0) + "\n", fsync=False)
    n_img = len({(t["scene_id"], t["im_id"]) for t in targets})
    n_inst = sum(t["inst_count"] for t in targets)
    print(f"wrote {args.out}: {len(targets)} targets ({n_inst} instances) in {n_img} images")
    return 0
