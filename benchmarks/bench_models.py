"""Network speed: forward + backward of the teacher and the student, fp32 vs bf16 autocast (+ channels_last).

Cases (each one model and input size; variants interleaved, the fp32 run is the baseline):

- teacher (ResNet18 + monodepth2 decoder) and students (GroupMamba + cost volume + PBU-HRNet; the
  ManyDepth-like ResNet18 + cost volume + plain decoder) at the paper size 1 x 3 x 192 x 640 with the
  paper's widths;
- the same three at the embedded size 4 x 3 x 96 x 320 with the embedded (CPU) widths.

Variants: ``fp32``; ``bf16`` (``torch.autocast`` on the input's device type, bf16); ``bf16+cl``
(the same with the model and input in ``channels_last``). The loss is the sum over scales of the
depth means (plus the log-variance means for PBU-HRNet), so every head is in the backward.

Run: ``OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m benchmarks --only models`` (``--quick``: tiny sizes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from benchmarks.harness import Case, Variant
from umdepth.config import profile_params
from umdepth.models.build import (
    StudentConfig,
    TeacherConfig,
    build_student,
    build_teacher,
    count_parameters,
    paper_student_config,
    paper_teacher_config,
    with_overrides,
)


def _K(b: int, h: int, w: int) -> torch.Tensor:
    K = torch.eye(4).repeat(b, 1, 1)
    K[:, 0, 0], K[:, 0, 2] = 0.58 * w, 0.5 * w
    K[:, 1, 1], K[:, 1, 2] = 1.92 * h, 0.5 * h
    return K


def _loss(out: Any) -> torch.Tensor:
    total = torch.zeros(())
    for p in out.scales.values():
        total = total + p.depth.float().mean()
        if p.log_var is not None:
            total = total + p.log_var.float().mean()
    return total


def _variant(
    name: str, make: Callable[[], tuple[torch.nn.Module, tuple[Any, ...]]], bf16: bool, channels_last: bool
) -> Variant:
    def setup() -> tuple[torch.nn.Module, tuple[Any, ...]]:
        torch.manual_seed(0)
        model, inputs = make()
        model.train()
        if channels_last:
            model = model.to(memory_format=torch.channels_last)
            inputs = tuple(
                x.contiguous(memory_format=torch.channels_last) if isinstance(x, torch.Tensor) and x.dim() == 4 else x
                for x in inputs
            )
        return model, inputs

    def run(state: tuple[torch.nn.Module, tuple[Any, ...]]) -> None:
        model, inputs = state
        model.zero_grad(set_to_none=True)
        device = inputs[0].device.type
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=bf16):
            out = model(*inputs)
            loss = _loss(out)
        loss.backward()

    return Variant(name=name, fn=run, setup=setup, info={"bf16_autocast": bf16, "channels_last": channels_last})


def _variants(make: Callable[[], tuple[torch.nn.Module, tuple[Any, ...]]]) -> list[Variant]:
    return [
        _variant("fp32", make, False, False),
        _variant("bf16", make, True, False),
        _variant("bf16+cl", make, True, True),
    ]


def _teacher_maker(cfg: TeacherConfig, b: int, h: int, w: int) -> Callable[[], tuple[torch.nn.Module, tuple[Any, ...]]]:
    def make() -> tuple[torch.nn.Module, tuple[Any, ...]]:
        return build_teacher(cfg), (torch.rand(b, 3, h, w),)

    return make


def _student_maker(cfg: StudentConfig, b: int, h: int, w: int) -> Callable[[], tuple[torch.nn.Module, tuple[Any, ...]]]:
    def make() -> tuple[torch.nn.Module, tuple[Any, ...]]:
        image = torch.rand(b, 3, h, w)
        lookup = torch.roll(image, shifts=2, dims=3)
        T = torch.eye(4).repeat(b, 1, 1)
        T[:, 2, 3] = 0.3
        return build_student(cfg), (image, lookup, T, _K(b, h, w))

    return make


def _case(
    name: str, make: Callable[[], tuple[torch.nn.Module, tuple[Any, ...]]], shape: tuple[int, ...], repeats: int
) -> Case:
    model, _ = make()
    info = {"input": list(shape), "parameters": count_parameters(model), "pass": "forward+backward"}
    return Case(
        name=name, variants=_variants(make), repeats=repeats, warmup=1, info=info, target="ratios only (shared machine)"
    )


def cases(quick: bool) -> list[Case]:
    # the ManyDepth-like student as the paper profile's ``baselines.manydepth`` defines it (own init: no weights file)
    baseline = {
        k: v for k, v in profile_params("paper").baselines.manydepth.overrides().items() if k != "encoder.weights"
    }
    if quick:
        b, h, w = 1, 64, 128
        return [
            _case("teacher embedded 1x64x128", _teacher_maker(TeacherConfig(), b, h, w), (b, 3, h, w), 1),
            _case("student groupmamba embedded 1x64x128", _student_maker(StudentConfig(), b, h, w), (b, 3, h, w), 1),
        ]
    out = []
    b, h, w = 1, 192, 640
    out.append(_case("teacher paper 1x192x640", _teacher_maker(paper_teacher_config(), b, h, w), (b, 3, h, w), 3))
    out.append(
        _case(
            "student groupmamba_tiny+pbu paper 1x192x640",
            _student_maker(paper_student_config(), b, h, w),
            (b, 3, h, w),
            3,
        )
    )
    out.append(
        _case(
            "student resnet18+plain paper 1x192x640",
            _student_maker(with_overrides(paper_student_config(), baseline), b, h, w),
            (b, 3, h, w),
            3,
        )
    )
    b, h, w = 4, 96, 320
    out.append(_case("teacher embedded 4x96x320", _teacher_maker(TeacherConfig(), b, h, w), (b, 3, h, w), 5))
    out.append(
        _case("student groupmamba+pbu embedded 4x96x320", _student_maker(StudentConfig(), b, h, w), (b, 3, h, w), 5)
    )
    out.append(
        _case(
            "student resnet18+plain embedded 4x96x320",
            _student_maker(with_overrides(StudentConfig(), {**baseline, "encoder.width": 0.25}), b, h, w),
            (b, 3, h, w),
            5,
        )
    )
    return out
