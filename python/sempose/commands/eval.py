"""``sempose eval``: evaluate a BOP results CSV against the ground truth of a split.

Example::

    sempose eval --dataset-root data/ycbv --split test --results sempose_ycbv-test.csv \\
        --protocol ycbv-posecnn --targets data/ycbv/test_targets_keyframe.json --out eval_ycbv

Prints a per-object table and writes ``metrics.json`` plus accuracy–threshold curves (PNG) to
``--out`` (default: ``<results stem>_eval`` beside the results file). Key documentation of
``metrics.json``: :mod:`sempose.evaluation`.

"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from sempose.commands._args import output_path, positive_float, positive_int, split_name
from sempose.errors import InvalidInputError
from sempose.evaluation.protocols import (
    DEFAULT_PROTOCOL,
    PROTOCOL_ALIASES,
    PROTOCOLS,
    check_visib_gt_min,
    help_text,
    resolve_protocol,
    visib_gt_min_help,
)
from sempose.metrics import EVAL_ROTATION_TOL

# The epilog of `sempose eval --help` lists the protocols and datasets from their tables.
__doc__ = (__doc__ or "") + help_text() + "\n"


def _ids(text: str) -> list[int]:
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integer ids, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dataset-root", type=Path, default=None, help="BOP dataset folder (required unless --check-only)"
    )
    parser.add_argument("--split", type=split_name, default="test", help="split folder")
    parser.add_argument("--results", required=True, type=Path, help="BOP results CSV")
    parser.add_argument(
        "--targets",
        type=Path,
        default=None,
        help="targets JSON (default: <root>/test_targets_bop19.json if present, else all GT with "
        "visib_fract >= --visib-gt-min)",
    )
    parser.add_argument(
        "--protocol",
        type=resolve_protocol,
        choices=list(PROTOCOLS),
        default=DEFAULT_PROTOCOL,
        help="a published table ("
        + ", ".join(n for n, p in PROTOCOLS.items() if p.is_preset)
        + ") or only the symmetric-object set of ADD(-S); see the list below ("
        + ", ".join(PROTOCOL_ALIASES)
        + ": older names)",
    )
    parser.add_argument(
        "--symmetric-ids",
        type=_ids,
        default=None,
        metavar="ID,ID,...",
        help="override the symmetric-object set (default: from --protocol)",
    )
    parser.add_argument(
        "--out",
        type=output_path,
        default=None,
        help="output folder for metrics.json and PNGs (default: <results stem>_eval beside --results)",
    )
    parser.add_argument(
        "--visib-gt-min",
        type=_visib_gt_min,
        default=None,
        help="which GT instances of a target are valid: -1 = its inst_count most visible (bop_toolkit's "
        "BOP19 rule), a fraction = those with visib_fract >= it, at most inst_count "
        f"(default: the protocol's, {visib_gt_min_help()})",
    )
    parser.add_argument(
        "--rot-tol",
        type=positive_float,
        default=None,
        help="rotations (results and GT) orthonormal to this are scored as given, further ones are "
        f"errors (default: {EVAL_ROTATION_TOL:g}; real BOP files are orthonormal only to ~1e-2)",
    )
    parser.add_argument(
        "--vsd",
        choices=("auto", "on", "off"),
        default="auto",
        help="VSD / AR_VSD with the CPU renderer (needs depth images); auto = on for bop19",
    )
    parser.add_argument(
        "--image-width",
        type=positive_int,
        default=None,
        help="image width, px, for the MSPD threshold scale (default: camera.json)",
    )
    parser.add_argument(
        "--save-errors",
        action="store_true",
        help="also write the error of every scored (estimate, GT) pair in bop_toolkit's errors-JSON "
        "layout to <out>/errors/<error=type_ntop=-1>/errors_<scene>.json",
    )
    parser.add_argument(
        "--check-only",
        action="store_true",
        help="only check --results as bop_toolkit's check_results_bop19.py does (format, one time per "
        "image, no duplicate estimates; images and objects against --dataset-root when given); "
        "exit 0 when it passes, 1 when not; no scoring",
    )
    parser.add_argument("--no-plots", action="store_true", help="do not write PNG curves")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--chunk-size", type=positive_int, default=8192, help="pose pairs per Rust call")


def _visib_gt_min(text: str) -> float:
    try:
        return check_visib_gt_min(float(text), "--visib-gt-min")
    except (ValueError, InvalidInputError) as exc:
        raise argparse.ArgumentTypeError(f"expected -1 or a number in [0, 1], got {text!r}") from exc


def _check_only(args: argparse.Namespace, tol: float) -> int:
    from sempose.data.bop import BopDataset
    from sempose.data.results import check_results

    split = BopDataset(args.dataset_root).split(args.split) if args.dataset_root is not None else None
    chk = check_results(args.results, split=split, rot_tol=tol)
    for msg in chk.messages:
        print(f"sempose eval --check-only: {msg}", file=sys.stderr)
    against = f" against {args.dataset_root} split {args.split}" if split is not None else ""
    if chk.ok:
        times = "times given" if chk.times_available else "times not all given (-1)"
        print(f"{args.results}: OK{against} ({chk.rows} estimates, {chk.images} images, {times})")
    else:
        print(f"{args.results}: FAILED{against}")
    return 0 if chk.ok else 1


def run(args: argparse.Namespace) -> int:
    from sempose.data.results import check_rot_tol, parse_results_filename, read_results
    from sempose.evaluation import EvalConfig, Evaluator, format_table, write_report
    from sempose.evaluation.report import write_bop_errors

    if args.chunk_size < 1:
        raise InvalidInputError(f"--chunk-size: must be >= 1, got {args.chunk_size}")
    tol = check_rot_tol(EVAL_ROTATION_TOL if args.rot_tol is None else args.rot_tol, "--rot-tol")
    if args.check_only:
        return _check_only(args, tol)
    if args.dataset_root is None:
        raise InvalidInputError("--dataset-root: required (except with --check-only)")
    config = EvalConfig.preset(
        args.protocol,
        symmetric_ids=args.symmetric_ids,
        visib_gt_min=args.visib_gt_min,
        image_width=args.image_width,
        chunk_size=args.chunk_size,
        rot_tol=tol,
        vsd={"auto": None, "on": True, "off": False}[args.vsd],
    )
    parsed = parse_results_filename(args.results)
    if parsed is not None and parsed[2] != args.split:
        print(
            f"sempose eval: warning: {args.results.name} names split {parsed[2]!r}, "
            f"evaluating {args.split!r}",
            file=sys.stderr,
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # printed below, once, with the report
        ev = Evaluator(args.dataset_root, args.split, args.targets, config, progress=not args.no_progress)
    for w in ev.warnings:
        print(f"sempose eval: warning: {w}", file=sys.stderr)
    t0 = time.perf_counter()
    results = read_results(args.results, split=ev.split, rot_tol=tol)
    read_s = time.perf_counter() - t0
    res = ev.evaluate(results, progress=not args.no_progress)
    res.metrics["timing_s"]["read_results"] = round(read_s, 4)
    out = args.out if args.out is not None else args.results.with_name(args.results.stem + "_eval")
    paths = write_report(res, out, plots=not args.no_plots)  # files first, then the table
    if args.save_errors:
        err_files = write_bop_errors(res, Path(out) / "errors")
        paths["errors"] = Path(out) / "errors"
        print(f"wrote {len(err_files)} errors files under {Path(out) / 'errors'}", file=sys.stderr)
    print(format_table(res))
    print(f"\nwrote {', '.join(str(p) for p in paths.values())}")
    return 0
