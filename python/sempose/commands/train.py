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
import contextlib
import json
import os
from pathlib import Path

from sempose.commands._args import output_path
from sempose.errors import InvalidInputError
from sempose.outputs import claim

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


#: Config keys a resumed run may change (where and how fast it runs, how often it logs); every
#: other key must be the checkpoint's, so that a resume continues the same training.
RESUME_MAY_CHANGE = (
    "schedule.device", "schedule.threads", "schedule.log_every", "schedule.val_every",
    "schedule.ckpt_every", "schedule.time_limit_min", "data.num_workers", "data.loader_timeout_s",
)  # fmt: skip


def check_resume_config(path: Path, current: dict) -> None:
    """Refuses to resume ``path`` with a config that differs from the checkpoint's in a key not in
    :data:`RESUME_MAY_CHANGE` (another config file, another ``data.root``): ConfigError names it."""
    from sempose import checkpoint
    from sempose.errors import ConfigError

    saved = checkpoint.load(path).get("config")
    if not isinstance(saved, dict):
        return

    def strip(d: dict) -> dict:
        d = json.loads(json.dumps(d))
        for dotted in RESUME_MAY_CHANGE:
            *parents, leaf = dotted.split(".")
            node = d
            for part in parents:
                node = node.get(part, {}) if isinstance(node, dict) else {}
            if isinstance(node, dict):
                node.pop(leaf, None)
        return d

    try:
        checkpoint.check_same_config(strip(saved), strip(current), "training config", path)
    except ConfigError as exc:
        raise ConfigError(
            f"--resume: {exc}; resume with the run's own config ({path.parent / 'config.json'})"
        ) from None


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
    if args.resume is not None:
        ckpt = args.out / "latest.pt" if args.resume == "latest" else Path(args.resume)
        if ckpt.is_file():
            check_resume_config(ckpt, config_to_dict(cfg))
    import torch.distributed as dist

    from sempose.device import init_distributed
    from sempose.train.run import build_trainer

    # rank 0 holds --out for the whole run (the other ranks of a torchrun write through it)
    held = contextlib.ExitStack()
    if os.environ.get("RANK", "0") == "0":
        inputs = [("--config", args.config)]
        if args.resume not in (None, "latest"):
            inputs.append(("--resume", args.resume))
        held.enter_context(
            claim(
                args.out,
                "train",
                overwrite=args.overwrite,
                reuse=args.resume is not None,
                names=RUN_OUTPUTS,
                legacy=("latest.pt",),
                inputs=inputs,
                hint=" (its checkpoints and logs), --resume to continue it",
            )
        )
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
        held.close()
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
