"""The oracle flow teacher: the synthetic world's true flow, for analysis (no estimation error).

It reads the truth from any object with ``flow(i, j) -> (H, W, 2) float32`` (t -> ref, as
:mod:`umdepth.models.flow.base` defines it), e.g. a rendered ``umdepth.data.synthetic`` Drive or a
reader of its sidecar truth files. The images are only checked for size; the pair is named by
``frames=(t, ref)``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from umdepth.models.flow.base import FlowProvider

__all__ = ["OracleFlow", "FlowTruth"]


class FlowTruth(Protocol):
    def flow(self, i: int, j: int) -> np.ndarray: ...


class OracleFlow(FlowProvider):
    """True flow of a synthetic sequence.

    Args:
        truth: object with ``flow(i, j)`` giving the true (H, W, 2) flow from frame i to frame j.
    """

    name = "oracle"

    def __init__(self, truth: FlowTruth) -> None:
        if not callable(getattr(truth, "flow", None)):
            raise TypeError(
                f"truth: expected an object with a flow(i, j) method (a synthetic Drive), got {type(truth).__name__}"
            )
        self.truth = truth

    def compute(self, img_t: np.ndarray, img_ref: np.ndarray, frames: tuple[int, int] | None) -> np.ndarray:
        if frames is None:
            raise ValueError("frames: the oracle flow reads stored truth and needs frames=(t, ref), got None")
        t, ref = frames
        return np.asarray(self.truth.flow(int(t), int(ref)), dtype=np.float32)
