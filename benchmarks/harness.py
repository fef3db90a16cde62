"""One harness for every benchmark case.

A *case* has a baseline variant and alternatives. After warm-up, the variants of a case run
interleaved (round-robin, ``repeats`` rounds) in one process so machine noise hits them alike;
the table reports each variant's median and its ratio to the baseline (> 1 means faster than the
baseline). Every run records threads, dtype, shapes and the torch version next to the numbers.

A benchmark module ``benchmarks/bench_<name>.py`` exposes ``cases(quick: bool) -> list[Case]``.
"""

from __future__ import annotations

import gc
import os
import platform
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from umdepth.allocator import retains_freed_memory

__all__ = ["Variant", "Case", "run_case", "print_table", "environment", "peak_rss_mb"]


@dataclass
class Variant:
    """A timed callable. ``setup`` runs once (untimed) and returns the state ``fn`` receives."""

    name: str
    fn: Callable[[Any], Any]
    setup: Callable[[], Any] = lambda: None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class Case:
    name: str
    variants: list[Variant]  # variants[0] is the baseline
    repeats: int = 5
    warmup: int = 1
    info: dict[str, Any] = field(default_factory=dict)  # shapes, dtype, ... recorded in the JSON
    target: str = ""  # human-readable target, e.g. "fast >= 2x mambapy"


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, in MB (Linux reports ``ru_maxrss`` in KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def environment() -> dict[str, Any]:
    import torch

    return {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "interop_threads": torch.get_num_interop_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", ""),
        "gomp_spincount": os.environ.get("GOMP_SPINCOUNT", ""),
        "retain_freed_memory": retains_freed_memory(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
    }


def _sync() -> None:
    import torch

    if torch.cuda.is_available():
        torch.cuda.synchronize()


def _close(states: list[Any]) -> None:
    for s in states:
        close = getattr(s, "close", None)
        if callable(close):
            close()


def stop_worker(proc: Any, timeout_s: float) -> None:
    """End a line-protocol worker process: ``quit`` on its stdin, then a kill if it does not exit in time."""
    import subprocess

    if proc.poll() is not None:
        return
    try:
        assert proc.stdin is not None
        proc.stdin.write("quit\n")
        proc.stdin.close()
        proc.wait(timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired):
        proc.kill()


def run_case(case: Case) -> dict[str, Any]:
    """Run ``case``; return a JSON-ready record with per-variant medians and ratios.

    A variant state with a ``close()`` method (e.g. a worker process) is closed when the case ends, so
    one case's processes and memory never overlap the next case's.
    """
    states: list[Any] = []
    try:
        for v in case.variants:
            states.append(v.setup())
        return _timed(case, states)
    finally:
        _close(states)


def _timed(case: Case, states: list[Any]) -> dict[str, Any]:
    for v, s in zip(case.variants, states):
        for _ in range(case.warmup):
            v.fn(s)
    _sync()
    times: list[list[float]] = [[] for _ in case.variants]
    for _ in range(case.repeats):
        for i, (v, s) in enumerate(zip(case.variants, states)):
            gc.collect()
            t0 = time.perf_counter()
            v.fn(s)
            _sync()
            times[i].append(time.perf_counter() - t0)
    base = statistics.median(times[0])
    rows = []
    for v, ts in zip(case.variants, times):
        med = statistics.median(ts)
        rows.append(
            {
                "variant": v.name,
                "median_s": med,
                "min_s": min(ts),
                "speedup_vs_baseline": base / med if med > 0 else float("inf"),
                "times_s": ts,
                **({"info": v.info} if v.info else {}),
            }
        )
    return {
        "case": case.name,
        "target": case.target,
        "info": case.info,
        "baseline": case.variants[0].name,
        "variants": rows,
    }


def print_table(records: list[dict[str, Any]]) -> str:
    lines = [f"{'case':<44} {'variant':<28} {'median ms':>10} {'x baseline':>10}"]
    lines.append("-" * len(lines[0]))
    for rec in records:
        if rec.get("error"):
            lines.append(f"{rec['case']:<44} FAILED: {rec['error']}")
            continue
        for row in rec["variants"]:
            lines.append(
                f"{rec['case']:<44} {row['variant']:<28} {row['median_s'] * 1e3:>10.2f} "
                f"{row['speedup_vs_baseline']:>10.2f}"
            )
        if rec.get("target"):
            lines.append(f"{'':<44} target: {rec['target']}")
    text = "\n".join(lines)
    print(text)
    return text


def write_json(path: str | Path, records: list[dict[str, Any]]) -> None:
    from umdepth.atomic import write_json as _write

    _write(path, {"environment": environment(), "cases": records})
