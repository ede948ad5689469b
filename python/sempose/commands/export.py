"""``sempose export``: export a trained checkpoint to ONNX (see :mod:`sempose.export`).

Examples::

    sempose export --checkpoint runs/demo/train/latest.pt --out model.onnx      # network + post-processing
    sempose export --checkpoint runs/synth/best.pt --out raw.onnx --postprocess none   # raw heads, any batch

With ``--verify`` the exported model is run with onnxruntime on a random image and compared with
the PyTorch network (maximum absolute difference printed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sempose.commands._args import output_path, positive_int

#: Oldest ONNX opset the export supports (``NonMaxSuppression``, ``TopK`` with a K input).
OPSET_MIN = 11


def _max_opset() -> int:
    """Newest opset of the installed torch exporter."""
    try:
        from torch.onnx._constants import ONNX_MAX_OPSET
    except ImportError:  # private module moved: keep the default's range
        from sempose.export import OPSET as ONNX_MAX_OPSET
    return int(ONNX_MAX_OPSET)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sempose.export import OPSET, POSTPROCESS_MODES

    def opset(text: str) -> int:
        n = positive_int(text)
        if not OPSET_MIN <= n <= _max_opset():
            raise argparse.ArgumentTypeError(f"expected an opset in {OPSET_MIN}-{_max_opset()}, got {text!r}")
        return n

    parser.add_argument(
        "--checkpoint", required=True, type=Path, help="latest.pt / best.pt from sempose train"
    )
    parser.add_argument("--out", required=True, type=output_path, help="the .onnx file to write")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace an existing --out file (never an input)"
    )
    parser.add_argument(
        "--postprocess",
        choices=POSTPROCESS_MODES,
        default="full",
        help="full: network + top-k, decoding and NMS (one image); none: network only",
    )
    parser.add_argument("--opset", type=opset, default=OPSET, help=f"ONNX opset, {OPSET_MIN}-{_max_opset()}")
    parser.add_argument(
        "--verify", action="store_true", help="compare onnxruntime with PyTorch on a random image"
    )


def _verify(model: object, path: Path, postprocess: str) -> float:
    import numpy as np
    import onnxruntime as ort
    import torch

    from sempose.export import FULL_OUTPUTS, RAW_OUTPUTS, _example_K

    width, height = model.cfg.input_size  # type: ignore[attr-defined]
    x = torch.rand(1, 3, height, width, generator=torch.Generator().manual_seed(1))
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        if postprocess == "full":
            K = _example_K(width, height)
            ref = model.predict(x, K)[0]  # type: ignore[attr-defined]
            got = sess.run(list(FULL_OUTPUTS), {"image": x.numpy(), "K": K.numpy()})
            refs = [ref[k].numpy() for k in FULL_OUTPUTS]
        else:
            ref = model(x)  # type: ignore[operator]
            got = sess.run(list(RAW_OUTPUTS), {"image": x.numpy()})
            refs = [ref[k].numpy() for k in RAW_OUTPUTS]
    diff = 0.0
    for g, r in zip(got, refs, strict=True):
        if g.shape != r.shape:
            return float("inf")
        if g.size:
            diff = max(diff, float(np.abs(g.astype(np.float64) - r.astype(np.float64)).max()))
    return diff


def run(args: argparse.Namespace) -> int:
    from sempose.export import export_onnx
    from sempose.outputs import check_output_file
    from sempose.predict import SEMPose

    net = SEMPose.from_checkpoint(args.checkpoint, device="cpu")
    check_output_file(args.out, args.overwrite, [("--checkpoint", args.checkpoint)])
    path = export_onnx(net.model, args.out, postprocess=args.postprocess, opset=args.opset)
    size_mb = path.stat().st_size / 2**20
    w, h = net.model.cfg.input_size
    full = args.postprocess == "full"
    inputs = f"image (1, 3, {h}, {w}), K (1, 3, 3)" if full else f"image (B, 3, {h}, {w})"
    print(
        f"sempose export: wrote {path} ({size_mb:.1f} MiB, postprocess={args.postprocess}, "
        f"inputs {inputs}, RGB in [0, 1])"
    )
    if args.verify:
        diff = _verify(net.model, path, args.postprocess)
        print(f"sempose export: onnxruntime vs PyTorch, max |difference| = {diff:.3g}")
        if not diff < 1e-3:
            return 1
    return 0
