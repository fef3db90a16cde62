"""The training step of the baseline and of the shipped code and settings, each variant in its own worker process.

torch's CPU threads come from GNU OpenMP (libgomp), which reads its settings once, when torch is
imported, so every variant is a worker process (:mod:`benchmarks.step_worker`) holding one
:class:`~benchmarks.bench_training.LoopStep`; a timed call sends it ``step`` and waits for ``done``
(the pipe round trip is microseconds against a step of hundreds of ms). Variants:

- ``baseline (PASSIVE, earlier kernels, per-tensor Adam)``: ``OMP_WAIT_POLICY=PASSIVE`` alone (idle threads
  sleep at once and every parallel op waits for them to wake) and the earlier kernels (``--before``:
  NaN fill of uninitialised memory, dilated depthwise conv, contiguous SSIM box filter, per-tensor Adam);
- ``kernels now, PASSIVE``: this code, the baseline's environment;
- ``now: PASSIVE + GOMP_SPINCOUNT=10000``: this code and the Makefile's environment (threads spin briefly,
  then sleep) -- the shipped default;
- ``now, libgomp default``: neither variable (spin 300,000 iterations, then sleep);
- ``now, bf16+cl``: the shipped environment and the loop's fastest switches, ``train.precision: bf16`` +
  ``train.channels_last: true``. Its ratio to the baseline is the "best settings vs plain fp32
  contiguous" figure (target: >= 2.5x);
- ``now, bf16+cl, glibc's default malloc`` (192 x 640 cases only): the same with
  ``train.retain_freed_memory: false``, glibc mapping and unmapping every tensor over 32 MiB
  (:mod:`umdepth.allocator`; no tensor of the embedded size is that large). Every other "now" variant keeps
  freed memory, as shipped; the baseline does not.

All workers live during the whole case; an idle one is blocked on its pipe, its OpenMP threads asleep
after their spin. The settings do not change results; a box crowded with other jobs favours no spin
(docs/decisions.md, "OpenMP"). Cases: teacher, UM-Depth student and ManyDepth-like at the embedded size,
the teacher and the UM-Depth student at 1 x 192 x 640 (paper profile widths; :data:`PAPER_SETTINGS` only:
memory; two warm-up steps: after a single warm-up the first timed step was still 20-40 % slower than the
next ones). Every worker runs the harness's thread count (``bench_training.HOST_THREADS``); a case's workers
are closed when it ends. Measured figures: docs/performance.md.

Run: ``.venv/bin/python -m benchmarks --only step_settings`` (``--quick``: tiny teacher, one repeat).
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from benchmarks.harness import Case, Variant, stop_worker

REPO = Path(__file__).resolve().parents[1]
_PASSIVE = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": None}
_SPIN = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "10000"}
_DEFAULT_MALLOC = "now, bf16+cl, glibc's default malloc"
#: the earlier kernels and environment every ratio of this bench is taken against
BASELINE = "baseline (PASSIVE, earlier kernels, per-tensor Adam)"
#: (variant name, environment overrides (None = unset), worker runs the earlier kernels, bf16 + channels_last,
#: glibc's default malloc instead of train.retain_freed_memory)
SETTINGS: tuple[tuple[str, dict[str, str | None], bool, bool, bool], ...] = (
    (BASELINE, _PASSIVE, True, False, True),
    ("kernels now, PASSIVE", _PASSIVE, False, False, False),
    ("now: PASSIVE + GOMP_SPINCOUNT=10000", _SPIN, False, False, False),
    ("now, libgomp default", {"OMP_WAIT_POLICY": None, "GOMP_SPINCOUNT": None}, False, False, False),
    ("now, bf16+cl", _SPIN, False, True, False),
    (_DEFAULT_MALLOC, _SPIN, False, True, True),
)


class Worker:
    """One :mod:`benchmarks.step_worker` process; :meth:`step` runs one loop step in it."""

    def __init__(
        self,
        model: str,
        size: str,
        env_overrides: dict[str, str | None],
        before: bool,
        bf16_cl: bool = False,
        default_malloc: bool = False,
    ) -> None:
        env = dict(os.environ)
        for key, value in env_overrides.items():
            if value is None:
                env.pop(key, None)
            else:
                env[key] = value
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        cmd = [
            sys.executable,
            "-m",
            "benchmarks.step_worker",
            model,
            "--size",
            size,
            *(["--before"] if before else []),
            *(["--bf16-cl"] if bf16_cl else []),
            *(["--default-malloc"] if default_malloc else []),
        ]
        self.cmd = cmd
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=str(REPO)
        )
        atexit.register(self.close)
        line = self._read()
        if line != "ready":
            raise RuntimeError(
                f"bench_step_settings: worker {' '.join(cmd)} did not start (said {line!r}; its stderr is above)"
            )

    def _read(self) -> str:
        assert self.proc.stdout is not None
        return self.proc.stdout.readline().strip()

    def step(self) -> float:
        assert self.proc.stdin is not None
        self.proc.stdin.write("step\n")
        self.proc.stdin.flush()
        line = self._read()
        if not line.startswith("done "):
            raise RuntimeError(
                f"bench_step_settings: worker {' '.join(self.cmd)} failed a step (said {line!r}; its stderr is above)"
            )
        return float(line.split()[1])

    def close(self) -> None:
        stop_worker(self.proc, 30)


def _variant(
    name: str,
    model: str,
    size: str,
    overrides: dict[str, str | None],
    before: bool,
    bf16_cl: bool,
    default_malloc: bool,
) -> Variant:
    info: dict[str, Any] = {
        "environment": dict(overrides),
        "earlier_kernels": before,
        "precision": "bf16" if bf16_cl else "fp32",
        "channels_last": bf16_cl,
        "retain_freed_memory": not default_malloc,
        "worker_step_s": [],
    }

    def run(worker: Worker) -> None:
        info["worker_step_s"].append(round(worker.step(), 6))  # the step as timed inside the worker

    return Variant(
        name=name, fn=run, setup=lambda: Worker(model, size, overrides, before, bf16_cl, default_malloc), info=info
    )


#: the variants of the 192 x 640 cases: a worker holding the paper-size student needs ~4 GB, five of them
#: did not fit the 24 GB box (one was killed for memory)
PAPER_SETTINGS = (BASELINE, "now: PASSIVE + GOMP_SPINCOUNT=10000", "now, bf16+cl", _DEFAULT_MALLOC)
#: the embedded cases: no tensor there is over glibc's 32 MiB mmap ceiling, so the malloc variant is left out
EMBEDDED_SETTINGS = tuple(s[0] for s in SETTINGS if s[0] != _DEFAULT_MALLOC)


def settings_case(model: str, size: str, *, repeats: int, warmup: int = 1, only: tuple[str, ...] | None = None) -> Case:
    chosen = [s for s in SETTINGS if only is None or s[0] in only]
    return Case(
        name=f"step settings {model} {size}",
        variants=[_variant(n, model, size, o, b, bf, dm) for n, o, b, bf, dm in chosen],
        repeats=repeats,
        warmup=warmup,
        info={"pass": "loop step, a worker process per variant", "model": model, "size": size},
        target="best >= 2.5x the baseline's plain fp32; a crowded box favours no spin",
    )


def cases(quick: bool) -> list[Case]:
    if quick:
        return [settings_case("teacher", "tiny", repeats=1)]
    return [
        *(settings_case(m, "embedded", repeats=5, only=EMBEDDED_SETTINGS) for m in ("teacher", "student", "manydepth")),
        *(settings_case(m, "paper", repeats=3, warmup=2, only=PAPER_SETTINGS) for m in ("teacher", "student")),
    ]
