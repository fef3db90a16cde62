"""ManyDepth's matching cost volume at H/4 and its adaptive depth range (the student's eq. (1) input).

For every pixel p of the current frame and every depth hypothesis d_k (linear between the adaptive
min and max), the lookup frame's feature is sampled where the point ``d_k K^-1 p`` projects in the
lookup camera (``T_lookup_from_current``), and the cost is the mean absolute difference over feature
channels. A (pixel, hypothesis) pair is *observed* when the projection lands in front of the lookup
camera within ``m <= x <= w - m``, ``m <= y <= h - m`` (``m = edge_margin``, inclusive, pixel centres at
integers: ManyDepth's box, whose far side is one pixel wider than the near one) and the current pixel
lies in rows / columns ``m .. size - 1 - m`` (ManyDepth, ``m = 2``, drops these borders of both
frames, where the encoder's zero padding corrupts features). Unobserved costs are 0; the confidence
mask marks pixels observed under every hypothesis, and the cost volume is multiplied by it (as
ManyDepth does).
``D_cv`` (eq. (7)) is the hypothesis of lowest cost among the observed ones.

Everything here runs without gradient, as in ManyDepth (the whole matching sits in ``no_grad``): the
current frame's feature still receives gradient through the concatenation in the student's reduce
conv, the lookup frame's never. Hypotheses are processed in chunks stacked along the height axis of
one ``grid_sample`` call, so no ``(B, n, C, h, w)`` warped-feature volume is ever held at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from umdepth.geometry.camera import as_3x3, backproject, project
from umdepth.geometry.warp import inside_image, sample_at_pixels

__all__ = ["CostVolume", "depth_hypotheses", "matching_cost_volume", "AdaptiveDepthRange"]


@dataclass
class CostVolume:
    """A matching cost volume.

    Attributes:
        cost: (B, n, h, w) mean |f_current - f_lookup(warped)| per hypothesis, 0 where unobserved and
            at pixels without full observation (multiplied by ``confidence``).
        confidence: (B, 1, h, w) float 1 where every hypothesis was observed (0 for skipped items); the
            loss distils the pixels where it is 0 (M = 1 in :func:`umdepth.losses.consistency_mask`).
        lowest_cost_depth: (B, 1, h, w) D_cv, the observed hypothesis of minimal cost (eq. (7)).
        depth_bins: (n,) the hypotheses.
    """

    cost: Tensor
    confidence: Tensor
    lowest_cost_depth: Tensor
    depth_bins: Tensor


def depth_hypotheses(
    min_depth: float | Tensor, max_depth: float | Tensor, num: int, *, device: torch.device | None = None
) -> Tensor:
    """``num`` depths linear in depth from ``min_depth`` to ``max_depth`` (ManyDepth's default spacing)."""
    lo, hi = float(min_depth), float(max_depth)
    if num < 2:
        raise ValueError(f"num: expected >= 2 hypotheses, got {num}")
    if not 0 < lo < hi:
        raise ValueError(f"min_depth/max_depth: expected 0 < min < max, got {lo}, {hi}")
    return torch.linspace(lo, hi, num, device=device)


@torch.no_grad()
def matching_cost_volume(
    current: Tensor,
    lookup: Tensor,
    T_lookup_from_current: Tensor,
    K: Tensor,
    depth_bins: Tensor,
    *,
    edge_margin: float = 2.0,
    chunk: int = 16,
    skip: Tensor | None = None,
) -> CostVolume:
    """Build the L1 feature-matching cost volume (ManyDepth, used by eqs. (1) and (7)).

    Args:
        current: (B, C, h, w) features of the current frame I_t.
        lookup: (B, C, h, w) features of the lookup frame I_{t-1}.
        T_lookup_from_current: (B, 4, 4) pose mapping current-camera points into the lookup camera.
        K: (B, 3|4, 3|4) intrinsics *at the feature resolution* h x w.
        depth_bins: (n,) depth hypotheses.
        edge_margin: border pixels (of both frames) counted as unobserved; the lookup frame keeps
            ``edge_margin <= x <= w - edge_margin`` (ManyDepth's inclusive box).
        chunk: hypotheses warped per ``grid_sample`` call (memory ~ B * C * chunk * h * w).
        skip: optional (B,) bool: items whose cost volume is all zero (the "no pose" augmentation,
            ManyDepth's zero relative pose): cost 0, confidence 0.

    Returns:
        :class:`CostVolume`.
    """
    if current.dim() != 4 or lookup.shape != current.shape:
        raise ValueError(
            f"current/lookup: expected equal (B, C, h, w) shapes, got {tuple(current.shape)} and {tuple(lookup.shape)}"
        )
    if depth_bins.dim() != 1 or depth_bins.numel() < 2:
        raise ValueError(f"depth_bins: expected (n,) with n >= 2, got {tuple(depth_bins.shape)}")
    if chunk < 1:
        raise ValueError(f"chunk: expected >= 1, got {chunk}")
    b, _, h, w = current.shape
    if (
        T_lookup_from_current.dim() != 3
        or T_lookup_from_current.shape[0] != b
        or T_lookup_from_current.shape[-2:] != (4, 4)
    ):
        raise ValueError(f"T_lookup_from_current: expected ({b}, 4, 4), got {tuple(T_lookup_from_current.shape)}")
    n = depth_bins.numel()
    work = torch.float32 if current.dtype in (torch.float16, torch.bfloat16) else current.dtype
    cur, look = current.to(work), lookup.to(work)
    K3 = as_3x3(K, b, "K").to(work)
    rays = backproject(torch.ones(b, 1, h, w, dtype=work, device=current.device), torch.linalg.inv(K3))  # (B, 3, h, w)
    bins = depth_bins.to(device=current.device, dtype=work)
    T = T_lookup_from_current.to(work)
    m = edge_margin
    rows = torch.arange(h, device=current.device)
    cols = torch.arange(w, device=current.device)
    inner = (
        (rows[:, None] >= m) & (rows[:, None] <= h - 1 - m) & (cols[None, :] >= m) & (cols[None, :] <= w - 1 - m)
    ).view(1, 1, h, w)
    costs, valids = [], []
    for start in range(0, n, chunk):
        d = bins[start : start + chunk]
        k = d.numel()
        # hypotheses stacked along the height axis: points (B, 3, k*h, w)
        points = (rays.unsqueeze(2) * d.view(1, 1, k, 1, 1)).reshape(b, 3, k * h, w)
        pix, z = project(points, K3, T)  # (B, k*h, w, 2), (B, 1, k*h, w)
        warped = sample_at_pixels(look, pix, padding_mode="zeros")  # (B, C, k*h, w)
        valid = inside_image(pix, z, h, w, margin=m, far_margin=m - 1).view(b, k, h, w) & inner
        # in place on grid_sample's fresh output (no_grad): two (B, C, k*h, w) buffers fewer per chunk
        diff = warped.view(b, -1, k, h, w).sub_(cur.unsqueeze(2)).abs_().mean(dim=1)  # (B, k, h, w)
        costs.append(diff * valid)
        valids.append(valid)
    cost = torch.cat(costs, dim=1)
    valid = torch.cat(valids, dim=1)
    if skip is not None:
        if skip.shape != (b,):
            raise ValueError(f"skip: expected a ({b},) bool tensor, got {tuple(skip.shape)}")
        keep = (~skip.to(torch.bool, copy=False)).view(b, 1, 1, 1)
        valid = valid & keep
        cost = cost * keep
    confidence = valid.all(dim=1, keepdim=True)
    lowest = torch.where(valid, cost, torch.full_like(cost, float("inf"))).argmin(dim=1, keepdim=True)
    return CostVolume(
        cost=(cost * confidence).to(current.dtype),
        confidence=confidence.to(current.dtype),
        lowest_cost_depth=bins[lowest].to(current.dtype),
        depth_bins=bins,
    )


class AdaptiveDepthRange(nn.Module):
    """The cost volume's depth range, tracked from the teacher's depth by an EMA (ManyDepth).

    Buffers (saved in the state dict): ``min_depth``, ``max_depth`` (scalars) and ``frozen`` (bool).
    Each :meth:`update` takes the batch statistics of the teacher depth, widens them
    (``min * 0.9``, floored at ``floor``; ``max * 1.1``) and moves the tracked values by
    ``v <- momentum v + (1 - momentum) new``. :meth:`freeze` (called when the teacher freezes) makes
    later updates no-ops.

    Args:
        init_min, init_max: starting range (ManyDepth: 0.1, 10).
        momentum: EMA momentum (0.99).
        min_scale, max_scale: widening factors (0.9, 1.1).
        floor: lower bound of the widened minimum (ManyDepth: the network's min_depth, 0.1).
        reduction: ``"mean_of_images"`` (ManyDepth: per-image min / max, averaged over the batch)
            or ``"batch"`` (min / max over the whole batch).
    """

    def __init__(
        self,
        init_min: float = 0.1,
        init_max: float = 10.0,
        *,
        momentum: float = 0.99,
        min_scale: float = 0.9,
        max_scale: float = 1.1,
        floor: float = 0.1,
        reduction: str = "mean_of_images",
    ) -> None:
        super().__init__()
        if not 0 < init_min < init_max:
            raise ValueError(f"init_min/init_max: expected 0 < min < max, got {init_min}, {init_max}")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum: expected in [0, 1), got {momentum}")
        if reduction not in ("mean_of_images", "batch"):
            raise ValueError(f"reduction: expected 'mean_of_images' or 'batch', got {reduction!r}")
        self.momentum = float(momentum)
        self.min_scale = float(min_scale)
        self.max_scale = float(max_scale)
        self.floor = float(floor)
        self.reduction = reduction
        self.register_buffer("min_depth", torch.tensor(float(init_min)))
        self.register_buffer("max_depth", torch.tensor(float(init_max)))
        self.register_buffer("frozen", torch.tensor(False))

    @property
    def is_frozen(self) -> bool:
        return bool(self.frozen.item())

    @torch.no_grad()
    def update(self, teacher_depth: Tensor) -> None:
        """One EMA step from the teacher's full-resolution depth (B, 1, H, W); no-op when frozen."""
        if teacher_depth.dim() != 4 or teacher_depth.shape[1] != 1:
            raise ValueError(f"teacher_depth: expected (B, 1, H, W), got {tuple(teacher_depth.shape)}")
        if self.is_frozen:
            return
        lo, hi = self._widened_statistics(teacher_depth)
        a = self.momentum
        self.min_depth.mul_(a).add_((1 - a) * lo.to(self.min_depth.dtype))
        self.max_depth.mul_(a).add_((1 - a) * hi.to(self.max_depth.dtype))

    def _widened_statistics(self, teacher_depth: Tensor) -> tuple[Tensor, Tensor]:
        """The batch statistic of :meth:`update`: (min x min_scale floored, max x max_scale)."""
        d = teacher_depth.detach().float().flatten(1)
        if not torch.isfinite(d).all():
            raise ValueError("teacher_depth: contains NaN or inf; the depth range would be corrupted")
        if self.reduction == "mean_of_images":
            lo, hi = d.min(dim=1).values.mean(), d.max(dim=1).values.mean()
        else:
            lo, hi = d.min(), d.max()
        lo = torch.clamp(lo * self.min_scale, min=self.floor)
        hi = hi * self.max_scale
        return lo, hi

    @torch.no_grad()
    def calibrate(self, teacher_depth: Tensor) -> None:
        """Set the range to the statistic of :meth:`update` over ``teacher_depth`` at once (no EMA).

        The EMA's fixed point for a teacher that no longer changes: used when a student starts from a
        trained teacher (docs/decisions.md, "Adaptive depth range"), so that a teacher frozen from the
        first step does not leave the range at its (0.1, 10) start. Works when frozen too (it is the
        value the freeze then keeps).

        Args:
            teacher_depth: (N, 1, H, W) the teacher's depth on N training images.
        """
        if teacher_depth.dim() != 4 or teacher_depth.shape[1] != 1:
            raise ValueError(f"teacher_depth: expected (N, 1, H, W), got {tuple(teacher_depth.shape)}")
        lo, hi = self._widened_statistics(teacher_depth)
        if not lo < hi:  # an EMA step may pass through such a batch; a range set at once may not
            raise ValueError(
                f"teacher_depth: the widened range ({float(lo):.4g}, {float(hi):.4g}) is empty "
                "(constant depth below the floor?)"
            )
        self.min_depth.fill_(float(lo))
        self.max_depth.fill_(float(hi))

    def freeze(self) -> None:
        """Stop tracking (the teacher froze); the buffers keep their last values."""
        self.frozen.fill_(True)

    def hypotheses(self, num: int) -> Tensor:
        """(num,) linear depth hypotheses over the tracked range."""
        return depth_hypotheses(self.min_depth, self.max_depth, num, device=self.min_depth.device)
