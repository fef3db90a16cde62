"""The evaluation sections: depth protocols (with their presets), odometry, per-region and uncertainty knobs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Mapping

from umdepth.config.schema import ConfigError, from_dict, spec, to_dict

__all__ = [
    "PROTOCOLS",
    "DepthEvalConfig",
    "depth_eval_config",
    "depth_config_from_dict",
    "DEVKIT_SEGMENT_LENGTHS",
    "OdometryEvalConfig",
    "RegionEvalConfig",
    "UncertaintyEvalConfig",
]

PROTOCOLS: tuple[str, ...] = ("eigen", "eigen_benchmark", "cityscapes", "dense")


@dataclass(frozen=True)
class DepthEvalConfig:
    """Every constant of a depth evaluation protocol (defaults: KITTI Eigen, monocular)."""

    protocol: Literal["eigen", "eigen_benchmark", "cityscapes", "dense"] = spec(
        "eigen", doc="name recorded with the metrics; use depth_eval_config(name) for the preset values"
    )
    min_depth: float = spec(
        1e-3, min=0.0, min_exclusive=True, doc="GT mask lower bound (exclusive) and prediction clamp"
    )
    max_depth: float = spec(
        80.0, min=0.0, min_exclusive=True, doc="GT mask upper bound (exclusive) and prediction clamp"
    )
    gt_range_mask: bool = spec(
        True, doc="mask min_depth < gt < max_depth; false: gt > 0 only (monodepth2's eigen_benchmark)"
    )
    crop: Literal["garg", "cityscapes", "none"] = spec("garg", doc="evaluation crop")
    gt_keep_top: float = spec(
        1.0,
        min=0.0,
        max=1.0,
        min_exclusive=True,
        doc="fraction of GT rows kept from the top before anything else (Cityscapes 0.75)",
    )
    median_scaling: bool = spec(True, doc="per-image median(gt)/median(pred) scaling (monocular models)")
    pred_depth_scale_factor: float = spec(
        1.0, min=0.0, min_exclusive=True, doc="fixed factor applied first (5.4 for stereo models)"
    )
    pred_kind: Literal["disparity", "depth"] = spec("disparity", doc="what the prediction arrays hold")

    def validate(self) -> None:
        if self.min_depth >= self.max_depth:
            raise ConfigError(f"min_depth: expected < max_depth ({self.max_depth}), got {self.min_depth}")


def depth_eval_config(protocol: str = "eigen", **overrides: Any) -> DepthEvalConfig:
    """The preset of a named protocol, with field overrides.

    - ``eigen``: KITTI Eigen split (697 images), Garg crop, 1e-3 < gt < 80, median scaling.
    - ``eigen_benchmark``: improved GT (652 images), no crop, mask gt > 0 (as monodepth2; GT above
      80 m then still counts, with the prediction clamped to 80).
    - ``cityscapes``: ManyDepth protocol: top 3/4 of the GT, crop ``[256:, 192:1856]`` at 1024x2048,
      1e-3 < gt < 80, median scaling.
    - ``dense``: dense synthetic GT: no crop, 1e-3 < gt < 80, median scaling.

    Raises:
        ConfigError: unknown protocol or an invalid override.
    """
    return _build(protocol, overrides, "")


_PRESETS: dict[str, dict[str, Any]] = {
    "eigen": dict(crop="garg", gt_range_mask=True, gt_keep_top=1.0),
    "eigen_benchmark": dict(crop="none", gt_range_mask=False, gt_keep_top=1.0),
    "cityscapes": dict(crop="cityscapes", gt_range_mask=True, gt_keep_top=0.75),
    "dense": dict(crop="none", gt_range_mask=True, gt_keep_top=1.0),
}


def _build(protocol: Any, overrides: Mapping[str, Any], path: str) -> DepthEvalConfig:
    prefix = f"{path}." if path else ""
    if protocol not in _PRESETS:
        raise ConfigError(f"{prefix}protocol: expected one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    base = to_dict(DepthEvalConfig())
    # from_dict checks types, bounds, unknown keys and validate() on preset + overrides together.
    return from_dict(DepthEvalConfig, {**base, **_PRESETS[protocol], **overrides, "protocol": protocol}, path)


def depth_config_from_dict(data: Mapping[str, Any] | None, path: str = "") -> DepthEvalConfig:
    """Build the config from a params mapping: the named ``protocol`` preset, then the other keys on top.

    ``from_dict(DepthEvalConfig, ...)`` alone would take ``protocol: cityscapes`` as a mere label and
    keep the Eigen crop; this applies the preset first. Errors carry the dotted ``path``.
    """
    data = dict(data or {})
    return _build(data.pop("protocol", "eigen"), data, path)


DEVKIT_SEGMENT_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


@dataclass(frozen=True)
class OdometryEvalConfig:
    """Constants of the odometry evaluation (defaults: the KITTI devkit, 7-DoF alignment)."""

    align: Literal["7dof", "scale", "6dof", "none"] = spec(
        "7dof", doc="alignment of the estimate to GT before the errors"
    )
    segment_lengths: tuple[float, ...] = spec(
        DEVKIT_SEGMENT_LENGTHS, min=0.0, min_exclusive=True, doc="segment lengths in metres (devkit: 100..800)"
    )
    step_frames: int = spec(10, min=1, doc="a segment starts every step_frames frames (devkit: 10)")
    snippet_frames: int = spec(5, min=2, doc="frames per snippet of the monodepth2 snippet ATE")

    def validate(self) -> None:
        if not self.segment_lengths:
            raise ConfigError("segment_lengths: expected at least one length")


@dataclass(frozen=True)
class RegionEvalConfig:
    """Knobs of the per-region evaluation."""

    boundary_px: int = spec(5, min=0, doc="half-width k of the boundary band (pixels each side of a dynamic-mask edge)")
    aggregate: Literal["per_image", "pooled"] = spec(
        "per_image",
        doc="per_image: mean of per-image errors over images where the region is non-empty; pooled: one error over all "
        "region pixels",
    )


@dataclass(frozen=True)
class UncertaintyEvalConfig:
    """Knobs of the sparsification evaluation."""

    n_intervals: int = spec(50, min=2, doc="removal fractions 0, 1/n, ..., (n-1)/n (mono-uncertainty: 50)")
