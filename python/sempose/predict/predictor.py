"""The predictor: ``SEMPose.from_checkpoint(path).predict(image, K)`` (see :mod:`sempose.predict`).

Images of any size are resized to the network input (K follows through
:func:`sempose.geometry.scale_intrinsics`); boxes come back in the original image, R and t in the
original camera (they do not change under a change of intrinsics).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from sempose import checkpoint as ckpt_io
from sempose.device import select_device
from sempose.errors import ConfigError, InvalidInputError
from sempose.geometry import scale_intrinsics
from sempose.model import build_model
from sempose.predict.final import DEFAULT_MAX_PER_OBJECT, DEFAULT_SCORE_THRESHOLD, final_detections

F64 = npt.NDArray[np.float64]


@dataclass
class Detection:
    """One detected object: BOP ``obj_id``, ``score`` in [0, 1], ``box`` ``(4,)`` x1, y1, x2, y2 px
    in the input image, ``R (3, 3)`` model→camera, ``t (3,)`` mm."""

    obj_id: int
    score: float
    box: F64
    R: F64
    t: F64

    def to_dict(self) -> dict[str, Any]:
        return {
            "obj_id": int(self.obj_id),
            "score": float(self.score),
            "box": [float(v) for v in self.box],
            "R": [float(v) for v in self.R.reshape(9)],
            "t": [float(v) for v in self.t],
        }


def check_image(image: Any, name: str = "image") -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise InvalidInputError(
            f"{name}: expected uint8 (H, W, 3) RGB, got {getattr(image, 'dtype', type(image))} {shape}"
        )
    return image


def check_K(K: Any, name: str = "K") -> F64:
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (9,):
        K = K.reshape(3, 3)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidInputError(
            f"{name}: expected a (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}"
        )
    return K


class SEMPose:
    """A trained SEMPose network ready for inference (batched, any image size).

    :meth:`predict` returns the final detections (:mod:`sempose.predict.final`: a score
    threshold, per object at most ``max_per_object``); ``raw=True`` the network's top-k
    candidates.

    Args:
        model: a :class:`sempose.model.SEMPoseNet` network.
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or a ``torch.device``.
        score_threshold: final detections score at least this (None: the threshold chosen on
            validation when the checkpoint has one, else
            :data:`~sempose.predict.final.DEFAULT_SCORE_THRESHOLD`). Given explicitly, it also
            filters the raw candidates.
        amp: ``torch.bfloat16`` / ``torch.float16`` runs the network (not the decoding) under
            autocast on CUDA, with channels_last; None: float32.
        max_per_object: final detections per object and image.
    """

    def __init__(
        self,
        model: nn.Module,
        device: str | torch.device = "auto",
        score_threshold: float | None = None,
        amp: torch.dtype | None = None,
        max_per_object: int = DEFAULT_MAX_PER_OBJECT,
    ):
        self.device = select_device(device)
        # Any: a SEMPoseNet, whose postprocess and cfg nn.Module's type does not know
        self.model: Any = model.to(self.device).eval()
        cfg = getattr(model, "cfg", None)
        if cfg is None:
            raise InvalidInputError("model: expected a sempose.model.SEMPoseNet network (with .cfg)")
        self.width, self.height = (int(v) for v in cfg.input_size)
        self.objects = list(cfg.objects)
        if max_per_object < 1:
            raise InvalidInputError(f"max_per_object: expected >= 1, got {max_per_object}")
        #: the explicit threshold (filters raw candidates too); None: raw candidates unfiltered
        self.raw_score_threshold = score_threshold
        #: the final detections' threshold
        self.score_threshold = DEFAULT_SCORE_THRESHOLD if score_threshold is None else float(score_threshold)
        #: where the final threshold comes from (``sempose predict`` prints it)
        self.threshold_source = "given" if score_threshold is not None else "default"
        self.max_per_object = int(max_per_object)
        self.amp = amp
        if amp is not None and self.device.type == "cuda":
            self.model = self.model.to(memory_format=torch.channels_last)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "auto",
        score_threshold: float | None = None,
        amp: torch.dtype | None = None,
        max_per_object: int = DEFAULT_MAX_PER_OBJECT,
    ) -> SEMPose:
        """Loads ``latest.pt``/``best.pt`` from ``sempose train`` (``weights_only=True``).
        ``score_threshold`` None: the checkpoint's ``metrics["score_threshold"]`` (chosen on
        validation, :func:`sempose.predict.final.choose_score_threshold`) when it has one.

        Raises DatasetError for a missing/corrupt file and ConfigError when the weights do not fit
        the model config stored in the checkpoint."""
        ck = ckpt_io.load(path)
        mcfg = ck.get("model_config")
        if not isinstance(mcfg, dict) or not mcfg:
            raise ConfigError(f"checkpoint {path} has no model config")
        try:
            model = build_model(mcfg)
        except (InvalidInputError, TypeError, ValueError, KeyError) as exc:
            raise ConfigError(f"checkpoint {path}: its model config is not valid: {exc}") from None
        try:
            model.load_state_dict(ck["model"])
        except RuntimeError as exc:
            raise ConfigError(f"checkpoint {path}: the weights do not fit its model config: {exc}") from exc
        net = cls(model, device, score_threshold, amp, max_per_object)
        stored = (ck.get("metrics") or {}).get("score_threshold")
        if score_threshold is None and isinstance(stored, int | float) and 0.0 <= stored <= 1.0:
            net.score_threshold = float(stored)
            net.threshold_source = "validation"
        return net

    # -- inference ----------------------------------------------------------------------------

    def _prepare(
        self, images: Sequence[np.ndarray], Ks: Sequence[Any]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch, k_in, k_orig = [], [], []
        for i, (img, K) in enumerate(zip(images, Ks, strict=True)):
            img = check_image(img, f"images[{i}]")
            K = check_K(K, f"K[{i}]")
            h, w = img.shape[:2]
            if (h, w) != (self.height, self.width):
                interp = cv2.INTER_AREA if self.width < w else cv2.INTER_LINEAR
                img = cv2.resize(img, (self.width, self.height), interpolation=interp)
            batch.append(torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))))
            k_in.append(scale_intrinsics(K, self.width / w, self.height / h))
            k_orig.append(K)
        x = torch.stack(batch).to(self.device).float().div_(255.0)
        return x, torch.as_tensor(np.stack(k_in)), torch.as_tensor(np.stack(k_orig))

    @torch.no_grad()
    def predict_batch(
        self, images: Sequence[np.ndarray], Ks: Sequence[Any], raw: bool = False
    ) -> list[list[Detection]]:
        """Detections of several images (one forward pass): list per image, by descending score;
        the final detections, or with ``raw`` the network's top-k candidates."""
        if len(images) != len(Ks):
            raise InvalidInputError(f"images ({len(images)}) and K ({len(Ks)}) must have the same length")
        if not images:
            return []
        x, k_in, k_orig = self._prepare(images, Ks)
        sizes = [tuple(int(v) for v in img.shape[:2]) for img in images]
        if self.amp is not None and self.device.type == "cuda":
            with torch.autocast(device_type="cuda", dtype=self.amp):
                heads = self.model(x.contiguous(memory_format=torch.channels_last))
        else:
            heads = self.model(x)
        # decoding in float32 (bf16 would cost millimetres on t)
        heads = {k: (v.float() if torch.is_floating_point(v) else v) for k, v in heads.items()}
        outs = self.model.postprocess(heads, k_in.float(), orig_K=k_orig.float(), orig_sizes=sizes)
        result = []
        for o in outs:
            o = {
                k: v.detach().float().cpu().numpy() if torch.is_floating_point(v) else v.cpu().numpy()
                for k, v in o.items()
            }
            dets = [
                Detection(
                    int(o["obj_ids"][j]),
                    float(o["scores"][j]),
                    o["boxes"][j].astype(np.float64),
                    o["R"][j].astype(np.float64),
                    o["t"][j].astype(np.float64),
                )
                for j in range(len(o["scores"]))
                if self.raw_score_threshold is None or o["scores"][j] >= self.raw_score_threshold
            ]
            if not raw:
                dets = final_detections(dets, self.score_threshold, self.max_per_object)
            result.append(dets)
        return result

    def predict(self, image: np.ndarray, K: Any, raw: bool = False) -> list[Detection]:
        """Detections in one RGB image ``(H, W, 3)`` uint8 with intrinsics ``K (3, 3)`` px: the
        final ones, or with ``raw`` the network's top-k candidates."""
        return self.predict_batch([image], [K], raw)[0]


__all__ = ["Detection", "SEMPose", "check_K", "check_image"]
