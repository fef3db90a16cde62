"""Selective scan: closed form, fast vs reference (values and gradients), gradcheck, extremes, errors."""

from __future__ import annotations

import math

import pytest
import torch

from umdepth.models.scan import selective_scan, selective_scan_reference
from umdepth.models.scan_chunked import default_chunk

SCAN_ARGS = ("u", "delta", "A", "B", "C", "D", "delta_bias")


def make_inputs(b, d, length, n, g, *, dtype=torch.float32, seed=0, dt_scale=1.0):
    """Random scan inputs at the standard initialisation (A = -(1..N), dt bias ~ softplus^-1 [1e-3, 0.1])."""
    gen = torch.Generator().manual_seed(seed)
    dt_init = torch.exp(torch.rand(d, generator=gen) * (math.log(0.1) - math.log(1e-3)) + math.log(1e-3))
    return {
        "u": torch.randn(b, d, length, generator=gen, dtype=dtype),
        "delta": dt_scale * torch.randn(b, d, length, generator=gen, dtype=dtype),
        "A": -torch.arange(1, n + 1, dtype=dtype).repeat(d, 1) * (0.5 + torch.rand(d, 1, generator=gen, dtype=dtype)),
        "B": torch.randn(b, g, n, length, generator=gen, dtype=dtype),
        "C": torch.randn(b, g, n, length, generator=gen, dtype=dtype),
        "D": torch.randn(d, generator=gen, dtype=dtype),
        "delta_bias": (dt_init + torch.log(-torch.expm1(-dt_init))).to(dtype),
    }


def values_and_grads(inputs, seed=1, **kw):
    leaves = {k: v.detach().clone().requires_grad_() for k, v in inputs.items() if v is not None}
    y = selective_scan(**leaves, **kw)
    gy = torch.randn(y.shape, generator=torch.Generator().manual_seed(seed)).to(y.dtype)
    grads = torch.autograd.grad(y, list(leaves.values()), gy)
    return y, dict(zip(leaves, grads))


def rel_err(a, b):
    """max |a - b| / max |b| (0 when both vanish)."""
    scale = b.abs().max()
    diff = (a - b).abs().max()
    return 0.0 if scale == 0 and diff == 0 else (diff / scale).item()


def assert_matches_reference(inputs, tol=1e-5, **kw):
    """The fast fp32 scan vs the reference loop run in float64 on the same inputs (the ground truth).

    (The fp32 reference itself drifts to ~1.1e-5 in the Δ gradient at extreme decays, so float64 it is.)
    """
    y_fast, g_fast = values_and_grads(inputs, impl="fast", **kw)
    ref_kw = {k: v for k, v in kw.items() if k != "chunk"}
    y_ref, g_ref = values_and_grads({k: v.double() for k, v in inputs.items()}, impl="reference", **ref_kw)
    y_fast, g_fast = y_fast.double(), {k: v.double() for k, v in g_fast.items()}
    assert torch.isfinite(y_fast).all() and torch.isfinite(y_ref).all()
    assert rel_err(y_fast, y_ref) <= tol, ("y", rel_err(y_fast, y_ref))
    for k in g_ref:
        assert torch.isfinite(g_fast[k]).all(), k
        assert rel_err(g_fast[k], g_ref[k]) <= tol, (k, rel_err(g_fast[k], g_ref[k]))


# ---------------------------------------------------------------- closed form ---------------------


@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_constant_inputs_closed_form(impl):
    # N = D = 1, Δ = c (no softplus), A = -a, B = C = u = 1: h_t = c (1 - q^(t+1)) / (1 - q), q = e^(-a c).
    length, a, c = 50, 0.7, 0.3
    ones = torch.ones(1, 1, length, dtype=torch.float64)
    y = selective_scan(
        ones,
        c * ones,
        torch.tensor([[-a]], dtype=torch.float64),
        ones[:, None],
        ones[:, None],
        delta_softplus=False,
        impl=impl,
        chunk=7,
    )
    q = math.exp(-a * c)
    t = torch.arange(length, dtype=torch.float64)
    torch.testing.assert_close(y[0, 0], c * (1 - q ** (t + 1)) / (1 - q), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_skip_softplus_and_groups_semantics(impl):
    # With C = 0 only the skip remains; with B of group 1 zero, channels of group 1 see only D u.
    x = make_inputs(2, 8, 30, 2, 2)
    x["C"] = torch.zeros_like(x["C"])
    torch.testing.assert_close(selective_scan(**x, impl=impl), x["D"][:, None] * x["u"])
    x = make_inputs(2, 8, 30, 2, 2)
    x["B"][:, 1] = 0
    y = selective_scan(**x, impl=impl)
    torch.testing.assert_close(y[:, 4:], x["D"][4:, None] * x["u"][:, 4:])
    assert (y[:, :4] - x["D"][:4, None] * x["u"][:, :4]).abs().max() > 1e-3
    # softplus is applied to delta + bias.
    x = make_inputs(1, 4, 12, 1, 1)
    manual = dict(x, delta=torch.nn.functional.softplus(x["delta"] + x["delta_bias"][:, None]), delta_bias=None)
    torch.testing.assert_close(
        selective_scan(**x, impl=impl), selective_scan(**manual, delta_softplus=False, impl=impl)
    )


# ---------------------------------------------------------------- fast vs reference ---------------


@pytest.mark.parametrize(
    "b,d,length,n,g,chunk",
    [
        (2, 8, 37, 1, 4, None),  # prime length: padded last chunk
        (2, 8, 64, 16, 1, None),
        (1, 12, 50, 3, 3, 7),
        (1, 4, 20, 2, 2, 1),  # chunk 1: all carry
        (1, 4, 20, 2, 2, 20),  # one chunk
        (1, 4, 1, 2, 1, None),  # a single step
    ],
)
def test_fast_matches_reference(b, d, length, n, g, chunk):
    assert_matches_reference(make_inputs(b, d, length, n, g), chunk=chunk)


@pytest.mark.parametrize("n", [1, 16])
def test_long_sequence_48x160_map(n):
    # L = 7680 tokens: the stage-1 map of a 192x640 image.
    assert_matches_reference(make_inputs(1, 4, 7680, n, 2, seed=3))


@pytest.mark.parametrize("n", [1, 16])
def test_extreme_decays_stay_finite_and_exact(n):
    # Per-step Δ·A from -50 (state wiped every step) to ~-1e-7 (no decay over 7680 steps).
    x = make_inputs(1, 4, 2000, n, 1, seed=4)
    x["A"] = -torch.ones(4, n)
    gen = torch.Generator().manual_seed(5)
    strong = 50 * torch.ones(1, 2, 2000)
    weak = 1e-7 * torch.ones(1, 1, 2000)
    mixed = 10 ** (torch.rand(1, 1, 2000, generator=gen) * 8.7 - 7)  # 1e-7 .. 50
    x["delta"] = torch.cat([strong, weak, mixed], dim=1)
    del x["delta_bias"]
    assert_matches_reference(x, delta_softplus=False)
    y = selective_scan(**x, delta_softplus=False)
    # Δ·A = -50 leaves h_t = Δ B u: y = C·(50 B u) + D u exactly.
    want = (x["C"][:, 0] * x["B"][:, 0]).sum(1) * 50 * x["u"][:, 0] + x["D"][0] * x["u"][:, 0]
    torch.testing.assert_close(y[:, 0], want, rtol=1e-5, atol=1e-6 * want.abs().max().item())


def test_standard_init_d_state_16_no_nan_long():
    # The configuration where exp(-cumsum) closed forms return NaN.
    x = make_inputs(2, 8, 7680, 16, 1, seed=6, dt_scale=3.0)
    y, grads = values_and_grads(x)
    assert torch.isfinite(y).all() and all(torch.isfinite(g).all() for g in grads.values())


# ---------------------------------------------------------------- gradcheck -----------------------


@pytest.mark.parametrize("impl,chunk", [("reference", None), ("fast", 4), ("fast", None)])
@pytest.mark.parametrize("n,g", [(1, 2), (3, 1)])
def test_gradcheck_float64(impl, chunk, n, g):
    x = make_inputs(2, 4, 13, n, g, dtype=torch.float64, seed=7)
    leaves = [x[k].clone().requires_grad_() for k in SCAN_ARGS]
    assert torch.autograd.gradcheck(lambda *a: selective_scan(*a, impl=impl, chunk=chunk), leaves)


def test_gradcheck_float64_tokens_layout_without_optional_args():
    x = make_inputs(1, 4, 9, 2, 2, dtype=torch.float64, seed=8)
    u, dt = x["u"].transpose(1, 2), x["delta"].transpose(1, 2)
    B, C = x["B"].permute(0, 3, 1, 2), x["C"].permute(0, 3, 1, 2)
    leaves = [t.contiguous().requires_grad_() for t in (u, dt, x["A"], B, C)]
    assert torch.autograd.gradcheck(lambda *a: selective_scan(*a, None, None, False, layout="tokens", chunk=4), leaves)


# ---------------------------------------------------------------- dtype / layout ------------------


def test_tokens_layout_equals_channels_layout():
    x = make_inputs(2, 8, 40, 2, 4)
    y = selective_scan(**x)
    yt = selective_scan(
        x["u"].transpose(1, 2),
        x["delta"].transpose(1, 2),
        x["A"],
        x["B"].permute(0, 3, 1, 2),
        x["C"].permute(0, 3, 1, 2),
        x["D"],
        x["delta_bias"],
        layout="tokens",
    )
    torch.testing.assert_close(yt.transpose(1, 2), y, rtol=1e-6, atol=1e-6)
    yr = selective_scan(
        x["u"].transpose(1, 2),
        x["delta"].transpose(1, 2),
        x["A"],
        x["B"].permute(0, 3, 1, 2),
        x["C"].permute(0, 3, 1, 2),
        x["D"],
        x["delta_bias"],
        layout="tokens",
        impl="reference",
    )
    torch.testing.assert_close(yr.transpose(1, 2), y, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_bf16_autocast_scans_in_fp32(impl):
    x = {k: v.to(torch.bfloat16) for k, v in make_inputs(1, 8, 64, 1, 4).items()}
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = selective_scan(**x, impl=impl)
    assert y.dtype == torch.bfloat16
    want = selective_scan_reference(**{k: v.float() for k, v in x.items()}).to(torch.bfloat16)
    torch.testing.assert_close(y, want, rtol=0, atol=0)
    leaves = {k: v.clone().requires_grad_() for k, v in x.items()}
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = selective_scan(**leaves, impl=impl)
    out.float().sum().backward()
    assert all(
        t.grad is not None and t.grad.dtype == torch.bfloat16 and torch.isfinite(t.grad.float()).all()
        for t in leaves.values()
    )


# ---------------------------------------------------------------- chunking / errors ---------------


def test_default_chunk_prefers_divisors_near_sqrt():
    assert default_chunk(7680) == 80 and 7680 % 80 == 0
    assert default_chunk(1920) == 40
    assert default_chunk(7919) == 89  # prime: padded
    assert default_chunk(3) == 3


def test_scan_errors():
    x = make_inputs(1, 8, 10, 2, 4)
    bad = {
        "u": (dict(x, u=x["u"][0]), r"u: expected \(B, D, L\)"),
        "delta": (dict(x, delta=x["delta"][..., :9]), "delta: expected the shape of u"),
        "A": (dict(x, A=x["A"][:4]), r"A: expected \(D=8, N\)"),
        "B": (dict(x, B=x["B"][..., :9]), r"B: expected \(B=1, G, N=2, L=10\)"),
        "C": (dict(x, C=x["C"][:, :2]), "C: expected G=4 groups"),
        "G": (dict(x, B=torch.randn(1, 3, 2, 10), C=torch.randn(1, 3, 2, 10)), "divisible by the G=3 groups"),
        "D": (dict(x, D=torch.ones(7)), r"D: expected \(D=8,\)"),
        "bias": (dict(x, delta_bias=torch.ones(8, 1)), r"delta_bias: expected \(D=8,\)"),
    }
    for _, (inputs, msg) in bad.items():
        with pytest.raises(ValueError, match=msg):
            selective_scan(**inputs)
    with pytest.raises(ValueError, match="impl"):
        selective_scan(**x, impl="cuda")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="layout"):
        selective_scan(**x, layout="nchw")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="chunk"):
        selective_scan(**x, chunk=0)
    with pytest.raises(ValueError, match=r"u: expected \(B, L, D\)"):
        selective_scan(x["u"][0], x["delta"][0], x["A"], x["B"], x["C"], layout="tokens")


def test_second_backward_with_retained_graph_recomputes_decays():
    x = make_inputs(1, 4, 30, 2, 2)
    leaves = {k: v.clone().requires_grad_() for k, v in x.items()}
    y = selective_scan(**leaves, chunk=4)
    gy = torch.randn_like(y)
    first = torch.autograd.grad(y, list(leaves.values()), gy, retain_graph=True)
    second = torch.autograd.grad(y, list(leaves.values()), gy)
    for a, b in zip(first, second):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
