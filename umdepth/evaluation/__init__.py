"""Evaluation protocols that match the community's numbers: depth (KITTI Eigen / benchmark, Cityscapes),
KITTI odometry (devkit segments, ATE, RPE, snippet ATE), per-region depth errors and uncertainty
calibration. One implementation each; training-time validation calls the same functions.

Modules: :mod:`.depth_metrics` (the seven errors), :mod:`.depth_protocol` (resize, mask, crop, scale),
:mod:`.odometry`, :mod:`.regions`, :mod:`.uncertainty`, :mod:`.cli` (``umdepth evaluate ...``).
"""

from umdepth.evaluation.depth_metrics import METRIC_NAMES, compute_errors
from umdepth.evaluation.depth_protocol import (
    DepthEvalConfig,
    DepthEvalResult,
    EvaluationInputError,
    depth_eval_config,
    evaluate_depth,
    merge_results,
)
from umdepth.evaluation.odometry import OdometryEvalConfig, chain_relative_poses, evaluate_odometry
from umdepth.evaluation.regions import RegionEvalConfig, region_depth_metrics
from umdepth.evaluation.uncertainty import UncertaintyEvalConfig, evaluate_uncertainty, sparsification

__all__ = [
    "METRIC_NAMES",
    "compute_errors",
    "DepthEvalConfig",
    "DepthEvalResult",
    "EvaluationInputError",
    "depth_eval_config",
    "evaluate_depth",
    "merge_results",
    "OdometryEvalConfig",
    "chain_relative_poses",
    "evaluate_odometry",
    "RegionEvalConfig",
    "region_depth_metrics",
    "UncertaintyEvalConfig",
    "evaluate_uncertainty",
    "sparsification",
]
