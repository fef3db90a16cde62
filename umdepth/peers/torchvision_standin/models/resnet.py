"""``torchvision.models.resnet`` of the stand-in: ResNet-18/34/50/101/152 with torchvision's API and names.

Same architecture and state-dict keys as torchvision's (``conv1``, ``bn1``, ``layer1.0.conv1``,
``layer2.0.downsample.0``, ..., ``fc``), so the peers' encoders (which subclass :class:`ResNet` and call
:meth:`ResNet._make_layer`) build as they do with the real package. :class:`BasicBlock` is umdepth's own
block (:class:`umdepth.models.encoders.resnet.BasicBlock`) behind torchvision's constructor; the
initialisation is umdepth's ResNet initialisation (He-normal fan-out convs, unit / zero BatchNorm).
:class:`Bottleneck` (ResNet-50 and deeper) is the 1x1 - 3x3 - 1x1 block of He et al. 2016 with the stride
on the 3x3 conv, as torchvision places it.

Only the configurations the peers use are supported (no groups, width-per-group, dilation or custom
norm layer). Pretrained weights cannot be downloaded here: ``pretrained=True`` / ``weights=...`` raise.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import torch
from torch import Tensor, nn

from umdepth.models.encoders.resnet import BasicBlock as _UmdepthBasicBlock
from umdepth.models.encoders.resnet import ResNetEncoder

__all__ = [
    "BasicBlock",
    "Bottleneck",
    "ResNet",
    "model_urls",
    "resnet18",
    "resnet34",
    "resnet50",
    "resnet101",
    "resnet152",
]

_NO_WEIGHTS = (
    "ImageNet weights are not available from umdepth's torchvision stand-in (umdepth.peers): nothing can be downloaded "
    "here. Build the peer from scratch (ManyDepth / Monodepth2: --weights_init scratch)"
)


def _only_defaults(owner: str, **given: Any) -> None:
    defaults = {
        "groups": 1,
        "base_width": 64,
        "width_per_group": 64,
        "dilation": 1,
        "norm_layer": None,
        "dilated_stages": False,
    }
    odd = {k: v for k, v in given.items() if v != defaults[k]}
    if odd:
        raise NotImplementedError(f"{owner}: umdepth's torchvision stand-in supports only the plain ResNets, got {odd}")


class BasicBlock(_UmdepthBasicBlock):
    """umdepth's two-3x3 residual block with torchvision's constructor (``downsample`` given by the caller)."""

    expansion = 1

    def __init__(
        self,
        inplanes: int,
        planes: int,
        stride: int = 1,
        downsample: nn.Module | None = None,
        groups: int = 1,
        base_width: int = 64,
        dilation: int = 1,
        norm_layer: Any = None,
    ) -> None:
        _only_defaults("BasicBlock", groups=groups, base_width=base_width, dilation=dilation, norm_layer=norm_layer)
        super().__init__(inplanes, planes, stride)
        if downsample is not None:  # torchvision's _make_layer builds the projection; it replaces the block's own
            self.downsample = downsample
        self.stride = stride


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (strided), 1x1 expand by 4, with the residual (torchvision names ``conv1..3``, ``bn1..3``)."""

    expansion = 4

    def __init__(
        self,
        inplanes: int,
        planes: int,
        stride: int = 1,
        downsample: nn.Module | None = None,
        groups: int = 1,
        base_width: int = 64,
        dilation: int = 1,
        norm_layer: Any = None,
    ) -> None:
        super().__init__()
        _only_defaults("Bottleneck", groups=groups, base_width=base_width, dilation=dilation, norm_layer=norm_layer)
        out = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """torchvision's ``ResNet(block, layers, num_classes=1000, ...)``: stem, four stages, global pool, ``fc``."""

    def __init__(
        self,
        block: type[nn.Module],
        layers: list[int],
        num_classes: int = 1000,
        zero_init_residual: bool = False,
        groups: int = 1,
        width_per_group: int = 64,
        replace_stride_with_dilation: Any = None,
        norm_layer: Any = None,
    ) -> None:
        super().__init__()
        _only_defaults(
            "ResNet",
            groups=groups,
            width_per_group=width_per_group,
            dilated_stages=any(replace_stride_with_dilation or ()),
            norm_layer=norm_layer,
        )
        if len(layers) != 4:
            raise ValueError(f"ResNet: layers: expected 4 block counts, got {list(layers)}")
        self.inplanes = 64
        self.dilation = 1
        self.groups = groups
        self.base_width = width_per_group
        self.conv1 = nn.Conv2d(3, self.inplanes, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(self.inplanes)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = self._make_layer(block, 64, layers[0])
        self.layer2 = self._make_layer(block, 128, layers[1], stride=2)
        self.layer3 = self._make_layer(block, 256, layers[2], stride=2)
        self.layer4 = self._make_layer(block, 512, layers[3], stride=2)
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512 * block.expansion, num_classes)  # type: ignore[attr-defined]
        ResNetEncoder._init_weights(self)  # type: ignore[arg-type]  # umdepth's ResNet init, on this module tree
        if zero_init_residual:
            for m in self.modules():
                last = (
                    getattr(m, "bn3", None)
                    if isinstance(m, Bottleneck)
                    else getattr(m, "bn2", None)
                    if isinstance(m, BasicBlock)
                    else None
                )
                if last is not None:
                    nn.init.zeros_(last.weight)

    def _make_layer(
        self, block: type[nn.Module], planes: int, blocks: int, stride: int = 1, dilate: bool = False
    ) -> nn.Sequential:
        if dilate:
            raise NotImplementedError("ResNet._make_layer: dilation is not supported by umdepth's torchvision stand-in")
        out = planes * block.expansion  # type: ignore[attr-defined]
        downsample = None
        if stride != 1 or self.inplanes != out:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, out, 1, stride=stride, bias=False), nn.BatchNorm2d(out))
        layers = [block(self.inplanes, planes, stride, downsample)]
        self.inplanes = out
        layers += [block(self.inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def _forward_impl(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))

    def forward(self, x: Tensor) -> Tensor:
        return self._forward_impl(x)


class _NoWeights(Mapping[str, str]):
    """``model_urls``: every lookup raises (nothing can be downloaded; the peers read it only when pretrained)."""

    def __getitem__(self, key: str) -> str:
        raise RuntimeError(f"model_urls[{key!r}]: {_NO_WEIGHTS}")

    def __iter__(self) -> Iterator[str]:
        return iter(())

    def __len__(self) -> int:
        return 0


model_urls: Mapping[str, str] = _NoWeights()


def _resnet(
    name: str, block: type[nn.Module], layers: list[int], pretrained: bool, weights: Any, kwargs: dict[str, Any]
) -> ResNet:
    if pretrained or weights is not None:
        raise RuntimeError(f"{name}(pretrained=True): {_NO_WEIGHTS}")
    kwargs.pop("progress", None)
    return ResNet(block, layers, **kwargs)


def resnet18(pretrained: bool = False, progress: bool = True, *, weights: Any = None, **kwargs: Any) -> ResNet:
    """ResNet-18 (BasicBlock, 2-2-2-2), random init."""
    return _resnet("resnet18", BasicBlock, [2, 2, 2, 2], pretrained, weights, kwargs)


def resnet34(pretrained: bool = False, progress: bool = True, *, weights: Any = None, **kwargs: Any) -> ResNet:
    """ResNet-34 (BasicBlock, 3-4-6-3), random init."""
    return _resnet("resnet34", BasicBlock, [3, 4, 6, 3], pretrained, weights, kwargs)


def resnet50(pretrained: bool = False, progress: bool = True, *, weights: Any = None, **kwargs: Any) -> ResNet:
    """ResNet-50 (Bottleneck, 3-4-6-3), random init."""
    return _resnet("resnet50", Bottleneck, [3, 4, 6, 3], pretrained, weights, kwargs)


def resnet101(pretrained: bool = False, progress: bool = True, *, weights: Any = None, **kwargs: Any) -> ResNet:
    """ResNet-101 (Bottleneck, 3-4-23-3), random init."""
    return _resnet("resnet101", Bottleneck, [3, 4, 23, 3], pretrained, weights, kwargs)


def resnet152(pretrained: bool = False, progress: bool = True, *, weights: Any = None, **kwargs: Any) -> ResNet:
    """ResNet-152 (Bottleneck, 3-8-36-3), random init."""
    return _resnet("resnet152", Bottleneck, [3, 8, 36, 3], pretrained, weights, kwargs)
