"""``sempose train``: train SEMPose from a YAML config (AdamW + OneCycle, AMP, DDP, exact resume).

Examples::

    sempose train --config configs/synth-cpu.yaml --set data.root=datasets/synth --out runs/synth
    sempose train --config configs/ycbv.yaml --set data.root=/data/bop/ycbv --out runs/ycbv
    torchrun --nproc_per_node 4 -m sempose.cli train --config configs/lmo.yaml \\
        --set data.root=/data/bop/lmo --out runs/lmo          # DDP (NCCL on GPU, gloo on CPU)
    sempose train --config configs/ycbv.yaml --out runs/ycbv --resume        # continue latest.pt
    sempose train --config configs/synth-cpu.yaml --out runs/synth --overwrite   # start runs/synth anew

Writes ``metrics.jsonl``, ``loss_curve.png``, ``latest.pt`` / ``best.pt`` and ``config.json`` to
``--out`` (see :mod:`sempose.train.trainer`). Ctrl-C writes ``latest.pt`` and exits (status 130).
An ``--out`` that holds a run already is refused unless ``--resume`` continues it or
``--overwrite`` deletes its outputs first.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from pathlib import Path

from sempose.commands._args import output_path
from sempose.errors import InvalidInputError

#: What a run writes into ``--out``: a folder holding any of them holds a run.
RUN_OUTPUTS = ("latest.pt", "best.pt", "metrics.jsonl", "config.json", "loss_curve.png", "tb")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="training config YAML, e.g. configs/synth-cpu.yaml (default: the built-in defaults)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key (dotted path, YAML value), e.g. --set optim.lr=1e-3 (repeatable)",
    )
    parser.add_argument("--out", type=output_path, default=Path("runs/train"), help="output folder")
    parser.add_argument(
        "--resume",
        nargs="?",
        const="latest",
        default=None,
        metavar="CKPT",
        help="resume exactly from CKPT; CKPT left out: <out>/latest.pt (default: a new run)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="start a new run in an --out that holds one (its checkpoints and logs are deleted); "
        "without it (or --resume) such an --out is refused",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config (JSON, stdout) and a summary (stderr: pretrained weights, frozen "
        "BN/stages, visibility threshold, validation set, total steps) and exit",
    )


def check_new_run(out: Path, overwrite: bool) -> None:
    """Refuses a new run in an ``out`` that holds one (:data:`RUN_OUTPUTS`) unless ``overwrite``,
    which deletes those outputs (on rank 0 only under torchrun)."""
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {out}: exists and is not a folder")
    found = [n for n in RUN_OUTPUTS if (out / n).exists()]
    if not found:
        return
    if not overwrite:
        raise InvalidInputError(
            f"--out {out} holds a run already ({', '.join(found)}); pass --resume to continue it, "
            "--overwrite to start anew there, or choose another folder"
        )
    if os.environ.get("RANK", "0") == "0":
        for name in found:
            path = out / name
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)


def run(args: argparse.Namespace) -> int:
    from sempose.train.config import config_to_dict, load_config

    cfg = load_config(args.config, args.overrides)
    if args.print_config:
        import sys

        from sempose.train.run import describe

        print(json.dumps(config_to_dict(cfg), indent=2))
        # the summary on stderr: stdout stays one JSON document
        print("\n".join(f"# {line}" for line in describe(cfg)), file=sys.stderr)
        return 0
    if args.resume is not None and args.overwrite:
        raise InvalidInputError("--resume and --overwrite: give one of them")
    if args.resume is None:
        check_new_run(args.out, args.overwrite)
    import torch.distributed as dist

    from sempose.device import init_distributed
    from sempose.train.run import build_trainer

    info = init_distributed(cfg.schedule.device)
    try:
        trainer = build_trainer(cfg, args.out, progress=not args.no_progress)
        resume = None
        if args.resume is not None:
            resume = args.out / "latest.pt" if args.resume == "latest" else Path(args.resume)
        result = trainer.fit(resume=resume)
    finally:
        if info.enabled and dist.is_initialized():
            dist.destroy_process_group()
    if info.is_main:
        best = (
            f", best {cfg.data.val.metric} = {result.best_metric:.2f}"
            if result.best_metric is not None
            else ""
        )
        print(
            f"sempose train: {result.status} at step {result.step}/{result.total_steps}{best}; "
            f"outputs in {args.out}"
        )
    return 130 if result.status == "interrupted" else 0
