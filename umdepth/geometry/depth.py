"""Disparity <-> depth with monodepth2's bounded parametrisation (the depth of eq. (1)).

A network's sigmoid output ``sigma`` in ``[0, 1]`` is mapped to the disparity range
``[1 / max_depth, 1 / min_depth]``: ``scaled_disp = 1/max + (1/min - 1/max) sigma``, ``depth = 1 / scaled_disp``.
With the defaults (0.1, 100) this is the ``0.01 + 9.99 sigma`` of the evaluation protocol.
"""

from __future__ import annotations

from torch import Tensor

__all__ = ["disp_to_depth", "depth_to_disp"]


def _check_range(fn: str, min_depth: float, max_depth: float) -> None:
    if not 0 < min_depth < max_depth:
        raise ValueError(f"{fn}: expected 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")


def disp_to_depth(disp: Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> tuple[Tensor, Tensor]:
    """Network disparity (sigmoid output) to ``(scaled_disp, depth)``.

    Args:
        disp: ``(B, 1, H, W)`` sigmoid output in ``[0, 1]`` (any shape works).
        min_depth: depth at ``disp = 1``.
        max_depth: depth at ``disp = 0``.

    Returns:
        ``scaled_disp`` (``1 / depth``) and ``depth``, both shaped like ``disp``.
    """
    _check_range("disp_to_depth", min_depth, max_depth)
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1.0 / scaled_disp


def depth_to_disp(depth: Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> Tensor:
    """Inverse of :func:`disp_to_depth`: the network-space disparity in ``[0, 1]`` of a depth map.

    ``1 / depth`` itself is the *scaled* disparity; this returns ``(1/depth - 1/max) / (1/min - 1/max)``, so
    ``depth_to_disp(disp_to_depth(d)[1]) == d``.

    Args:
        depth: depth map (any shape), expected within ``[min_depth, max_depth]``.
        min_depth: depth at ``disp = 1``.
        max_depth: depth at ``disp = 0``.

    Returns:
        Disparity shaped like ``depth``.
    """
    _check_range("depth_to_disp", min_depth, max_depth)
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    return (1.0 / depth - min_disp) / (max_disp - min_disp)
