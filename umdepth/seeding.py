"""One seed derivation for the whole product: the synthetic world and every random draw of training."""

from __future__ import annotations

import hashlib
import json

__all__ = ["derive_seed"]


def derive_seed(seed: int, *keys: int | str) -> int:
    """A 63-bit seed derived from ``seed`` and ``keys``, stable across processes, machines and versions.

    Python's ``hash`` is salted per process, so it cannot be used; a SHA-256 of the JSON of the
    parts is stable and mixes well (``derive_seed(0, "epoch", 1)`` and ``(0, "epoch", 2)`` are
    unrelated). Standard library only, so the torch-free data layer shares it with training.
    """
    blob = json.dumps([int(seed), *keys], separators=(",", ":")).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:8], "little") >> 1
