"""Frozen optical-flow teachers (training only): DIS (default), RPKNet (ptlflow), oracle (true flow).

``build_flow_provider(cfg, truth=None)`` returns the :class:`FlowProvider` of ``cfg.method``; see
:mod:`umdepth.models.flow.base` for the flow's direction (t -> ref, as the rigid flow of eq. (11)).
"""

from __future__ import annotations

from umdepth.models.flow.base import FlowConfig, FlowProvider, check_flow, check_image_pair
from umdepth.models.flow.dis import DISFlow
from umdepth.models.flow.oracle import FlowTruth, OracleFlow

__all__ = [
    "FlowConfig",
    "FlowProvider",
    "DISFlow",
    "OracleFlow",
    "FlowTruth",
    "build_flow_provider",
    "check_flow",
    "check_image_pair",
]


def build_flow_provider(cfg: FlowConfig, truth: FlowTruth | None = None) -> FlowProvider:
    """The flow teacher named by ``cfg.method``.

    Args:
        cfg: the flow section.
        truth: for ``"oracle"``: the object holding the true flow (a synthetic Drive).

    Raises:
        ValueError: ``"oracle"`` without ``truth``.
        FileNotFoundError / RPKNetUnavailable: ``"rpknet"`` without a readable checkpoint or ptlflow.
    """
    cfg.validate()
    if cfg.method == "dis":
        return DISFlow(cfg.dis_preset)
    if cfg.method == "oracle":
        if truth is None:
            raise ValueError(
                "truth: flow.method 'oracle' needs the synthetic world's truth (an object with flow(i, j)), got None"
            )
        return OracleFlow(truth)
    from umdepth.models.flow.rpknet import RPKNetFlow

    return RPKNetFlow(
        cfg.rpknet_weights, iters=cfg.rpknet_iters, group_norm_groups=cfg.rpknet_group_norm_groups, device=cfg.device
    )
