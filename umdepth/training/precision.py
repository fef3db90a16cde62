"""Whether this machine computes bf16 natively: the precision a profile asks for must follow the hardware.

bf16 autocast is faster only where the hardware has bf16 arithmetic: CUDA GPUs of compute capability
8.0 and later, and CPUs with AVX512-BF16 or AMX-BF16. Elsewhere PyTorch emulates it and the same step
is slower than in fp32 (a side-by-side run on an AVX-512F CPU without either: 1.7-1.9x slower,
docs/performance.md). The loop warns and records the fact in the run's tags, so a table computed with
emulated bf16 says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

__all__ = ["Bf16Support", "bf16_support"]

_CPU_FLAGS = ("avx512_bf16", "amx_bf16", "avx512f", "amx_tile")


@dataclass(frozen=True)
class Bf16Support:
    """What the device offers for bf16: ``native`` and how it was decided."""

    device: str
    native: bool
    detail: str

    def tags(self) -> dict[str, str]:
        return {"umdepth.bf16_native": str(self.native).lower(), "umdepth.bf16_support": self.detail}


def _cpu_flags(cpuinfo: str | None = None) -> set[str]:
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace")
        except OSError:
            return set()
    flags: set[str] = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[1].split())
    return flags & set(_CPU_FLAGS)


def bf16_support(device: torch.device | str = "cpu", *, cpuinfo: str | None = None) -> Bf16Support:
    """Native bf16 on ``device``: CUDA capability >= 8.0, or a CPU with AVX512-BF16 / AMX-BF16.

    oneDNN's own check comes first.
    """
    dev = torch.device(device)
    if dev.type == "cuda":
        major, minor = torch.cuda.get_device_capability(dev)
        return Bf16Support("cuda", major >= 8, f"CUDA compute capability {major}.{minor}")
    flags = _cpu_flags(cpuinfo)
    onednn = False
    if cpuinfo is None:
        try:
            onednn = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            onednn = False
    native = onednn or bool(flags & {"avx512_bf16", "amx_bf16"})
    shown = ", ".join(sorted(flags)) or "none of " + "/".join(_CPU_FLAGS)
    return Bf16Support("cpu", native, f"CPU flags: {shown}; oneDNN bf16: {str(onednn).lower()}")
