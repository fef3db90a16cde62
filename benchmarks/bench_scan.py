"""Selective scan fwd+bwd: mambapy's pscan (baseline) vs our fast chunked scan vs the reference loop.

Batch 2, D 128, d_state 1 (GroupMamba) and 16 (Mamba default), L 1920 (a 24x80 map) and 7680
(48x160, stage 1 of a 192x640 image); standard initialisation (A = -(1..N), dt bias from
softplus^-1 of log-uniform [1e-3, 0.1]). Every variant computes y and the gradients of all seven
inputs (``torch.autograd.grad`` with a fixed output gradient) and is checked for NaN/inf once, untimed.

mambapy is run in its own layout (tokens (B, L, D), B/C shared by all channels, softplus outside, as
its ``MambaBlock.selective_scan``); ours in the same token-major layout (``layout="tokens"``) and in the
CUDA kernel's (B, D, L) contract layout (which adds transposes). Run:
``.venv/bin/python -m benchmarks --only scan``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from benchmarks.harness import Case, Variant

ARGS = ("u", "delta", "A", "B", "C", "D", "delta_bias")


def _inputs_tokens(b: int, d: int, length: int, n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    dt = torch.exp(torch.rand(d, generator=gen) * (math.log(0.1) - math.log(1e-3)) + math.log(1e-3))
    return {
        "u": torch.randn(b, length, d, generator=gen),
        "delta": torch.randn(b, length, d, generator=gen),
        "A": -torch.arange(1, n + 1, dtype=torch.float32).repeat(d, 1),
        "B": torch.randn(b, length, 1, n, generator=gen),
        "C": torch.randn(b, length, 1, n, generator=gen),
        "D": torch.ones(d),
        "delta_bias": dt + torch.log(-torch.expm1(-dt)),
    }


def _mambapy_scan(u, delta, A, B, C, D, delta_bias):
    """mambapy's selective scan on token-major inputs (its MambaBlock.selective_scan + softplus)."""
    from mambapy.pscan import pscan

    dt = F.softplus(delta + delta_bias)  # (b, L, d)
    delta_a = torch.exp(dt.unsqueeze(-1) * A)  # (b, L, d, n)
    bx = dt.unsqueeze(-1) * B[:, :, 0].unsqueeze(2) * u.unsqueeze(-1)  # (b, L, d, n)
    hs = pscan(delta_a, bx)
    y = (hs @ C[:, :, 0].unsqueeze(-1)).squeeze(3)
    return y + D * u


def _ours(layout: str, impl: str):
    from umdepth.models.scan import selective_scan

    def run(u, delta, A, B, C, D, delta_bias):
        if layout == "tokens":
            return selective_scan(u, delta, A, B, C, D, delta_bias, impl=impl, layout="tokens")
        # The kernel's contract layout: (b, d, L) and (b, G, N, L) inputs, prepared outside the timing.
        return selective_scan(u, delta, A, B, C, D, delta_bias, impl=impl)

    return run


def _variant(name: str, fn, inputs: dict[str, torch.Tensor], channels: bool) -> Variant:
    def setup():
        x = dict(inputs)
        if channels:
            x = {
                k: (
                    v.transpose(1, 2).contiguous()
                    if k in ("u", "delta")
                    else v.permute(0, 2, 3, 1).contiguous()
                    if k in ("B", "C")
                    else v
                )
                for k, v in x.items()
            }
        leaves = [x[k].clone().requires_grad_() for k in ARGS]
        gy_shape = leaves[0].shape
        gy = torch.randn(gy_shape, generator=torch.Generator().manual_seed(1))
        y = fn(*leaves)
        grads = torch.autograd.grad(y, leaves, gy)
        bad = [k for k, t in zip(("y", *ARGS), (y, *grads)) if not torch.isfinite(t).all()]
        if bad:
            raise RuntimeError(f"{name}: non-finite values in {bad}")
        return leaves, gy

    def run(state):
        leaves, gy = state
        y = fn(*leaves)
        torch.autograd.grad(y, leaves, gy)

    return Variant(name, run, setup)


def cases(quick: bool) -> list[Case]:
    b, d = 2, 128
    shapes = [(1, 1920), (1, 7680), (16, 1920), (16, 7680)]
    if quick:
        b, d, shapes = 1, 8, [(1, 64), (16, 64)]
    out = []
    for n, length in shapes:
        inputs = _inputs_tokens(b, d, length, n)
        variants = [
            _variant("mambapy.pscan", _mambapy_scan, inputs, channels=False),
            _variant("fast (tokens layout)", _ours("tokens", "fast"), inputs, channels=False),
            _variant("fast (B,D,L contract)", _ours("channels", "fast"), inputs, channels=True),
            _variant("reference loop (B,D,L)", _ours("channels", "reference"), inputs, channels=True),
        ]
        heavy = n * length >= 16 * 7680
        out.append(
            Case(
                name=f"scan fwd+bwd N={n} L={length}",
                variants=variants,
                repeats=3 if heavy else 7,
                warmup=1,
                info={"batch": b, "channels": d, "d_state": n, "length": length, "dtype": "float32", "groups": 1},
                target="fast >= 2x mambapy at N=1, L=7680" if (n, length) == (1, 7680) else "",
            )
        )
    return out
