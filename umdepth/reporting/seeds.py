"""Aggregation over seeds: mean ± std of a metric, and whether a gap between two rows exceeds the spread.

Rule (docs/decisions.md, reporting section): with values x_1..x_n of one row,

.. math::

    \\bar x = \\frac1n \\sum_i x_i, \\qquad s = \\sqrt{\\frac{1}{n-1}\\sum_i (x_i - \\bar x)^2}\\ (n \\ge 2)

(the sample standard deviation; undefined for one seed). The gap between rows a and b is
*within the seed spread* when :math:`|\\bar x_a - \\bar x_b| \\le s_a + s_b` — their mean ± std
intervals overlap — and *exceeds* it otherwise. With a single seed on either side the spread is not
measured and the verdict is *unknown*: one run cannot tell a gap from noise (monodepth2 issue #303:
abs_rel 0.113–0.116 for identical runs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

__all__ = ["SeedStats", "GapVerdict", "aggregate", "compare"]

Verdict = Literal["exceeds", "within", "unknown"]


@dataclass(frozen=True)
class SeedStats:
    """Mean, sample std (None for one seed) and the number of seeds of one metric of one row."""

    mean: float
    std: float | None
    n: int
    values: tuple[float, ...]


@dataclass(frozen=True)
class GapVerdict:
    """``gap = a.mean − b.mean``; ``spread = a.std + b.std`` (None when a side has one seed)."""

    gap: float
    spread: float | None
    verdict: Verdict

    @property
    def within(self) -> bool:
        return self.verdict == "within"


def aggregate(values: Sequence[float]) -> SeedStats:
    """Mean and sample standard deviation (ddof = 1) of one metric over seeds.

    Args:
        values: the finite value of each seed (at least one).

    Raises:
        ValueError: no value, or a non-finite one (a NaN seed must be reported, not averaged).
    """
    vals = tuple(float(v) for v in values)
    if not vals:
        raise ValueError("aggregate: expected at least one seed value, got none")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"aggregate: expected finite values, got {list(vals)}")
    n = len(vals)
    mean = math.fsum(vals) / n
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in vals) / (n - 1)) if n >= 2 else None
    return SeedStats(mean, std, n, vals)


def compare(a: SeedStats, b: SeedStats) -> GapVerdict:
    """Is the gap between rows ``a`` and ``b`` larger than their seed spread (see the module rule)?"""
    gap = a.mean - b.mean
    if a.std is None or b.std is None:
        return GapVerdict(gap, None, "unknown")
    spread = a.std + b.std
    return GapVerdict(gap, spread, "within" if abs(gap) <= spread else "exceeds")
