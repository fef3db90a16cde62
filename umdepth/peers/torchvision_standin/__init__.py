"""A torchvision stand-in for the official ManyDepth / Monodepth2 code (``umdepth.peers``).

The real torchvision wheel does not load beside this CPU torch, and the peers import it at module level
(``torchvision.models`` for their ResNet encoders, ``torchvision.transforms`` in their demo modules).
:func:`umdepth.peers.install_torchvision_standin` puts this package into ``sys.modules["torchvision"]``
only when ``import torchvision`` fails. It provides what the peers' network and training code touch:
``models.ResNet``, ``models.resnet.BasicBlock`` / ``Bottleneck``, ``models.resnet18 ... resnet152``
(random init; ImageNet weights cannot be fetched here) with torchvision's module tree and parameter names,
built on umdepth's own ResNet blocks and initialisation. ``transforms`` is an empty namespace: the peers'
image-loading demos are not supported.
"""

from umdepth.peers.torchvision_standin import models, transforms

__all__ = ["models", "transforms", "STANDIN", "__version__"]

#: marks this package as the stand-in (a real torchvision has no such attribute)
STANDIN = True
__version__ = "0.0.0+umdepth.standin"
#: why the real torchvision was not used (set by :func:`umdepth.peers.install_torchvision_standin`)
STANDIN_REASON = ""
