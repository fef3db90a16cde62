"""The loss stack (eqs. (3)-(17)) forward + backward: paper size and embedded default, fp32 vs bf16 autocast,
monodepth2's box SSIM vs kornia's Gaussian SSIM, and the triplet loss with/without recomputation.

The "network outputs" are leaf tensors (depth per scale, decoder features at H/2, H/4, H/8 with monodepth2's
32/64/128 channels, a log-variance per scale); the bf16 variant casts them to bf16, as a bf16-autocast network
would emit them, and runs the objective under ``torch.autocast(dtype=bfloat16)``. The motion mask is a few
rectangles ("cars"), so the triplet loss has realistic boundary anchors.

Run: ``.venv/bin/python -m benchmarks --only losses`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

from typing import Any

import torch

from benchmarks.harness import Case, Variant
from umdepth.geometry import pose_vec_to_mat
from umdepth.losses import (
    ObjectiveConfig,
    ObjectiveInputs,
    build_objective,
    isolated_triplet_loss,
    photometric_error,
    ssim_stats,
)

DEC_CHANNELS = {1: 32, 2: 64, 3: 128}


def make_inputs(b: int, h: int, w: int, seed: int = 0) -> dict[str, Any]:
    """Leaf tensors standing in for a batch and the networks' outputs."""
    g = torch.Generator().manual_seed(seed)
    K = torch.eye(4).expand(b, 4, 4).clone()
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = 0.58 * w, 1.92 * h, 0.5 * w - 0.5, 0.5 * h - 0.5
    motion = torch.zeros(b, 1, h, w, dtype=torch.bool)
    for i in range(3):  # three "cars" per image
        y0, x0 = int(h * (0.45 + 0.1 * i)), int(w * (0.1 + 0.3 * i))
        motion[:, :, y0 : y0 + h // 5, x0 : x0 + w // 8] = True
    return {
        "target": torch.rand(b, 3, h, w, generator=g),
        "sources": {f: torch.rand(b, 3, h, w, generator=g) for f in (-1, 1)},
        "poses": {
            f: pose_vec_to_mat(0.01 * torch.randn(b, 3, generator=g), 0.1 * torch.randn(b, 3, generator=g))
            for f in (-1, 1)
        },
        "K": K,
        "inv_K": torch.linalg.inv(K),
        "depth": {s: (torch.rand(b, 1, h >> s, w >> s, generator=g) * 20 + 1).requires_grad_() for s in range(4)},
        "teacher_depth": torch.rand(b, 1, h, w, generator=g) * 20 + 1,
        "cost_volume_depth": torch.rand(b, 1, h // 4, w // 4, generator=g) * 20 + 1,
        "augmented": torch.rand(b, generator=g) < 0.5,
        "motion_mask": motion,
        "triplet_features": {
            s: torch.randn(b, c, h >> s, w >> s, generator=g).requires_grad_() for s, c in DEC_CHANNELS.items()
        },
        "log_variance": {s: torch.zeros(b, 1, h >> s, w >> s).requires_grad_() for s in range(4)},
    }


def _leaves(x: dict[str, Any]) -> list[torch.Tensor]:
    return [*x["depth"].values(), *x["triplet_features"].values(), *x["log_variance"].values()]


def _objective_step(x: dict[str, Any], ssim_window: str, bf16: bool) -> float:
    for t in _leaves(x):
        t.grad = None
    obj = build_objective(ObjectiveConfig(ssim_window=ssim_window))  # type: ignore[arg-type]
    cast = (lambda t: t.bfloat16()) if bf16 else (lambda t: t)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        inputs = ObjectiveInputs(
            target=x["target"],
            sources=x["sources"],
            poses=x["poses"],
            K=x["K"],
            inv_K=x["inv_K"],
            depth={s: cast(d) for s, d in x["depth"].items()},
            teacher_depth=x["teacher_depth"],
            cost_volume_depth=x["cost_volume_depth"],
            augmented=x["augmented"],
            motion_mask=x["motion_mask"],
            triplet_features={s: cast(f) for s, f in x["triplet_features"].items()},
            log_variance={s: cast(v) for s, v in x["log_variance"].items()},
        )
        total, _ = obj(inputs, generator=torch.Generator().manual_seed(0))
    total.backward()
    return float(total.detach())


def _objective_case(name: str, b: int, h: int, w: int, repeats: int) -> Case:
    def variant(label: str, ssim_window: str, bf16: bool) -> Variant:
        return Variant(label, lambda x: _objective_step(x, ssim_window, bf16), setup=lambda: make_inputs(b, h, w))

    return Case(
        name=name,
        variants=[
            variant("fp32 box3-SSIM", "box3", False),
            variant("bf16-autocast box3-SSIM", "box3", True),
            variant("fp32 kornia-gauss11-SSIM", "gaussian11", False),
        ],
        repeats=repeats,
        info={"batch": b, "height": h, "width": w, "terms": "all five", "scales": 4, "sources": 2},
        target="fp32 box3 is the reference; bf16 / kornia columns are ratios",
    )


def _pe_case(b: int, h: int, w: int, repeats: int) -> Case:
    def setup() -> tuple[torch.Tensor, torch.Tensor]:
        g = torch.Generator().manual_seed(1)
        return torch.rand(b, 3, h, w, generator=g).requires_grad_(), torch.rand(b, 3, h, w, generator=g)

    def setup_shared() -> tuple[torch.Tensor, torch.Tensor, Any]:
        pred, tgt = setup()
        return pred, tgt, ssim_stats(tgt)  # what the objective does: the target filtered once per step

    def step(state: tuple[Any, ...], window: str) -> None:
        pred, tgt = state[:2]
        stats = state[2] if len(state) > 2 else None
        pred.grad = None
        photometric_error(pred, tgt, ssim_window=window, target_stats=stats).mean().backward()  # type: ignore[arg-type]

    return Case(
        name=f"pe fwd+bwd {b}x3x{h}x{w}",
        variants=[
            Variant("box3 (monodepth2)", lambda s: step(s, "box3"), setup),
            Variant("box3 + shared target stats", lambda s: step(s, "box3"), setup_shared),
            Variant("kornia gauss11", lambda s: step(s, "gaussian11"), setup),
        ],
        repeats=repeats,
        info={
            "shape": [b, 3, h, w],
            "note": "shared stats: the target's E[y], E[y^2] are filtered once outside the timed call",
        },
    )


def _box_filter_case(b: int, h: int, w: int, repeats: int) -> Case:
    """The 3x3 reflect-padded mean of SSIM's five statistics: avg_pool2d (monodepth2) vs depthwise conv (ours)."""
    import torch.nn.functional as F

    from umdepth.losses.photometric import _box3

    def setup() -> torch.Tensor:
        return torch.rand(b, 15, h, w, generator=torch.Generator().manual_seed(2)).requires_grad_()

    def pool(t: torch.Tensor) -> None:
        t.grad = None
        F.avg_pool2d(F.pad(t, (1, 1, 1, 1), mode="reflect"), 3, stride=1).sum().backward()

    def conv(t: torch.Tensor) -> None:
        t.grad = None
        _box3(t).sum().backward()

    return Case(
        name=f"box3 filter fwd+bwd {b}x15x{h}x{w}",
        variants=[Variant("avg_pool2d", pool, setup), Variant("depthwise conv2d (ours)", conv, setup)],
        repeats=repeats,
        info={"shape": [b, 15, h, w]},
    )


def _triplet_case(b: int, h: int, w: int, repeats: int) -> Case:
    def setup() -> dict[str, Any]:
        return make_inputs(b, h, w)

    def step(x: dict[str, Any], recompute: bool) -> None:
        for f in x["triplet_features"].values():
            f.grad = None
        loss = sum(
            isolated_triplet_loss(f, x["motion_mask"], recompute=recompute) for f in x["triplet_features"].values()
        )
        loss.backward()  # type: ignore[union-attr]

    return Case(
        name=f"triplet L1-3 fwd+bwd b{b} {h}x{w}",
        variants=[
            Variant("recompute (default)", lambda x: step(x, True), setup),
            Variant("no recompute", lambda x: step(x, False), setup),
        ],
        repeats=repeats,
        info={"levels": DEC_CHANNELS},
    )


def cases(quick: bool) -> list[Case]:
    if quick:
        return [
            _objective_case("objective fwd+bwd quick b2 48x160", 2, 48, 160, 1),
            _pe_case(2, 48, 160, 1),
            _box_filter_case(2, 48, 160, 1),
            _triplet_case(2, 48, 160, 1),
        ]
    return [
        _objective_case("objective fwd+bwd paper b12 192x640", 12, 192, 640, 3),
        _objective_case("objective fwd+bwd embedded b8 96x320", 8, 96, 320, 5),
        _pe_case(12, 192, 640, 3),
        _box_filter_case(8, 96, 320, 7),
        _triplet_case(12, 192, 640, 3),
    ]
