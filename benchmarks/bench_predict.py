"""Inference speed of ``umdepth predict`` (:class:`umdepth.inference.predict.DepthPredictor`), batch 1.

Cases (variants interleaved; the first is the baseline):

- ``predict student paper 1x3x192x640``: the UM-Depth student at the paper profile's widths
  (GroupMamba-Tiny + cost volume + PBU-HRNet, random init) on a KITTI-size frame pair (375 x 1242,
  resized to 192 x 640 by the predictor, as a user's run); variants ``fp32``, ``bf16``, ``bf16+cl``
  (the predictor's ``precision`` / ``channels_last`` options). Target: bf16 >= 2x fp32.
- the same at the embedded profile's size and widths (``training.student.height/width``).
- ``flow teacher at inference``: the paper's claim that the flow teacher costs nothing at inference.
  ``student`` (fp32, what ``umdepth predict`` runs) vs ``student + teacher + flow + rigid flow``:
  the same predictor call plus what training-time motion masking computes for that pair -- the
  teacher's depth and the shared pose net (eq. (2)), the DIS optical flow ``F_{t->t-1}`` of eq. (10)
  (``models.flow`` of params.yaml, at the network size as the flow cache stores it), the rigid flow
  of eq. (11) and the motion mask of eq. (12). The ratio says what inference would cost if the
  flow teacher were needed there.

Run: ``OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m benchmarks --only predict`` (``--quick``: tiny
networks at 64 x 64).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch

from benchmarks.bench_training import _tiny_models, embedded_params, intrinsics, paper_params
from benchmarks.harness import Case, Variant
from umdepth.config import Params
from umdepth.inference.predict import DepthPredictor
from umdepth.models.build import count_parameters

__all__ = ["FRAME_SIZE", "frame_pair", "make_predictor", "cases"]

#: KITTI's raw image size (H, W): what ``umdepth predict`` is given
FRAME_SIZE = (375, 1242)
#: (name, precision, channels_last)
PREDICT_VARIANTS = (("fp32", "fp32", False), ("bf16", "bf16", False), ("bf16+cl", "bf16", True))


def frame_pair(height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(current, previous) uint8 RGB frames: a smooth texture panning by 4 pixels."""
    rng = np.random.default_rng(seed)
    coarse = (rng.random((max(height // 8, 2), max((width + 8) // 8, 2), 3)) * 255).astype(np.uint8)
    tex = cv2.resize(coarse, (width + 8, height), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(tex[:, 4 : 4 + width]), np.ascontiguousarray(tex[:, :width])


def make_predictor(
    params: Params,
    height: int,
    width: int,
    *,
    precision: str = "fp32",
    channels_last: bool = False,
    tiny: bool = False,
    seed: int = 0,
) -> DepthPredictor:
    """A student :class:`DepthPredictor` of ``params.models`` (random init) at ``height x width``."""
    from umdepth.training.student_system import build_student_system, model_description

    models = _tiny_models(params) if tiny else params.models
    torch.manual_seed(seed)
    system = build_student_system(models.teacher, models.pose, models.student)
    description = model_description(
        "student", teacher=models.teacher, pose=models.pose, student=models.student, height=height, width=width
    )
    return DepthPredictor(system, description, "student", precision=precision, channels_last=channels_last)  # type: ignore[arg-type]


def _predict_case(
    params: Params,
    label: str,
    height: int,
    width: int,
    frames: tuple[np.ndarray, np.ndarray],
    *,
    tiny: bool,
    repeats: int,
) -> Case:
    image, previous = frames

    def variant(name: str, precision: str, channels_last: bool) -> Variant:
        return Variant(
            name=name,
            fn=lambda p: p(image, previous),
            setup=lambda: make_predictor(
                params, height, width, precision=precision, channels_last=channels_last, tiny=tiny
            ),
            info={"precision": precision, "channels_last": channels_last},
        )

    probe = make_predictor(params, height, width, tiny=tiny)
    info = {
        "network_input": [1, 3, height, width],
        "frame": list(image.shape),
        "parameters": count_parameters(probe.system),
        "pass": "DepthPredictor(image, previous): resize, pose, student, resize back",
        "profile": params.profile,
    }
    return Case(
        name=f"predict student {label} 1x3x{height}x{width}",
        variants=[variant(*v) for v in PREDICT_VARIANTS],
        repeats=repeats,
        warmup=1,
        info=info,
        target="bf16 >= 2x fp32; ratios only (shared machine)",
    )


class _WithFlowTeacher:
    """The predictor call plus the training-time motion masking of the same pair (eqs. (2), (10)-(12))."""

    def __init__(self, predictor: DepthPredictor, flow_params: Params) -> None:
        from umdepth.models.flow import build_flow_provider

        self.predictor = predictor
        self.provider = build_flow_provider(flow_params.models.flow)
        self.K, self.inv_K = intrinsics(1, predictor.height, predictor.width)

    @torch.no_grad()
    def __call__(self, image: np.ndarray, previous: np.ndarray) -> Any:
        from umdepth.data.images import resize_image
        from umdepth.geometry.flow import rigid_flow
        from umdepth.losses import motion_mask
        from umdepth.models.pose import pose_source_from_target

        p = self.predictor
        result = p(image, previous)  # the student, as umdepth predict runs it
        h, w = p.height, p.width
        small_t = np.ascontiguousarray(resize_image(image, h, w))
        small_p = np.ascontiguousarray(resize_image(previous, h, w))
        flow = torch.from_numpy(self.provider(small_t, small_p)).permute(2, 0, 1)[None]  # eq. (10), F_{t -> t-1}
        target, lookup = p._tensor(image, "image"), p._tensor(previous, "previous")
        system = p.system
        teacher_depth = system.teacher(target)[0].depth  # type: ignore[union-attr]
        pose = pose_source_from_target(system.pose, target, lookup, -1)  # type: ignore[union-attr, arg-type]
        rigid = rigid_flow(teacher_depth.float(), self.K, self.inv_K, pose.float())  # eq. (11)
        return result, motion_mask(flow, rigid)  # eq. (12)


def _flow_case(
    params: Params, height: int, width: int, frames: tuple[np.ndarray, np.ndarray], *, tiny: bool, repeats: int
) -> Case:
    image, previous = frames
    flow_params = embedded_params()
    student = Variant(
        name="student", fn=lambda p: p(image, previous), setup=lambda: make_predictor(params, height, width, tiny=tiny)
    )
    full = Variant(
        name="student+teacher+flow+rigid",
        fn=lambda f: f(image, previous),
        setup=lambda: _WithFlowTeacher(make_predictor(params, height, width, tiny=tiny), flow_params),
        info={"flow": flow_params.models.flow.method, "dis_preset": flow_params.models.flow.dis_preset},
    )
    info = {
        "network_input": [1, 3, height, width],
        "frame": list(image.shape),
        "profile": params.profile,
        "precision": "fp32",
        "note": "x baseline < 1: the flow teacher + rigid flow would make inference that much slower",
    }
    return Case(
        name=f"flow teacher at inference {params.profile} 1x3x{height}x{width}",
        variants=[student, full],
        repeats=repeats,
        warmup=1,
        info=info,
        target="a number for the claim 'the flow teacher costs nothing at inference'",
    )


def cases(quick: bool) -> list[Case]:
    if quick:
        emb = embedded_params()
        frames = frame_pair(48, 80)
        return [
            _predict_case(emb, "tiny", 64, 64, frames, tiny=True, repeats=1),
            _flow_case(emb, 64, 64, frames, tiny=True, repeats=1),
        ]
    frames = frame_pair(*FRAME_SIZE)
    paper, emb = paper_params(), embedded_params()
    run = emb.training.student
    return [
        _predict_case(paper, "paper", 192, 640, frames, tiny=False, repeats=5),
        _predict_case(emb, emb.profile, run.height, run.width, frames, tiny=False, repeats=5),
        _flow_case(paper, 192, 640, frames, tiny=False, repeats=5),
    ]
