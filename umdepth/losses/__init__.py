"""Every loss of UM-Depth as pure functions, one module per equation group (paper numbering):

- :mod:`.photometric`: ``pe`` (eq. (4)), minimum over sources (eq. (5)), automasking;
- :mod:`.smoothness`: edge-aware smoothness (eq. (6));
- :mod:`.consistency`: inconsistency mask and consistency loss (eqs. (7)-(9));
- :mod:`.motion`: motion mask from optical vs rigid flow (eqs. (10)-(12));
- :mod:`.triplet`: isolated triplet loss (eqs. (13)-(15));
- :mod:`.uncertainty`: uncertainty loss (eq. (16)) and mask (eq. (20));
- :mod:`.objective`: the total objective (eq. (17)) from named, build-time-selected terms.
"""

from umdepth.losses.consistency import consistency_loss, consistency_mask
from umdepth.losses.motion import RigidMotion, flow_difference, motion_mask, rigid_motion
from umdepth.losses.objective import (
    TERM_NAMES,
    LossWeights,
    Objective,
    ObjectiveConfig,
    ObjectiveInputs,
    build_objective,
)
from umdepth.losses.photometric import (
    PhotometricResult,
    SSIMStats,
    automask,
    masked_mean,
    min_over_sources,
    photometric_error,
    photometric_loss,
    ssim,
    ssim_stats,
)
from umdepth.losses.smoothness import normalise_disparity, smoothness_loss
from umdepth.losses.triplet import TripletConfig, boundary_anchors, isolated_triplet_loss, multiscale_triplet_loss
from umdepth.losses.uncertainty import soft_log_variance, uncertainty_loss, uncertainty_mask

__all__ = [
    "consistency_loss",
    "consistency_mask",
    "flow_difference",
    "motion_mask",
    "RigidMotion",
    "rigid_motion",
    "TERM_NAMES",
    "LossWeights",
    "Objective",
    "ObjectiveConfig",
    "ObjectiveInputs",
    "build_objective",
    "PhotometricResult",
    "automask",
    "masked_mean",
    "min_over_sources",
    "photometric_error",
    "photometric_loss",
    "ssim",
    "SSIMStats",
    "ssim_stats",
    "normalise_disparity",
    "smoothness_loss",
    "TripletConfig",
    "boundary_anchors",
    "isolated_triplet_loss",
    "multiscale_triplet_loss",
    "soft_log_variance",
    "uncertainty_loss",
    "uncertainty_mask",
]
