"""ResNet18/34 feature encoders with torchvision's parameter names.

Written in-house (torchvision does not import here), with the module tree of
``torchvision.models.resnet`` (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0``, ...)
so a user's ImageNet checkpoint loads by name; the classifier ``fc`` is absent on purpose.

Levels (as monodepth2's ``ResnetEncoder``): 0 = relu(bn1(conv1)) at stride 2, 1 = layer1 after the
max-pool at stride 4, 2..4 = layer2..layer4 at strides 8, 16, 32.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from umdepth.models.encoders.base import Encoder, InputNorm

__all__ = ["BasicBlock", "ResNetEncoder", "RESNET_LAYERS", "scaled_channels"]

# Blocks per stage for the BasicBlock ResNets.
RESNET_LAYERS: dict[int, tuple[int, int, int, int]] = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}


def scaled_channels(base: int, width: float) -> int:
    """Channel count ``base`` scaled by ``width`` (at least 4, so BatchNorm has something to do)."""
    return max(4, int(round(base * width)))


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual; a 1x1 strided projection when the shape changes (torchvision names)."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_ch),
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetEncoder(Encoder):
    """ResNet18/34 without its classifier, as a 5-level encoder.

    Args:
        depth: 18 or 34.
        width: channel multiplier (1 = torchvision's 64/64/128/256/512).
        num_input_images: RGB frames stacked on the channel axis (``conv1`` takes ``3 * n`` channels).
        input_norm: see :mod:`umdepth.models.encoders.base`.

    Shapes:
        input (B, 3 * num_input_images, H, W) in [0, 1], H and W multiples of 32;
        level l: (B, channels[l], H / 2**(l+1), W / 2**(l+1)).
    """

    checkpoint_ignored_prefixes = ("fc.",)

    def __init__(
        self, depth: int = 18, *, width: float = 1.0, num_input_images: int = 1, input_norm: InputNorm = "monodepth2"
    ) -> None:
        super().__init__(num_input_images=num_input_images, input_norm=input_norm)
        if depth not in RESNET_LAYERS:
            raise ValueError(f"depth: expected one of {sorted(RESNET_LAYERS)}, got {depth}")
        self.depth = depth
        self.width = width
        stem = scaled_channels(64, width)
        stage = [scaled_channels(c, width) for c in (64, 128, 256, 512)]
        self.channels = (stem, *stage)
        self.reductions = (2, 4, 8, 16, 32)

        self.conv1 = nn.Conv2d(3 * num_input_images, stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        in_ch = stem
        for i, (out_ch, blocks) in enumerate(zip(stage, RESNET_LAYERS[depth])):
            stride = 1 if i == 0 else 2
            layer = [BasicBlock(in_ch, out_ch, stride)] + [BasicBlock(out_ch, out_ch) for _ in range(blocks - 1)]
            self.add_module(f"layer{i + 1}", nn.Sequential(*layer))
            in_ch = out_ch
        self._init_weights()

    def _init_weights(self) -> None:
        # torchvision's initialisation: He-normal (fan_out) convs, unit BN scale, zero BN shift.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def run_level(self, level: int, x: Tensor) -> Tensor:
        if level == 0:
            return self.relu(self.bn1(self.conv1(x)))
        if level == 1:
            return self.layer1(self.maxpool(x))
        return getattr(self, f"layer{level}")(x)

    def adapt_checkpoint(self, state_dict: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Repeat an RGB ``conv1.weight`` over the stacked frames, divided by their count (monodepth2).

        The first conv then gives the same response to ``n`` identical frames as the RGB net to one.
        """
        sd = dict(state_dict)
        w = sd.get("conv1.weight")
        n = self.num_input_images
        if n > 1 and isinstance(w, Tensor) and w.dim() == 4 and w.shape[1] == 3:
            sd["conv1.weight"] = torch.cat([w] * n, dim=1) / n
        return sd
