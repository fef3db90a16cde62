"""glibc malloc settings for CPU tensors larger than glibc's mmap threshold.

glibc serves every allocation above its mmap threshold with a fresh ``mmap`` and hands the pages back on
``free``. The threshold adapts upwards to freed blocks, but never past 32 MiB on 64-bit systems, so
each larger tensor (a 1 x 128 x 192 x 640 fp32 bin-logit map is 63 MB; the paper profile's student
makes dozens per step) is page-faulted in and zeroed by the kernel on every allocation. Measured on 2
cores: ``x.neg()`` of such a map 26.7 ms with the default allocator, 11.5 ms with freed memory kept;
the paper-size student's bf16 + channels_last training step 1.07-1.36x faster in three benchmark runs
(docs/decisions.md, "Freed CPU memory is kept for reuse"). At the embedded size no tensor is
that large and nothing changes.

:func:`retain_freed_memory` switches ``mmap`` off for the heap (``M_MMAP_MAX = 0``) and stops trimming
its top (``M_TRIM_THRESHOLD``), so freed blocks are reused in-process, which is what jemalloc or
tcmalloc give (the PyTorch CPU tuning guide's advice, here without an ``LD_PRELOAD``). Peak memory is
unchanged when a process's largest working set is reached again every step, as in training: the peak
RSS of the paper-size student step was 3.84-3.91 GB with it, 3.81-3.88 GB without (two runs each). The
setting is process-wide and stays until exit; on a C library without ``mallopt`` (macOS, musl) it does
nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import sys

__all__ = ["retain_freed_memory", "retains_freed_memory"]

_log = logging.getLogger(__name__)

# mallopt parameters of glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
#: free space at the heap's top that glibc keeps before trimming it (the largest int mallopt takes: 2 GiB)
_TRIM_THRESHOLD = 2**31 - 1

_applied = False


def retains_freed_memory() -> bool:
    """Whether :func:`retain_freed_memory` is in force in this process."""
    return _applied


def retain_freed_memory() -> bool:
    """Keep freed heap memory for reuse instead of unmapping it (glibc only; see the module docstring).

    Returns:
        True when glibc accepted both settings (now or in an earlier call), False where the C library
        has no ``mallopt`` or refused a setting (large blocks are then still mmapped).
    """
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        _log.debug("retain_freed_memory: this C library has no mallopt; allocator left as it is")
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # the trim threshold first: were M_MMAP_MAX refused after it, the heap would only keep more of its top
    if mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) != 1 or mallopt(_M_MMAP_MAX, 0) != 1:
        _log.debug("retain_freed_memory: mallopt refused a setting; large blocks are still mmapped")
        return False
    _applied = True
    return True
