"""``sempose viz-labels``: draw the visibility maps and positive samples of one image.

Examples::

    sempose viz-labels --dataset-root data/synth --split test --image 0/3 --out labels.png
    sempose viz-labels --dataset-root /data/bop/ycbv --split train_real --image 48/1 \
        --strategy visible_mask --out labels_ycbv.png

The PNG shows the image, each GT's visibility map P(c) and the points assigned to it as positive
samples (the cache of sempose preprocess is used where there is one).
"""

from __future__ import annotations

import argparse

import numpy as np

from sempose.commands._args import output_path, split_name, unit_float
from sempose.errors import InvalidInputError
from sempose.labels.assign import DEFAULT_THRESHOLD, STRATEGIES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset-root", required=True, help="BOP dataset folder")
    parser.add_argument("--split", required=True, type=split_name, help="split name, e.g. test")
    parser.add_argument("--image", required=True, help="SCENE/IM, e.g. 1/0 or 000001/000000")
    parser.add_argument("--out", required=True, type=output_path, help="output PNG")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing --out file (never an input)"
    )
    parser.add_argument(
        "--strategy", default="visible_mbd", choices=STRATEGIES, help="positive-sample strategy"
    )
    parser.add_argument("--cache-dir", default=None, help="visibility cache (default: as sempose preprocess)")
    parser.add_argument("--threshold", type=unit_float, default=DEFAULT_THRESHOLD, help="P(c) threshold")


def _parse_image(spec: str) -> tuple[int, int]:
    try:
        scene, im = spec.split("/")
        if not all(p.isascii() and p.isdigit() and len(p) <= 18 for p in (scene, im)):
            raise ValueError(spec)  # int() also takes non-ASCII digits, spaces and '_'
        return int(scene), int(im)
    except ValueError:
        raise InvalidInputError(
            f"--image: expected SCENE/IM (two integers of ASCII digits), got {spec!r}"
        ) from None


def run(args: argparse.Namespace) -> int:
    from sempose.data.bop import BopDataset
    from sempose.labels.assign import assign_targets
    from sempose.labels.cache import load_or_compute_visibility
    from sempose.labels.visibility import boxes_from_bop
    from sempose.labels.viz import draw_labels
    from sempose.outputs import check_output_file

    scene_id, im_id = _parse_image(args.image)
    ds = BopDataset(args.dataset_root)
    split = ds.split(args.split)
    check_output_file(args.out, args.overwrite, [("--split", split.path), ("--cache-dir", args.cache_dir)])
    image = split.rgb(scene_id, im_id)
    gt = split.gt_arrays(scene_id, im_id, info=True)
    if "bbox_obj" not in gt:
        raise InvalidInputError(f"{split.scene_gt_info_path(scene_id)}: needed for bbox_obj")
    boxes = boxes_from_bop(gt["bbox_obj"])
    h, w = image.shape[:2]
    keep = np.array([b[2] > b[0] and b[3] > b[1] for b in boxes], dtype=bool)
    try:
        obj_ids = ds.obj_ids
    except Exception:  # noqa: BLE001 - models are optional for this figure
        obj_ids = sorted({int(o) for o in gt["obj_id"]})
    cls = np.array([obj_ids.index(int(o)) if int(o) in obj_ids else int(o) - 1 for o in gt["obj_id"]])
    maps = None
    if args.strategy != "center":
        maps = load_or_compute_visibility(
            split,
            scene_id,
            im_id,
            strategy=args.strategy,
            cache_dir=args.cache_dir,
            image=image,
            num_threads=0,
        )
    idx = np.flatnonzero(keep)
    targets = assign_targets(
        (h, w),
        boxes[idx],
        cls[idx],
        gt["R"][idx],
        gt["t"][idx],
        split.camera(scene_id, im_id)["K"],
        strategy=args.strategy,
        visibility=None if maps is None else [maps[i] for i in idx],
        threshold=DEFAULT_THRESHOLD if args.threshold is None else args.threshold,
    )
    names = [f"obj {int(gt['obj_id'][i])}" for i in idx]
    draw_labels(
        image,
        boxes[idx],
        [None] * len(idx) if maps is None else [maps[i] for i in idx],
        targets,
        args.out,
        title=f"{args.split} scene {scene_id} image {im_id} — strategy {args.strategy}",
        names=names,
    )
    n_pos = int((targets["gt_index"] >= 0).sum())
    print(f"wrote {args.out}: {len(idx)} GTs, {n_pos} positive points")
    return 0
