"""``torchvision.transforms`` of the stand-in: an empty namespace.

The peers import it at module level (their image-loading demos, ``test_simple``); their network and
training code never call it. Any attribute raises an error that says so.
"""

from __future__ import annotations


def __getattr__(name: str):
    if name.startswith("__"):
        raise AttributeError(name)
    raise AttributeError(
        f"torchvision.transforms.{name}: not provided by umdepth's torchvision stand-in (umdepth.peers), which serves "
        "only the ResNets of the peers' networks; install a torchvision that loads beside this torch to use it"
    )
