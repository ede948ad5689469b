"""ONNX export of a SEMPose network (``sempose export``) and an onnxruntime predictor.

Two graphs can be exported (``postprocess=``):

- ``"full"`` (default): the network **and** the whole post-processing of
  :func:`sempose.model.postprocess.postprocess_detections` (per-level top-k, decoding of box,
  rotation and translation, class-wise NMS as ONNX ``NonMaxSuppression``, score threshold, at most
  ``max_detections``). It is the PyTorch code itself, traced, for **one image**:

  ======== ============================ ==================================================
  name     shape, dtype                 meaning
  ======== ============================ ==================================================
  image    ``(1, 3, H, W)`` float32     RGB in [0, 1] at the model's ``input_size`` (W, H)
  K        ``(1, 3, 3)`` float32        intrinsics of that (resized) image, px
  obj_ids  ``(N,)`` int64               BOP obj_id per detection (by descending score)
  scores   ``(N,)`` float32             in [0, 1]
  boxes    ``(N, 4)`` float32           x1, y1, x2, y2 px in the network input
  R        ``(N, 3, 3)`` float32        model → camera rotation
  t        ``(N, 3)`` float32           translation, mm
  ======== ============================ ==================================================

- ``"none"``: the network only (dynamic batch ``B``): ``image (B, 3, H, W)`` → the raw head
  tensors of :meth:`sempose.model.SEMPoseNet.forward`: ``cls_logits (B, P, C)``,
  ``bbox_regression (B, P, 4)``, ``rotation (B, P, 6|4)``, ``translation (B, P, 3)``
  (anchors and strides are constants of the input size; :func:`sempose.model.make_anchors`).
  With ``coder.rotation_frame: allocentric`` (in ``sempose.model_config``) the rotation code is
  relative to the viewing ray: ``R = R_ray(t) · decode(rotation)``
  (:meth:`sempose.model.coder.PoseCoder.decode`); the ``"full"`` graph applies it.

The model's metadata (``metadata_props``) holds ``sempose.objects`` (JSON list of obj_ids),
``sempose.input_size`` (``[W, H]``), ``sempose.postprocess`` and ``sempose.model_config``.
:class:`OnnxSEMPose` runs a ``"full"`` export with onnxruntime on an image of any size (resize
and intrinsics as :class:`sempose.predict.SEMPose` does) and returns
:class:`sempose.predict.Detection` objects.

The export uses the TorchScript-based exporter (``dynamo=False``; the dynamo exporter needs
``onnxscript``, which is not a dependency), ONNX opset :data:`OPSET`.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from sempose import atomic
from sempose.errors import ConfigError, InvalidInputError

OPSET = 17
POSTPROCESS_MODES = ("full", "none")
RAW_OUTPUTS = ("cls_logits", "bbox_regression", "rotation", "translation")
FULL_OUTPUTS = ("obj_ids", "scores", "boxes", "R", "t")


class _FullGraph(nn.Module):
    """Network + post-processing of one image (see the module docstring)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model: Any = model  # a SEMPoseNet: postprocess is not nn.Module's

    def forward(self, image: Tensor, K: Tensor) -> tuple[Tensor, ...]:
        det = self.model.postprocess(self.model(image), K)[0]
        return tuple(det[k] for k in FULL_OUTPUTS)


class _RawGraph(nn.Module):
    """Network only: the raw head tensors."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: Tensor) -> tuple[Tensor, ...]:
        out = self.model(image)
        return tuple(out[k] for k in RAW_OUTPUTS)


def _flip(g: Any, x: Any, dim: int) -> Any:
    """ONNX ``Slice`` with step -1 along ``dim`` (= ``torch.flip``)."""

    def const(v: int) -> Any:
        return g.op("Constant", value_t=torch.tensor([v], dtype=torch.int64))

    return g.op("Slice", x, const(-1), const(-(2**63) + 1), const(dim), const(-1))


def _rot90_symbolic(g: Any, x: Any, k: Any, dims: Any) -> Any:
    """``aten::rot90`` (used by the TS-FPN's cross-dimension attention; the TorchScript exporter
    has no symbolic for it) as ONNX Slice/Transpose, following ATen: k=1: flip(dims[1]) then
    swap; k=2: flip both; k=3: flip(dims[0]) then swap."""
    from torch.onnx import symbolic_helper as sh

    k = int(sh._maybe_get_const(k, "i")) % 4
    d0, d1 = (int(d) for d in sh._maybe_get_const(dims, "is"))
    rank = sh._get_tensor_rank(x)
    if rank is None:
        raise ConfigError("onnx export: rot90 needs an input of known rank")
    d0, d1 = d0 % rank, d1 % rank
    if k == 0:
        return x
    if k == 2:
        return _flip(g, _flip(g, x, d0), d1)
    perm = list(range(rank))
    perm[d0], perm[d1] = perm[d1], perm[d0]
    return g.op("Transpose", _flip(g, x, d1 if k == 1 else d0), perm_i=perm)


#: torch ScalarType code -> ONNX TensorProto type (the float types linspace may ask for).
_ONNX_FLOAT = {5: 10, 6: 1, 7: 11, 15: 16}


def _linspace_symbolic(
    g: Any, start: Any, end: Any, steps: Any, dtype: Any, layout: Any, device: Any, pin_memory: Any
) -> Any:
    """``aten::linspace`` as the exporter's opset-9 symbolic, plus the cast to the requested
    ``dtype`` that it drops (without it the CoordConv channels come out as float64)."""
    from torch.onnx import symbolic_helper as sh
    from torch.onnx._internal.torchscript_exporter import symbolic_opset9

    out = symbolic_opset9.linspace(g, start, end, steps, dtype, layout, device, pin_memory)
    code = sh._maybe_get_const(dtype, "i")
    to = _ONNX_FLOAT.get(int(code), 1) if isinstance(code, int) else 1
    return g.op("Cast", out, to_i=to)


def _register_symbolics(opset: int) -> None:
    torch.onnx.register_custom_op_symbolic("aten::rot90", _rot90_symbolic, opset)
    torch.onnx.register_custom_op_symbolic("aten::linspace", _linspace_symbolic, opset)


def _example_K(width: int, height: int) -> Tensor:
    f = 1.6 * max(width, height)
    return torch.tensor([[[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]]])


def export_onnx(
    model: nn.Module,
    out: str | os.PathLike[str],
    postprocess: str = "full",
    opset: int = OPSET,
    check: bool = True,
    score_threshold: float | None = None,
) -> Path:
    """Exports a :class:`sempose.model.SEMPoseNet` to ONNX (atomic write); returns the path.

    Args:
        model: the network (put in eval mode here; its ``cfg.input_size`` fixes H and W).
        out: the ``.onnx`` file to write.
        postprocess: ``"full"`` (network + post-processing, batch 1) or ``"none"`` (network
            only, dynamic batch); see the module docstring for inputs and outputs.
        opset: ONNX opset (>= 11 for ``NonMaxSuppression``).
        check: run :func:`onnx.checker.check_model` on the result.
        score_threshold: the final detections' threshold chosen on validation (metadata
            ``sempose.score_threshold``, read by :class:`OnnxSEMPose`); None: not stored.
    """
    import onnx

    if postprocess not in POSTPROCESS_MODES:
        raise InvalidInputError(f"postprocess: expected one of {POSTPROCESS_MODES}, got {postprocess!r}")
    cfg = getattr(model, "cfg", None)
    if cfg is None:
        raise InvalidInputError("model: expected a sempose.model.SEMPoseNet network (with .cfg)")
    width, height = (int(v) for v in cfg.input_size)
    was_training = model.training
    image = torch.rand(1, 3, height, width, generator=torch.Generator().manual_seed(0))
    graph: nn.Module
    args: tuple[Tensor, ...]
    if postprocess == "full":
        graph, args = _FullGraph(model), (image, _example_K(width, height))
        input_names, output_names = ["image", "K"], list(FULL_OUTPUTS)
        dynamic_axes: dict[str, dict[int, str]] = {k: {0: "N"} for k in FULL_OUTPUTS}
    else:
        graph, args = _RawGraph(model), (image,)
        input_names, output_names = ["image"], list(RAW_OUTPUTS)
        dynamic_axes = {"image": {0: "B"}, **{k: {0: "B"} for k in RAW_OUTPUTS}}
    # eval() on the wrapper too: the exporter restores the wrapper's mode afterwards, and a
    # wrapper left in training mode would switch the network's BatchNorm to batch statistics.
    graph.eval()
    _register_symbolics(opset)
    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp_dir, warnings.catch_warnings():
        # the tracer warns about every Python int taken from a tensor (constant input size)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=UserWarning)
        warnings.filterwarnings("ignore", category=FutureWarning)
        tmp = Path(tmp_dir) / "model.onnx"
        with torch.no_grad():
            torch.onnx.export(
                graph,
                args,
                str(tmp),
                dynamo=False,
                input_names=input_names,
                output_names=output_names,
                dynamic_axes=dynamic_axes,
                opset_version=opset,
                do_constant_folding=True,
            )
        proto = onnx.load(str(tmp))
    model.train(was_training)
    meta = {
        "sempose.objects": json.dumps([int(o) for o in cfg.objects]),
        "sempose.input_size": json.dumps([width, height]),
        "sempose.postprocess": postprocess,
        "sempose.model_config": json.dumps(cfg.to_dict()),
    }
    if score_threshold is not None:
        meta["sempose.score_threshold"] = repr(float(score_threshold))
    onnx.helper.set_model_props(proto, meta)
    proto.producer_name = "sempose"
    if check:
        onnx.checker.check_model(proto)
    atomic.write(out, proto.SerializeToString())
    return out


def export_checkpoint(
    checkpoint: str | os.PathLike[str], out: str | os.PathLike[str], postprocess: str = "full", **kwargs: Any
) -> Path:
    """:func:`export_onnx` of a ``sempose train`` checkpoint (loaded with ``weights_only=True``)."""
    from sempose.predict import SEMPose as Predictor

    net = Predictor.from_checkpoint(Path(checkpoint), device="cpu")
    if net.threshold_source == "validation":
        kwargs.setdefault("score_threshold", net.score_threshold)
    return export_onnx(net.model, out, postprocess=postprocess, **kwargs)


class OnnxSEMPose:
    """Runs a ``"full"`` ONNX export with onnxruntime (CPU by default).

    ``predict(image, K)`` takes an RGB ``(H, W, 3)`` uint8 image of any size and its intrinsics
    ``K (3, 3)`` px, resizes to the model input (K follows), and returns
    :class:`sempose.predict.Detection` objects with boxes in the original image (R, t unchanged):
    the final detections as :meth:`sempose.predict.SEMPose.predict` returns them (the threshold
    of ``sempose.score_threshold`` when the export has one), or with ``raw=True`` the graph's
    top-k candidates.
    """

    def __init__(self, path: str | os.PathLike[str], providers: Sequence[str] | None = None) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise InvalidInputError(f"onnx model not found: {path}")
        self.session = ort.InferenceSession(str(path), providers=list(providers or ["CPUExecutionProvider"]))
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("sempose.postprocess") != "full":
            raise ConfigError(
                f"{path}: OnnxSEMPose needs an export with postprocess='full', got "
                f"{meta.get('sempose.postprocess')!r}"
            )
        self.objects = json.loads(meta["sempose.objects"])
        self.width, self.height = json.loads(meta["sempose.input_size"])
        from sempose.predict.final import DEFAULT_MAX_PER_OBJECT, DEFAULT_SCORE_THRESHOLD

        self.score_threshold = float(meta.get("sempose.score_threshold", DEFAULT_SCORE_THRESHOLD))
        self.max_per_object = DEFAULT_MAX_PER_OBJECT

    def predict(self, image: np.ndarray, K: Any, raw: bool = False) -> list[Any]:
        import cv2

        from sempose.geometry import scale_intrinsics
        from sempose.predict.final import final_detections
        from sempose.predict.predictor import Detection, check_image, check_K

        image = check_image(image)
        K = check_K(K)
        h, w = image.shape[:2]
        if (h, w) != (self.height, self.width):
            interp = cv2.INTER_AREA if self.width < w else cv2.INTER_LINEAR
            image = cv2.resize(image, (self.width, self.height), interpolation=interp)
        k_in = scale_intrinsics(K, self.width / w, self.height / h)
        x = (image.transpose(2, 0, 1)[None].astype(np.float32) / np.float32(255.0)).copy()
        obj_ids, scores, boxes, R, t = self.session.run(
            list(FULL_OUTPUTS), {"image": x, "K": k_in[None].astype(np.float32)}
        )
        # boxes: network input -> original image (same camera centre and axes); boxes are pixel
        # edges and K's principal point is a pixel centre, as in postprocess.map_boxes_to_camera
        sx, sy = K[0, 0] / k_in[0, 0], K[1, 1] / k_in[1, 1]
        b = boxes.astype(np.float64)
        b[:, 0::2] = ((b[:, 0::2] - 0.5 - k_in[0, 2]) * sx + K[0, 2] + 0.5).clip(0, w)
        b[:, 1::2] = ((b[:, 1::2] - 0.5 - k_in[1, 2]) * sy + K[1, 2] + 0.5).clip(0, h)
        dets = [
            Detection(
                int(obj_ids[i]), float(scores[i]), b[i], R[i].astype(np.float64), t[i].astype(np.float64)
            )
            for i in range(len(scores))
        ]
        return dets if raw else final_detections(dets, self.score_threshold, self.max_per_object)


__all__ = [
    "FULL_OUTPUTS",
    "OPSET",
    "POSTPROCESS_MODES",
    "RAW_OUTPUTS",
    "OnnxSEMPose",
    "export_checkpoint",
    "export_onnx",
]
