"""The training run's figure: ``loss_curve.png`` (train loss and the validation metric)."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sempose import atomic
from sempose.evaluation.names import label  # one display name per metric


def plot_curves(
    history: Sequence[Mapping[str, Any]], path: Path, val_key: str = "add_or_adds_recall_0.1d"
) -> None:
    """Train loss (log scale) and the validation metric against steps, written atomically;
    nothing where matplotlib is not installed (the GPU check runs beside a bare CUDA torch)."""
    train = [(r["step"], r["loss"]) for r in history if r.get("kind") == "train" and "loss" in r]
    val = [(r["step"], r[val_key]) for r in history if r.get("kind") == "val" and val_key in r]
    if not train and not val:
        return
    try:
        import matplotlib
    except ImportError:  # a bare CUDA torch image: metrics.jsonl holds the same numbers
        return

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    if train:
        xs, ys = zip(*train, strict=True)
        ax.plot(xs, ys, color="tab:blue", lw=1, label="train loss")
        if min(ys) > 0:
            ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("train loss", color="tab:blue")
    if val:
        ax2 = ax.twinx()
        xs, ys = zip(*val, strict=True)
        ax2.plot(xs, ys, "o-", color="tab:red", lw=1.5, label=f"val {label(val_key)}")
        ax2.set_ylabel(f"val {label(val_key)} (%)", color="tab:red")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic.write_bytes(path, buf.getvalue())


__all__ = ["plot_curves"]
