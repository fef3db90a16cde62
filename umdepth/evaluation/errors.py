"""The error every evaluation protocol raises on bad input (its own module: the protocols import it, not each other)."""

from __future__ import annotations

__all__ = ["EvaluationInputError"]


class EvaluationInputError(ValueError):
    """Predictions or ground truth handed to an evaluation have the wrong shape, count or content."""
