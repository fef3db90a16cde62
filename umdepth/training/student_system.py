"""The learnable parts of the student stages (full UM-Depth, its ablations, odometry, Cityscapes).

:class:`StudentSystem` holds the single-frame teacher, the one pose network shared by teacher,
student and cost volume, and the multi-frame student. Parameter groups ``teacher``, ``pose``,
``student`` (:meth:`StudentSystem.param_groups`); at ``train.freeze_at`` (ManyDepth: epoch 15 of
20) the loop calls :meth:`StudentSystem.freeze_teacher` (teacher and pose to eval mode, the cost
volume's adaptive depth range frozen) and takes the ``teacher`` and ``pose`` groups out of Adam.

Also here: initialising the teacher and pose from the teacher stage's weights
(:func:`init_from_teacher_run`), the self-describing *model description* that a stage stores in
its params so that ``umdepth predict`` can rebuild the network from a weights file alone
(:func:`model_description`, :func:`system_from_description`), and the pose-net weights file of the
odometry stage (:func:`save_pose_net`, :func:`load_pose_net`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn

from umdepth.data.kitti_calib import KITTI_NORMALISED_K
from umdepth.models.build import (
    PoseConfig,
    StudentConfig,
    TeacherConfig,
    build_pose,
    build_student,
    build_teacher,
    with_overrides,
)
from umdepth.models.pose import PoseNet, pose_source_from_target
from umdepth.models.student import Student, StudentOutput
from umdepth.models.teacher import Teacher
from umdepth.schema import ConfigError, from_dict, to_dict
from umdepth.training.checkpoint import CheckpointError, load_weights, save_weights

__all__ = [
    "StudentSystem",
    "build_student_system",
    "init_from_teacher_run",
    "calibrate_depth_range",
    "init_student_from_run",
    "student_forward",
    "Network",
    "model_description",
    "system_from_description",
    "description_of",
    "save_pose_net",
    "load_pose_net",
]

Network = Literal["teacher", "student"]
_DESCRIPTION_VERSION = 1


class StudentSystem(nn.Module):
    """Teacher depth net + shared pose net + cost-volume student.

    Args:
        teacher: the single-frame depth network theta_single (its depth D_hat feeds eqs. (7), (8), (11)
            and the adaptive depth range).
        pose: the two-frame pose network theta_pose of eq. (2).
        student: the multi-frame student theta_multi of eq. (1).
    """

    def __init__(self, teacher: Teacher, pose: PoseNet, student: Student) -> None:
        super().__init__()
        self.teacher = teacher
        self.pose = pose
        self.student = student

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """``teacher``, ``pose`` and ``student`` groups (the loop freezes the first two)."""
        return {
            "teacher": list(self.teacher.parameters()),
            "pose": list(self.pose.parameters()),
            "student": list(self.student.parameters()),
        }

    def freeze_teacher(self) -> None:
        """The freeze hook (idempotent): teacher and pose in eval mode, the depth range frozen.

        ManyDepth puts the frozen networks in eval mode (BatchNorm then uses its running statistics)
        and stops updating the cost volume's depth range from then on.
        """
        self.teacher.eval()
        self.pose.eval()
        self.student.depth_range.freeze()

    @property
    def teacher_frozen(self) -> bool:
        """Whether :meth:`freeze_teacher` has run (kept in the state dict via the depth range)."""
        return self.student.depth_range.is_frozen


def build_student_system(
    teacher: TeacherConfig | None = None, pose: PoseConfig | None = None, student: StudentConfig | None = None
) -> StudentSystem:
    """Build the three networks from their config sections (defaults: the embedded CPU profile)."""
    return StudentSystem(build_teacher(teacher), build_pose(pose), build_student(student))


def _sub_state(state: Mapping[str, Tensor], prefix: str) -> dict[str, Tensor]:
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


def init_from_teacher_run(system: StudentSystem, path: str | os.PathLike[str]) -> dict[str, Any]:
    """Initialise the teacher and pose networks from the teacher stage's weights file.

    Args:
        system: the student system to initialise (its student is left as built).
        path: ``model.pt`` of the ``train_teacher`` stage (a :class:`~umdepth.training.teacher_step.TeacherSystem`
            state with ``depth.*`` and ``pose.*`` keys), or a student stage's weights (``teacher.*``,
            ``pose.*``).

    Returns:
        The file's metadata (stage, step, params hash, ...), without the state dict.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointError: unreadable file, or its tensors do not fit the configured teacher / pose
            (missing, unexpected or differently shaped keys are named).
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"teacher weights {p!r} do not exist (the train_teacher stage writes <out>/model.pt)")
    data = load_weights(p)
    state = data["model"]
    depth = _sub_state(state, "depth.") or _sub_state(state, "teacher.")
    pose = _sub_state(state, "pose.")
    if not depth or not pose:
        raise CheckpointError(
            f"{p}: expected teacher weights with 'depth.*' (or 'teacher.*') and 'pose.*' keys, "
            f"got keys like {sorted(state)[:3]}"
        )
    _load_part(system.teacher, depth, p, "teacher")
    _load_part(system.pose, pose, p, "pose")
    return {k: v for k, v in data.items() if k != "model"}


def _load_part(module: nn.Module, state: Mapping[str, Tensor], path: str, name: str) -> None:
    """``module.load_state_dict(state, strict=True)``; a mismatch names the file and the network."""
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: the {name} weights do not fit the configured {name} network: {exc}") from None


def init_student_from_run(system: StudentSystem, path: str | os.PathLike[str]) -> dict[str, Any]:
    """Initialise the student network from another student run's weights (``student.*`` keys).

    The depth range comes along but is *unfrozen*: the run calibrates it again from its own teacher
    (:func:`calibrate_depth_range`), since the new run's teacher and data set its scale.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointError: no ``student.*`` keys, or they do not fit the configured student.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(
            f"student weights {p!r} do not exist (the KITTI train_student / train_baseline stage writes <out>/model.pt)"
        )
    data = load_weights(p)
    sub = _sub_state(data["model"], "student.")
    if not sub:
        raise CheckpointError(
            f"{p}: expected student weights with 'student.*' keys, got keys like {sorted(data['model'])[:3]}"
        )
    _load_part(system.student, sub, p, "student")
    system.student.depth_range.frozen.fill_(False)
    return {k: v for k, v in data.items() if k != "model"}


@torch.no_grad()
def calibrate_depth_range(
    system: StudentSystem, dataset: Any, *, max_items: int = 32, batch_size: int = 8
) -> tuple[float, float]:
    """Start the cost volume's depth range from the (trained) teacher's depth on training frames.

    ManyDepth starts the range at (0.1, 10) because its teacher starts untrained too; a student that
    starts from a trained teacher (``init_from_teacher``) would otherwise match over a range that has
    nothing to do with the teacher's self-supervised scale, and with ``freeze_at: 0`` the range would
    be frozen at that start (docs/decisions.md, "Adaptive depth range"). The teacher runs in eval
    mode (as after the freeze) on ``max_items`` items spread evenly over ``dataset`` (their
    ``("color", 0, 0)``); the global RNG is not touched; the modes of every module are restored.

    Returns:
        The calibrated ``(min_depth, max_depth)``.
    """
    from umdepth.training.determinism import rng_fork

    n = len(dataset)
    if n == 0:
        raise ValueError("calibrate_depth_range: the training set is empty")
    count = min(max_items, n)
    indices = sorted({round(i * (n - 1) / max(count - 1, 1)) for i in range(count)})
    device = next(system.teacher.parameters()).device
    modes = [(m, m.training) for m in system.teacher.modules()]
    system.teacher.eval()
    depths = []
    try:
        with rng_fork():
            for start in range(0, len(indices), batch_size):
                frames = torch.stack([dataset[i][("color", 0, 0)] for i in indices[start : start + batch_size]]).to(
                    device
                )
                depths.append(system.teacher(frames, scales=(0,))[0].depth.float())
    finally:
        for m, mode in modes:
            m.training = mode
    system.student.depth_range.calibrate(torch.cat(depths))
    r = system.student.depth_range
    return float(r.min_depth), float(r.max_depth)


def student_forward(
    system: StudentSystem,
    target: Tensor,
    lookup: Tensor,
    K: Tensor,
    *,
    lookup_offset: int = -1,
    static_camera: Tensor | None = None,
    no_pose: Tensor | None = None,
    T_lookup_from_current: Tensor | None = None,
    scales: Sequence[int] | None = None,
) -> StudentOutput:
    """The student's depth of ``target`` from (target, lookup), the matching pose from the shared pose net.

    Args:
        system: the networks.
        target: (B, 3, H, W) current frame I_t.
        lookup: (B, 3, H, W) lookup frame (ManyDepth: I_{t-1}; ``lookup_offset`` says which).
        K: (B, 4, 4) intrinsics of the H x W images.
        lookup_offset: frame offset of ``lookup`` (negative: earlier).
        static_camera, no_pose: (B,) bool matching-augmentation flags (:meth:`Student.forward`).
        T_lookup_from_current: the matching pose if already computed; else the pose net gives it
            (``pose_source_from_target``) without gradient, as ManyDepth computes matching poses.
        scales: the decoder's output scales (None: all; inference needs ``(0,)``).
    """
    if T_lookup_from_current is None:
        with torch.no_grad():
            T_lookup_from_current = pose_source_from_target(system.pose, target, lookup, lookup_offset)
    return system.student(
        target, lookup, T_lookup_from_current.detach(), K, static_camera=static_camera, no_pose=no_pose, scales=scales
    )


# ---------------------------------------------------------------------------- descriptions ----
def model_description(
    network: Network,
    *,
    teacher: TeacherConfig,
    pose: PoseConfig,
    student: StudentConfig | None = None,
    height: int,
    width: int,
    intrinsics: Any = None,
    lookup_offset: int = -1,
) -> dict[str, Any]:
    """The plain mapping a stage stores under ``params["model"]`` so its weights can be rebuilt.

    :func:`umdepth.training.train` writes the params into every checkpoint and ``model.pt``
    (``config``); ``umdepth predict`` reads ``config["model"]`` back with :func:`system_from_description`.

    Args:
        network: ``"teacher"`` (a :class:`~umdepth.training.teacher_step.TeacherSystem`: ``depth.*``,
            ``pose.*``) or ``"student"`` (a :class:`StudentSystem`).
        teacher, pose, student: the architecture sections (``student`` required for ``"student"``).
        height, width: the training resolution (inference resizes inputs to it).
        intrinsics: (3|4, 3|4) normalised K of the training camera (row 0 / width, row 1 / height),
            used by the student's cost volume at inference; default KITTI's fixed K.
        lookup_offset: the student's lookup frame offset (-1; Cityscapes too: its loader's
            ``frame_stride=2`` makes -1 the frame number - 2).
    """
    if network not in ("teacher", "student"):
        raise ConfigError(f"network: expected 'teacher' or 'student', got {network!r}")
    if network == "student" and student is None:
        raise ConfigError("student: a student description needs the student section")
    K = torch.as_tensor(KITTI_NORMALISED_K if intrinsics is None else intrinsics, dtype=torch.float64)
    if K.shape not in ((3, 3), (4, 4)):
        raise ConfigError(f"intrinsics: expected a (3, 3) or (4, 4) normalised K, got shape {tuple(K.shape)}")
    return {
        "version": _DESCRIPTION_VERSION,
        "network": network,
        "teacher": to_dict(teacher),
        "pose": to_dict(pose),
        "student": to_dict(student) if student is not None else None,
        "height": int(height),
        "width": int(width),
        "intrinsics": K[:3, :3].tolist(),
        "lookup_offset": int(lookup_offset),
    }


def _without_weights(cfg: Any) -> Any:
    # ImageNet init paths of the training machine are irrelevant once trained weights are loaded.
    return with_overrides(cfg, {"encoder.weights": None})


def system_from_description(description: Mapping[str, Any]) -> nn.Module:
    """Rebuild the (untrained) module a :func:`model_description` describes.

    Returns:
        a :class:`~umdepth.training.teacher_step.TeacherSystem` or a :class:`StudentSystem`.

    Raises:
        ConfigError: the description is malformed (the dotted key is named).
    """
    from umdepth.training.teacher_step import TeacherSystem

    if not isinstance(description, Mapping) or description.get("version") != _DESCRIPTION_VERSION:
        raise ConfigError(
            f"model: expected a model description of version {_DESCRIPTION_VERSION} "
            "(umdepth.training.student_system.model_description)"
        )
    network = description.get("network")
    teacher = _without_weights(from_dict(TeacherConfig, description.get("teacher"), "model.teacher"))
    pose = _without_weights(from_dict(PoseConfig, description.get("pose"), "model.pose"))
    if network == "teacher":
        return TeacherSystem(build_teacher(teacher), build_pose(pose))
    if network == "student":
        student = _without_weights(from_dict(StudentConfig, description.get("student"), "model.student"))
        return build_student_system(teacher, pose, student)
    raise ConfigError(f"model.network: expected 'teacher' or 'student', got {network!r}")


def description_of(weights: Mapping[str, Any], source: str = "weights") -> dict[str, Any]:
    """The model description stored in a weights file's ``config["model"]``.

    Raises:
        CheckpointError: the file carries no description (its stage did not pass
            ``params={"model": model_description(...), ...}`` to ``train``).
    """
    config = weights.get("config")
    model = config.get("model") if isinstance(config, Mapping) else None
    if not isinstance(model, Mapping) or "network" not in model:
        raise CheckpointError(
            f"{source}: the weights carry no model description (config['model']); the training stage must pass "
            "params={'model': model_description(...), ...} to umdepth.training.train"
        )
    return dict(model)


# ------------------------------------------------------------------------- pose-net weights ----
def save_pose_net(
    system: nn.Module, path: str | os.PathLike[str], pose_config: PoseConfig, meta: Mapping[str, Any] | None = None
) -> None:
    """Write the shared pose network alone (the odometry stage's artifact), atomically.

    The file is a :func:`umdepth.training.checkpoint.save_weights` file: ``model`` = the pose net's
    state, ``pose_config`` = its section (so :func:`load_pose_net` rebuilds it), plus ``meta``.
    """
    pose = getattr(system, "pose", system)
    if not isinstance(pose, PoseNet):
        raise TypeError(
            f"system: expected a module with a PoseNet at .pose (or a PoseNet), got {type(system).__name__}"
        )
    save_weights(path, pose.state_dict(), {**dict(meta or {}), "pose_config": to_dict(pose_config)})


def load_pose_net(path: str | os.PathLike[str], map_location: str | torch.device = "cpu") -> PoseNet:
    """Rebuild and load a pose net written by :func:`save_pose_net` (eval mode).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: not a pose-net weights file, or the weights do not fit its config.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"pose weights {p!r} do not exist")
    data = load_weights(p, map_location=map_location)
    if "pose_config" not in data:
        raise CheckpointError(f"{p}: not a pose-net weights file (no 'pose_config'; written by save_pose_net?)")
    net = build_pose(_without_weights(from_dict(PoseConfig, data["pose_config"], "pose_config")))
    try:
        net.load_state_dict(data["model"], strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{p}: the pose weights do not fit their pose_config: {exc}") from None
    return net.eval()
