r"""The training step of the single-frame teacher (the ``train_teacher`` stage, Monodepth2-like).

The teacher depth network :math:`\theta_{single}` and the pose network :math:`\theta_{pose}` train
together on the self-supervised objective of monodepth2, as in ManyDepth's teacher branch:

.. math::

    L = \frac{1}{S} \sum_s \Bigl( \mathrm{automask}\bigl(\min_{s'} pe(I_{s' \to t}, I_t)\bigr)
        + \frac{\lambda_{sm}}{2^s} L_{sm,s} \Bigr)

with ``pe`` of eq. (4), the minimum over sources of eq. (5), the warp of eq. (3) and the smoothness
of eq. (6) — all computed by :class:`umdepth.losses.Objective` with
:meth:`umdepth.losses.ObjectiveConfig.teacher` (terms ``photometric`` and ``smoothness``,
automasking on). This module only wires the networks to it:

- both networks read the colour-augmented frames ``("color_aug", f, 0)``; the loss compares the
  un-augmented ``("color", f, 0)`` (monodepth2);
- poses ``T_source_from_target`` come from :func:`umdepth.models.pose.pose_source_from_target`
  (frames in temporal order, the earlier->later matrix inverted for a past source);
- the smoothness reads each scale's ``DepthPrediction.disp`` (the decoder's documented choice:
  the sigmoid output for the plain decoder, as monodepth2/ManyDepth).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from torch import Tensor, nn

from umdepth.losses import Objective, ObjectiveConfig, ObjectiveInputs, build_objective
from umdepth.models.pose import PoseNet, pose_source_from_target
from umdepth.models.teacher import Teacher
from umdepth.training.loop import StepContext

__all__ = ["TeacherSystem", "teacher_inputs", "make_teacher_step"]


class TeacherSystem(nn.Module):
    """The learnable parts of the teacher stage: depth network + pose network.

    Parameter groups (for :func:`umdepth.training.train`): ``"teacher"`` (depth) and ``"pose"``.
    The teacher stage trains both for the whole run (``train.freeze_at: null``).
    """

    def __init__(self, depth: Teacher, pose: PoseNet) -> None:
        super().__init__()
        self.depth = depth
        self.pose = pose

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"teacher": list(self.depth.parameters()), "pose": list(self.pose.parameters())}


def _get(batch: Mapping[Any, Tensor], key: Any) -> Tensor:
    try:
        return batch[key]
    except KeyError:
        raise KeyError(
            f"teacher step: the batch has no key {key!r} (a monodepth2-style item is expected, see umdepth/__init__.py)"
        ) from None


def teacher_inputs(
    system: TeacherSystem, batch: Mapping[Any, Tensor], *, source_ids: Sequence[int], scales: Sequence[int]
) -> ObjectiveInputs:
    """Run both networks on a batch and collect what the teacher objective reads.

    Args:
        system: the depth + pose networks.
        batch: collated monodepth2-style items (``("color", f, 0)``, ``("color_aug", f, 0)``,
            ``("K", 0)``, ``("inv_K", 0)``), each (B, ...).
        source_ids: the source frame offsets (e.g. ``(-1, 1)``).
        scales: the decoder scales the objective uses.

    Returns:
        :class:`ObjectiveInputs` with target, sources, poses, K, inv_K, depth and disp per scale.
    """
    if not source_ids or 0 in source_ids:
        raise ValueError(f"source_ids: expected non-zero frame offsets, got {tuple(source_ids)}")
    target_aug = _get(batch, ("color_aug", 0, 0))
    out = system.depth(target_aug)
    missing = [s for s in scales if s not in out.scales]
    if missing:
        raise ValueError(
            f"teacher step: the objective uses scales {list(scales)}, the decoder gives {sorted(out.scales)}"
        )
    poses = {
        f: pose_source_from_target(system.pose, target_aug, _get(batch, ("color_aug", f, 0)), f) for f in source_ids
    }
    return ObjectiveInputs(
        target=_get(batch, ("color", 0, 0)),
        sources={f: _get(batch, ("color", f, 0)) for f in source_ids},
        poses=poses,
        K=_get(batch, ("K", 0)),
        inv_K=_get(batch, ("inv_K", 0)),
        depth={s: out.scales[s].depth for s in scales},
        disp={s: out.scales[s].disp for s in scales},
    )


def make_teacher_step(
    system: TeacherSystem, objective: Objective | None = None, *, source_ids: Sequence[int] = (-1, 1)
):
    """The step function of the teacher stage, for :func:`umdepth.training.train`.

    Args:
        system: the depth + pose networks.
        objective: default ``build_objective(ObjectiveConfig.teacher())`` (automasked photometric
            + smoothness).
        source_ids: source frame offsets of the photometric loss (ManyDepth: -1, +1).

    Returns:
        ``step(batch, ctx) -> (total, {"photometric": ..., "smoothness": ...})``.
    """
    objective = objective or build_objective(ObjectiveConfig.teacher())
    scales = tuple(objective.config.scales)

    def step(batch: Mapping[Any, Tensor], ctx: StepContext) -> tuple[Tensor, dict[str, Tensor]]:
        inputs = teacher_inputs(system, batch, source_ids=source_ids, scales=scales)
        # The automask tie-break noise draws from the global generator: seeded and checkpointed
        # by the loop, so it is reproducible and resumes exactly.
        return objective(inputs)

    return step
