"""The objective sections: the terms of eqs. (9) and (17), their weights and the triplet loss's switches."""

from __future__ import annotations

import dataclasses
from typing import Literal

from umdepth.config.schema import ConfigError, spec

__all__ = [
    "TermName",
    "TERM_NAMES",
    "TEACHER_OBJECTIVE_KEYS",
    "SSIMWindow",
    "LossWeights",
    "ObjectiveConfig",
    "TripletConfig",
]

Distance = Literal["squared", "euclidean"]


Negative = Literal["mean", "hardest"]


CountRule = Literal["greater_than_k", "at_least_k_minus_1"]


OutOfImage = Literal["exclude", "negative"]


ScaleWeighting = Literal["mean", "pow2"]


@dataclasses.dataclass(frozen=True)
class TripletConfig:
    """Knobs of the isolated triplet loss (eqs. (13)-(15)); defaults follow the paper's text."""

    kernel_size: int = spec(5, min=3, doc="k: window side (odd); the paper leaves it open, TriDepth uses 5")
    margin: float = spec(
        0.65, min=0.0, doc="m0 of eq. (15), in the units of distance (TriDepth tuned 0.65 on the Euclidean one)"
    )
    distance: Distance = spec(
        "squared",
        doc="squared: ||f_i - f_j||^2 of eqs. (13)-(14) (paper); euclidean: ||f_i - f_j|| = sqrt(2 - 2 cos) (TriDepth)",
    )
    negative: Negative = spec("mean", doc="mean negative distance (paper) or hardest negative (TriDepth)")
    count_rule: CountRule = spec("greater_than_k", doc="|P+| > k and |P-| > k (paper) or >= k - 1 (TriDepth)")
    anchor_in_positives: bool = spec(False, doc="count the anchor itself as a positive (TriDepth)")
    out_of_image: OutOfImage = spec(
        "exclude", doc="window pixels outside the image: excluded, or zero-feature negatives (TriDepth)"
    )
    scale_weighting: ScaleWeighting = spec(
        "mean", doc="mean over feature levels (paper) or sum of L_s / 2^s (TriDepth)"
    )
    recompute: bool = spec(True, doc="recompute gathered windows in backward (memory O(k N C) instead of O(k^2 N C))")

    def validate(self) -> None:
        if self.kernel_size % 2 != 1:
            raise ConfigError(f"kernel_size: expected an odd int >= 3, got {self.kernel_size}")

    @classmethod
    def tridepth(cls, **overrides: object) -> TripletConfig:
        """The TriDepth-code variant of every switch."""
        values: dict[str, object] = dict(
            distance="euclidean",
            negative="hardest",
            count_rule="at_least_k_minus_1",
            anchor_in_positives=True,
            out_of_image="negative",
            scale_weighting="pow2",
        )
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]

    def loss_kwargs(self) -> dict[str, object]:
        """Keyword arguments of :func:`isolated_triplet_loss`."""
        return {
            "kernel_size": self.kernel_size,
            "margin": self.margin,
            "distance": self.distance,
            "negative": self.negative,
            "count_rule": self.count_rule,
            "anchor_in_positives": self.anchor_in_positives,
            "out_of_image": self.out_of_image,
            "recompute": self.recompute,
        }


SSIMWindow = Literal["box3", "gaussian11"]


TermName = Literal["photometric", "smoothness", "consistency", "triplet", "uncertainty"]


TERM_NAMES: tuple[str, ...] = ("photometric", "smoothness", "consistency", "triplet", "uncertainty")


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Term weights of eqs. (9) and (17) (paper values)."""

    photometric: float = spec(1.0, min=0.0, doc="weight of L_ph")
    smoothness: float = spec(1e-3, min=0.0, doc="lambda_sm of eq. (9) (further / 2^s per scale)")
    consistency: float = spec(1.0, min=0.0, doc="weight of L_consistency (1 in eq. (9))")
    triplet: float = spec(0.1, min=0.0, doc="lambda_tri of eq. (17)")
    uncertainty: float = spec(1.0, min=0.0, doc="lambda_u of eq. (17)")


#: The objective keys the single-frame teacher reads (automasked photometric + smoothness, eqs. (4)-(6));
#: the others (consistency, triplet, uncertainty) exist only in the student runs' objective.
TEACHER_OBJECTIVE_KEYS: tuple[str, ...] = (
    "terms",
    "weights.photometric",
    "weights.smoothness",
    "scales",
    "alpha",
    "ssim_window",
    "photometric_mask",
    "automask_noise",
    "smoothness_scale_decay",
    "padding_mode",
)


@dataclasses.dataclass(frozen=True)
class ObjectiveConfig:
    """Which terms the objective holds and how each is computed. Defaults: the UM-Depth student."""

    terms: tuple[TermName, ...] = spec(TERM_NAMES, doc="enabled terms; an ablation removes names here")
    weights: LossWeights = spec(default_factory=LossWeights, doc="term weights")
    scales: tuple[int, ...] = spec((0, 1, 2, 3), min=0, doc="decoder scales s (resolution / 2^s); S = len(scales)")
    alpha: float = spec(0.85, min=0.0, max=1.0, doc="SSIM weight of eq. (4)")
    ssim_window: SSIMWindow = spec(
        "box3", doc="box3: monodepth2's 3x3 box SSIM; gaussian11: kornia's (comparison only)"
    )
    photometric_mask: Literal["none", "automask", "consistency"] = spec(
        "consistency", doc="automask: single-frame teacher; consistency: (1 - M) of eq. (9) for the student"
    )
    automask_noise: float = spec(1e-5, min=0.0, doc="tie-break noise of the identity error (0: deterministic)")
    consistency_threshold: float = spec(1.0, min=0.0, doc="threshold of eq. (7)")
    consistency_teacher: Literal["scale0", "same_scale"] = spec(
        "scale0",
        doc="D_hat of eq. (8) at scale s: scale0 = the full-resolution teacher at every scale (the paper's one D_hat); "
        "same_scale = the teacher's scale-s depth upsampled as the student's (ManyDepth)",
    )
    smoothness_scale_decay: bool = spec(True, doc="weight the smoothness of scale s by 1 / 2^s (ManyDepth)")
    padding_mode: Literal["border", "zeros", "reflection"] = spec("border", doc="grid_sample padding of the warp")
    triplet: TripletConfig = spec(default_factory=TripletConfig, doc="isolated triplet loss switches")
    uncertainty_residual: Literal["gradient", "detached"] = spec(
        "gradient",
        doc="gradient: eq. (16)'s residual carries gradient, so L_u re-weights the photometric error on depth by "
        "1/sigma^2 (paper); detached: L_u trains only sigma^2",
    )

    def validate(self) -> None:
        if len(set(self.terms)) != len(self.terms):
            raise ConfigError(f"terms: duplicated names in {list(self.terms)}")
        if not self.terms:
            raise ConfigError("terms: expected at least one term, got none")
        if not self.scales or len(set(self.scales)) != len(self.scales):
            raise ConfigError(f"scales: expected distinct scale indices, got {list(self.scales)}")

    @classmethod
    def teacher(cls, **overrides: object) -> ObjectiveConfig:
        """The single-frame teacher: automasked photometric loss + smoothness (monodepth2/ManyDepth)."""
        values: dict[str, object] = dict(terms=("photometric", "smoothness"), photometric_mask="automask")
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]
