"""Inference for users: ``umdepth predict`` (:mod:`.predict`, :mod:`.cli`).

A trained checkpoint (the single-frame teacher, or the multi-frame student with the previous frame)
on an image folder or a video file; writes relative depth (``.npz``, network units: monocular
self-supervision has no metric scale) and colour-mapped previews, and, given a metric scale, metres
(``.npz`` and the KITTI 16-bit PNG, metres * 256).
"""

from umdepth.inference.predict import DepthPredictor, DepthResult, PredictError, PredictSummary, run_predict

__all__ = ["DepthPredictor", "DepthResult", "PredictError", "PredictSummary", "run_predict"]
