"""Fast selective scan on CPU: a two-level chunked linear recurrence with a hand-written backward.

Works token-major — ``u``, ``delta``: (b, L, D); ``B``, ``C``: (b, L, G, N) — because that is how the
encoder holds its tokens and because then one time step of every chunk is a set of contiguous
channel rows. The recurrence ``h_t = a_t h_{t-1} + x_t`` (``a_t = exp(Δ_t A)``, ``x_t = Δ_t B_t u_t``)
is cut into ``nc`` chunks of ``T ≈ sqrt(L)`` steps (a free view (b, nc, T, D·N)) and run as

1. scan every chunk from a zero state (T steps, all chunks at once) → each chunk's final local state;
2. carry the true state across chunks (nc steps): ``H_c = P_c H_{c-1} + s_c`` with the chunk decay
   ``P_c = exp(Σ_chunk Δ A)``;
3. rescan every chunk from its true initial state (T steps) → all states,

i.e. about 2T + nc ≈ 3 sqrt(L) vectorised steps instead of L. No exponent is ever positive (no
``exp(-cumsum)`` closed form, which overflows for strong decays), so the scan is safe from Δ·A = −∞ to
0. The backward is the adjoint recurrence run the same way in reverse: with
``μ_t = a_t (∂L/∂h_t + μ_{t+1})`` — whose chunk decay is the same ``P_c`` — the gradient w.r.t. the
drive is ``λ_t = ∂L/∂h_t + μ_{t+1}`` and w.r.t. the log-decay ``μ_t h_{t-1}``. States and decays are
kept from the forward (each the size of ``x``, B·L·D·N) and the backward overwrites the decays with the
adjoint; large temporaries go to one reused scratch buffer: on this CPU a fresh 8 MB tensor costs about
twice an in-place pass.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["selective_scan_tokens", "default_chunk"]


def default_chunk(length: int) -> int:
    """A chunk length near sqrt(L) that divides L when such a divisor is close (no padding)."""
    if length <= 4:
        return max(1, length)
    root = math.sqrt(length)
    best = None
    for t in range(max(1, int(root / 1.5)), int(root * 1.5) + 1):
        if length % t == 0 and (best is None or abs(t - root) < abs(best - root)):
            best = t
    return best if best is not None else max(1, round(root))


def check_token_inputs(
    u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Tensor | None, delta_bias: Tensor | None
) -> tuple[int, int, int, int, int]:
    """Validate the token-major shapes; return ``(batch, length, channels, state, groups)``."""
    if u.dim() != 3:
        raise ValueError(f"u: expected (B, L, D), got {tuple(u.shape)}")
    b, length, d = u.shape
    if delta.shape != u.shape:
        raise ValueError(f"delta: expected the shape of u {tuple(u.shape)}, got {tuple(delta.shape)}")
    if A.dim() != 2 or A.shape[0] != d:
        raise ValueError(f"A: expected (D={d}, N), got {tuple(A.shape)}")
    n = A.shape[1]
    for name, t in (("B", B), ("C", C)):
        if t.dim() != 4 or t.shape[0] != b or t.shape[1] != length or t.shape[3] != n:
            raise ValueError(f"{name}: expected (B={b}, L={length}, G, N={n}), got {tuple(t.shape)}")
    g = B.shape[2]
    if C.shape[2] != g:
        raise ValueError(f"C: expected G={g} groups like B, got {C.shape[2]}")
    if d % g:
        raise ValueError(f"B: D={d} channels must be divisible by the G={g} groups")
    for name, t in (("D", D), ("delta_bias", delta_bias)):
        if t is not None and t.shape != (d,):
            raise ValueError(f"{name}: expected (D={d},), got {tuple(t.shape)}")
    return b, length, d, n, g


def _pad_steps(x: Tensor, pad: int) -> Tensor:
    """Zero-pad dim 1 (the steps) by ``pad``; padded steps have Δ = 0, so they never touch real ones."""
    if not pad:
        return x
    return F.pad(x, (0, 0) * (x.dim() - 2) + (0, pad))


def _forward_states(a: Tensor, x: Tensor, decay: Tensor) -> Tensor:
    """All states of ``h_t = a_t h_{t-1} + x_t`` (h_{-1} = 0); chunked (b, nc, T, M); overwrites ``x``.

    ``decay`` (b, nc, M) is each chunk's product of ``a``.
    """
    b, nc, chunk, m = a.shape
    # 1. chunk-local final states from zero.
    s = x[:, :, 0].clone()
    for t in range(1, chunk):
        s.mul_(a[:, :, t]).add_(x[:, :, t])
    # 2. carry: init[:, c] is the true state before chunk c.
    init = torch.empty_like(s)
    h = s.new_zeros(b, m)
    for c in range(nc):
        init[:, c] = h
        h = torch.addcmul(s[:, c], decay[:, c], h)
    # 3. rescan from the true initial states, in place of x.
    x[:, :, 0].addcmul_(a[:, :, 0], init)
    for t in range(1, chunk):
        x[:, :, t].addcmul_(a[:, :, t], x[:, :, t - 1])
    return x


def _adjoint(a: Tensor, g: Tensor, decay: Tensor) -> tuple[Tensor, Tensor]:
    """Reverse scan of the backward, chunked (b, nc, T, M); returns ``(λ, μ)`` written over ``(g, a)``.

    ``g_t = ∂L/∂h_t`` (direct), ``μ_t = a_t (g_t + μ_{t+1})`` (μ after the end = 0), ``λ_t = g_t + μ_{t+1}``.
    """
    b, nc, chunk, m = a.shape
    # 1. chunk-local μ at each chunk's first step, from μ = 0 after its last step.
    s = a[:, :, chunk - 1] * g[:, :, chunk - 1]
    for t in range(chunk - 2, -1, -1):
        s.add_(g[:, :, t]).mul_(a[:, :, t])
    # 2. carry backwards: after[:, c] is the true μ at the first step of chunk c + 1.
    after = torch.empty_like(s)
    mu = s.new_zeros(b, m)
    for c in range(nc - 1, -1, -1):
        after[:, c] = mu
        mu = torch.addcmul(s[:, c], decay[:, c], mu)
    # 3. rescan in place: g becomes λ, a becomes μ.
    nxt = after
    for t in range(chunk - 1, -1, -1):
        g[:, :, t].add_(nxt)
        a[:, :, t].mul_(g[:, :, t])
        nxt = a[:, :, t]
    return g, a


def _decays(dt: Tensor, A: Tensor, nc: int, chunk: int) -> tuple[Tensor, Tensor]:
    """``a = exp(Δ A)`` as (b, nc, T, D·N) and the chunk products ``exp(Σ_chunk Δ A)`` (b, nc, D·N)."""
    b, steps, d = dt.shape
    n = A.shape[1]
    log_a = dt * A[:, 0] if n == 1 else dt[..., None] * A  # (b, Lp, d[, n]); every entry <= 0 for A <= 0
    log_a = log_a.view(b, nc, chunk, d * n)
    decay = log_a.sum(2).exp_()
    return log_a.exp_(), decay


class _TokenScan(torch.autograd.Function):
    @staticmethod
    def forward(ctx, u, delta, A, B, C, D, delta_bias, delta_softplus, chunk):  # type: ignore[override]
        b, length, d, n, g = check_token_inputs(u, delta, A, B, C, D, delta_bias)
        chunk = default_chunk(length) if chunk is None else int(chunk)
        if chunk < 1:
            raise ValueError(f"chunk: expected >= 1, got {chunk}")
        chunk = min(chunk, length)
        nc = -(-length // chunk)
        pad = nc * chunk - length
        steps = nc * chunk
        dg = d // g
        # z = delta + bias in a fresh token-major buffer (delta may be a transposed view).
        z = torch.empty((b, length, d), dtype=u.dtype, device=u.device)
        if delta_bias is None:
            z.copy_(delta)
        else:
            torch.add(delta, delta_bias, out=z)
        dt = F.softplus(z) if delta_softplus else z
        dt = _pad_steps(dt, pad)
        u = _pad_steps(u.contiguous(), pad)
        Bt = _pad_steps(B.contiguous(), pad)  # (b, Lp, g, n)
        Ct = _pad_steps(C.contiguous(), pad)
        a, decay = _decays(dt, A, nc, chunk)
        x = dt * u  # (b, Lp, d)
        if n == 1:
            x.view(b, steps, g, dg).mul_(Bt.view(b, steps, g, 1))
        else:
            x = x.view(b, steps, g, dg, 1) * Bt.view(b, steps, g, 1, n)
        h = _forward_states(a, x.view(b, nc, chunk, d * n), decay)  # (b, nc, T, d*n)
        if n == 1:
            y = (h.view(b, steps, g, dg) * Ct.view(b, steps, g, 1)).view(b, steps, d)
        else:
            y = (h.view(b, steps, g, dg, n) * Ct.view(b, steps, g, 1, n)).sum(-1).view(b, steps, d)
        if D is not None:
            y.addcmul_(u, D)
        # The decays are kept for the backward, which overwrites them with the adjoint; z is kept for the
        # softplus derivative sigmoid(z).
        ctx.save_for_backward(dt, u, Bt, Ct, h, A, D, z if delta_softplus else None)
        ctx.meta = (b, length, d, n, g, chunk, nc, pad, delta_softplus, delta_bias is not None)
        # Held outside save_for_backward: the backward consumes it in place (no version-counter error).
        ctx.decays = (a, decay)
        return y[:, :length] if pad else y

    @staticmethod
    def backward(ctx, gy):  # type: ignore[override]
        dt, u, Bt, Ct, h, A, D, z = ctx.saved_tensors
        b, length, d, n, g, chunk, nc, pad, delta_softplus, has_bias = ctx.meta
        steps = nc * chunk
        dg = d // g
        with torch.autocast(device_type=gy.device.type, enabled=False):
            gy = _pad_steps(gy.to(dt.dtype).contiguous(), pad)  # (b, Lp, d)
            work = torch.empty_like(dt)  # one reusable (b, Lp, d) scratch buffer
            if n == 1:
                gy4 = gy.view(b, steps, g, dg)
                grad_C = torch.mul(h.view(b, steps, g, dg), gy4, out=work.view(b, steps, g, dg)).sum(
                    -1, keepdim=True
                )  # (b, Lp, g, 1)
                lam = gy4 * Ct.view(b, steps, g, 1)  # ∂L/∂h_t, becomes λ
            else:
                gy5 = gy.view(b, steps, g, dg, 1)
                grad_C = (h.view(b, steps, g, dg, n) * gy5).sum(3)  # (b, Lp, g, n)
                lam = gy5 * Ct.view(b, steps, g, 1, n)
            if ctx.decays is None:  # a second backward through the same graph (retain_graph=True)
                a, decay = _decays(dt, A, nc, chunk)
            else:
                (a, decay), ctx.decays = ctx.decays, None
            lam, mu = _adjoint(a, lam.view(b, nc, chunk, d * n), decay)
            # ∂L/∂log a_t = μ_t h_{t-1}; chunks are contiguous in L, so h_{t-1} is a shift by one step.
            glog = mu.view(b, steps, d * n)
            glog[:, 1:].mul_(h.view(b, steps, d * n)[:, :-1])
            glog[:, 0].zero_()
            if n == 1:
                grad_A = torch.mul(glog, dt, out=work).sum((0, 1)).unsqueeze(-1)  # (d, 1)
                grad_dt = glog.mul_(A[:, 0])  # (b, Lp, d)
                lam4 = lam.view(b, steps, g, dg)
                du = torch.mul(dt, u, out=work).view(b, steps, g, dg)  # Δ u, the drive without B
                grad_B = du.mul_(lam4).sum(-1, keepdim=True)  # (b, Lp, g, 1)
                lam_b = lam4.mul_(Bt.view(b, steps, g, 1)).view(b, steps, d)  # ∂L/∂(Δ u)
            else:
                glog4 = glog.view(b, steps, d, n)
                grad_A = (glog4 * dt[..., None]).sum((0, 1))  # (d, n)
                grad_dt = (glog4 * A).sum(-1)  # (b, Lp, d)
                lam5 = lam.view(b, steps, g, dg, n)
                du = torch.mul(dt, u, out=work)
                grad_B = (lam5 * du.view(b, steps, g, dg, 1)).sum(3)  # (b, Lp, g, n)
                lam_b = (lam5 * Bt.view(b, steps, g, 1, n)).sum(-1).view(b, steps, d)
            grad_dt.addcmul_(lam_b, u)
            grad_u = lam_b.mul_(dt)
            grad_D = None
            if D is not None:
                grad_u.addcmul_(gy, D)
                grad_D = torch.mul(gy, u, out=work).sum((0, 1))
            if delta_softplus:
                if pad:
                    grad_dt = grad_dt[:, :length]
                grad_dt.mul_(torch.sigmoid(z, out=work[:, :length]))  # softplus'(z) = sigmoid(z)
            grad_bias = grad_dt.sum((0, 1)) if has_bias else None
            if pad:
                grad_u, grad_dt, grad_B, grad_C = (t[:, :length] for t in (grad_u, grad_dt, grad_B, grad_C))
            return grad_u, grad_dt, grad_A, grad_B, grad_C, grad_D, grad_bias, None, None


def selective_scan_tokens(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Tensor | None = None,
    delta_bias: Tensor | None = None,
    delta_softplus: bool = True,
    chunk: int | None = None,
) -> Tensor:
    """The chunked scan, token-major: u, delta (b, L, D); B, C (b, L, G, N) -> y (b, L, D).

    Same maths as :func:`umdepth.models.scan.selective_scan`; no dtype or autocast handling here
    (use ``selective_scan(..., layout="tokens")`` for that). Inputs may be non-contiguous views.
    """
    return _TokenScan.apply(u, delta, A, B, C, D, delta_bias, delta_softplus, chunk)
