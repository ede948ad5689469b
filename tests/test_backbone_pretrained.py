"""Pretrained backbones: weights from a file made here, torchvision names through
the torch hub cache, the offline error, frozen BN + frozen stages, SyncBatchNorm under DDP."""

from __future__ import annotations

import pytest
import torch
import torchvision
from torch import nn
from torchvision.ops import FrozenBatchNorm2d

from sempose.errors import ConfigError
from sempose.model.backbone import ResNetBackbone, hub_weight_file
from sempose.model.config import BackboneConfig, load_config


def _reference_resnet18(seed: int = 0) -> torchvision.models.ResNet:
    """A torchvision ResNet-18 whose BN statistics and affine are not the init values (so a
    backbone that ignored them, or re-initialised them, would differ)."""
    torch.manual_seed(seed)
    net = torchvision.models.resnet18()
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.1, 0.1)
    return net.eval()


def _features(net: torchvision.models.ResNet, x: torch.Tensor) -> list[torch.Tensor]:
    mean = torch.tensor((0.485, 0.456, 0.406)).view(1, 3, 1, 1)
    std = torch.tensor((0.229, 0.224, 0.225)).view(1, 3, 1, 1)
    y = net.maxpool(net.relu(net.bn1(net.conv1((x - mean) / std))))
    c3 = net.layer2(net.layer1(y))
    c4 = net.layer3(c3)
    return [c3, c4, net.layer4(c4)]


@pytest.fixture(scope="module")
def weight_file(tmp_path_factory):
    ref = _reference_resnet18()
    path = tmp_path_factory.mktemp("w") / "r18.pth"
    torch.save(ref.state_dict(), path)
    return ref, path


def test_weights_are_in_the_network_and_frozen_bn_keeps_them(weight_file) -> None:
    ref, path = weight_file
    cfg = load_config(
        "sempose-r18-cpu", {"backbone": {"weights": str(path), "norm": "auto", "frozen_stages": None}}
    )
    assert (cfg.backbone.norm, cfg.backbone.frozen_stages) == ("frozen_bn", 2)  # the defaults with weights
    bb = ResNetBackbone(cfg.backbone)
    assert isinstance(bb.stem[1], FrozenBatchNorm2d) and isinstance(bb.layer4[1].bn2, FrozenBatchNorm2d)
    torch.testing.assert_close(bb.layer3[1].conv2.weight, ref.layer3[1].conv2.weight)
    torch.testing.assert_close(bb.layer2[0].bn1.running_var, ref.layer2[0].bn1.running_var)
    x = torch.rand(1, 3, 48, 64)
    bb.train()  # frozen BN: training mode uses the stored statistics, exactly as eval
    with torch.no_grad():
        for a, b in zip(bb(x), _features(ref, x), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_frozen_parameters_get_no_gradient_and_do_not_move(weight_file) -> None:
    _, path = weight_file
    bb = ResNetBackbone(BackboneConfig(name="resnet18", weights=str(path), norm="frozen_bn", frozen_stages=2))
    frozen = list(bb.stem.parameters()) + list(bb.layer1.parameters())
    assert frozen and not any(p.requires_grad for p in frozen)
    before = {n: p.detach().clone() for n, p in bb.named_parameters()}
    buffers = {n: b.clone() for n, b in bb.named_buffers()}
    opt = torch.optim.AdamW([p for p in bb.parameters() if p.requires_grad], lr=1e-2, weight_decay=0.5)
    bb.train()
    for _ in range(2):
        opt.zero_grad()
        sum(f.square().mean() for f in bb(torch.rand(1, 3, 32, 32))).backward()
        assert all(p.grad is None for p in frozen)
        opt.step()
    after = dict(bb.named_parameters())
    for n, p in before.items():
        if n.startswith(("stem.", "layer1.")):
            torch.testing.assert_close(after[n], p, rtol=0, atol=0)
    assert not torch.equal(after["layer2.0.conv1.weight"], before["layer2.0.conv1.weight"])
    for n, b in bb.named_buffers():  # no running statistics moved anywhere
        torch.testing.assert_close(b, buffers[n], rtol=0, atol=0)


def test_trainer_optimises_only_trainable_parameters(weight_file, tmp_path) -> None:
    """Through the Trainer's AdamW (weight decay 5e-4): the frozen stages stay bit-identical."""
    from sempose.train.trainer import Trainer
    from support.toy_training import ToyData, toy_config

    _, path = weight_file

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.bb = ResNetBackbone(
                BackboneConfig(name="resnet18", weights=str(path), norm="frozen_bn", frozen_stages=2)
            )
            self.fc = nn.Linear(512, 1)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.fc(self.bb(x)[-1].mean((2, 3)))

    def step(model, batch, device):
        pred = model(batch["image"].to(device).float() / 255.0)
        loss = ((pred - batch["y"].to(device)) ** 2).mean()
        return {"loss": loss}

    from sempose.data.dataset import ResumableSampler
    from support.toy_training import toy_collate

    cfg = toy_config(iterations=2, batch_size=2)
    net = Net()
    stem0 = net.bb.stem[0].weight.detach().clone()
    l2 = net.bb.layer2[0].conv1.weight.detach().clone()
    data = ToyData(n=4, size=16)
    tr = Trainer(cfg, net, data, ResumableSampler([4], seed=0), toy_collate, step, tmp_path, progress=False)
    n_opt = sum(p.numel() for g in tr.optimizer.param_groups for p in g["params"])
    assert n_opt == sum(p.numel() for p in net.parameters() if p.requires_grad)
    tr.fit()
    torch.testing.assert_close(net.bb.stem[0].weight, stem0, rtol=0, atol=0)
    assert not torch.equal(net.bb.layer2[0].conv1.weight, l2)


def test_torchvision_name_reads_the_hub_cache_and_offline_error_names_the_file(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))

    def offline(url, dst, hash_prefix=None, progress=True):
        raise OSError("network is unreachable")

    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    url, where = hub_weight_file("resnet18", "IMAGENET1K_V1")
    assert where == tmp_path / "hub" / "checkpoints" / "resnet18-f37072fd.pth" and url.endswith(where.name)
    with pytest.raises(ConfigError) as err:
        ResNetBackbone(BackboneConfig(name="resnet18", weights="IMAGENET1K_V1"))
    msg = str(err.value)
    assert str(where) in msg and "resnet18-f37072fd.pth" in msg and url in msg
    # the file in the cache: used without any network access
    ref = _reference_resnet18(seed=1)
    where.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ref.state_dict(), where)
    bb = ResNetBackbone(BackboneConfig(name="resnet18", weights="IMAGENET1K_V1"))
    torch.testing.assert_close(bb.layer4[0].conv1.weight, ref.layer4[0].conv1.weight)


def test_weight_files_load_with_weights_only(tmp_path) -> None:
    """A pickle that is not a plain state dict (here: a whole module object) is refused."""
    path = tmp_path / "module.pth"
    torch.save(torchvision.models.resnet18(), path)
    with pytest.raises(ConfigError, match="cannot read"):
        ResNetBackbone(BackboneConfig(name="resnet18", weights=str(path)))


def test_from_scratch_defaults_and_sync_batchnorm() -> None:
    from sempose.device import convert_sync_batchnorm

    cfg = load_config("sempose-r50")
    assert (cfg.backbone.weights, cfg.backbone.norm, cfg.backbone.frozen_stages) == (None, "bn", 0)

    def net() -> nn.Sequential:
        return nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4), FrozenBatchNorm2d(4))

    cpu = convert_sync_batchnorm(net(), torch.device("cpu"))  # gloo/CPU: unchanged
    off = convert_sync_batchnorm(net(), torch.device("cuda", 0), enabled=False)
    assert type(cpu[1]) is nn.BatchNorm2d and type(off[1]) is nn.BatchNorm2d
    conv = convert_sync_batchnorm(net(), torch.device("cuda", 0))
    assert isinstance(conv[1], nn.SyncBatchNorm) and isinstance(conv[2], FrozenBatchNorm2d)
