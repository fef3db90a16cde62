"""GroupMamba (Shaker et al., 2024) as a 4-level depth encoder, parameter names as the official model.

UM-Depth's student encoder (paper, Sec. "Multi-View Mamba Encoder"; Implementation Details:
"ImageNet-pretrained GroupMamba-Tiny"). The module tree mirrors the official
``classification/models/groupmamba.py`` (``patch_embed{i}``, ``block{i}.{j}.attn.mamba_g{k}.*``,
``norm{i}``) so its ImageNet checkpoint loads by name; the classification tail (``post_network``,
``head``, ``dist_head``) is absent and reported as unexpected when loading.

Structure (Tiny: stem 32, dims 64/128/348/448, depths 3/4/9/3, MLP ratios 8/8/4/4):

- level 0 (stride 4): :class:`Stem` — Conv7×7 s2 + BN + ReLU, 2 × (Conv3×3 + BN + ReLU), Conv3×3 s2,
  LayerNorm on the tokens; levels 1–3 (strides 8, 16, 32): :class:`DownSamples` — Conv3×3 s2 + LayerNorm;
- then ``depths[i]`` :class:`GroupMambaBlock` s: ``x + GroupMambaLayer(x)``, ``x + FFN(norm2(x))``;
- then the stage norm ``norm{i}`` (LayerNorm, eps 1e-6), reshaped to (B, C, H, W). The official model
  applies ``norm4`` after its class-token block; as an encoder we apply it to the stage-4 tokens, like
  ``norm1``–``norm3``.
- stage ``i + 1``'s patch embedding sees only ``norm{i}``'s output, as in the official forward; a level
  output replaced by a caller (the student's fused cost-volume feature) goes through the same ``norm{i}``
  first (:meth:`GroupMambaEncoder.normalize_replacement`).

:class:`GroupMambaLayer` (the "Modulated Group Mamba" layer): ``y = LN(x)``; channel-affinity weights
``ca = σ(fc2(relu(fc1(mean_tokens(y)))))``; ``y`` split into 4 channel groups, group k scanned by its own
:class:`SS2D` branch in direction k (row-major, column-major, row-major reversed, column-major
reversed); ``out = proj(LN(cat(groups) · skip_scale · y · ca))`` with the **same** LayerNorm module as
at the input (as the official code). The four groups' selective scans run as one call with G = 4.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from umdepth.models.encoders.base import Encoder, InputNorm
from umdepth.models.scan import ScanImpl, selective_scan

__all__ = [
    "GroupMambaEncoder",
    "GroupMambaLayer",
    "GroupMambaBlock",
    "SS2D",
    "Stem",
    "DownSamples",
    "PVT2FFN",
    "DropPath",
]

_NUM_GROUPS = 4


# --------------------------------------------------------------------------- scan directions -----
def to_direction(x: Tensor, k: int) -> Tensor:
    """(B, d, H, W) feature map -> (B, L, d) token sequence in scan direction ``k``.

    0: row-major, 1: column-major, 2: row-major reversed, 3: column-major reversed.
    """
    b, d, h, w = x.shape
    seq = x.permute(0, 2, 3, 1) if k in (0, 2) else x.permute(0, 3, 2, 1)  # (B, H, W, d) or (B, W, H, d)
    seq = seq.reshape(b, h * w, d)
    return seq.flip(1) if k >= 2 else seq


def from_direction(seq: Tensor, k: int, h: int, w: int) -> Tensor:
    """Inverse of :func:`to_direction` for a (B, L, d) sequence; returns (B, H, W, d) (maybe a view)."""
    b, _, d = seq.shape
    if k >= 2:
        seq = seq.flip(1)
    if k in (0, 2):
        return seq.reshape(b, h, w, d)
    return seq.reshape(b, w, h, d).transpose(1, 2)


# --------------------------------------------------------------------------- init -----------------
def _init_official(m: nn.Module) -> None:
    """The official per-module initialisation (truncated-normal Linear, unit LayerNorm, He-style conv)."""
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
        nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
        if m.bias is not None:
            nn.init.zeros_(m.bias)


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch per sample with probability ``p`` (training only)."""

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"drop_path: expected 0 <= p < 1, got {p}")
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.dim() - 1)).bernoulli_(keep)
        return x * mask / keep


# --------------------------------------------------------------------------- SS2D branch -----------
class SS2D(nn.Module):
    """One direction's selective-scan branch (official ``SS2D`` with one scan direction, expand 1).

    ``in_proj`` (d → 2d) gives (x, z); x → depthwise Conv3×3 → SiLU → ``x_proj`` (dt of rank R, B, C),
    ``dt_projs`` (R → d) with bias; A = −exp(A_logs); after the scan ``out_norm`` → · SiLU(z) →
    ``out_proj``. The scan itself runs in :class:`GroupMambaLayer` (all four groups at once); this
    module holds the parameters and the per-token projections.
    """

    def __init__(
        self,
        d_model: int,
        d_state: int = 1,
        d_conv: int = 3,
        dt_min: float = 1e-3,
        dt_max: float = 0.1,
        dt_init_floor: float = 1e-4,
    ) -> None:
        super().__init__()
        d = d_model  # expand (ssm_ratio) 1: d_inner == d_model
        self.d_model = d
        self.d_state = d_state
        self.dt_rank = math.ceil(d_model / 16)
        self.in_proj = nn.Linear(d, 2 * d, bias=False)
        self.conv2d = nn.Conv2d(d, d, d_conv, padding=(d_conv - 1) // 2, groups=d, bias=True)
        self.act = nn.SiLU()
        # Official layout: stacked over K = 1 scan copies.
        proj = nn.Linear(d, self.dt_rank + 2 * d_state, bias=False)  # default (Kaiming-uniform) init, as official
        self.x_proj_weight = nn.Parameter(proj.weight.detach().clone()[None])  # (1, R + 2N, d)
        dt_std = self.dt_rank**-0.5
        self.dt_projs_weight = nn.Parameter(torch.empty(1, d, self.dt_rank).uniform_(-dt_std, dt_std))  # (1, d, R)
        # Bias = softplus^-1(dt) with dt log-uniform in [dt_min, dt_max] (floored): Δ starts in that range.
        dt = torch.exp(torch.rand(d) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min)).clamp(
            min=dt_init_floor
        )
        self.dt_projs_bias = nn.Parameter((dt + torch.log(-torch.expm1(-dt)))[None])  # (1, d)
        self.A_logs = nn.Parameter(torch.log(torch.arange(1, d_state + 1, dtype=torch.float32)).repeat(d, 1))  # (d, N)
        self.Ds = nn.Parameter(torch.ones(d))
        self.out_norm = nn.LayerNorm(d)
        self.out_proj = nn.Linear(d, d, bias=False)

    def scan_inputs(self, x: Tensor, k: int) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Project a (B, H, W, d) group for direction ``k``.

        Returns:
            u, dt (B, L, d) and Bs, Cs (B, L, N) in scan order, and the gate SiLU(z) (B, H, W, d).
        """
        xz = self.in_proj(x)
        xs, z = xz.chunk(2, dim=-1)
        xs = self.act(self.conv2d(xs.permute(0, 3, 1, 2)))  # (B, d, H, W)
        u = to_direction(xs, k)  # (B, L, d)
        x_dbl = F.linear(u, self.x_proj_weight[0])  # (B, L, R + 2N)
        dt, Bs, Cs = torch.split(x_dbl, [self.dt_rank, self.d_state, self.d_state], dim=-1)
        dt = F.linear(dt, self.dt_projs_weight[0])  # (B, L, d)
        return u, dt, Bs, Cs, self.act(z)

    def finish(self, y: Tensor, gate: Tensor) -> Tensor:
        """(B, H, W, d) scan output (row-major again) -> out_proj(out_norm(y) · gate)."""
        y = self.out_norm(y).to(gate.dtype)
        return self.out_proj(y * gate)


# --------------------------------------------------------------------------- layer / block --------
class GroupMambaLayer(nn.Module):
    """Modulated Group Mamba layer on (B, H, W, C) tokens (C divisible by 4). See the module docstring."""

    def __init__(self, dim: int, d_state: int = 1, reduction: int = 16, scan_impl: ScanImpl = "fast") -> None:
        super().__init__()
        if dim % _NUM_GROUPS:
            raise ValueError(f"dim: expected a multiple of {_NUM_GROUPS} (four scan groups), got {dim}")
        hidden = dim // reduction
        if hidden < 1:
            raise ValueError(f"dim: expected >= {reduction} for the channel-affinity bottleneck, got {dim}")
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)
        self.norm = nn.LayerNorm(dim)
        for k in range(1, _NUM_GROUPS + 1):
            self.add_module(f"mamba_g{k}", SS2D(dim // _NUM_GROUPS, d_state=d_state))
        self.proj = nn.Linear(dim, dim)
        self.skip_scale = nn.Parameter(torch.ones(1))
        self.scan_impl = scan_impl

    def branches(self) -> list[SS2D]:
        return [getattr(self, f"mamba_g{k}") for k in range(1, _NUM_GROUPS + 1)]

    def forward(self, x: Tensor) -> Tensor:
        b, h, w, c = x.shape
        y = self.norm(x)
        ca = torch.sigmoid(self.fc2(F.relu(self.fc1(y.mean(dim=(1, 2))))))  # (B, C) channel affinity
        groups = y.chunk(_NUM_GROUPS, dim=-1)
        branches = self.branches()
        parts = [br.scan_inputs(g, k) for k, (br, g) in enumerate(zip(branches, groups))]
        # One scan call for the four directions (G = 4): channels of group k are block k. fp32 inputs,
        # as the official force_fp32.
        u = torch.cat([p[0] for p in parts], dim=-1).float()  # (B, L, C)
        dt = torch.cat([p[1] for p in parts], dim=-1).float()  # (B, L, C)
        Bs = torch.stack([p[2] for p in parts], dim=2).float()  # (B, L, 4, N)
        Cs = torch.stack([p[3] for p in parts], dim=2).float()
        A = -torch.exp(torch.cat([br.A_logs for br in branches], dim=0).float())  # (C, N)
        D = torch.cat([br.Ds for br in branches]).float()
        bias = torch.cat([br.dt_projs_bias[0] for br in branches]).float()
        ys = selective_scan(
            u, dt, A, Bs, Cs, D, bias, delta_softplus=True, impl=self.scan_impl, layout="tokens"
        )  # (B, L, C) fp32
        d = c // _NUM_GROUPS
        outs = [
            br.finish(from_direction(ys[..., k * d : (k + 1) * d], k, h, w), p[4])
            for k, (br, p) in enumerate(zip(branches, parts))
        ]
        out = torch.cat(outs, dim=-1) * self.skip_scale * y  # gated by the normalised input
        out = out * ca[:, None, None, :]  # channel modulation
        return self.proj(self.norm(out))  # the same LayerNorm again, as the official layer


class PVT2FFN(nn.Module):
    """Linear(C → rC) → depthwise Conv3×3 → GELU → Linear(rC → C) on (B, H, W, C) tokens (PVTv2 FFN)."""

    def __init__(self, in_features: int, hidden_features: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden_features)
        self.dwconv = _DWConv(hidden_features)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden_features, in_features)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.dwconv(self.fc1(x))))


class _DWConv(nn.Module):
    """Depthwise 3×3 conv on (B, H, W, C) tokens (a wrapper so the parameter is ``dwconv.dwconv``)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, bias=True, groups=dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.dwconv(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)


class GroupMambaBlock(nn.Module):
    """``x + drop(attn(x))``; ``x + drop(mlp(norm2(x)))`` on (B, H, W, C) tokens (official ``Block_mamba``)."""

    def __init__(
        self, dim: int, mlp_ratio: float, drop_path: float = 0.0, d_state: int = 1, scan_impl: ScanImpl = "fast"
    ) -> None:
        super().__init__()
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = GroupMambaLayer(dim, d_state=d_state, scan_impl=scan_impl)
        self.mlp = PVT2FFN(dim, int(dim * mlp_ratio))
        self.drop_path = DropPath(drop_path)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.drop_path(self.attn(x))
        return x + self.drop_path(self.mlp(self.norm2(x)))


# --------------------------------------------------------------------------- patch embeddings -----
class Stem(nn.Module):
    """Stride-4 stem: Conv7×7 s2 + BN + ReLU, 2 × (Conv3×3 + BN + ReLU), Conv3×3 s2; LN on the tokens."""

    def __init__(self, in_channels: int, hidden: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(hidden),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, stride=1, padding=1, bias=False),
            nn.BatchNorm2d(hidden),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, stride=1, padding=1, bias=False),
            nn.BatchNorm2d(hidden),
            nn.ReLU(inplace=True),
        )
        self.proj = nn.Conv2d(hidden, out_channels, 3, stride=2, padding=1)
        self.norm = nn.LayerNorm(out_channels)

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, H, W) -> (B, H/4, W/4, C_out) tokens."""
        return self.norm(self.proj(self.conv(x)).permute(0, 2, 3, 1))


class DownSamples(nn.Module):
    """Conv3×3 s2 + LayerNorm: (B, C_in, H, W) -> (B, H/2, W/2, C_out) tokens."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, out_channels, 3, stride=2, padding=1)
        self.norm = nn.LayerNorm(out_channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.norm(self.proj(x).permute(0, 2, 3, 1))


# --------------------------------------------------------------------------- encoder --------------
class GroupMambaEncoder(Encoder):
    """GroupMamba backbone as a 4-level encoder (strides 4, 8, 16, 32; channels ``dims``).

    Args:
        stem_channels: stem width (Tiny: 32).
        dims: stage widths, each divisible by 4 (Tiny: 64, 128, 348, 448).
        depths: blocks per stage (Tiny: 3, 4, 9, 3).
        mlp_ratios: FFN expansion per stage (Tiny: 8, 8, 4, 4).
        d_state: SSM state size (official: 1).
        drop_path: stochastic-depth rate, linear from 0 over all blocks (official rule).
        num_input_images: RGB frames stacked on the channel axis.
        input_norm: see :mod:`umdepth.models.encoders.base` (ImageNet statistics by default via config).
        scan_impl: ``"fast"`` or ``"reference"`` selective scan.

    Shapes:
        input (B, 3 * num_input_images, H, W) in [0, 1], H and W multiples of 32;
        level l: (B, dims[l], H / 2**(l+2), W / 2**(l+2)).
    """

    checkpoint_ignored_prefixes = ("post_network.", "head.", "dist_head.")

    def __init__(
        self,
        *,
        stem_channels: int = 32,
        dims: Sequence[int] = (64, 128, 348, 448),
        depths: Sequence[int] = (3, 4, 9, 3),
        mlp_ratios: Sequence[float] = (8, 8, 4, 4),
        d_state: int = 1,
        drop_path: float = 0.0,
        num_input_images: int = 1,
        input_norm: InputNorm = "imagenet",
        scan_impl: ScanImpl = "fast",
    ) -> None:
        super().__init__(num_input_images=num_input_images, input_norm=input_norm)
        if not (len(dims) == len(depths) == len(mlp_ratios) == 4):
            raise ValueError(
                f"dims, depths, mlp_ratios: expected 4 stages each, got {len(dims)}, {len(depths)}, {len(mlp_ratios)}"
            )
        self.channels = tuple(int(d) for d in dims)
        self.reductions = (4, 8, 16, 32)
        rates = torch.linspace(0, drop_path, sum(depths)).tolist()
        cur = 0
        for i, (dim, depth, ratio) in enumerate(zip(self.channels, depths, mlp_ratios)):
            embed = Stem(3 * num_input_images, stem_channels, dim) if i == 0 else DownSamples(self.channels[i - 1], dim)
            blocks = nn.ModuleList(
                GroupMambaBlock(dim, ratio, rates[cur + j], d_state, scan_impl) for j in range(depth)
            )
            cur += depth
            self.add_module(f"patch_embed{i + 1}", embed)
            self.add_module(f"block{i + 1}", blocks)
            self.add_module(f"norm{i + 1}", nn.LayerNorm(dim, eps=1e-6))
        # The official model applies its init rule to every Linear / LayerNorm / Conv2d (the SSM
        # parameters, plain Parameters, keep their Mamba initialisation).
        self.apply(_init_official)

    def _stage_norm(self, level: int, tokens: Tensor) -> Tensor:
        """``norm{level+1}`` on (B, h, w, C) tokens -> the (B, C, h, w) level output."""
        return getattr(self, f"norm{level + 1}")(tokens).permute(0, 3, 1, 2).contiguous()

    def run_level(self, level: int, x: Tensor) -> Tensor:
        tokens = getattr(self, f"patch_embed{level + 1}")(x)  # (B, h, w, C)
        for blk in getattr(self, f"block{level + 1}"):
            tokens = blk(tokens)
        return self._stage_norm(level, tokens)

    def normalize_replacement(self, level: int, feature: Tensor) -> Tensor:
        """The stage norm ``norm{level+1}`` over the channels of a replaced level output (B, C, h, w).

        The official forward feeds ``patch_embed{level+2}`` only ``norm{level+1}``'s output (per-token
        standardised, then that norm's pretrained affine); a fused feature (ReLU conv output) goes through
        the same LayerNorm so the ImageNet weights of the next stages see the statistics they were trained
        on. The norm is shared with the unfused path: no new parameters, official key names unchanged.
        """
        self._check_level(level)
        if feature.dim() != 4 or feature.shape[1] != self.channels[level]:
            raise ValueError(
                f"feature: expected (B, {self.channels[level]}, h, w) for level {level}, got {tuple(feature.shape)}"
            )
        return self._stage_norm(level, feature.permute(0, 2, 3, 1))
