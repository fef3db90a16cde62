"""The knobs of one training run (:class:`TrainConfig`), shared by every training stage.

The defaults are the embedded CPU profile (a short run on 2 cores); the paper profile sets the
ManyDepth/UM-Depth recipe: Adam 1e-4, batch 12, 20 epochs (5 on Cityscapes), lr x0.1 for the last
5 of 20 epochs and the teacher + pose frozen from epoch 15 of 20. Both events are given as
*fractions of the run* (0.75) so that the same recipe scales to a 300-step smoke run.
"""

from __future__ import annotations

from umdepth.config.training import TrainConfig

__all__ = ["TrainConfig"]
