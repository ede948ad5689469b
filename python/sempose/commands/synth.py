"""``sempose synth``: generate a BOP-format synthetic dataset (see :mod:`sempose.synth`).

Examples::

    sempose synth --out data/synth --train-images 2000 --test-images 200 --workers 2
    sempose synth --out data/synth5 --object-ids 1,2,6-8 --rotations tabletop --rest-poses 1 \\
        --width 320 --height 240 --depth 400-900
    sempose synth --out data/synth --train-images 500 --overwrite     # replace that dataset
    sempose synth --models my_parts/models --out data/parts --distractors 3 --rotations tabletop

Writes camera.json, models/ (obj_*.ply, models_info.json), test_targets_bop19.json and the
split folders (BOP layout) under --out. With --models DIR (a BOP models/ folder: obj_NNNNNN.ply in
mm and models_info.json; textures named by the PLY's "comment TextureFile" line; a sibling
models_eval/ is used for the metrics) the user's objects replace the built-in set and are copied
to --out/models as they are; --distractors N adds N unannotated built-in objects per image.

An existing, non-empty --out is refused unless
--overwrite is given, which deletes the files an earlier ``sempose synth`` wrote there (and only
those: see :mod:`sempose.outputs`).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from sempose.commands._args import (
    count_or_all,
    float_range,
    int_range,
    nonneg_float,
    nonneg_int,
    object_ids,
    output_path,
    positive_float,
    positive_int,
    split_name,
    unit_float,
    worker_count,
)
from sempose.errors import InvalidInputError
from sempose.outputs import claim

#: Largest image side: the generator renders each object alone on a canvas of three times the
#: image size (amodal boxes as bop_toolkit computes them), and the renderer's limit is 32768 px.
MAX_SIDE = 32768 // 3


def image_side(text: str) -> int:
    """An image side of 1..:data:`MAX_SIDE` px."""
    n = positive_int(text)
    if n > MAX_SIDE:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_SIDE} px, got {text!r}")
    return n


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=output_path, help="dataset root folder to write")
    parser.add_argument(
        "--overwrite", action="store_true",
        help="replace the dataset an earlier sempose synth wrote in a non-empty --out (the files it "
        "wrote are deleted first, other files stay); without it such an --out is refused",
    )  # fmt: skip
    parser.add_argument("--train-images", type=nonneg_int, default=200, help="images of the train split")
    parser.add_argument("--test-images", type=nonneg_int, default=50, help="images of the test split")
    parser.add_argument("--seed", type=nonneg_int, default=0, help="random seed; same seed, same dataset")
    parser.add_argument(
        "--models", default=None, metavar="DIR",
        help="your own objects: a BOP models/ folder (obj_NNNNNN.ply in mm + models_info.json; "
        "textures via 'comment TextureFile', vertex colours, or neither) instead of the built-in set",
    )  # fmt: skip
    parser.add_argument(
        "--distractors", type=nonneg_int, default=0, metavar="N",
        help="with --models: N built-in objects per image as unannotated distractors (default: 0)",
    )  # fmt: skip
    parser.add_argument(
        "--lighting", choices=("plain", "varied"), default=None,
        help="plain: random directional + ambient light; varied: also light colour jitter, a "
        "specular term and per-object material jitter (default: varied with --models, else plain)",
    )  # fmt: skip
    parser.add_argument(
        "--objects", type=positive_int, default=8, metavar="N",
        help="number of objects of the set: obj_ids 1..N, N in 1-8",
    )  # fmt: skip
    parser.add_argument(
        "--object-ids", type=object_ids, default=None, metavar="IDS",
        help="exactly these obj_ids of the set, e.g. 1,2,6-8 (overrides --objects; default: 1..N; "
        "with --models: ids of its models_info.json, default all)",
    )  # fmt: skip
    parser.add_argument(
        "--rotations", choices=("uniform", "tabletop"), default="uniform",
        help="object orientations: uniform over SO(3), or tabletop (resting in a stable pose on a "
        "plane seen from above, random yaw)",
    )  # fmt: skip
    parser.add_argument(
        "--rest-poses", type=count_or_all, default=None, metavar="N",
        help="tabletop: keep each object's N most probable rest poses (0 or all: all; default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--depth", type=float_range, default=None, metavar="MIN-MAX",
        help="range of the object distances from the camera, mm (default: 400-1600)",
    )  # fmt: skip
    parser.add_argument(
        "--border-margin", type=nonneg_float, default=0.0, metavar="M",
        help="keep projected object centres at least M projected bounding radii inside the image "
        "border (0: anywhere in the central 90 %%)",
    )  # fmt: skip
    parser.add_argument(
        "--spread", type=positive_float, default=0.14, metavar="S",
        help="std of the projected object centres around the image's cluster centre, x image width "
        "(smaller: tighter clusters, more occlusion)",
    )  # fmt: skip
    parser.add_argument(
        "--workers", type=worker_count, default=min(4, os.cpu_count() or 1),
        help="worker processes (default: min(4, cores))",
    )  # fmt: skip
    parser.add_argument("--images-per-scene", type=positive_int, default=500, help="images per scene folder")
    parser.add_argument(
        "--objects-per-image", type=int_range, default=(3, 10), metavar="MIN-MAX",
        help="objects per image (default: 3-10)",
    )  # fmt: skip
    parser.add_argument(
        "--backgrounds", default=None, help="folder of background images (default: procedural)"
    )
    parser.add_argument(
        "--noise", type=nonneg_float, default=0.0, help="std of Gaussian RGB noise, grey levels"
    )
    parser.add_argument(
        "--blur", type=unit_float, default=0.0, help="probability of a Gaussian blur per image"
    )
    parser.add_argument(
        "--train-split", type=split_name, default="train_pbr", help="name of the train split folder"
    )
    parser.add_argument("--test-split", type=split_name, default="test", help="name of the test split folder")
    parser.add_argument("--width", type=image_side, default=640, help=f"image width, px (at most {MAX_SIDE})")
    parser.add_argument(
        "--height", type=image_side, default=480, help=f"image height, px (at most {MAX_SIDE})"
    )
    parser.add_argument(
        "--K",
        type=float,
        nargs=4,
        metavar=("FX", "FY", "CX", "CY"),
        default=None,
        help="intrinsics, px (default: YCB-V's, 1066.778 1067.487 312.9869 241.3109)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


#: What ``sempose synth`` writes at the top of a dataset root (besides the split folders).
DATASET_ENTRIES = ("camera.json", "models", "test_targets_bop19.json", "cache", "demo_synth.json")
#: Folder names a split may not take: the dataset's other entries and BOP's model folders.
RESERVED_NAMES = (*DATASET_ENTRIES, "models_eval", "models_cad", "models_fine")


def run(args: argparse.Namespace) -> int:
    from sempose.synth import CameraSpec, SceneConfig, SynthConfig, generate
    from sempose.synth.scenes import list_backgrounds

    cam = CameraSpec(width=args.width, height=args.height)
    if args.K is not None:
        cam = CameraSpec(args.width, args.height, *args.K)
    lo, hi = args.objects_per_image
    if args.train_split == args.test_split:
        raise InvalidInputError(f"--train-split and --test-split: both are {args.train_split!r}")
    for opt, name in (("--train-split", args.train_split), ("--test-split", args.test_split)):
        if name in RESERVED_NAMES or name.startswith("."):
            raise InvalidInputError(
                f"{opt} {name}: the name of a dataset entry ({', '.join(RESERVED_NAMES)}); "
                "choose another split name"
            )
    if args.distractors and args.models is None:
        raise InvalidInputError("--distractors: needs --models (the built-in set has no distractors)")
    lighting = args.lighting or ("varied" if args.models is not None else "plain")
    scene = SceneConfig(
        min_objects=lo,
        max_objects=hi,
        noise_sigma=args.noise,
        blur_prob=args.blur,
        backgrounds=args.backgrounds,
        rotations=args.rotations,
        rest_poses=args.rest_poses,
        border_margin=args.border_margin,
        spread=args.spread,
        distractors=args.distractors,
        varied_lighting=lighting == "varied",
        **({"min_depth": args.depth[0], "max_depth": args.depth[1]} if args.depth else {}),
    )
    cfg = SynthConfig(
        train_images=args.train_images,
        test_images=args.test_images,
        seed=args.seed,
        num_objects=args.objects,
        object_ids=args.object_ids,
        images_per_scene=args.images_per_scene,
        workers=args.workers,
        train_split=args.train_split,
        test_split=args.test_split,
        camera=cam,
        scene=scene,
        models=args.models,
    )
    out = Path(args.out)
    cfg.check()  # bad settings fail before anything is deleted
    if args.backgrounds:
        list_backgrounds(args.backgrounds)
    if args.models is not None:
        from sempose.synth.models import load_models, resolve_models_dir

        if resolve_models_dir(args.models).resolve().is_relative_to(out.resolve()):
            raise InvalidInputError(f"--models {args.models}: lies inside --out {out}, which synth writes")
        load_models(args.models, args.object_ids)
    with claim(
        out,
        "synth",
        overwrite=args.overwrite,
        names=(*DATASET_ENTRIES, args.train_split, args.test_split),
        inputs=[("--backgrounds", args.backgrounds)],
        hint=" (the dataset an earlier sempose synth wrote there)",
    ):
        s = generate(out, cfg, progress=not args.no_progress)
    if sum(s.images.values()) and not sum(s.gts.values()):
        raise InvalidInputError(
            f"--depth {cfg.scene.min_depth:g}-{cfg.scene.max_depth:g}: no object could be placed in any "
            f"image, the dataset in {s.root} has no ground truth; choose distances beyond the objects' "
            "size (default: 400-1600 mm)"
        )
    total = sum(s.images.values())
    print(
        f"wrote {total} images ({', '.join(f'{k}: {v}' for k, v in s.images.items())}), "
        f"{sum(s.gts.values())} GT instances, {s.targets} test targets to {s.root} "
        f"in {s.seconds:.1f} s ({total / max(s.seconds, 1e-9):.1f} images/s)"
    )
    return 0
