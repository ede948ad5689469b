"""The sempose command line: one subcommand per module in sempose.commands.

Each command module defines ``add_arguments(parser)`` and ``run(args) -> int``; its docstring, less
the first line, is the subcommand's epilog (examples). Modules are imported only when their
command runs, so ``sempose --help`` stays fast (no torch import).

Errors: bad arguments are argparse errors (exit 2); a :class:`sempose.errors.InvalidInputError`
(bad dataset, config, checkpoint, ...) or an ``OSError`` while running prints one line naming the
file or option (exit 2; ``SEMPOSE_DEBUG=1`` re-raises it with its traceback).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Sequence

from sempose.errors import InvalidInputError

# name -> (module, one-line help), in the pipeline's order
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("sempose.commands.synth", "generate a BOP-format synthetic dataset"),
    "preprocess": ("sempose.commands.preprocess", "compute and cache visibility maps of a BOP split"),
    "train": ("sempose.commands.train", "train a model from a YAML config"),
    "predict": ("sempose.commands.predict", "run a checkpoint on a BOP split or image files"),
    "eval": ("sempose.commands.eval", "evaluate a BOP results CSV against ground truth"),
    "targets": ("sempose.commands.targets", "BOP targets JSON from a keyframe.txt or (scene, image) list"),
    "export": ("sempose.commands.export", "export a checkpoint to ONNX"),
    "demo": ("sempose.commands.demo", "the whole chain on the embedded synthetic default"),
    "viz-labels": ("sempose.commands.viz_labels", "draw visibility maps and positive samples of one image"),
    "info": ("sempose.commands.info", "what a checkpoint or run folder was trained on, or a model config"),
}

DESCRIPTION = "SEMPose: multi-object 6D pose estimation in one network (training, inference, BOP evaluation)."

EPILOG = """\
pipeline (each step's output is the next one's input):
  1. sempose synth       a BOP dataset (or bring a real one: YCB-V, LM-O, ...)
  2. sempose preprocess  cache the visibility maps of the training split
  3. sempose train       train from a YAML config      -> <out>/best.pt, latest.pt
  4. sempose predict     run a checkpoint on a split    -> BOP results CSV, JSON, overlays
  5. sempose eval        score the CSV against the GT   -> metrics.json, curves
  sempose demo runs 1-5 on the embedded synthetic default; sempose export writes ONNX.

example:
  sempose synth --out data/synth --train-images 200 --test-images 50
  sempose preprocess --dataset-root data/synth --split train_pbr
  sempose train --config configs/synth-cpu.yaml --set data.root=data/synth --out runs/synth
  sempose predict --checkpoint runs/synth/best.pt --dataset-root data/synth --split test --out pred
  sempose eval --dataset-root data/synth --split test --results pred/sempose_synth-test.csv

'sempose COMMAND --help' shows a command's options; SEMPOSE_DEBUG=1 shows tracebacks of errors."""


def _available() -> dict[str, tuple[str, str]]:
    return {name: spec for name, spec in COMMANDS.items() if importlib.util.find_spec(spec[0]) is not None}


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def plain_text(doc: str) -> str:
    """A reStructuredText docstring as plain help text: ``x`` and :role:`x` become x, ``::``
    ends a line with ``:``."""
    text = _ROLE.sub(r"\1", doc).replace("``", "")
    return re.sub(r"::$", ":", text, flags=re.MULTILINE)


def _epilog(module: object) -> str | None:
    doc = (getattr(module, "__doc__", None) or "").strip()
    body = doc.split("\n", 1)[1].strip() if "\n" in doc else ""
    return plain_text(body) or None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sempose",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version="sempose 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in _available().items():
        p = sub.add_parser(name, help=help_text, description=help_text, add_help=False)
        p.set_defaults(_module=module)
    return parser


def command_parser(name: str) -> argparse.ArgumentParser:
    """The full argument parser of subcommand ``name`` (imports its module)."""
    from sempose.commands._args import HelpFormatter

    module = importlib.import_module(COMMANDS[name][0])
    sub = argparse.ArgumentParser(
        prog=f"sempose {name}",
        description=COMMANDS[name][1],
        epilog=_epilog(module),
        formatter_class=HelpFormatter,
    )
    module.add_arguments(sub)
    return sub


_WORKER_LINE = re.compile(r"^(?:[\w.]+\.)?\w+(?:Error|Exception): (.+)$")


def error_line(exc: BaseException) -> str:
    """One line for ``exc``: an OSError as ``FILE: reason``; an error re-raised by a DataLoader
    worker (its message holds the worker's traceback) as the original message."""
    if isinstance(exc, OSError) and exc.strerror:
        names = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
        return f"{' -> '.join(names)}: {exc.strerror}" if names else exc.strerror
    msg = str(exc)
    if "Original Traceback" in msg:  # torch.utils.data._utils.ExceptionWrapper.reraise
        for line in reversed(msg.splitlines()):
            m = _WORKER_LINE.match(line.strip())
            if m:
                return m.group(1)
    return " ".join(msg.split()) or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # Parse the command name first, then let its module add its own arguments.
    known, _ = parser.parse_known_args(argv)
    if known.command is None:
        parser.print_help()
        return 2
    if known.command in ("train", "demo"):
        from sempose.train.threads import passive_openmp

        passive_openmp()  # before the command imports torch: OpenMP reads it when it loads
    module = importlib.import_module(known._module)
    sub = command_parser(known.command)
    args = sub.parse_args(argv[argv.index(known.command) + 1 :])
    try:
        return int(module.run(args) or 0)
    except (InvalidInputError, OSError) as exc:
        if os.environ.get("SEMPOSE_DEBUG", "") not in ("", "0"):
            raise
        print(f"sempose {known.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sempose {known.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
