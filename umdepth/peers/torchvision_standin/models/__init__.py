"""``torchvision.models`` of the stand-in: the ResNets (see :mod:`.resnet`)."""

from umdepth.peers.torchvision_standin.models import resnet
from umdepth.peers.torchvision_standin.models.resnet import (
    BasicBlock,
    Bottleneck,
    ResNet,
    resnet18,
    resnet34,
    resnet50,
    resnet101,
    resnet152,
)

__all__ = ["resnet", "ResNet", "BasicBlock", "Bottleneck", "resnet18", "resnet34", "resnet50", "resnet101", "resnet152"]
