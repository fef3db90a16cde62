"""The full training step as the loop runs it: forward, objective, backward, Adam, lr scheduler.

Cases (one model and size each; variants interleaved in one process; ``fp32`` is the baseline):

- ``teacher``: the Monodepth2-like teacher stage (teacher depth + pose net, automasked photometric +
  smoothness) with :func:`umdepth.training.teacher_step.make_teacher_step`;
- ``student``: full UM-Depth (GroupMamba + cost volume + PBU-HRNet, all five terms of eq. (17), the
  teacher's own loss before the freeze) with :func:`umdepth.training.student_step.make_student_step`;
- ``manydepth``: the ManyDepth-like baseline (``baselines.manydepth``: ResNet18 + plain decoder,
  photometric + smoothness + consistency);
- ``resnet34``: the Table IV ResNet34 student (``ablations.resnet34``);

each at (a) the embedded size: ``training.<run>.height/width`` and ``train.batch_size`` with the
architectures of ``/work/main/params.yaml`` (:func:`umdepth.config.load_params` on the committed file,
so the bench follows the profile), and (b) ``1 x 3 x 192 x 640`` with the paper profile's widths
(:func:`umdepth.config.profile_params` ``"paper"``, ImageNet weights paths nulled: random init).

Variants are the loop's own switches, ``train.precision`` and ``train.channels_last`` (a copy of the
run's :class:`~umdepth.training.TrainConfig` with them replaced): ``fp32`` (contiguous), ``bf16``
(autocast), ``bf16+cl`` (autocast + channels_last), and ``fp32 NaN-fill (before)``: fp32 with
``torch.utils.deterministic.fill_uninitialized_memory`` back on, as every step ran before
:func:`~umdepth.training.determinism.configure` turned it off (its ratio < 1 is that change's gain). One
timed call is one loop step, built from :mod:`umdepth.training.loop`'s pieces in the loop's order (the
loop has no per-step function to call): ``to_device(batch, channels_last=...)``,
``torch.autocast(..., enabled=precision == "bf16")`` around the step function, the finite-loss check,
``zero_grad`` / ``backward`` / Adam (:func:`~umdepth.training.schedule.build_optimizer` over the model's
parameter groups) / the ``LambdaLR`` schedule, under the run's ``configure(threads, deterministic)``.
The step is one before the teacher freeze (the first 3/4 of a student run; after it the teacher is not
trained).

Inputs are synthetic (:func:`synthetic_batch`): smooth random textures panning by a few pixels
between frames, KITTI's normalised K, all frames valid, no matching augmentation, and a cached flow
with a moving block so the motion mask of eq. (12) and the triplet term have moving and static
pixels. Every term the run has is computed (checked once per case at build time).

Each variant's info records ``images_per_step`` and ``images_per_s`` (median over its own timed calls
after the first). Run: ``OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m benchmarks --only training``
(``--quick``: tiny networks at 1 x 64 x 64).

In-process interference (measured): variants that share a process slow each other, and unevenly.
The embedded UM-Depth student, 2 threads: each variant alone in its process fp32 ~830 ms, bf16+cl ~620 ms
(1.33x); the two interleaved in one process fp32 1222, bf16+cl 1296 ms (0.94x); with
``ONEDNN_PRIMITIVE_CACHE_CAPACITY=16384`` 952 / 857 ms (1.11x); even two fp32 copies of the step interleaved
run 10-25 % slower than one alone. So this module's ratios understate bf16+cl at the embedded size; the
precision decisions rest on :mod:`benchmarks.bench_step_settings`, which holds each variant in its own worker
process (docs/performance.md, "In-process interference of bench variants").

Threads: every case runs at the harness's thread count (:data:`HOST_THREADS`), not the profile's
``train.threads``: the paper profile's 8 threads on a 2-core box oversubscribe the cores (the 192 x 640 cases
once ran so, and bf16 looked 3x slower than fp32 there: docs/performance.md, "Thread count of the benchmark cases").

Known problem (torch 2.13 CPU), avoided: under bf16 autocast the weight gradient of a *dilated*
depthwise conv is wrong (NaN / garbage; some shapes segfault). The PBU-HRNet refiner (dilations 1, 2, 4)
now runs those convs as undilated convs over sub-grids (:func:`umdepth.models.refine.dilated_depthwise_conv3x3`),
whose bf16 gradients are right, so the ``bf16+cl`` students train with finite gradients, as the loop
runs them. ``LoopStep(sanitize_grads=True)`` still zeroes non-finite gradient entries before Adam
(counted in ``info.steps_with_non_finite_grads``) for experiments with other kernels; a NaN loss, where
the loop would stop, is recorded in ``info.non_finite`` either way.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from benchmarks.harness import Case, Variant
from umdepth.config import Params, load_params, profile_params
from umdepth.data.kitti_calib import KITTI_NORMALISED_K
from umdepth.losses import build_objective
from umdepth.models.build import build_pose, build_teacher, count_parameters, with_overrides
from umdepth.stages.sections import StudentRunConfig, TeacherRunConfig
from umdepth.training.config import TrainConfig
from umdepth.training.determinism import configure, restore_settings
from umdepth.training.loop import NonFiniteLossError, StepContext, _finite_values, resolve_device, to_device
from umdepth.training.schedule import Schedule, build_optimizer, build_scheduler, resolve_param_groups
from umdepth.training.student_step import make_student_step
from umdepth.training.student_system import build_student_system
from umdepth.training.teacher_step import TeacherSystem, make_teacher_step

__all__ = [
    "PARAMS_PATH",
    "MODELS",
    "PRECISION_VARIANTS",
    "TrainingSetup",
    "build_setup",
    "synthetic_batch",
    "LoopStep",
    "cases",
]

#: the committed params file the embedded cases follow
PARAMS_PATH = Path(__file__).resolve().parents[1] / "params.yaml"
MODELS = ("teacher", "student", "manydepth", "resnet34")
#: (name, train.precision, train.channels_last)
PRECISION_VARIANTS = (("fp32", "fp32", False), ("bf16", "bf16", False), ("bf16+cl", "bf16", True))
#: the fp32 step as it ran earlier: torch's NaN fill of every ``torch.empty`` left on (it comes with
#: ``use_deterministic_algorithms``; :func:`umdepth.training.determinism.configure` now turns it off)
NAN_FILL_VARIANT = "fp32 NaN-fill (before)"
#: the paper profile names ImageNet checkpoints that are not shipped: random init instead
_NO_WEIGHTS = (
    "models.teacher.encoder.weights=null",
    "models.pose.encoder.weights=null",
    "models.student.encoder.weights=null",
    "ablations.resnet34.model.encoder.weights=null",
    "baselines.manydepth.model.encoder.weights=null",
)
#: the run's schedule length: long enough that no lr decay or freeze happens while timing
_TOTAL_STEPS = 1_000_000
#: the harness's thread count (``--threads``, else torch's default: one per available core), read at import.
#: Every case runs at it: the paper profile's ``train.threads: 8`` on a 2-core box oversubscribes the cores
#: and made bf16 weight gradients 25x slower (docs/performance.md, "Thread count of the benchmark cases")
HOST_THREADS = torch.get_num_threads()


def paper_params() -> Params:
    """The paper profile (192 x 640, paper widths) without the ImageNet weights paths."""
    return profile_params("paper", PARAMS_PATH, overrides=_NO_WEIGHTS)


def embedded_params() -> Params:
    """``params.yaml`` as committed (the embedded profile unless another one was applied)."""
    return load_params(PARAMS_PATH)


# ------------------------------------------------------------------------------ inputs ----
def _texture(b: int, h: int, w: int, generator: torch.Generator) -> torch.Tensor:
    coarse = torch.rand(b, 3, max(h // 8, 2), max(w // 8, 2), generator=generator)
    return F.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False).clamp_(0.0, 1.0)


def intrinsics(b: int, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 4, 4) K of KITTI's normalised intrinsics at ``h x w`` and its inverse (monodepth2)."""
    K = torch.as_tensor(KITTI_NORMALISED_K, dtype=torch.float32).clone()
    K[0] *= w
    K[1] *= h
    K = K[None].repeat(b, 1, 1)
    return K, torch.linalg.inv(K)


def synthetic_batch(
    b: int, h: int, w: int, frame_ids: tuple[int, ...], *, flow_source: int | None = None, seed: int = 0
) -> dict[Any, Any]:
    """A collated monodepth2-style training batch (CPU) of ``b`` items at ``h x w``.

    Frames are one smooth texture panned by 2 pixels per frame offset; ``color_aug`` is a brightness
    change of ``color``. With ``flow_source`` the batch carries the student's cached-flow keys: a
    flow that is the panning shift everywhere except a moving block (a quarter of the image) that
    moves 8 more pixels, so eq. (12) finds moving and static pixels.
    """
    g = torch.Generator().manual_seed(seed)
    pad = 2 * max(abs(f) for f in frame_ids) + 1
    wide = _texture(b, h, w + 2 * pad, g)
    batch: dict[Any, Any] = {}
    for f in frame_ids:
        img = wide[..., pad + 2 * f : pad + 2 * f + w].contiguous()
        batch[("color", f, 0)] = img
        batch[("color_aug", f, 0)] = (img * 1.1).clamp(0.0, 1.0)
        batch[("valid", f)] = torch.ones(b, dtype=torch.bool)
    batch[("K", 0)], batch[("inv_K", 0)] = intrinsics(b, h, w)
    batch["static_camera"] = torch.zeros(b, dtype=torch.bool)
    batch["no_pose"] = torch.zeros(b, dtype=torch.bool)
    if flow_source is not None:
        flow = torch.zeros(b, 2, h, w)
        flow[:, 0] = 2.0 * flow_source
        flow[:, 0, h // 4 : h // 2, w // 4 : w // 2] += 8.0
        batch[("flow", 0, flow_source)] = flow
        batch[("flow_valid", 0, flow_source)] = torch.ones(b, dtype=torch.bool)
    return batch


# ------------------------------------------------------------------------------ models ----
@dataclass
class TrainingSetup:
    """What one training run consists of: the learnable system, its step function, its batch."""

    name: str
    system: nn.Module
    step_fn: Callable[[Any, StepContext], Any]
    batch: dict[Any, Any]
    train: TrainConfig
    terms: tuple[str, ...]

    @property
    def images_per_step(self) -> int:
        return int(self.batch[("color", 0, 0)].shape[0])


def _run_config(params: Params, model: str) -> TeacherRunConfig | StudentRunConfig:
    return params.training.teacher if model == "teacher" else params.training.student


def build_setup(
    params: Params,
    model: str,
    *,
    height: int | None = None,
    width: int | None = None,
    batch_size: int | None = None,
    tiny: bool = False,
    seed: int = 0,
) -> TrainingSetup:
    """Build ``model`` (one of :data:`MODELS`) as its stage does (``umdepth/stages/train.py``).

    Args:
        params: the params (embedded or paper profile).
        model: ``teacher``, ``student`` (full UM-Depth), ``manydepth`` (``baselines.manydepth``) or
            ``resnet34`` (``ablations.resnet34``).
        height, width, batch_size: default: the run section's ``height``, ``width``, ``train.batch_size``.
        tiny: shrink every network to a few channels (``--quick``: checks the bench runs, times nothing).
        seed: seed of the weight init and of the batch.
    """
    if model not in MODELS:
        raise ValueError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
    run = _run_config(params, model)
    h, w = int(height or run.height), int(width or run.width)
    b = int(batch_size or run.train.batch_size)
    models = _tiny_models(params) if tiny else params.models
    torch.manual_seed(seed)
    if model == "teacher":
        assert isinstance(run, TeacherRunConfig)
        system: nn.Module = TeacherSystem(build_teacher(models.teacher), build_pose(models.pose))
        objective = build_objective(run.objective)
        step = make_teacher_step(system, objective, source_ids=run.source_ids)  # type: ignore[arg-type]
        batch = synthetic_batch(b, h, w, tuple(sorted({0, *run.source_ids})), seed=seed)
        terms = tuple(run.objective.terms)
    else:
        assert isinstance(run, StudentRunConfig)
        variant = {
            "student": None,
            "manydepth": params.baselines.manydepth,
            "resnet34": params.ablations.get("resnet34"),
        }[model]
        if model == "resnet34" and variant is None:
            raise KeyError("ablations: the params have no row 'resnet34'")
        student_cfg = models.student if variant is None else variant.student_config(models.student)
        if tiny and variant is not None and student_cfg.encoder.name.startswith("resnet"):
            student_cfg = with_overrides(student_cfg, {"encoder.width": 0.0625})
        objective_cfg = run.objective if variant is None else variant.objective_config(run.objective)
        system = build_student_system(models.teacher, models.pose, student_cfg)
        step = make_student_step(system, objective_cfg, step_cfg=run.step)
        ids = tuple(sorted({0, *run.step.source_ids, run.step.lookup_id, run.step.flow_source}))
        flow = run.step.flow_source if "triplet" in objective_cfg.terms else None
        batch = synthetic_batch(b, h, w, ids, flow_source=flow, seed=seed)
        terms = tuple(objective_cfg.terms) + (
            ("teacher/photometric", "teacher/smoothness") if run.step.teacher_loss else ()
        )
    return TrainingSetup(model, system, step, batch, dataclasses.replace(run.train, threads=HOST_THREADS), terms)


def _tiny_models(params: Params) -> Any:
    """``params.models`` shrunk to a few channels (the architecture families kept)."""
    m = params.models
    teacher = with_overrides(m.teacher, {"encoder.width": 0.0625, "decoder_channels": [4, 4, 8, 8, 16]})
    pose = with_overrides(m.pose, {"encoder.width": 0.0625, "hidden_channels": 8})
    student = with_overrides(m.student, {
        "encoder.name": "groupmamba", "encoder.stem_channels": 8, "encoder.dims": [16, 16, 16, 16],
        "encoder.depths": [1, 1, 1, 1], "encoder.mlp_ratios": None, "pbu.channels": [4, 4, 8, 8, 8, 8], "pbu.n_bins": 8,
        "pbu.bin_width_hidden": 8, "pbu.bin_logit_hidden": 8, "pbu.prompt_size": [2, 4], "pbu.refine_hidden": 16,
        "plain_channels": [4, 4, 8, 8, 16], "cost_volume.num_depth_bins": 8,
    })  # fmt: skip
    return dataclasses.replace(m, teacher=teacher, pose=pose, student=student)


# -------------------------------------------------------------------------- the step ----
class LoopStep:
    """One optimiser step of :func:`umdepth.training.train`, with the run's precision switches.

    Built like the loop builds its state: model on the device (channels_last if asked), the
    model's parameter groups, Adam, the LambdaLR schedule. :meth:`__call__` runs the loop body.

    Args:
        setup: the system, step function, batch and the run's TrainConfig.
        precision, channels_last: the loop switches (``train.precision``, ``train.channels_last``).
        sanitize_grads: replace non-finite gradient entries by 0 before Adam (NOT what the loop does;
            default off: the refiner's dilated convs no longer use the torch 2.13 CPU kernel whose bf16
            weight gradient is broken, see the module docstring). Adam's update is bounded by the lr,
            so finite garbage gradients would keep the weights finite and the kernels' cost unchanged.
            :attr:`grads_sanitized` counts the steps where it changed something.
    """

    def __init__(
        self,
        setup: TrainingSetup,
        *,
        precision: str,
        channels_last: bool,
        sanitize_grads: bool = False,
        nan_fill: bool = False,
    ) -> None:
        self.cfg = dataclasses.replace(setup.train, precision=precision, channels_last=channels_last)  # type: ignore[arg-type]
        self.cfg.validate()
        self.setup = setup
        self.device = resolve_device(self.cfg.device)
        model = setup.system
        model.to(self.device)
        if self.cfg.channels_last:
            model.to(memory_format=torch.channels_last)
        schedule = Schedule.from_config(self.cfg, _TOTAL_STEPS)
        frozen = tuple(self.cfg.freeze_groups) if schedule.freeze_step is not None else ()
        self.optimizer = build_optimizer(resolve_param_groups(model), self.cfg)
        self.scheduler = build_scheduler(self.optimizer, schedule, frozen)
        model.train()
        self.step = 0
        self.terms: dict[str, float] = {}
        self.non_finite: str | None = None  # the loop's NonFiniteLossError message, the first time it occurred
        self.sanitize_grads = bool(sanitize_grads)
        self.grads_sanitized = 0
        self.nan_fill = bool(nan_fill)
        self._params = [q for g in self.optimizer.param_groups for q in g["params"]]

    def __call__(self) -> float:
        """One step; returns the total loss.

        A NaN/inf loss, where the loop stops with :class:`~umdepth.training.loop.NonFiniteLossError`,
        is recorded in :attr:`non_finite` (first occurrence) and the step goes on: the kernels cost
        the same on NaN values, so the timing stays meaningful while the record says the run would
        have stopped.
        """
        cfg, device = self.cfg, self.device
        before = configure(
            threads=cfg.threads,
            deterministic=cfg.deterministic,
            device=device,
            retain_freed_memory=cfg.retain_freed_memory,
        )
        if self.nan_fill:
            torch.utils.deterministic.fill_uninitialized_memory = True  # restored by restore_settings
        try:
            ctx = StepContext(self.step, 0, _TOTAL_STEPS, False, device)
            batch = to_device(
                self.setup.batch, device, channels_last=cfg.channels_last, non_blocking=device.type == "cuda"
            )
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.precision == "bf16"):
                loss, terms = self.setup.step_fn(batch, ctx)
            try:
                value, self.terms = _finite_values(
                    loss, terms, step=self.step + 1, epoch=0, stage=f"bench_{self.setup.name}", last_checkpoint=None
                )
            except NonFiniteLossError as exc:
                value = float("nan")
                if self.non_finite is None:
                    self.non_finite = str(exc)
                    print(
                        f"[bench] WARNING {self.setup.name} precision={cfg.precision} "
                        f"channels_last={cfg.channels_last}: {exc} "
                        "(the loop would stop here; timing goes on)",
                        file=sys.stderr,
                        flush=True,
                    )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.sanitize_grads:
                grads = [q.grad for q in self._params if q.grad is not None]
                if not bool(torch.stack([torch.isfinite(g).all() for g in grads]).all()):
                    self.grads_sanitized += 1
                    for g in grads:
                        torch.nan_to_num_(g, nan=0.0, posinf=0.0, neginf=0.0)
            self.optimizer.step()
            self.scheduler.step()
            self.step += 1
            return value
        finally:
            restore_settings(before)


def _variant(
    make: Callable[[], TrainingSetup],
    name: str,
    precision: str,
    channels_last: bool,
    images: int,
    nan_fill: bool = False,
) -> Variant:
    info: dict[str, Any] = {
        "precision": precision,
        "channels_last": channels_last,
        "images_per_step": images,
        "nan_fill": nan_fill,
    }
    times: list[float] = []

    def run(step: LoopStep) -> None:
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
        timed = times[1:] or times  # the first call (warm-up) initialises Adam's state
        info["images_per_s"] = round(images / statistics.median(timed), 3)
        if step.non_finite is not None:
            info["non_finite"] = step.non_finite
        if step.grads_sanitized:
            info["steps_with_non_finite_grads"] = step.grads_sanitized

    return Variant(
        name=name,
        fn=run,
        setup=lambda: LoopStep(make(), precision=precision, channels_last=channels_last, nan_fill=nan_fill),
        info=info,
    )


def _check_terms(setup: TrainingSetup) -> dict[str, float]:
    """One fp32 step on a throw-away copy: every term of the run is computed and finite."""
    step = LoopStep(setup, precision="fp32", channels_last=False)
    step()
    missing = [t for t in setup.terms if t not in step.terms]
    if missing:
        raise RuntimeError(
            f"bench_training {setup.name}: the step did not compute the term(s) {missing} (got {sorted(step.terms)})"
        )
    return step.terms


def training_case(
    params: Params,
    model: str,
    label: str,
    *,
    height: int | None = None,
    width: int | None = None,
    batch_size: int | None = None,
    tiny: bool = False,
    repeats: int = 3,
) -> Case:
    """The three precision variants of one model's training step (``fp32`` first: the baseline), and the fp32
    step with torch's NaN fill of uninitialised memory back on (how every step ran earlier)."""

    def make() -> TrainingSetup:
        return build_setup(params, model, height=height, width=width, batch_size=batch_size, tiny=tiny)

    probe = make()
    terms = _check_terms(probe)
    b, _, h, w = probe.batch[("color", 0, 0)].shape
    info = {
        "input": [int(b), 3, int(h), int(w)],
        "parameters": count_parameters(probe.system),
        "terms": {k: round(v, 5) for k, v in terms.items()},
        "pass": "loop step: forward + objective + backward + Adam + lr schedule",
        "deterministic": probe.train.deterministic,
        "threads": probe.train.threads,
        "profile": params.profile,
    }
    variants = [_variant(make, n, p, cl, int(b)) for n, p, cl in PRECISION_VARIANTS]
    variants.append(_variant(make, NAN_FILL_VARIANT, "fp32", False, int(b), nan_fill=True))
    return Case(
        name=f"train {model} {label} {b}x{h}x{w}",
        variants=variants,
        repeats=repeats,
        warmup=1,
        info=info,
        target="best >= 2.5x fp32; ratios only (shared machine)",
    )


def cases(quick: bool) -> list[Case]:
    if quick:
        params = embedded_params()
        return [
            training_case(params, m, "tiny", height=64, width=64, batch_size=1, tiny=True, repeats=1) for m in MODELS
        ]
    out = []
    emb = embedded_params()
    for m in MODELS:
        out.append(training_case(emb, m, emb.profile, repeats=5))
    paper = paper_params()
    for m in MODELS:
        out.append(training_case(paper, m, "paper", height=192, width=640, batch_size=1, repeats=3))
    return out
