"""``sempose predict``: run a checkpoint on a BOP split or on image files.

Examples::

    sempose predict --checkpoint runs/synth/best.pt --dataset-root datasets/synth --split test \\
        --out pred_synth                          # -> pred_synth/sempose_synth-test.csv, json/, overlays/
    sempose eval --dataset-root datasets/synth --split test --results pred_synth/sempose_synth-test.csv
    sempose predict --checkpoint best.pt --images "photos/*.png" --camera camera.json --out pred

Outputs are described in :mod:`sempose.predict`. With ``--images``, the CSV uses ``scene_id`` 0 and
``im_id`` = the file's position in the sorted glob; JSON/overlay files are named by file stem,
``<stem>_<im_id>`` where stems repeat (``a/x.png``, ``b/x.png``).

The outputs hold the final detections: scored at least the threshold chosen on validation
(stored in the checkpoint; 0.1 when it has none, ``--score-threshold`` to override), per object
and image at most ``--max-per-object`` (default: 3). ``--raw-topk`` writes the network's top-k candidates
instead (up to 100 per image; the evaluator scores the top ``inst_count`` per object either way).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sempose.commands._args import (
    device_name,
    method_name,
    nonneg_int,
    output_path,
    positive_int,
    split_name,
    unit_float,
)
from sempose.errors import InvalidInputError
from sempose.outputs import claim

#: sempose.predict.final's defaults, repeated so that ``--help`` imports no torch (tests/test_cli.py
#: checks that they agree)
DEFAULT_SCORE_THRESHOLD = 0.1
DEFAULT_MAX_PER_OBJECT = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint", required=True, type=Path, help="latest.pt / best.pt from sempose train"
    )
    parser.add_argument("--dataset-root", type=Path, default=None, help="BOP dataset folder")
    parser.add_argument("--split", type=split_name, default=None, help="split of --dataset-root (e.g. test)")
    parser.add_argument("--images", default=None, help="glob of image files (quote it), instead of a split")
    parser.add_argument(
        "--camera", type=Path, default=None, help="camera JSON for --images (fx, fy, cx, cy or K)"
    )
    parser.add_argument(
        "--models",
        type=Path,
        default=None,
        help="models folder (models_info.json, obj_*.ply) for overlays with --images",
    )
    parser.add_argument("--out", type=output_path, required=True, help="output folder")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty --out: the files an earlier sempose predict wrote there are "
        "deleted first, other files stay; without it such an --out is refused",
    )
    parser.add_argument("--batch-size", type=positive_int, default=8, help="images per network call")
    parser.add_argument("--device", type=device_name, default="auto", help="auto | cpu | cuda | cuda:N | mps")
    parser.add_argument(
        "--score-threshold",
        type=unit_float,
        default=None,
        help="final detections score at least this (default: the threshold chosen on validation, "
        f"stored in the checkpoint, else {DEFAULT_SCORE_THRESHOLD:g}); with --raw-topk it filters the "
        "candidates",
    )
    parser.add_argument(
        "--max-per-object",
        type=positive_int,
        default=DEFAULT_MAX_PER_OBJECT,
        help="final detections per object and image",
    )
    parser.add_argument(
        "--raw-topk",
        action="store_true",
        help="write the network's top-k candidates (its class-wise NMS, up to 100 per image) "
        "instead of the final detections",
    )
    parser.add_argument(
        "--amp",
        choices=("none", "bf16", "fp16"),
        default="none",
        help="network under autocast on CUDA (decoding stays float32)",
    )
    parser.add_argument(
        "--max-images", type=positive_int, default=None, help="only the first N images (default: all)"
    )
    parser.add_argument(
        "--method", type=method_name, default="sempose", help="method name of the CSV file (no '_', '/')"
    )
    parser.add_argument("--no-overlays", action="store_true", help="do not write overlay images")
    parser.add_argument(
        "--overlay-points",
        type=nonneg_int,
        default=2000,
        help="overlays draw the models' contours (0: projected 3D boxes instead)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _models(
    root: Path | None, n_points: int, obj_ids: list[int], models_dir: str = "models"
) -> tuple[dict, dict]:
    """(model points per obj_id, models_info) for overlays; empty where there are no models."""
    if root is None or not (root / models_dir).is_dir():
        return {}, {}
    from sempose.data.bop import BopDataset

    ds = BopDataset(root, models_dir=models_dir)
    info = ds.models_info
    points = {}
    if n_points > 0:  # the meshes: overlays draw their contours, as the report's
        from sempose.overlay import load_models

        points = load_models(ds, [o for o in obj_ids if o in info and ds.model_path(o).is_file()], [])
    return points, info


def run(args: argparse.Namespace) -> int:
    from sempose.data.results import results_filename
    from sempose.predict import SEMPose, glob_items, load_camera_json, run_prediction, split_items

    if (args.images is None) == (args.dataset_root is None or args.split is None):
        raise InvalidInputError("give either --dataset-root with --split, or --images with --camera")
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise InvalidInputError(f"--device {args.device}: CUDA is not available on this machine")
    if args.device.startswith("cuda:") and int(args.device[5:]) >= torch.cuda.device_count():
        raise InvalidInputError(
            f"--device {args.device}: this machine has {torch.cuda.device_count()} GPU(s)"
        )
    if args.device == "mps" and not torch.backends.mps.is_available():
        raise InvalidInputError("--device mps: MPS is not available on this machine")
    amp = {"none": None, "bf16": torch.bfloat16, "fp16": torch.float16}[args.amp]
    net = SEMPose.from_checkpoint(
        args.checkpoint,
        device=args.device,
        score_threshold=args.score_threshold,
        amp=amp,
        max_per_object=args.max_per_object,
    )
    if args.images is not None:
        if args.camera is None:
            raise InvalidInputError("--images needs --camera (a JSON with fx, fy, cx, cy or K)")
        items = glob_items(args.images, load_camera_json(args.camera))
        csv_name = results_filename(args.method, "images", "glob")
        model_root = args.models.parent if args.models is not None else None
        models_dir = args.models.name if args.models is not None else "models"
        if args.models is not None and not (args.models / "models_info.json").is_file():
            raise InvalidInputError(f"--models: {args.models / 'models_info.json'} not found")
    else:
        from sempose.data.bop import BopDataset

        ds = BopDataset(args.dataset_root)
        items = split_items(ds.split(args.split))
        csv_name = results_filename(args.method, ds.root.name.replace("_", "-"), args.split.replace("_", "-"))
        model_root = ds.root
        models_dir = "models"
    if args.max_images is not None:
        items = items[: args.max_images]
    if not items:
        raise InvalidInputError(f"--split {args.split}: {args.dataset_root} has no images in that split")
    points, info = _models(model_root, args.overlay_points, net.objects, models_dir)
    inputs = [("--checkpoint", args.checkpoint), ("--camera", args.camera), ("--models", args.models)]
    if args.images is None:
        inputs.append(("--split", ds.split(args.split).path))
    with claim(
        args.out, "predict", overwrite=args.overwrite, names=(csv_name, "json", "overlays"), inputs=inputs
    ):
        summary = run_prediction(
            net,
            items,
            args.out,
            csv_name,
            batch_size=args.batch_size,
            overlays=not args.no_overlays,
            model_points=points,
            models_info=info,
            progress=not args.no_progress,
            raw=args.raw_topk,
        )
    what = (
        "top-k candidates"
        if args.raw_topk
        else f"final detections (score >= {net.score_threshold:.3g} from {net.threshold_source}, "
        f"<= {net.max_per_object} per object)"
    )
    print(
        f"sempose predict: {summary['images']} images, {summary['detections']} {what}, "
        f"{1000 * summary['mean_time_s']:.1f} ms/image; results {summary['csv']}"
    )
    return 0
