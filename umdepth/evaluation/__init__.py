"""Evaluation protocols that match the community's numbers: depth (KITTI Eigen / benchmark, Cityscapes),
KITTI odometry (devkit segments, ATE, RPE, snippet ATE), per-region depth errors and uncertainty
calibration. One implementation each; training-time validation calls the same functions.

Modules: :mod:`.depth_metrics` (the seven errors), :mod:`.depth_protocol` (resize, mask, crop, scale),
:mod:`.odometry`, :mod:`.regions`, :mod:`.uncertainty`, :mod:`.cli` (``umdepth evaluate ...``).
"""

from __future__ import annotations

from umdepth.lazy import lazy_exports

# Exported lazily: importing one protocol (``umdepth.evaluation.odometry`` for the odometry run's trajectories)
# runs this file, and must not import the others, or every stage that writes trajectories would depend on the
# depth protocol's code (umdepth.stages.graph follows these names to the module that defines them).
_EXPORTS = {
    "METRIC_NAMES": "depth_metrics",
    "compute_errors": "depth_metrics",
    "DepthEvalConfig": "depth_protocol",
    "DepthEvalResult": "depth_protocol",
    "EvaluationInputError": "depth_protocol",
    "depth_eval_config": "depth_protocol",
    "evaluate_depth": "depth_protocol",
    "merge_results": "depth_protocol",
    "OdometryEvalConfig": "odometry",
    "chain_relative_poses": "odometry",
    "evaluate_odometry": "odometry",
    "RegionEvalConfig": "regions",
    "region_depth_metrics": "regions",
    "UncertaintyEvalConfig": "uncertainty",
    "evaluate_uncertainty": "uncertainty",
    "sparsification": "uncertainty",
}

__all__ = list(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
