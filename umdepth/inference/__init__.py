"""Inference for users: ``umdepth predict`` (:mod:`.predict`, :mod:`.cli`).

A trained checkpoint (the single-frame teacher, or the multi-frame student with the previous frame)
on an image folder or a video file; writes 16-bit PNG depth (KITTI convention, depth * 256),
``.npz`` arrays and colour-mapped previews.
"""

from umdepth.inference.predict import DepthPredictor, DepthResult, PredictError, PredictSummary, run_predict

__all__ = ["DepthPredictor", "DepthResult", "PredictError", "PredictSummary", "run_predict"]
