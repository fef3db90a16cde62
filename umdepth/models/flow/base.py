"""The flow-teacher interface (eq. (10)): ``F_{t -> ref} = theta_flow(I_t, I_ref)``.

Direction: the flow is defined on the grid of ``img_t``; ``F(p)`` is the displacement in pixels
from pixel p of ``img_t`` to where the same scene point appears in ``img_ref``, i.e.
``img_t(p) ~ img_ref(p + F(p))``. With ``ref = t - 1`` this is the direction of the rigid flow
``F_hat_{t -> t-1} = K T_{t->t-1} D_t K^-1 p - p`` of eq. (11) (``umdepth.geometry.flow.rigid_flow``),
so eq. (12) compares like with like. Channel 0 is dx (columns), channel 1 dy (rows).

Providers are frozen (no training) and run on numpy images: the flow for every training pair is
computed once and cached by the flow stage.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from umdepth.config.models import FlowConfig

__all__ = ["FlowProvider", "FlowConfig", "check_image_pair", "check_flow"]


def check_image_pair(img_t: np.ndarray, img_ref: np.ndarray) -> tuple[int, int]:
    """Validate two (H, W, 3) uint8 RGB images of one size; return (H, W)."""
    for name, img in (("img_t", img_t), ("img_ref", img_ref)):
        if not isinstance(img, np.ndarray):
            raise TypeError(f"{name}: expected a numpy array (H, W, 3) uint8 RGB, got {type(img).__name__}")
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"{name}: expected (H, W, 3) uint8 RGB, got shape {img.shape} dtype {img.dtype}")
    if img_t.shape != img_ref.shape:
        raise ValueError(f"img_t/img_ref: expected the same size, got {img_t.shape} and {img_ref.shape}")
    return img_t.shape[0], img_t.shape[1]


def check_flow(flow: np.ndarray, height: int, width: int, source: str) -> np.ndarray:
    """Validate and return a provider's flow as contiguous (H, W, 2) float32."""
    flow = np.ascontiguousarray(flow, dtype=np.float32)
    if flow.shape != (height, width, 2):
        raise ValueError(f"{source}: expected flow of shape ({height}, {width}, 2), got {flow.shape}")
    return flow


class FlowProvider(ABC):
    """A frozen optical-flow teacher (eq. (10)): ``provider(img_t, img_ref) -> (H, W, 2) float32`` flow t -> ref.

    ``frames`` optionally names the pair (frame indices ``(t, ref)`` in the provider's sequence);
    only providers that read stored truth (:class:`~umdepth.models.flow.oracle.OracleFlow`) need it.
    """

    name: str = "flow"

    @abstractmethod
    def compute(self, img_t: np.ndarray, img_ref: np.ndarray, frames: tuple[int, int] | None) -> np.ndarray:
        """Return the raw (H, W, 2) flow from img_t to img_ref."""

    def __call__(self, img_t: np.ndarray, img_ref: np.ndarray, *, frames: tuple[int, int] | None = None) -> np.ndarray:
        h, w = check_image_pair(img_t, img_ref)
        return check_flow(self.compute(img_t, img_ref, frames), h, w, type(self).__name__)
