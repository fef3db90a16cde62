r"""The training objective (eqs. (9) and (17)) assembled from named terms chosen at build time.

.. math::

    L_{total} = \frac{1}{S} \sum_{s=0}^{S-1} \bigl(L_{self,s} + \lambda_u L_{u,s} + \lambda_{tri} L_{tri,s}\bigr),
    \qquad L_{self,s} = (1 - M) L_{ph,s} + L_{consistency,s} + \frac{\lambda_{sm}}{2^s} L_{sm,s}

Terms and their scale aggregation (docs/decisions.md, losses section):

- ``photometric`` (eqs. (4)-(5), (9)): per scale, the depth is upsampled (as disparity, bilinear) to full
  resolution, every source is warped (eq. (3)) and ``min_s pe`` is averaged with pixel weights: the automask
  (single-frame teacher, ``photometric_mask="automask"``), ``1 - M`` normalised by its sum (multi-frame
  student, ``"consistency"``) or none; then the mean over scales.
- ``smoothness`` (eq. (6)): at each scale's own resolution, weighted ``1 / 2^s`` (ManyDepth), mean over scales;
  ``lambda_sm = 1e-3`` is the term weight.
- ``consistency`` (eq. (8)): ``mean(M |D_s - D_hat|)`` per scale at full resolution, mean over scales; ``D_hat`` is
  the full-resolution teacher at every scale (``consistency_teacher="scale0"``, the paper's single ``D_hat``) or the
  teacher's own scale-``s`` depth upsampled like ``D_s`` (``"same_scale"``, ManyDepth); ``M`` is
  computed once from the scale-0 teacher depth, the cost volume's confidence and the augmentation flags
  (ManyDepth).
- ``triplet`` (eq. (15)): over the decoder levels given in ``ObjectiveInputs.triplet_features``, aggregated
  by ``TripletConfig.scale_weighting`` (paper: mean over levels).
- ``uncertainty`` (eq. (16)): per scale with a log-variance map, upsampled (bilinear) to full resolution, the
  residual being that scale's photometric residual (with gradient unless ``uncertainty_residual`` is
  ``detached``); mean over those scales.

``total = sum_k weight_k * term_k``; the returned dict holds each enabled term's *unweighted* value and, next to
them, detached statistics named ``<term>/<statistic>`` that never enter the total (``uncertainty/log_var_mean``,
``_std``, ``_min``, ``_max``: ``log sigma^2`` over the full-resolution maps of every scale, to watch the variance
against its floor). A term left out of ``ObjectiveConfig.terms`` is never computed (nor are the warps if no
enabled term needs them).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor

from umdepth.config.objective import TERM_NAMES, LossWeights, ObjectiveConfig
from umdepth.geometry.warp import warp_image
from umdepth.losses.consistency import consistency_loss, consistency_mask
from umdepth.losses.photometric import PhotometricResult, SSIMStats, identity_errors, photometric_loss, ssim_stats
from umdepth.losses.smoothness import smoothness_loss
from umdepth.losses.triplet import multiscale_triplet_loss
from umdepth.losses.uncertainty import uncertainty_loss

__all__ = [
    "TERM_NAMES",
    "UNCERTAINTY_STATISTICS",
    "LossWeights",
    "ObjectiveConfig",
    "ObjectiveInputs",
    "Objective",
    "build_objective",
]

# logged next to the terms when ``uncertainty`` is enabled, never summed into the total
UNCERTAINTY_STATISTICS: tuple[str, ...] = tuple(f"uncertainty/log_var_{k}" for k in ("mean", "std", "min", "max"))


@dataclasses.dataclass
class ObjectiveInputs:
    """Everything the objective may read; only what the enabled terms need must be given.

    Attributes:
        target: ``(B, 3, H, W)`` target image ``I_t`` at full resolution.
        sources: frame id -> ``(B, 3, H, W)`` source image ``I_s`` (full resolution).
        poses: frame id -> ``(B, 4, 4)`` ``T_{t->s}`` mapping target-camera points into source ``s``.
        K: ``(B, 4, 4)`` full-resolution intrinsics; ``inv_K`` its inverse.
        depth: scale ``s`` -> ``(B, 1, H/2^s, W/2^s)`` predicted depth ``D_t``.
        disp: scale -> disparity for the smoothness term (default ``1 / depth``; monodepth2 smooths the
            sigmoid output instead).
        colour: scale -> ``I_t`` at that scale for the smoothness term (default: area-resized ``target``).
        teacher_depth: ``(B, 1, H, W)`` teacher depth ``D_hat``, or scale -> ``(B, 1, H/2^s, W/2^s)`` the
            teacher's depth per scale (needed by ``consistency_teacher="same_scale"``); scale 0 gives ``M``.
        cost_volume_depth: ``(B, 1, h, w)`` arg-min depth of the cost volume ``D_cv``.
        augmented: ``(B,)`` bool, items with static-camera / zero-pose augmentation (``M = 1``).
        cost_volume_confidence: ``(B, 1, h, w)`` the cost volume's confidence (1 = every hypothesis
            observed); 0 gives ``M = 1`` (ManyDepth). None: every pixel confident.
        consistency_mask: a precomputed ``M`` ``(B, 1, H, W)`` (overrides the three inputs above).
        motion_mask: ``(B, 1, H, W)`` ``M_flow`` (1 = moving).
        triplet_features: scale -> ``(B, C, H/2^s, W/2^s)`` decoder features for the triplet loss.
        log_variance: scale -> ``(B, 1, h, w)`` predicted ``s = log sigma^2``.
    """

    target: Tensor
    sources: Mapping[int, Tensor] = dataclasses.field(default_factory=dict)
    poses: Mapping[int, Tensor] = dataclasses.field(default_factory=dict)
    K: Tensor | None = None
    inv_K: Tensor | None = None
    depth: Mapping[int, Tensor] = dataclasses.field(default_factory=dict)
    disp: Mapping[int, Tensor] | None = None
    colour: Mapping[int, Tensor] | None = None
    teacher_depth: Tensor | Mapping[int, Tensor] | None = None
    cost_volume_depth: Tensor | None = None
    augmented: Tensor | None = None
    cost_volume_confidence: Tensor | None = None
    consistency_mask: Tensor | None = None
    motion_mask: Tensor | None = None
    triplet_features: Mapping[int, Tensor] | None = None
    log_variance: Mapping[int, Tensor] | None = None


def _full_resolution(depth: Tensor, size: torch.Size) -> Tensor:
    """``depth`` at ``size``, upsampled as disparity (bilinear), as monodepth2/ManyDepth do before converting."""
    if depth.shape[-2:] == size:
        return depth
    return 1.0 / F.interpolate(1.0 / depth, size=size, mode="bilinear", align_corners=False)


class _Context:
    """Per-call cache of the pieces several terms share (warps, ``M``); computed on first use only."""

    def __init__(self, cfg: ObjectiveConfig, inputs: ObjectiveInputs, generator: torch.Generator | None) -> None:
        self.cfg, self.x, self.generator = cfg, inputs, generator
        self._full_depth: dict[int, Tensor] = {}
        self._photometric: dict[int, PhotometricResult] = {}
        self._mask: Tensor | None = None
        self._target_stats: SSIMStats | None = None
        self._identity_errors: dict[str, list[Tensor]] = {}  # term -> pe(I_s, I_t) per source (automask)
        self.statistics: dict[str, Tensor] = {}  # "<term>/<name>" -> detached scalar, logged but never summed

    def need(self, term: str, field: str) -> object:
        value = getattr(self.x, field)
        if value is None or (isinstance(value, Mapping) and len(value) == 0):
            raise ValueError(f"objective: term {term!r} needs ObjectiveInputs.{field}, which is missing")
        return value

    def depth_at(self, term: str, s: int) -> Tensor:
        depth = self.need(term, "depth")
        assert isinstance(depth, Mapping)
        if s not in depth:
            raise ValueError(
                f"objective: term {term!r} needs ObjectiveInputs.depth[{s}] (scales {list(self.cfg.scales)})"
            )
        return depth[s]

    def full_depth(self, term: str, s: int) -> Tensor:
        if s not in self._full_depth:
            self._full_depth[s] = _full_resolution(self.depth_at(term, s), self.x.target.shape[-2:])
        return self._full_depth[s]

    def teacher_depth(self, term: str, s: int) -> Tensor:
        td = self.need(term, "teacher_depth")
        if isinstance(td, Mapping):
            if s not in td:
                raise ValueError(f"objective: term {term!r} needs ObjectiveInputs.teacher_depth[{s}]")
            return td[s]
        assert isinstance(td, Tensor)
        if s != 0:
            raise ValueError(
                f"objective: term {term!r} with consistency_teacher 'same_scale' needs "
                "ObjectiveInputs.teacher_depth as scale -> depth, got one map"
            )
        return td

    def consistency_target(self, s: int) -> Tensor:
        """``D_hat`` that scale ``s`` of eq. (8) is compared with, at full resolution."""
        teacher = self.teacher_depth("consistency", s if self.cfg.consistency_teacher == "same_scale" else 0)
        return _full_resolution(teacher, self.x.target.shape[-2:])

    def mask(self, term: str) -> Tensor:
        if self._mask is None:
            if self.x.consistency_mask is not None:
                self._mask = self.x.consistency_mask
            else:
                d_cv = self.need(term, "cost_volume_depth")
                assert isinstance(d_cv, Tensor)
                self._mask = consistency_mask(
                    d_cv,
                    self.teacher_depth(term, 0),
                    self.x.augmented,
                    confidence=self.x.cost_volume_confidence,
                    threshold=self.cfg.consistency_threshold,
                )
        return self._mask

    def photometric(self, term: str, s: int) -> PhotometricResult:
        if s not in self._photometric:
            cfg, x = self.cfg, self.x
            sources = self.need(term, "sources")
            poses = self.need(term, "poses")
            K, inv_K = self.need(term, "K"), self.need(term, "inv_K")
            assert isinstance(sources, Mapping) and isinstance(poses, Mapping)
            ids = sorted(sources)
            missing = [f for f in ids if f not in poses]
            if missing:
                raise ValueError(f"objective: term {term!r} needs ObjectiveInputs.poses for frames {missing}")
            depth = self.full_depth(term, s)
            warped = [warp_image(sources[f], depth, K, inv_K, poses[f], padding_mode=cfg.padding_mode)[0] for f in ids]  # type: ignore[arg-type]
            if self._target_stats is None and cfg.ssim_window == "box3":
                # the full-resolution target is compared at every scale and source: filter it once
                with torch.no_grad():
                    self._target_stats = ssim_stats(x.target.detach())
            weight = None
            if cfg.photometric_mask == "consistency":
                weight = 1.0 - self.mask(term)
            identity_sources = [sources[f] for f in ids] if cfg.photometric_mask == "automask" else None
            if identity_sources is not None and term not in self._identity_errors:
                # the same at every scale: once per step, not per scale
                self._identity_errors[term] = identity_errors(
                    identity_sources,
                    x.target,
                    alpha=cfg.alpha,
                    ssim_window=cfg.ssim_window,
                    target_stats=self._target_stats,
                )
            self._photometric[s] = photometric_loss(
                warped,
                x.target,
                identity_sources=identity_sources,
                identity=self._identity_errors.get(term),
                weight=weight,
                alpha=cfg.alpha,
                ssim_window=cfg.ssim_window,
                noise_std=cfg.automask_noise,
                generator=self.generator,
                target_stats=self._target_stats,
            )
        return self._photometric[s]


def _mean(values: list[Tensor]) -> Tensor:
    return torch.stack(values).mean()


def _photometric(ctx: _Context) -> Tensor:
    return _mean([ctx.photometric("photometric", s).loss for s in ctx.cfg.scales])


def _smoothness(ctx: _Context) -> Tensor:
    x, out = ctx.x, []
    for s in ctx.cfg.scales:
        disp = x.disp[s] if x.disp is not None and s in x.disp else 1.0 / ctx.depth_at("smoothness", s)
        if x.colour is not None and s in x.colour:
            colour = x.colour[s]
        elif disp.shape[-2:] == x.target.shape[-2:]:
            colour = x.target
        else:
            colour = F.interpolate(x.target, size=disp.shape[-2:], mode="area")
        loss = smoothness_loss(disp, colour)
        out.append(loss / (2.0**s) if ctx.cfg.smoothness_scale_decay else loss)
    return _mean(out)


def _consistency(ctx: _Context) -> Tensor:
    m = ctx.mask("consistency")
    return _mean(
        [consistency_loss(ctx.full_depth("consistency", s), ctx.consistency_target(s), m) for s in ctx.cfg.scales]
    )


def _triplet(ctx: _Context) -> Tensor:
    feats = ctx.need("triplet", "triplet_features")
    mask = ctx.need("triplet", "motion_mask")
    assert isinstance(feats, Mapping) and isinstance(mask, Tensor)
    t = ctx.cfg.triplet
    return multiscale_triplet_loss(feats, mask, scale_weighting=t.scale_weighting, **t.loss_kwargs())


def _uncertainty(ctx: _Context) -> Tensor:
    log_var = ctx.need("uncertainty", "log_variance")
    assert isinstance(log_var, Mapping)
    scales = [s for s in ctx.cfg.scales if s in log_var]
    if not scales:
        raise ValueError(
            "objective: term 'uncertainty' needs ObjectiveInputs.log_variance at one of scales "
            f"{list(ctx.cfg.scales)}, got {sorted(log_var)}"
        )
    losses, maps = [], []
    gradient = ctx.cfg.uncertainty_residual == "gradient"
    for s in scales:
        residual = ctx.photometric("uncertainty", s).residual
        lv = log_var[s]
        if lv.shape[-2:] != residual.shape[-2:]:
            lv = F.interpolate(lv, size=residual.shape[-2:], mode="bilinear", align_corners=False)
        losses.append(uncertainty_loss(residual, lv, residual_gradient=gradient))
        maps.append(lv.detach().float().flatten())
    with torch.no_grad():
        every = torch.cat(maps)
        stats = (every.mean(), every.std(correction=0), every.min(), every.max())
        ctx.statistics.update(zip(UNCERTAINTY_STATISTICS, stats))
    return _mean(losses)


_TERM_FUNCTIONS: dict[str, Callable[[_Context], Tensor]] = {
    "photometric": _photometric,
    "smoothness": _smoothness,
    "consistency": _consistency,
    "triplet": _triplet,
    "uncertainty": _uncertainty,
}


class Objective:
    """Callable objective of eqs. (9) and (17) holding only the enabled terms (see module docstring).

    Stateless between calls.
    """

    def __init__(self, config: ObjectiveConfig) -> None:
        config.validate()  # a config built directly (not through from_dict) is checked here
        self.config = config
        self.terms: tuple[tuple[str, float, Callable[[_Context], Tensor]], ...] = tuple(
            (name, float(getattr(config.weights, name)), _TERM_FUNCTIONS[name]) for name in config.terms
        )

    def __call__(
        self, inputs: ObjectiveInputs, *, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Evaluate the enabled terms.

        Args:
            inputs: network outputs and batch tensors (:class:`ObjectiveInputs`).
            generator: random generator of the automasking noise (reproducible runs).

        Returns:
            ``(total, terms)``: ``total = sum(weight * value)`` (scalar with graph); ``terms`` maps each enabled
            term name to its unweighted scalar value, then the detached ``<term>/<statistic>`` entries (not
            in ``total``; see the module docstring).
        """
        ctx = _Context(self.config, inputs, generator)
        values: dict[str, Tensor] = {}
        total: Tensor | None = None
        for name, weight, fn in self.terms:
            value = fn(ctx)
            values[name] = value
            # sum in at least float32 (terms computed under bf16 autocast are promoted; float64 stays)
            contribution = value.to(torch.promote_types(value.dtype, torch.float32)) * weight
            total = contribution if total is None else total + contribution
        assert total is not None  # ObjectiveConfig.validate forbids an empty term list
        values.update(ctx.statistics)
        return total, values


def build_objective(config: ObjectiveConfig | None = None) -> Objective:
    """The objective of ``config`` (default: the UM-Depth student, all five terms)."""
    return Objective(config or ObjectiveConfig())
