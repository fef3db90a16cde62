"""Lazy exports of a package: names listed in its ``_EXPORTS`` are imported from their submodule on first use.

A package whose ``__init__`` imported its submodules would make each of them a code dependency of every stage
that imports any one (``umdepth.stages.graph`` follows a lazily exported name to the module that defines it
only where the name is imported).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package``: ``name`` -> ``getattr(<package>.<exports[name]>, name)``."""

    def __getattr__(name: str) -> Any:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{exports[name]}"), name)

    return __getattr__
