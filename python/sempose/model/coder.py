"""The pose coder: one class owns every encode/decode between network outputs and
boxes/poses (torchvision ``BoxCoder`` style). It follows :mod:`sempose.geometry` exactly
(the Rust coder) through :mod:`sempose.geometry_torch`.

- Boxes: ``(l, t, r, b) / stride`` from the anchor point to the box sides ↔ ``(x1, y1, x2, y2)`` px.
- Rotation ``6d`` (paper): the first two **columns** of R, Gram–Schmidt decoding.
  Rotation ``quat`` (C0): ``(w, x, y, z)``, the encoded GT has ``w >= 0``.
- Translation ``offset_depth`` (paper): ``(Δx/s, Δy/s, ln(t_z/1000 · f_ref/f))`` at the anchor
  ``((j+0.5)s, (i+0.5)s)``, ``f = (f_x+f_y)/2``; decoded t in mm.
  Translation ``direct`` (C1): t in **metres** (``t_mm / 1000``), no anchor, no K.
- Rotation frame ``egocentric`` (paper): the code is R itself. ``allocentric`` (GDR-Net's
  choice; a departure from the paper, off by default): the code is
  ``R_allo = R_ray(t)ᵀ · R``, the rotation relative to the viewing ray of the object, so that one
  appearance always maps to one code wherever the object is in the image; it is decoded with the
  predicted t (:meth:`PoseCoder.decode`) and encoded with the GT t (the loss).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from sempose import geometry_torch as tgeo
from sempose.geometry import DEFAULT_FOCAL_REF

DIRECT_T_SCALE = 1000.0  # mm per unit of the direct (C1) translation code
ROTATION_FRAMES = ("egocentric", "allocentric")


def matrix_to_quaternion(R: Tensor) -> Tensor:
    """``(..., 3, 3)`` rotations → ``(..., 4)`` unit quaternions ``(w, x, y, z)`` with ``w >= 0``.

    Branch-free (Shepperd's method: the best-conditioned of four candidates per matrix)."""
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    q_abs = torch.sqrt(
        torch.stack(
            (1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), dim=-1
        ).clamp_min(0.0)
    )
    m21_12, m02_20, m10_01 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    m21p12, m02p20, m10p01 = (
        m[..., 2, 1] + m[..., 1, 2],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 0] + m[..., 0, 1],
    )
    cands = torch.stack(
        (
            torch.stack((q_abs[..., 0] ** 2, m21_12, m02_20, m10_01), dim=-1),
            torch.stack((m21_12, q_abs[..., 1] ** 2, m10p01, m02p20), dim=-1),
            torch.stack((m02_20, m10p01, q_abs[..., 2] ** 2, m21p12), dim=-1),
            torch.stack((m10_01, m02p20, m21p12, q_abs[..., 3] ** 2), dim=-1),
        ),
        dim=-2,
    ) / (2.0 * q_abs[..., None].clamp_min(0.1))
    best = q_abs.argmax(dim=-1)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = F.normalize(q, dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)


class PoseCoder:
    """Encodes/decodes boxes, rotations and translations (see the module docstring)."""

    def __init__(
        self,
        rotation: str = "6d",
        translation: str = "offset_depth",
        focal_ref: float = DEFAULT_FOCAL_REF,
        rotation_frame: str = "egocentric",
    ) -> None:
        if rotation not in ("6d", "quat"):
            raise ValueError(f"rotation: expected '6d' or 'quat', got {rotation!r}")
        if translation not in ("offset_depth", "direct"):
            raise ValueError(f"translation: expected 'offset_depth' or 'direct', got {translation!r}")
        if rotation_frame not in ROTATION_FRAMES:
            raise ValueError(f"rotation_frame: expected one of {ROTATION_FRAMES}, got {rotation_frame!r}")
        self.rotation = rotation
        self.rotation_frame = rotation_frame
        self.translation = translation
        self.focal_ref = float(focal_ref)

    @property
    def rot_dim(self) -> int:
        """Channels of the rotation code: 6 (6D) or 4 (quaternion)."""
        return 6 if self.rotation == "6d" else 4

    def rotation_init(self) -> tuple[float, ...]:
        """Code of the identity rotation, where the rotation head starts."""
        return (1.0, 0.0, 0.0, 0.0, 1.0, 0.0) if self.rotation == "6d" else (1.0, 0.0, 0.0, 0.0)

    def translation_init(self) -> tuple[float, float, float]:
        """Code value the translation head starts from: zero offset at 1 m (normalised) depth."""
        return (0.0, 0.0, 0.0) if self.translation == "offset_depth" else (0.0, 0.0, 1.0)

    # -- boxes -------------------------------------------------------------------------------
    @staticmethod
    def decode_boxes(reg: Tensor, anchors: Tensor, strides: Tensor) -> Tensor:
        """``reg (..., 4)`` = ``(l, t, r, b)/s`` at ``anchors (..., 2)`` px → ``(x1, y1, x2, y2)`` px."""
        s = strides[..., None]
        return torch.cat((anchors - reg[..., :2] * s, anchors + reg[..., 2:] * s), dim=-1)

    @staticmethod
    def encode_boxes(boxes: Tensor, anchors: Tensor, strides: Tensor) -> Tensor:
        """Inverse of :meth:`decode_boxes`."""
        s = strides[..., None]
        return torch.cat(((anchors - boxes[..., :2]) / s, (boxes[..., 2:] - anchors) / s), dim=-1)

    # -- rotation ----------------------------------------------------------------------------
    def decode_rotation(self, code: Tensor) -> Tensor:
        """``(..., D)`` → ``(..., 3, 3)`` (eps-guarded: always finite)."""
        if self.rotation == "6d":
            return tgeo.rot6d_to_matrix(code)
        return tgeo.quaternion_to_matrix(code)

    def encode_rotation(self, R: Tensor) -> Tensor:
        """``(..., 3, 3)`` → ``(..., D)``."""
        if self.rotation == "6d":
            return tgeo.matrix_to_rot6d(R)
        return matrix_to_quaternion(R)

    def rotation_target(self, R: Tensor, t: Tensor) -> Tensor:
        """The rotation the code must decode to, for the GT pose ``R (..., 3, 3)``,
        ``t (..., 3)`` (any unit): R (egocentric) or ``R_ray(t)ᵀ · R`` (allocentric)."""
        if self.rotation_frame == "allocentric":
            return tgeo.egocentric_to_allocentric(R, t)
        return R

    def pose_rotation(self, R_code: Tensor, t: Tensor) -> Tensor:
        """Inverse of :meth:`rotation_target`: the decoded code's rotation ``(..., 3, 3)`` and
        the (predicted) ``t (..., 3)`` → the camera-frame (egocentric) R."""
        if self.rotation_frame == "allocentric":
            return tgeo.allocentric_to_egocentric(R_code, t)
        return R_code

    # -- translation -------------------------------------------------------------------------
    def decode_translation(self, code: Tensor, anchors: Tensor, strides: Tensor, K: Tensor) -> Tensor:
        """``code (..., 3)`` → ``t (..., 3)`` mm; ``anchors (..., 2)``, ``strides (...)``,
        ``K (..., 3, 3)`` broadcast."""
        if self.translation == "direct":
            return code * DIRECT_T_SCALE
        return tgeo.decode_translation(code, anchors, strides, K, self.focal_ref)

    def encode_translation(self, t: Tensor, anchors: Tensor, strides: Tensor, K: Tensor) -> Tensor:
        """``t (..., 3)`` mm → code ``(..., 3)``."""
        if self.translation == "direct":
            return t / DIRECT_T_SCALE
        return tgeo.encode_translation(t, anchors, strides, K, self.focal_ref)

    def decode_target_translation(self, trans: Tensor, anchors: Tensor, strides: Tensor, K: Tensor) -> Tensor:
        """GT t (mm) from the label assigner's ``trans`` targets, which always use the
        ``offset_depth`` code of :mod:`sempose.geometry` with this coder's ``focal_ref``."""
        return tgeo.decode_translation(trans, anchors, strides, K, self.focal_ref)

    def decode(
        self, reg: Tensor, rot: Tensor, trans: Tensor, anchors: Tensor, strides: Tensor, K: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Boxes ``(..., 4)`` px, R ``(..., 3, 3)`` (camera frame, whatever the code's frame),
        t ``(..., 3)`` mm from raw head outputs."""
        t = self.decode_translation(trans, anchors, strides, K)
        R = self.pose_rotation(self.decode_rotation(rot), t)
        return self.decode_boxes(reg, anchors, strides), R, t


__all__ = ["DIRECT_T_SCALE", "ROTATION_FRAMES", "PoseCoder", "matrix_to_quaternion"]
