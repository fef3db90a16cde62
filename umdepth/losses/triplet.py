r"""Isolated triplet loss on motion-mask boundaries (eqs. (13)-(15)).

.. math::

    D_i^{\pm} = \frac{1}{|P_i^{\pm}|} \sum_{j \in P_i^{\pm}} \lVert \hat f_i - \hat f_j \rVert_2^2, \qquad
    L_{tri} = \frac{1}{|\Gamma|} \sum_{i \in \Gamma} \bigl(D_i^+ + [m_0 - D_i^-]_+\bigr)

For every pixel ``i`` (the anchor) of a feature map, the ``k x k`` window around it is split by the binary
motion mask ``M_flow`` (eq. (12)): ``P+`` = window pixels with the anchor's label, ``P-`` = the others.
``f_hat`` are the ``l2``-normalised features. Only *boundary* anchors ``Gamma`` (enough pixels on both sides)
contribute; an empty ``Gamma`` gives exactly 0 (with a graph, so ``backward`` works), never NaN.

The paper's text and TriDepth's code (chen2023self) differ; every difference is a switch (defaults = paper):

============================  ==============================  =====================================
switch                        paper text (default)            TriDepth code
============================  ==============================  =====================================
``distance``                  ``"squared"`` ``||.||^2``       ``"euclidean"`` ``sqrt(2 - 2 cos)``
``negative``                  ``"mean"`` over ``P-``          ``"hardest"`` (minimum) negative
``count_rule``                ``"greater_than_k"``            ``"at_least_k_minus_1"``
``anchor_in_positives``       False (neighbours only)         True (adds a zero distance)
``out_of_image``              ``"exclude"``                   ``"negative"`` (zero feature, counts in P-)
``scale_weighting``           ``"mean"`` over scales          ``"pow2"``: sum of ``L_s / 2^s``
============================  ==============================  =====================================

The margin ``m0 = 0.65`` is TriDepth's, tuned on its Euclidean distance; the paper keeps it and squares the
distance (eqs. (13)-(14)), so for unit features the hinge is active while ``D- < 0.65`` in squared units, i.e.
up to a Euclidean distance of 0.806 instead of 0.65: active at many more anchors
(:func:`triplet_hinge_stats` counts them). The default is the paper's squared distance.

Memory: the boundary set is found with box sums of the label map (no features involved); distances are
computed only at the ``N`` anchors, one window row (``k`` offsets) at a time, each row under activation
checkpointing (``recompute=True``), so the peak extra memory is ``O(k N C)`` instead of the ``k^2 B C H W`` of an
``unfold`` implementation (or ``k^2 N C`` without recomputation).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from umdepth.config.objective import CountRule, Distance, Negative, OutOfImage, ScaleWeighting, TripletConfig

__all__ = [
    "TripletConfig",
    "TripletHingeStats",
    "boundary_anchors",
    "isolated_triplet_loss",
    "multiscale_triplet_loss",
    "triplet_hinge_stats",
]


def _labels_at(mask: Tensor, size: tuple[int, int]) -> Tensor:
    if mask.ndim != 4 or mask.shape[1] != 1:
        raise ValueError(f"isolated_triplet_loss: motion_mask: expected shape (B, 1, H, W), got {tuple(mask.shape)}")
    lab = mask.detach().to(torch.float32)
    if lab.shape[-2:] != size:
        # nearest keeps the labels binary (TriDepth resizes its segmentation the same way)
        lab = F.interpolate(lab, size=size, mode="nearest")
    return (lab > 0.5).to(torch.float32)


@torch.no_grad()
def boundary_anchors(
    labels: Tensor,
    *,
    kernel_size: int = 5,
    count_rule: CountRule = "greater_than_k",
    anchor_in_positives: bool = False,
    out_of_image: OutOfImage = "exclude",
) -> tuple[Tensor, Tensor, Tensor]:
    """The boundary-anchor set ``Gamma`` of eq. (15) and the window counts ``|P+|``, ``|P-|``.

    Args:
        labels: ``(B, 1, h, w)`` float ``{0, 1}`` motion labels at the feature resolution.
        kernel_size: ``k``.
        count_rule: ``"greater_than_k"`` (paper: ``|P+| > k and |P-| > k``) or ``"at_least_k_minus_1"``.
        anchor_in_positives: count the anchor in ``P+``.
        out_of_image: ``"negative"`` counts window pixels outside the image in ``P-``.

    Returns:
        ``(gamma (B, 1, h, w) bool, n_pos (B, 1, h, w), n_neg (B, 1, h, w))``.
    """
    k = kernel_size
    r = k // 2
    area = float(k * k)
    # box sums with zero padding: pixels inside the window and moving pixels inside it
    inside = F.avg_pool2d(torch.ones_like(labels), k, stride=1, padding=r, count_include_pad=True) * area
    moving = F.avg_pool2d(labels, k, stride=1, padding=r, count_include_pad=True) * area
    inside, moving = inside.round(), moving.round()
    same = torch.where(labels > 0.5, moving, inside - moving)  # includes the anchor
    n_pos = same if anchor_in_positives else same - 1.0
    n_neg = inside - same
    if out_of_image == "negative":
        n_neg = n_neg + (area - inside)
    if count_rule == "greater_than_k":
        gamma = (n_pos > k) & (n_neg > k)
    elif count_rule == "at_least_k_minus_1":
        gamma = (n_pos >= k - 1) & (n_neg >= k - 1)
    else:
        raise ValueError(
            f"boundary_anchors: count_rule: expected greater_than_k or at_least_k_minus_1, got {count_rule!r}"
        )
    return gamma, n_pos, n_neg


def _sq_distances(table: Tensor, anchor: Tensor, index: Tensor) -> Tensor:
    # gather the neighbours (N, m, C) at m window offsets -> (N, m) squared distances to the anchors
    n, m = index.shape
    neigh = table.index_select(0, index.reshape(-1)).reshape(n, m, -1)
    return (neigh - anchor.unsqueeze(1)).square().sum(dim=2)


def _safe_sqrt(x: Tensor) -> Tensor:
    # sqrt with a zero (not infinite) gradient at 0: coinciding features give distance exactly 0
    pos = x > 1e-12
    return torch.where(pos, x.clamp(min=1e-12).sqrt(), torch.zeros_like(x))


def _anchor_distances(
    features: Tensor,
    motion_mask: Tensor,
    *,
    kernel_size: int,
    distance: Distance,
    negative: Negative,
    count_rule: CountRule,
    anchor_in_positives: bool,
    out_of_image: OutOfImage,
    recompute: bool,
) -> tuple[Tensor, Tensor] | None:
    """``(D+, D-)`` of eqs. (13)-(14) at each boundary anchor, ``(N,)`` each; None when ``Gamma`` is empty."""
    if not isinstance(features, Tensor) or features.ndim != 4:
        shape = tuple(features.shape) if isinstance(features, Tensor) else type(features).__name__
        raise ValueError(f"isolated_triplet_loss: features: expected shape (B, C, h, w), got {shape}")
    if kernel_size < 3 or kernel_size % 2 != 1:
        raise ValueError(f"isolated_triplet_loss: kernel_size: expected an odd int >= 3, got {kernel_size}")
    if (
        distance not in ("squared", "euclidean")
        or negative not in ("mean", "hardest")
        or out_of_image not in ("exclude", "negative")
    ):
        raise ValueError(
            f"isolated_triplet_loss: distance/negative/out_of_image: got {distance!r}/{negative!r}/{out_of_image!r}; "
            "expected squared|euclidean, mean|hardest, exclude|negative"
        )
    b, c, h, w = features.shape
    if not isinstance(motion_mask, Tensor):
        raise TypeError(
            f"isolated_triplet_loss: motion_mask: expected a torch.Tensor, got {type(motion_mask).__name__}"
        )
    if motion_mask.shape[0] != b:
        raise ValueError(f"isolated_triplet_loss: motion_mask batch {motion_mask.shape[0]} != features batch {b}")
    labels = _labels_at(motion_mask, (h, w))
    gamma, _, _ = boundary_anchors(
        labels,
        kernel_size=kernel_size,
        count_rule=count_rule,
        anchor_in_positives=anchor_in_positives,
        out_of_image=out_of_image,
    )
    where = gamma[:, 0].nonzero(as_tuple=False)  # (N, 3): batch, row, col
    if where.shape[0] == 0:
        return None

    r = kernel_size // 2
    hp, wp = h + 2 * r, w + 2 * r
    # one channels-last padded copy of the unit features: rows of this table are gathered per window row
    # distances in >= float32: bf16 features would quantise 2 - 2 cos to ~1e-2 near the margin
    # = F.normalize(dim=1) (x / max(||x||, 1e-12)) written out: 2.8x faster fwd+bwd at 4x16x32x96 on CPU
    f32 = features.to(torch.promote_types(features.dtype, torch.float32))
    unit = f32 / f32.square().sum(1, keepdim=True).sqrt().clamp_min(1e-12)
    table = F.pad(unit, (r, r, r, r)).permute(0, 2, 3, 1).reshape(b * hp * wp, c)
    lab_table = F.pad(labels, (r, r, r, r), value=-1.0).reshape(-1)  # -1 = outside the image
    centre = where[:, 0] * (hp * wp) + (where[:, 1] + r) * wp + (where[:, 2] + r)  # (N,)
    anchor = table.index_select(0, centre)  # (N, C)
    anchor_label = lab_table[centre]

    k = kernel_size
    dy, dx = torch.meshgrid(torch.arange(-r, r + 1), torch.arange(-r, r + 1), indexing="ij")
    offsets = (dy * wp + dx).reshape(-1).to(centre.device)  # (k^2,), row-major window order
    index = centre.unsqueeze(1) + offsets  # (N, k^2)
    lab = lab_table[index]
    inside = lab >= 0
    pos_b = (lab == anchor_label.unsqueeze(1)) & inside
    if not anchor_in_positives:
        pos_b[:, (k * k) // 2] = False
    neg_b = lab != anchor_label.unsqueeze(1)
    if out_of_image == "exclude":
        neg_b = neg_b & inside
    if recompute and torch.is_grad_enabled() and features.requires_grad:
        # one window row per checkpoint: only (N, k, C) gathered features are alive at a time, in both passes
        rows = [
            checkpoint(_sq_distances, table, anchor, index[:, i * k : (i + 1) * k], use_reentrant=False)
            for i in range(k)
        ]
        d2 = torch.cat(rows, dim=1)
    else:
        d2 = _sq_distances(table, anchor, index)  # (N, k^2); the centre column is exactly 0
    d = d2 if distance == "squared" else _safe_sqrt(d2)
    pos_m = pos_b.to(d.dtype)
    d_pos = (d * pos_m).sum(1) / pos_m.sum(1)  # |P+| > 0 on Gamma by construction
    if negative == "mean":
        neg_m = neg_b.to(d.dtype)
        d_neg = (d * neg_m).sum(1) / neg_m.sum(1)
    else:
        d_neg = torch.where(neg_b, d, torch.full_like(d, float("inf"))).min(dim=1).values
    return d_pos, d_neg


def isolated_triplet_loss(
    features: Tensor,
    motion_mask: Tensor,
    *,
    kernel_size: int = 5,
    margin: float = 0.65,
    distance: Distance = "squared",
    negative: Negative = "mean",
    count_rule: CountRule = "greater_than_k",
    anchor_in_positives: bool = False,
    out_of_image: OutOfImage = "exclude",
    recompute: bool = True,
) -> Tensor:
    """Isolated triplet loss of eq. (15) at one feature level, with ``D+`` / ``D-`` of eqs. (13)-(14).

    Args:
        features: ``(B, C, h, w)`` depth-decoder features (normalised here along ``C``).
        motion_mask: ``(B, 1, H, W)`` bool/float ``M_flow`` (1 = moving); resized (nearest) to ``(h, w)``.
        kernel_size: ``k`` (odd).
        margin: ``m0``.
        distance: ``"squared"`` (eqs. (13)-(14)) or ``"euclidean"`` (TriDepth; its square root).
        negative: ``"mean"`` (eq. (14)) or ``"hardest"`` (TriDepth).
        count_rule: see :func:`boundary_anchors`.
        anchor_in_positives: count the anchor (distance 0) in ``P+``.
        out_of_image: ``"exclude"`` or ``"negative"`` (zero feature, so squared distance 1 to a unit anchor).
        recompute: checkpoint each window row's gather (saves memory, costs one more gather in backward).

    Returns:
        Scalar; exactly 0 when no pixel is a boundary anchor.
    """
    terms = _anchor_distances(
        features,
        motion_mask,
        kernel_size=kernel_size,
        distance=distance,
        negative=negative,
        count_rule=count_rule,
        anchor_in_positives=anchor_in_positives,
        out_of_image=out_of_image,
        recompute=recompute,
    )
    if terms is None:
        return features.reshape(-1)[:0].sum()  # exactly 0, connected to the graph
    d_pos, d_neg = terms
    return (d_pos + F.relu(margin - d_neg)).mean()


@dataclasses.dataclass(frozen=True)
class TripletHingeStats:
    """How often the hinge ``[m0 - D-]_+`` of eq. (15) is active at one feature level.

    Attributes:
        anchors: ``|Gamma|``.
        active: anchors with ``D- < m0`` (the hinge pushes their negatives apart).
        active_fraction: ``active / anchors`` (0 when there is no anchor).
        loss: the loss value, as :func:`isolated_triplet_loss` (no graph).
    """

    anchors: int
    active: int
    active_fraction: float
    loss: Tensor


@torch.no_grad()
def triplet_hinge_stats(
    features: Tensor, motion_mask: Tensor, *, margin: float = 0.65, **kwargs: object
) -> TripletHingeStats:
    """:class:`TripletHingeStats` of :func:`isolated_triplet_loss` called with the same arguments."""
    opts: dict[str, object] = dict(
        kernel_size=5,
        distance="squared",
        negative="mean",
        count_rule="greater_than_k",
        anchor_in_positives=False,
        out_of_image="exclude",
    )
    opts.update(kwargs)
    opts["recompute"] = False  # no graph here
    terms = _anchor_distances(features, motion_mask, **opts)  # type: ignore[arg-type]
    if terms is None:
        return TripletHingeStats(anchors=0, active=0, active_fraction=0.0, loss=features.new_zeros(()))
    d_pos, d_neg = terms
    active = int((d_neg < margin).sum())
    loss = (d_pos + F.relu(margin - d_neg)).mean()
    return TripletHingeStats(
        anchors=int(d_neg.numel()), active=active, active_fraction=active / d_neg.numel(), loss=loss
    )


def multiscale_triplet_loss(
    features: Mapping[int, Tensor],
    motion_mask: Tensor,
    *,
    scale_weighting: ScaleWeighting = "mean",
    **kwargs: object,
) -> Tensor:
    """``L_tri`` over several decoder levels.

    Args:
        features: scale ``s`` -> ``(B, C_s, H / 2^s, W / 2^s)`` features (TriDepth: levels 1-3).
        motion_mask: ``(B, 1, H, W)`` ``M_flow`` at full resolution.
        scale_weighting: ``"mean"``: average over the given levels (eq. (17)'s ``1/S``); ``"pow2"``:
            ``sum_s L_s / 2^s`` (TriDepth).
        **kwargs: passed to :func:`isolated_triplet_loss`.

    Returns:
        Scalar.
    """
    if len(features) == 0:
        raise ValueError("multiscale_triplet_loss: features: expected at least one level, got none")
    if scale_weighting not in ("mean", "pow2"):
        raise ValueError(f"multiscale_triplet_loss: scale_weighting: expected mean or pow2, got {scale_weighting!r}")
    losses = {s: isolated_triplet_loss(f, motion_mask, **kwargs) for s, f in sorted(features.items())}  # type: ignore[arg-type]
    if scale_weighting == "mean":
        return torch.stack(list(losses.values())).mean()
    return torch.stack([loss / (2.0**s) for s, loss in losses.items()]).sum()
