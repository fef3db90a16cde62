"""The torchvision stand-in of ``umdepth.peers`` and how the peers are installed.

The stand-in must build torchvision's ResNets (same module tree, parameter names and counts), serve
``import torchvision`` only when the real package fails to import, and carry the official encoders.
"""

from __future__ import annotations

import re
import sys
import tomllib
import types
from pathlib import Path

import pytest
import torch

from umdepth.models.encoders.resnet import ResNetEncoder
from umdepth.peers import install_torchvision_standin, is_standin, peers_missing
from umdepth.peers.torchvision_standin import models as tv_models

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def clean_torchvision(monkeypatch):
    """No ``torchvision*`` in ``sys.modules`` during the test; the previous entries come back after it."""
    saved = {k: v for k, v in sys.modules.items() if k == "torchvision" or k.startswith("torchvision.")}
    for k in saved:
        monkeypatch.delitem(sys.modules, k)
    yield
    for k in [k for k in sys.modules if k == "torchvision" or k.startswith("torchvision.")]:
        del sys.modules[k]
    sys.modules.update(saved)


@pytest.fixture(scope="module")
def nets():
    """One stand-in ResNet of each family, built once (the He-normal init of 25 M weights is the cost)."""
    torch.manual_seed(0)
    return {18: tv_models.resnet18(), 34: tv_models.resnet34(), 50: tv_models.resnet50()}


def test_resnet18_state_dict_has_torchvision_names_and_counts(nets):
    net = nets[18]
    sd = net.state_dict()
    for key in (
        "conv1.weight",
        "bn1.weight",
        "bn1.running_mean",
        "bn1.running_var",
        "bn1.num_batches_tracked",
        "layer1.0.conv1.weight",
        "layer1.1.bn2.bias",
        "layer2.0.downsample.0.weight",
        "layer2.0.downsample.1.running_var",
        "layer4.1.conv2.weight",
        "fc.weight",
        "fc.bias",
    ):
        assert key in sd, key
    assert not any(k.startswith("layer1.0.downsample") for k in sd)  # layer1 keeps 64 channels at stride 1
    assert len(sd) == 122  # 62 parameters + 3 buffers for each of 20 BatchNorms
    # torchvision's published sizes
    assert sum(p.numel() for p in net.parameters()) == 11_689_512
    assert sum(p.numel() for p in nets[34].parameters()) == 21_797_672
    assert sum(p.numel() for p in nets[50].parameters()) == 25_557_032
    assert tuple(sd["layer2.0.downsample.0.weight"].shape) == (128, 64, 1, 1)
    assert tuple(sd["fc.weight"].shape) == (1000, 512)


def test_resnet50_has_bottleneck_names(nets):
    sd = nets[50].state_dict()
    for key in (
        "layer1.0.conv3.weight",
        "layer1.0.bn3.running_mean",
        "layer1.0.downsample.0.weight",
        "layer4.2.conv3.weight",
    ):
        assert key in sd, key
    assert tuple(sd["layer1.0.conv3.weight"].shape) == (256, 64, 1, 1)
    assert tuple(sd["fc.weight"].shape) == (1000, 2048)


def test_standin_resnet_is_umdepths_resnet_with_the_classifier(nets):
    # the same module tree and shapes as umdepth's ResNetEncoder (which has no fc), built from its blocks
    for depth in (18, 34):
        ours = {k: tuple(v.shape) for k, v in ResNetEncoder(depth).state_dict().items()}
        theirs = {k: tuple(v.shape) for k, v in nets[depth].state_dict().items() if not k.startswith("fc.")}
        assert theirs == ours
    from umdepth.models.encoders.resnet import BasicBlock

    assert isinstance(nets[18].layer1[0], BasicBlock)


def test_forward_shapes(nets):
    x = torch.rand(2, 3, 64, 96)
    net = nets[18].eval()
    with torch.no_grad():
        assert tuple(net(x).shape) == (2, 1000)
        assert tuple(nets[50].eval()(x).shape) == (2, 1000)
        assert tuple(tv_models.ResNet(tv_models.BasicBlock, [1, 1, 1, 1], num_classes=10)(x).shape) == (2, 10)
        feats = net.layer4(net.layer3(net.layer2(net.layer1(net.maxpool(net.relu(net.bn1(net.conv1(x))))))))
    assert tuple(feats.shape) == (2, 512, 2, 3)


def test_pretrained_weights_raise_a_clear_error():
    with pytest.raises(RuntimeError, match="scratch"):
        tv_models.resnet18(pretrained=True)
    with pytest.raises(RuntimeError, match="resnet18"):
        tv_models.resnet.model_urls["resnet18"]
    with pytest.raises(NotImplementedError, match="groups"):
        tv_models.ResNet(tv_models.Bottleneck, [3, 4, 6, 3], groups=32)


def test_standin_serves_import_torchvision_when_the_real_one_is_missing(clean_torchvision, monkeypatch):
    class Absent:
        @staticmethod
        def find_spec(name, path=None, target=None):
            if name == "torchvision":
                raise ModuleNotFoundError("No module named 'torchvision'")
            return None

    monkeypatch.setattr(sys, "meta_path", [Absent(), *sys.meta_path])
    tv = install_torchvision_standin()
    assert is_standin(tv) and "ModuleNotFoundError" in tv.STANDIN_REASON
    import torchvision.models as models
    from torchvision import transforms

    assert models.resnet18 is tv_models.resnet18 and models.resnet.BasicBlock is tv_models.BasicBlock
    with pytest.raises(AttributeError, match="stand-in"):
        transforms.ToTensor  # noqa: B018
    assert install_torchvision_standin() is tv  # idempotent


def test_a_torchvision_that_fails_part_way_is_replaced_whole(clean_torchvision, monkeypatch):
    # a wheel built for another torch raises RuntimeError at import, after registering some submodules
    class Broken:
        @staticmethod
        def find_spec(name, path=None, target=None):
            if name == "torchvision":
                sys.modules["torchvision._meta_registrations"] = types.ModuleType("torchvision._meta_registrations")
                raise RuntimeError("operator torchvision::nms does not exist")
            return None

    monkeypatch.setattr(sys, "meta_path", [Broken(), *sys.meta_path])
    tv = install_torchvision_standin()
    assert is_standin(tv) and "torchvision::nms" in tv.STANDIN_REASON
    assert "torchvision._meta_registrations" not in sys.modules


def test_a_real_torchvision_is_left_alone(clean_torchvision, monkeypatch):
    real = types.ModuleType("torchvision")
    monkeypatch.setitem(sys.modules, "torchvision", real)
    assert install_torchvision_standin() is real and not is_standin(real)


@pytest.mark.skipif(bool(peers_missing()), reason="official peers not installed (make setup)")
def test_official_encoders_build_on_the_standin(nets):
    from umdepth.peers import import_manydepth

    networks = import_manydepth("networks")
    pose_enc = networks.ResnetEncoder(18, False, num_input_images=2)
    assert tuple(pose_enc.encoder.conv1.weight.shape) == (64, 6, 7, 7)
    assert set(pose_enc.encoder.state_dict()) == set(nets[18].state_dict())
    with torch.no_grad():
        feats = pose_enc(torch.rand(1, 6, 64, 96))
    assert [tuple(f.shape[1:]) for f in feats] == [(64, 32, 48), (64, 16, 24), (128, 8, 12), (256, 4, 6), (512, 2, 3)]
    matching = networks.ResnetEncoderMatching(18, False, input_height=64, input_width=96, num_depth_bins=8)
    assert tuple(matching.layer2[0].conv1.weight.shape) == (128, 64, 3, 3)


def test_makefile_installs_the_peers_extra_without_dependencies_at_pinned_versions():
    extra = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["peers"]
    makefile = (REPO / "Makefile").read_text()
    peers = re.search(r"^PEERS\s*:=\s*(.+)$", makefile, re.M)
    assert peers is not None and peers.group(1).split() == extra
    assert re.search(r"pip install .*--no-deps -c constraints\.txt \$\(PEERS\)", makefile)
    pins = dict(re.findall(r"^([A-Za-z0-9_.-]+)==(\S+)$", (REPO / "constraints.txt").read_text(), re.M))
    assert all(name in pins for name in extra), (extra, pins)
    assert pins["torch"] == "2.13.0"
