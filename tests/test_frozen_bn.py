"""The backbone's FrozenBatchNorm2d keeps a bf16 activation in bf16 (torchvision's turns it into
fp32, and every following elementwise op of the backbone with it) and equals torchvision's."""

from __future__ import annotations

import torch
from torchvision.ops import FrozenBatchNorm2d as TorchvisionFrozenBN

from sempose.model.backbone import FrozenBatchNorm2d, ResNetBackbone
from sempose.model.config import BackboneConfig


def test_frozen_bn_keeps_the_dtype_and_the_values() -> None:
    torch.manual_seed(0)
    ours, ref = FrozenBatchNorm2d(8), TorchvisionFrozenBN(8)
    for m in (ours, ref):
        m.weight.copy_(torch.linspace(0.5, 2, 8))
        m.bias.copy_(torch.linspace(-1, 1, 8))
        m.running_mean.copy_(torch.linspace(-0.3, 0.3, 8))
        m.running_var.copy_(torch.linspace(0.5, 3, 8))
    x = torch.randn(2, 8, 5, 5)
    torch.testing.assert_close(ours(x), ref(x), rtol=1e-6, atol=1e-6)
    assert ref(x.bfloat16()).dtype == torch.float32  # the behaviour replaced
    y = ours(x.bfloat16())
    assert y.dtype == torch.bfloat16
    torch.testing.assert_close(y.float(), ref(x), rtol=2e-2, atol=2e-2)
    assert set(ours.state_dict()) == set(ref.state_dict())  # checkpoints and weights still load


def test_the_frozen_backbone_runs_bf16_end_to_end() -> None:
    net = ResNetBackbone(BackboneConfig(name="resnet18", norm="frozen_bn", frozen_stages=2, width=0.25))
    assert any(isinstance(m, FrozenBatchNorm2d) for m in net.modules())
    feats = net.to(torch.bfloat16)(torch.rand(1, 3, 64, 48, dtype=torch.bfloat16))
    assert all(f.dtype == torch.bfloat16 for f in feats)
