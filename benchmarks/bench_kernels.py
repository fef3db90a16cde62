"""Single kernels the training step spends its time in, against the form they replaced.

Cases:

- ``dilated depthwise 3x3``: the refiner's dilated depthwise conv (PBU-HRNet, dilations 2 and 4),
  forward + backward, as ``F.conv2d(..., dilation=d, groups=C)`` (the baseline, the form it
  replaced) vs :func:`umdepth.models.refine.dilated_depthwise_conv3x3` (an undilated depthwise conv over
  the ``d x d`` sub-grids). Sizes: the embedded student's refiner inputs (4 x 32 x 64 x 192 and
  4 x 32 x 32 x 96) and the paper size 1 x 32 x 192 x 640.
- ``refiner depthwise 3x3`` and ``refiner pointwise 1x1``: the first separable conv of the residual logit
  refiner, whose input is the 128 bin logits and the 16-channel decoder feature at full resolution
  (``C = 144``), forward + backward. Depthwise: one ``F.conv2d(groups=C)`` (shipped) vs the same conv over
  16-channel slices, concatenated. Pointwise 144 -> 32: ``F.conv2d`` (shipped) vs a batched matmul over the
  flattened map. Alternatives that were measured, not shipped (docs/performance.md). Sizes: the embedded
  student's 4 x 144 x 64 x 192 and the paper's 1 x 144 x 192 x 640.

Run: ``OMP_WAIT_POLICY=PASSIVE .venv/bin/python -m benchmarks --only kernels`` (``--quick``: tiny sizes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
import torch.nn.functional as F

from benchmarks.harness import Case, Variant
from umdepth.models.refine import dilated_depthwise_conv3x3

Conv = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, int], torch.Tensor]


def dilated_conv_before(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None, d: int) -> torch.Tensor:
    """The refiner's dilated depthwise conv in the form it replaced (``F.conv2d`` with ``dilation=d``)."""
    return F.conv2d(x, w, b, padding=d, dilation=d, groups=x.shape[1])


def _variant(name: str, conv: Conv, shape: tuple[int, int, int, int], dilation: int) -> Variant:
    def setup() -> dict[str, Any]:
        g = torch.Generator().manual_seed(0)
        c = shape[1]
        x = torch.randn(shape, generator=g).requires_grad_()
        w = torch.randn(c, 1, 3, 3, generator=g).requires_grad_()
        b = torch.randn(c, generator=g).requires_grad_()
        return {"x": x, "w": w, "b": b, "g": torch.randn(shape, generator=g)}

    def run(s: dict[str, Any]) -> None:
        for t in (s["x"], s["w"], s["b"]):
            t.grad = None
        y = conv(s["x"], s["w"], s["b"], dilation)
        y.backward(s["g"])

    return Variant(name=name, fn=run, setup=setup, info={"dilation": dilation})


def _case(name: str, variants: list[Variant], shape: tuple[int, int, int, int], repeats: int) -> Case:
    """A forward + backward case of ``variants`` on one fp32 input ``shape`` (the shape ends the name)."""
    return Case(
        name=f"{name} {'x'.join(map(str, shape))}",
        variants=variants,
        repeats=repeats,
        warmup=1,
        info={"input": list(shape), "dtype": "float32", "pass": "forward + backward (input, weight, bias grads)"},
        target="ratios only (shared machine)",
    )


def dilated_case(shape: tuple[int, int, int, int], dilation: int, repeats: int) -> Case:
    variants = [
        _variant("conv2d dilated (before)", dilated_conv_before, shape, dilation),
        _variant("sub-grid", dilated_depthwise_conv3x3, shape, dilation),
    ]
    return _case(f"dilated depthwise 3x3 d={dilation}", variants, shape, repeats)


def _depthwise_slices(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None, d: int) -> torch.Tensor:
    parts = zip(x.split(16, dim=1), w.split(16, dim=0), b.split(16, dim=0) if b is not None else [None] * x.shape[1])
    return torch.cat([F.conv2d(xc, wc, bc, padding=d, dilation=d, groups=xc.shape[1]) for xc, wc, bc in parts], 1)


def refiner_depthwise_case(shape: tuple[int, int, int, int], repeats: int) -> Case:
    variants = [
        _variant("conv2d (shipped)", dilated_conv_before, shape, 1),  # at d = 1: the plain depthwise conv
        _variant("16-channel slices", _depthwise_slices, shape, 1),
    ]
    return _case("refiner depthwise 3x3", variants, shape, repeats)


def _pointwise_variant(name: str, matmul: bool, shape: tuple[int, int, int, int], out_channels: int) -> Variant:
    def setup() -> dict[str, Any]:
        g = torch.Generator().manual_seed(0)
        b, c, h, w = shape
        return {
            "x": torch.randn(shape, generator=g).requires_grad_(),
            "w": torch.randn(out_channels, c, 1, 1, generator=g).requires_grad_(),
            "b": torch.randn(out_channels, generator=g).requires_grad_(),
            "g": torch.randn(b, out_channels, h, w, generator=g),
        }

    def run(s: dict[str, Any]) -> None:
        x, w, bias = s["x"], s["w"], s["b"]
        for t in (x, w, bias):
            t.grad = None
        if matmul:
            n, c, h, wd = x.shape
            flat = torch.baddbmm(bias.view(1, -1, 1), w.view(1, out_channels, c).expand(n, -1, -1), x.reshape(n, c, -1))
            y = flat.view(n, out_channels, h, wd)
        else:
            y = F.conv2d(x, w, bias)
        y.backward(s["g"])

    return Variant(name=name, fn=run, setup=setup, info={"out_channels": out_channels})


def refiner_pointwise_case(shape: tuple[int, int, int, int], out_channels: int, repeats: int) -> Case:
    variants = [
        _pointwise_variant("conv2d (shipped)", False, shape, out_channels),
        _pointwise_variant("batched matmul", True, shape, out_channels),
    ]
    return _case(f"refiner pointwise 1x1 {shape[1]}->{out_channels}", variants, shape, repeats)


def cases(quick: bool) -> list[Case]:
    if quick:
        return [
            dilated_case((1, 4, 8, 16), 2, repeats=1),
            refiner_depthwise_case((1, 20, 8, 16), repeats=1),
            refiner_pointwise_case((1, 20, 8, 16), 4, repeats=1),
        ]
    refiner = ((4, 144, 64, 192), (1, 144, 192, 640))
    return (
        [
            dilated_case(shape, d, repeats=7)
            for shape in ((4, 32, 64, 192), (4, 32, 32, 96), (1, 32, 192, 640))
            for d in (2, 4)
        ]
        + [refiner_depthwise_case(shape, repeats=9) for shape in refiner]
        + [refiner_pointwise_case(shape, 32, repeats=9) for shape in refiner]
    )
