"""``train_odometry``: the student recipe on KITTI Odometry 00-08, then the pose net and the test trajectories.

Its own module (not :mod:`umdepth.stages.train`): the trajectories are chained by the odometry code of
:mod:`umdepth.evaluation`, which the other training stages do not run (:mod:`umdepth.stages.graph`).
"""

from __future__ import annotations

from typing import Any

from umdepth.config import Params
from umdepth.stages.runs import odometry_run, teacher_run
from umdepth.stages.train import _student_common

__all__ = ["run_train_odometry"]


def run_train_odometry(params: Params) -> Any:
    """``train_odometry``: the student recipe on sequences 00-08; saves the pose net and the test trajectories."""
    from umdepth.stages.common import manifest_of
    from umdepth.training.loop import resolve_device
    from umdepth.training.odometry_inference import write_trajectories
    from umdepth.training.student_system import save_pose_net

    cfg = params.training.odometry
    run = odometry_run()
    teacher = teacher_run().weights if cfg.init_from_teacher else None
    result, system, _ = _student_common(params, run, cfg, "odometry", "odometry", None, teacher, model_name="odometry")
    save_pose_net(
        system,
        run.directory / "pose_net.pt",
        params.models.pose,
        {"stage": run.stage, "params_hash": result.params_hash},
    )
    m = manifest_of("odometry")
    paths = write_trajectories(
        system.pose,
        m["dataset_root"],
        m["test_sequences"],
        cfg.height,
        cfg.width,
        run.directory / "trajectories",
        device=resolve_device(cfg.train.device),
        img_ext=m.get("img_ext", "png"),
    )
    print(f"{run.stage}: trajectories {', '.join(str(p) for p in paths.values())}")
    return result
