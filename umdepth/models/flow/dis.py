"""OpenCV DIS optical flow (Kroeger et al. 2016): the embedded, weight-free flow teacher.

Measured on a synthetic pair at 192x640 (components-notes.md): medium ~10 ms with EPE 0.07 px (0.48 px
on the moving object), ultrafast 1.6 ms (0.14 / 1.16), fast 2.4 ms (0.13 / 1.22).
``cv2.DISOpticalFlow.calc(prev, next)`` returns ``prev(p) ~ next(p + F(p))``: with prev = I_t and
next = I_ref it is the t -> ref flow of :mod:`umdepth.models.flow.base`.
"""

from __future__ import annotations

import numpy as np

from umdepth.models.flow.base import FlowProvider

__all__ = ["DISFlow", "DIS_PRESETS"]

DIS_PRESETS = ("ultrafast", "fast", "medium")


class DISFlow(FlowProvider):
    """DIS flow on the grey images of the pair.

    Args:
        preset: ``"ultrafast"``, ``"fast"`` or ``"medium"`` (default, the most accurate).
    """

    name = "dis"

    def __init__(self, preset: str = "medium") -> None:
        import cv2

        presets = {
            "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
            "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
        }
        if preset not in presets:
            raise ValueError(f"preset: expected one of {', '.join(DIS_PRESETS)}, got {preset!r}")
        self.preset = preset
        self._cv2 = cv2
        self._dis = cv2.DISOpticalFlow_create(presets[preset])

    def compute(self, img_t: np.ndarray, img_ref: np.ndarray, frames: tuple[int, int] | None) -> np.ndarray:
        grey_t = self._cv2.cvtColor(img_t, self._cv2.COLOR_RGB2GRAY)
        grey_ref = self._cv2.cvtColor(img_ref, self._cv2.COLOR_RGB2GRAY)
        return self._dis.calc(grey_t, grey_ref, None)
