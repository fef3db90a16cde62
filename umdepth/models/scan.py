"""The selective scan (Mamba's S6 recurrence) with the CUDA kernel's contract, in pure torch.

.. math::

    \\Delta = \\operatorname{softplus}(\\delta + b_\\Delta), \\qquad
    h_t = e^{\\Delta_t A} \\odot h_{t-1} + \\Delta_t B_t u_t, \\qquad
    y_t = \\langle C_t, h_t \\rangle + D\\, u_t, \\qquad h_{-1} = 0.

Shapes (as ``selective_scan_fn`` of ``mamba_ssm`` / VMamba's ``selective_scan_cuda``):

- ``u``, ``delta``: (B, D, L) — D channels, L steps;
- ``A``: (D, N) — N is the state size (``d_state``);
- ``B``, ``C``: (B, G, N, L) — G groups, channel d uses group ``d // (D // G)`` (contiguous blocks);
  a GroupMamba layer runs its four direction groups in one call with G = 4;
- ``D``, ``delta_bias``: (D,) or None;
- returns ``y``: (B, D, L), in the dtype of ``u``.

Two implementations, both autograd-correct: :func:`selective_scan_reference` (a readable loop over
``unbind``, autograd does the backward) and the default fast one
(:func:`umdepth.models.scan_chunked.selective_scan_tokens`: a two-level chunked scan with a
hand-written reverse-scan backward, run token-major). The recurrence always runs in float32 (float64 inputs stay
float64), also under bf16/fp16 autocast: the exponentials of cumulated decays are what low precision
breaks first. With ``A <= 0`` and ``Δ >= 0`` (the softplus guarantees the latter) every exponent the
implementations evaluate is <= 0, so nothing overflows at any decay.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["selective_scan", "selective_scan_reference", "ScanImpl", "check_scan_inputs"]

ScanImpl = Literal["fast", "reference"]


def check_scan_inputs(
    u: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor, D: Tensor | None, delta_bias: Tensor | None
) -> tuple[int, int, int, int, int]:
    """Validate the contract's shapes; return ``(batch, channels, length, state, groups)``."""
    if u.dim() != 3:
        raise ValueError(f"u: expected (B, D, L), got {tuple(u.shape)}")
    b, d, length = u.shape
    if delta.shape != u.shape:
        raise ValueError(f"delta: expected the shape of u {tuple(u.shape)}, got {tuple(delta.shape)}")
    if A.dim() != 2 or A.shape[0] != d:
        raise ValueError(f"A: expected (D={d}, N), got {tuple(A.shape)}")
    n = A.shape[1]
    for name, t in (("B", B), ("C", C)):
        if t.dim() != 4 or t.shape[0] != b or t.shape[2] != n or t.shape[3] != length:
            raise ValueError(f"{name}: expected (B={b}, G, N={n}, L={length}), got {tuple(t.shape)}")
    g = B.shape[1]
    if C.shape[1] != g:
        raise ValueError(f"C: expected G={g} groups like B, got {C.shape[1]}")
    if d % g:
        raise ValueError(f"B: D={d} channels must be divisible by the G={g} groups")
    for name, t in (("D", D), ("delta_bias", delta_bias)):
        if t is not None and t.shape != (d,):
            raise ValueError(f"{name}: expected (D={d},), got {tuple(t.shape)}")
    return b, d, length, n, g


def _scan_dtype(t: Tensor) -> torch.dtype:
    return torch.float64 if t.dtype == torch.float64 else torch.float32


def selective_scan_reference(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Tensor | None = None,
    delta_bias: Tensor | None = None,
    delta_softplus: bool = True,
) -> Tensor:
    """The recurrence step by step (readable; autograd builds the backward). Same contract as :func:`selective_scan`."""
    b, d, length, n, g = check_scan_inputs(u, delta, A, B, C, D, delta_bias)
    dt = delta if delta_bias is None else delta + delta_bias[:, None]
    if delta_softplus:
        dt = F.softplus(dt)
    # Channel d reads group d // (D // G): repeat each group's B, C over its block of channels.
    Bx = B.repeat_interleave(d // g, dim=1)  # (b, d, n, L)
    Cx = C.repeat_interleave(d // g, dim=1)  # (b, d, n, L)
    decay = torch.exp(dt[:, :, None, :] * A[None, :, :, None])  # (b, d, n, L)
    drive = dt[:, :, None, :] * Bx * u[:, :, None, :]  # (b, d, n, L)
    h = u.new_zeros(b, d, n)
    ys = []
    for a_t, x_t, c_t in zip(decay.unbind(-1), drive.unbind(-1), Cx.unbind(-1)):
        h = a_t * h + x_t
        ys.append((h * c_t).sum(-1))  # (b, d)
    y = torch.stack(ys, dim=-1)
    if D is not None:
        y = y + D[:, None] * u
    return y


def selective_scan(
    u: Tensor,
    delta: Tensor,
    A: Tensor,
    B: Tensor,
    C: Tensor,
    D: Tensor | None = None,
    delta_bias: Tensor | None = None,
    delta_softplus: bool = True,
    *,
    impl: ScanImpl = "fast",
    chunk: int | None = None,
    layout: Literal["channels", "tokens"] = "channels",
) -> Tensor:
    """Selective scan with the CUDA kernel's contract (see the module docstring for the maths).

    Args:
        u: input (B, D, L).
        delta: step-size logits (B, D, L).
        A: state matrix diagonal (D, N), normally ``-exp(A_log)`` (<= 0).
        B: input projection (B, G, N, L).
        C: output projection (B, G, N, L).
        D: skip weights (D,) or None.
        delta_bias: added to ``delta`` before the softplus (D,) or None.
        delta_softplus: apply the softplus to ``delta + delta_bias``.
        impl: ``"fast"`` (chunked scan, hand-written backward) or ``"reference"`` (step loop).
        chunk: chunk length of the fast scan (default: a divisor of L near sqrt(L)).
        layout: ``"channels"`` — the kernel's (B, D, L) / (B, G, N, L) layout above — or ``"tokens"``:
            u, delta, y (B, L, D) and B, C (B, L, G, N), how an encoder holds its tokens; the fast
            scan works token-major, so this layout saves the transposes.

    Returns:
        y in ``u``'s dtype and layout (with ``layout="channels"`` and ``impl="fast"``, a transposed
        view of a token-major result); computed in float32 (float64 for float64 inputs) with
        autocast disabled.
    """
    if layout not in ("channels", "tokens"):
        raise ValueError(f"layout: expected 'channels' or 'tokens', got {layout!r}")
    if impl not in ("fast", "reference"):
        raise ValueError(f"impl: expected 'fast' or 'reference', got {impl!r}")
    from umdepth.models.scan_chunked import check_token_inputs, selective_scan_tokens

    if layout == "channels":
        check_scan_inputs(u, delta, A, B, C, D, delta_bias)
    else:
        check_token_inputs(u, delta, A, B, C, D, delta_bias)
    out_dtype = u.dtype
    dtype = _scan_dtype(u)
    u, delta, A, B, C, D, delta_bias = (t if t is None else t.to(dtype) for t in (u, delta, A, B, C, D, delta_bias))
    with torch.autocast(device_type=u.device.type, enabled=False):
        if impl == "reference":
            if layout == "tokens":  # the reference loop is written channel-major
                y = selective_scan_reference(
                    u.transpose(1, 2),
                    delta.transpose(1, 2),
                    A,
                    B.permute(0, 2, 3, 1),
                    C.permute(0, 2, 3, 1),
                    D,
                    delta_bias,
                    delta_softplus,
                )
                y = y.transpose(1, 2)
            else:
                y = selective_scan_reference(u, delta, A, B, C, D, delta_bias, delta_softplus)
        elif layout == "tokens":
            y = selective_scan_tokens(u, delta, A, B, C, D, delta_bias, delta_softplus, chunk)
        else:
            y = selective_scan_tokens(
                u.transpose(1, 2),
                delta.transpose(1, 2),
                A,
                B.permute(0, 3, 1, 2),
                C.permute(0, 3, 1, 2),
                D,
                delta_bias,
                delta_softplus,
                chunk,
            )
            y = y.transpose(1, 2)
    return y.to(out_dtype)
