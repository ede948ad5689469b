"""``sempose info``: what a model is, or what was trained.

Examples::

    sempose info runs/demo                        # what the demo trained (its train/latest.pt)
    sempose info runs/ycbv/best.pt                # one checkpoint
    sempose info --config sempose-r18-cpu         # a model config as shipped, untrained

A checkpoint (``.pt`` of ``sempose train``, loaded with ``weights_only=True``) or a run folder
(``latest.pt``/``best.pt`` inside it, or ``train/latest.pt`` of a ``sempose demo`` folder) prints
what was trained: the model, its input size, the classes (with the names of the training data's
``models_info.json`` where it has them), the parameters, the training steps and the last
validation. For a ``sempose demo`` training (a ``plan.json`` beside the checkpoint) the planned
steps are the timing run's plan, as in the demo's report (its step bound,
``schedule.iterations``, is a multiple of it: the demo ends by the clock). ``--config`` prints
a model config as shipped (or a model YAML), untrained: a training may override its input size
and classes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sempose.errors import ConfigError, DatasetError

if TYPE_CHECKING:
    from sempose.model import SEMPoseNet


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "path",
        nargs="?",
        default=None,
        metavar="RUN_OR_CHECKPOINT",
        help="a checkpoint (.pt) or a run folder: what was trained",
    )
    parser.add_argument(
        "--config",
        default=None,
        help="a model config as shipped (sempose-r50, sempose-r18-cpu) or a model YAML, untrained "
        "(default: sempose-r50, when no RUN_OR_CHECKPOINT is given)",
    )
    parser.add_argument(
        "--ablation",
        action="append",
        default=[],
        metavar="ROW",
        help="apply an ablation row (B0, C0, C1, C2, D0, E0) to --config; repeatable",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def summary(model: SEMPoseNet) -> dict:
    """Parameter counts (total and trainable) per part, plus the config's key switches."""
    cfg = model.cfg
    parts = {}
    for name, module in model.parts().items():
        params = list(module.parameters())
        parts[name] = {
            "params": sum(p.numel() for p in params),
            "trainable": sum(p.numel() for p in params if p.requires_grad),
            "type": type(module).__name__,
        }
    return {
        "name": cfg.name,
        "input_size": cfg.input_size,
        "num_classes": cfg.num_classes,
        "objects": cfg.objects,
        "strides": list(cfg.strides),
        "backbone": f"{cfg.backbone.name} (weights={cfg.backbone.weights}, norm={cfg.backbone.norm}, "
        f"frozen_stages={cfg.backbone.frozen_stages})",
        "neck": f"{cfg.neck.type} ({cfg.neck.channels} ch, attention {cfg.neck.attention_kernel}x"
        f"{cfg.neck.attention_kernel})",
        "heads": f"class/box {cfg.head.num_convs} convs; pose {cfg.head.pose_head} "
        f"(pose_convs={cfg.head.pose_convs}, iter_convs={cfg.head.iter_convs}, "
        f"iterations={cfg.head.iterations}), width {cfg.head.channels or cfg.neck.channels}",
        "coder": f"rotation {cfg.coder.rotation}, translation {cfg.coder.translation}, "
        f"focal_ref {cfg.coder.focal_ref}",
        "loss": f"translation {cfg.loss.translation}; weights cls {cfg.loss.cls} box {cfg.loss.box} "
        f"rot {cfg.loss.rot} trans_xy {cfg.loss.trans_xy} trans_z {cfg.loss.trans_z}",
        "assigner": cfg.assigner,
        "ablations": cfg.ablations,
        "parts": parts,
        "total_params": sum(p["params"] for p in parts.values()),
    }


# ---------------------------------------------------------------------------------------------
# what was trained


def find_checkpoint(path: str | Path) -> Path:
    """The checkpoint a path names: the file itself, or in a folder ``latest.pt``, ``best.pt``,
    ``train/latest.pt``, ``train/best.pt`` (the first present). DatasetError otherwise."""
    p = Path(path)
    if p.is_file():
        return p
    if p.is_dir():
        for rel in ("latest.pt", "best.pt", "train/latest.pt", "train/best.pt"):
            if (p / rel).is_file():
                return p / rel
        raise DatasetError(
            f"{p}: no checkpoint in this folder (expected latest.pt or best.pt of sempose train, "
            "or train/latest.pt of sempose demo)"
        )
    raise DatasetError(f"{p}: no such file or folder")


def _names(train_cfg: dict[str, Any], obj_ids: list[int]) -> dict[int, str]:
    """Names from the training data's models_info.json when it is still there and has them."""
    from sempose.overlay import object_name

    root = (train_cfg.get("data") or {}).get("root")
    out: dict[int, str] = {}
    info: dict[str, Any] = {}
    if isinstance(root, str):
        f = Path(root) / "models" / "models_info.json"
        try:
            info = json.loads(f.read_text()) if f.is_file() else {}
        except (OSError, ValueError):
            info = {}
    for o in obj_ids:
        entry = info.get(str(o)) if isinstance(info, dict) else None
        out[o] = object_name(o, entry if isinstance(entry, dict) else None)
    return out


def _last_validation(ckpt_path: Path, ck: dict[str, Any]) -> dict[str, Any] | None:
    """The last ``kind == "val"`` record of ``metrics.jsonl`` beside the checkpoint, else the
    checkpoint's own ``metrics``."""
    log = ckpt_path.parent / "metrics.jsonl"
    last = None
    if log.is_file():
        for line in log.read_text(errors="replace").splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if isinstance(r, dict) and r.get("kind") == "val":
                last = r
    if last is None and isinstance(ck.get("metrics"), dict) and ck["metrics"]:
        last = dict(ck["metrics"])
    return last


def trained_summary(path: str | Path) -> dict[str, Any]:
    """What a checkpoint or run folder holds (see the module docstring) as a JSON-ready dict."""
    from sempose import checkpoint as ckpt_io
    from sempose.model import build_model

    ckpt_path = find_checkpoint(path)
    with ckpt_path.open("rb") as f:
        head = f.read(4)
    if head[:2] != b"PK" and ckpt_path.suffix != ".pt":
        raise DatasetError(
            f"{ckpt_path}: not a checkpoint (a .pt file of sempose train) nor a run folder; "
            "for a model config use sempose info --config NAME_OR_YAML"
        )
    ck = ckpt_io.load(ckpt_path)
    mcfg = ck.get("model_config")
    if not isinstance(mcfg, dict) or not mcfg:
        raise ConfigError(f"checkpoint {ckpt_path} has no model config")
    model = build_model(mcfg)
    info = summary(model)
    train_cfg: dict[str, Any] = ck["config"] if isinstance(ck.get("config"), dict) else {}
    obj_ids = [int(o) for o in (ck.get("obj_ids") or info["objects"] or [])]
    sched = train_cfg.get("schedule") or {}
    val = _last_validation(ckpt_path, ck)
    from sempose.demo.planning import step_counts

    demo = step_counts(ckpt_path.parent)
    info.update(
        checkpoint=str(ckpt_path),
        classes={str(o): n for o, n in _names(train_cfg, obj_ids).items()},
        step=int(ck.get("step", 0)),
        epoch=ck.get("epoch"),
        planned_steps=demo["planned"] if demo is not None else sched.get("iterations"),
        step_bound=sched.get("iterations"),
        demo_plan=demo,
        batch_size=sched.get("batch_size"),
        data_root=(train_cfg.get("data") or {}).get("root"),
        best_metric=ck.get("best_metric"),
        last_validation=None
        if val is None
        else {k: v for k, v in val.items() if isinstance(v, int | float) and not isinstance(v, bool)},
    )
    return info


def _print_trained(info: dict[str, Any]) -> None:
    w, h = info["input_size"]
    classes = ", ".join(f"{o} {n}" for o, n in info["classes"].items())
    rows = [
        ("checkpoint", info["checkpoint"]),
        ("model", f"{info['name']}: {info['backbone']}"),
        ("input size", f"{w}x{h} (images of any size are resized to it)"),
        ("classes", f"{len(info['classes'])}: {classes}"),
        ("parameters", f"{info['total_params']:,}"),
        (
            "training",
            f"{info['step']} steps"
            + (f" of {info['planned_steps']} planned" if info.get("planned_steps") else "")
            + (
                f" (sempose demo: re-planned to {info['demo_plan']['expected']}, ended by the clock)"
                if (info.get("demo_plan") or {}).get("expected") not in (None, info.get("planned_steps"))
                else ""
            )
            + (f", batch {info['batch_size']}" if info.get("batch_size") else ""),
        ),
        ("data", str(info.get("data_root"))),
    ]
    val = info.get("last_validation")
    if val:
        parts = [f"step {int(val['step'])}"] if "step" in val else []
        for k, label in (
            ("add_or_adds_recall_0.1d", "ADD(-S) 0.1d {:.1f} %"),
            ("auc_adds_vocap", "AUC ADD-S {:.1f}"),
            ("minutes", "after {:.1f} min"),
        ):
            if k in val:
                parts.append(label.format(float(val[k])))
        rows.append(("last validation", ", ".join(parts) or "-"))
    else:
        rows.append(("last validation", "none recorded"))
    for k, v in rows:
        print(f"{k:>16}: {v}")


# ---------------------------------------------------------------------------------------------
# a model config


def _model_config(name_or_path: str, ablations: list[str]) -> Any:
    """load_config with clear errors for files that are not a model config."""
    from sempose.model import load_config

    p = Path(name_or_path)
    if p.is_dir() or p.suffix == ".pt":
        raise ConfigError(
            f"--config {p}: a run folder or checkpoint, not a model config; use sempose info {p}"
        )
    if p.is_file():
        raw = p.read_bytes()
        if raw[:2] == b"PK":
            raise ConfigError(f"--config {p}: a checkpoint, not a model config; use sempose info {p}")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError(f"--config {p}: a binary file, not a model config (YAML)") from None
        data: Any = None
        try:
            data = json.loads(text) if p.suffix == ".json" else None
        except ValueError:
            data = None
        if data is None:
            import yaml

            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError:
                data = None
        if isinstance(data, dict) and "model" in data and ("schedule" in data or "data" in data):
            raise ConfigError(
                f"--config {p}: a training config (sempose train), not a model config; to see what "
                f"a run trained use sempose info RUN_FOLDER (e.g. sempose info {p.parent}), or "
                f"sempose info --config {data['model']} for its model as shipped"
            )
    return load_config(name_or_path, ablations=ablations)


def run(args: argparse.Namespace) -> int:
    from sempose.model import SEMPoseNet

    if args.path is not None:
        if args.config is not None or args.ablation:
            raise ConfigError("give either RUN_OR_CHECKPOINT or --config/--ablation, not both")
        info = trained_summary(args.path)
        if args.json:
            print(json.dumps(info))
        else:
            _print_trained(info)
        return 0
    name = args.config or "sempose-r50"
    cfg = _model_config(name, list(args.ablation))
    info = summary(SEMPoseNet(cfg))
    if args.json:
        print(json.dumps(info))
        return 0
    w, h = info["input_size"]
    print(
        f"model config {name} as configured, untrained: input {w}x{h}, {info['num_classes']} classes "
        "(a training may override both: sempose info RUN_FOLDER shows what was trained)"
    )
    for key in (
        "name",
        "input_size",
        "num_classes",
        "backbone",
        "neck",
        "heads",
        "coder",
        "loss",
        "assigner",
    ):
        print(f"{key:>12}: {info[key]}")
    print(f"{'ablations':>12}: {', '.join(info['ablations']) or 'none'}")
    print()
    print(f"{'part':<18}{'params':>14}{'trainable':>14}  module")
    for name, p in info["parts"].items():
        print(f"{name:<18}{p['params']:>14,}{p['trainable']:>14,}  {p['type']}")
    print(f"{'total':<18}{info['total_params']:>14,}")
    return 0
