r"""The training step of the full UM-Depth student (``train_student``, ablations, odometry, Cityscapes).

One step, ManyDepth's recipe with UM-Depth's additions (paper numbering, see paper-notes.md):

1. **Teacher** ``D_hat = theta_single(I_t)`` and the **shared pose net** ``T_{t->s}`` (eq. (2)) for
   every source frame, with gradient until the freeze, under ``no_grad`` after it. Only the teacher's
   own objective trains them: the student's objective sees the poses detached (ManyDepth: "don't
   update posenet based on multi frame prediction"), and ``D_hat`` is detached in eq. (8).
2. **Student** ``D_t = theta_multi(I_t, I_{t-1})`` (eq. (1)): the cost volume uses the matching pose
   ``T_{t -> lookup}`` = the loss pose *detached* (the same pose-net forward, so the same numbers as
   ManyDepth's separate ``no_grad`` call) and the items' matching-augmentation flags
   (``static_camera``: lookup := the un-augmented current frame ``("color", 0, 0)``, as ManyDepth;
   ``no_pose``: zero cost volume; drawn per item by
   :class:`StudentItems` from the item seed). A lookup frame the loader could not find counts as
   ``no_pose`` too.
3. The cost volume's **adaptive depth range** takes one EMA step from ``D_hat`` (after the student
   used the range, as ManyDepth); frozen with the teacher.
4. **Motion mask** (eqs. (10)-(12)), only when the ``triplet`` term is enabled: the CACHED optical flow
   ``F_{t->t-1}`` (``("flow", 0, -1)``, :mod:`umdepth.training.flow_cache`) vs the rigid flow of the
   teacher's depth and pose ``F_hat_{t->t-1}`` (eq. (11)); pixels whose rigid flow leaves the image,
   and items whose source frame was missing, are never "moving".
5. **Objective** (eq. (17)) of :class:`umdepth.losses.Objective`: photometric with ``(1 - M)`` and
   consistency (eqs. (4)-(9), ``M`` of eq. (7) from ``D_cv`` and ``D_hat``; augmented items and pixels
   the cost volume did not observe under every hypothesis ``M = 1``, as ManyDepth),
   smoothness (eq. (6)), isolated triplet on the student's decoder features (eqs. (13)-(15)),
   uncertainty (eq. (16)) on the student's log-variance; the refinement (eqs. (20)-(22)) lives in
   the decoder. Until the freeze, the teacher's own objective (automasked photometric + smoothness,
   as the teacher stage) is added, logged as ``teacher/photometric`` and ``teacher/smoothness``.

An ablation removes a term from ``ObjectiveConfig.terms`` (its ``terms`` in ``params.yaml``'s
``ablations``); a removed term is never computed, and neither is what only it needs (no motion mask
without ``triplet``). The model-side switches (prompt, uncertainty head, refinement, encoder, plain
decoder) are the student's model config (the row's ``model`` overrides;
:meth:`umdepth.config.sections.VariantConfig.objective_config` and ``student_config`` give a row's
objective and student).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from umdepth.config.training import MatchingAugmentationConfig, StudentStepConfig
from umdepth.losses import Objective, ObjectiveConfig, ObjectiveInputs, build_objective, rigid_motion
from umdepth.models.pbu_hrnet import PBUHRNet
from umdepth.models.pose import pose_source_from_target
from umdepth.schema import ConfigError
from umdepth.training.determinism import derive_seed
from umdepth.training.flow_cache import FlowCache, flip_flow
from umdepth.training.loop import StepContext
from umdepth.training.student_system import StudentSystem

__all__ = [
    "MatchingAugmentationConfig",
    "StudentStepConfig",
    "matching_flags",
    "StudentItems",
    "make_student_step",
]


def matching_flags(seed: int, epoch: int, index: int, config: MatchingAugmentationConfig) -> tuple[bool, bool]:
    """``(static_camera, zero_cost_volume)`` of item ``index`` in ``epoch``: a pure function of the three.

    One uniform ``u`` from a generator seeded by ``derive_seed(seed, "matching", epoch, index)``:
    static camera if ``u < p_static``, zero cost volume if ``p_static <= u < p_static + p_zero``
    (exclusive, as ManyDepth's single ``random.random()`` per item). Independent of DataLoader
    workers and of where a run was resumed.
    """
    u = float(np.random.default_rng(derive_seed(seed, "matching", epoch, index)).random())
    static = u < config.static_camera_prob
    zero = (not static) and u < config.static_camera_prob + config.zero_cost_volume_prob
    return static, zero


class StudentItems(Dataset):
    """Training items of the student: a sequence dataset's items plus matching flags and cached flow.

    Adds to each item of ``dataset``:

    - ``"static_camera"``, ``"no_pose"``: bool scalars (:func:`matching_flags`; all False when
      ``augment_matching`` is off);
    - for each source id of the cache: ``("flow", 0, f)`` (2, H, W) float32, the cached flow
      ``F_{t -> f}`` mirrored when the item was flipped (``"do_flip"``), and ``("flow_valid", 0, f)``
      (False, flow zeros, when the loader had no such frame).

    Args:
        dataset: a sequence dataset (items with ``"name"``, ``"do_flip"``, ``("color", 0, 0)``).
        flow_cache: the cache (or its folder); None: no flow keys (runs without the triplet term).
        seed: seed of the matching flags (use ``train.seed``).
        matching: the flag probabilities.
        augment_matching: draw flags (training) or not (validation).
    """

    def __init__(
        self,
        dataset: Dataset,
        flow_cache: FlowCache | str | os.PathLike[str] | None = None,
        *,
        seed: int = 0,
        matching: MatchingAugmentationConfig = MatchingAugmentationConfig(),
        augment_matching: bool = True,
    ) -> None:
        matching.validate()
        self.dataset = dataset
        self.cache = flow_cache if flow_cache is None or isinstance(flow_cache, FlowCache) else FlowCache(flow_cache)
        if self.cache is not None:
            h, w = getattr(dataset, "height", None), getattr(dataset, "width", None)
            if h is not None and (h, w) != (self.cache.height, self.cache.width):
                raise ConfigError(
                    f"flow_cache: {self.cache.directory} holds flow at {self.cache.height}x{self.cache.width}, "
                    f"the dataset's images are {h}x{w}"
                )
        self.seed, self.matching, self.augment_matching = int(seed), matching, bool(augment_matching)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def set_epoch(self, epoch: int) -> None:
        """Called by the training loop's item stream; forwarded to the wrapped dataset."""
        self.epoch = int(epoch)
        inner = getattr(self.dataset, "set_epoch", None)
        if callable(inner):
            inner(epoch)

    def __getitem__(self, index: int) -> dict[Any, Any]:
        item = dict(self.dataset[index])
        static, zero = (
            matching_flags(self.seed, self.epoch, index, self.matching) if self.augment_matching else (False, False)
        )
        item["static_camera"] = torch.tensor(static)
        item["no_pose"] = torch.tensor(zero)
        if self.cache is not None:
            if "name" not in item:
                raise KeyError(
                    f"StudentItems: item {index} of {type(self.dataset).__name__} has no 'name' "
                    "(the flow cache is keyed by it)"
                )
            flip = bool(item.get("do_flip", False))
            for f in self.cache.source_ids:
                flow = self.cache.load(item["name"], f)
                valid = flow is not None
                if flow is None:
                    flow = np.zeros((self.cache.height, self.cache.width, 2), dtype=np.float32)
                elif flip:
                    flow = flip_flow(flow)
                item[("flow", 0, f)] = torch.from_numpy(np.ascontiguousarray(flow.transpose(2, 0, 1)))
                item[("flow_valid", 0, f)] = torch.tensor(valid)
        return item


def _get(batch: Mapping[Any, Any], key: Any, why: str = "") -> Any:
    try:
        return batch[key]
    except KeyError:
        hint = f" ({why})" if why else ""
        raise KeyError(f"student step: the batch has no key {key!r}{hint}") from None


def _flag(batch: Mapping[Any, Any], key: str, b: int, device: torch.device) -> Tensor:
    value = batch.get(key)
    if value is None:
        return torch.zeros(b, dtype=torch.bool, device=device)
    return value.to(device=device, dtype=torch.bool).reshape(b)


def _check_compatible(system: StudentSystem, objective: Objective, cfg: StudentStepConfig) -> None:
    terms = set(objective.config.terms)
    decoder = system.student.decoder
    scales = set(getattr(decoder, "scales", ()))
    missing = [s for s in objective.config.scales if s not in scales]
    if missing:
        raise ConfigError(f"objective.scales: the student decoder gives scales {sorted(scales)}, not {missing}")
    if "uncertainty" in terms and not (isinstance(decoder, PBUHRNet) and decoder.config.uncertainty):
        raise ConfigError(
            "objective.terms: 'uncertainty' needs a student with an uncertainty head "
            "(decoder pbu_hrnet, pbu.uncertainty: true)"
        )
    if "triplet" in terms:
        bad = [s for s in cfg.triplet_scales if s not in scales]
        if bad:
            raise ConfigError(f"triplet_scales: the student decoder gives scales {sorted(scales)}, not {bad}")
    if "consistency" in terms and objective.config.consistency_teacher == "same_scale":
        teacher_scales = set(getattr(system.teacher.decoder, "scales", ()))
        bad = [s for s in objective.config.scales if s not in teacher_scales]
        if bad:
            raise ConfigError(
                "objective.consistency_teacher: 'same_scale' compares each scale with the teacher's, "
                f"which gives scales {sorted(teacher_scales)}, not {bad}"
            )
    if objective.config.photometric_mask != "consistency" and "consistency" in terms:
        raise ConfigError(
            "objective.photometric_mask: the student's photometric term is masked by (1 - M) of eq. (9): "
            "expected 'consistency'"
        )


def make_student_step(
    system: StudentSystem,
    objective_cfg: ObjectiveConfig | None = None,
    *,
    teacher_objective_cfg: ObjectiveConfig | None = None,
    step_cfg: StudentStepConfig | None = None,
):
    """The step function of the student stages, for :func:`umdepth.training.train`.

    Args:
        system: teacher + pose + student.
        objective_cfg: the student objective (default: UM-Depth, all five terms;
            :meth:`~umdepth.config.sections.VariantConfig.objective_config` gives each ablation's).
        teacher_objective_cfg: the teacher's own objective until the freeze (default
            ``ObjectiveConfig.teacher()``: automasked photometric + smoothness).
        step_cfg: source / lookup / flow frames, motion-mask rule and floor, triplet scales.

    Returns:
        ``step(batch, ctx) -> (total, terms)``; ``terms`` holds every enabled student term under its
        name and, before the freeze, ``teacher/photometric`` and ``teacher/smoothness``.

    Raises:
        ConfigError: the objective needs an output the student does not have (e.g. ``uncertainty``
            without an uncertainty head) or a scale the decoder does not give.
    """
    cfg = step_cfg or StudentStepConfig()
    cfg.validate()
    objective = build_objective(objective_cfg or ObjectiveConfig())
    teacher_objective = build_objective(teacher_objective_cfg or ObjectiveConfig.teacher())
    _check_compatible(system, objective, cfg)
    terms = set(objective.config.terms)
    scales = tuple(objective.config.scales)
    frame_ids = tuple(sorted(set(cfg.source_ids) | {cfg.lookup_id}))

    def step(batch: Mapping[Any, Any], ctx: StepContext) -> tuple[Tensor, dict[str, Tensor]]:
        train_teacher = cfg.teacher_loss and not ctx.teacher_frozen
        aug = {f: _get(batch, ("color_aug", f, 0)) for f in (0, *frame_ids)}
        target_aug = aug[0]
        b, device = target_aug.shape[0], target_aug.device
        K, inv_K = _get(batch, ("K", 0)), _get(batch, ("inv_K", 0))

        # 1. teacher depth and the shared poses; no graph where nothing trains (after the freeze).
        # The graph serves the teacher's objective only: the student's sees them detached (step 5).
        with torch.set_grad_enabled(train_teacher):
            teacher_out = system.teacher(target_aug)
        with torch.set_grad_enabled(train_teacher):
            poses = {f: pose_source_from_target(system.pose, target_aug, aug[f], f) for f in frame_ids}
        teacher_depth = teacher_out[0].depth

        # 2. the student, matching with the detached loss pose and the items' flags
        lookup_valid = batch.get(("valid", cfg.lookup_id))
        no_pose = _flag(batch, "no_pose", b, device)
        if lookup_valid is not None:
            no_pose = no_pose | ~lookup_valid.to(device=device, dtype=torch.bool).reshape(b)
        # a static-camera item matches against the un-augmented current frame, as ManyDepth
        out = system.student(
            target_aug,
            aug[cfg.lookup_id],
            poses[cfg.lookup_id].detach(),
            K,
            static_camera=_flag(batch, "static_camera", b, device),
            no_pose=no_pose,
            static_lookup=_get(batch, ("color", 0, 0)),
        )

        # 3. adaptive depth range from the teacher (a no-op once frozen)
        system.student.depth_range.update(teacher_depth.detach())

        # 4. motion mask from the cached flow, only for the triplet term
        moving = None
        if "triplet" in terms:
            f = cfg.flow_source
            flow = _get(
                batch,
                ("flow", 0, f),
                "the triplet term needs the cached optical flow: wrap the dataset in StudentItems with a flow cache",
            )
            moving = rigid_motion(
                flow,
                teacher_depth.detach(),
                K,
                inv_K,
                poses[f].detach(),
                item_valid=batch.get(("flow_valid", 0, f)),
                min_threshold=cfg.motion_min_threshold,
                rule=cfg.motion_threshold,
                relative_stds=cfg.motion_relative_stds,
            ).mask

        # 5. the objective(s)
        colour = {f: _get(batch, ("color", f, 0)) for f in (0, *cfg.source_ids)}
        common = dict(target=colour[0], sources={f: colour[f] for f in cfg.source_ids}, K=K, inv_K=inv_K)
        # the student's warps use the poses as constants: the pose net learns from the teacher's loss alone
        student_inputs = ObjectiveInputs(
            **common,
            poses={f: poses[f].detach() for f in cfg.source_ids},
            depth={s: out[s].depth for s in scales},
            disp={s: out[s].disp for s in scales},
            teacher_depth={s: p.depth.detach() for s, p in teacher_out.scales.items()},
            cost_volume_depth=out.cost_volume.lowest_cost_depth,
            augmented=out.augmented,
            cost_volume_confidence=out.cost_volume.confidence,
            motion_mask=moving,
            triplet_features={s: out[s].feature for s in cfg.triplet_scales} if "triplet" in terms else None,
            log_variance={s: out[s].log_var for s in scales if out[s].log_var is not None}
            if "uncertainty" in terms
            else None,
        )
        total, values = objective(student_inputs)
        logged: dict[str, Tensor] = dict(values)
        if train_teacher:
            t_scales = teacher_objective.config.scales
            t_total, t_values = teacher_objective(
                ObjectiveInputs(
                    **common,
                    poses={f: poses[f] for f in cfg.source_ids},
                    depth={s: teacher_out[s].depth for s in t_scales},
                    disp={s: teacher_out[s].disp for s in t_scales},
                )
            )
            total = total + t_total
            logged.update({f"teacher/{k}": v for k, v in t_values.items()})
        return total, logged

    return step
