"""What a person watching a run sees: a tqdm bar on a terminal, plain lines elsewhere.

Under CI, in DVC logs or in a pipe, a bar would print thousands of carriage-return frames; there
:class:`Progress` writes one line every ``log_every`` steps instead (step, epoch, loss terms, lr,
images/s, ETA). :class:`Throughput` measures images/s over the steps themselves: validation and
checkpoint writing are excluded with :meth:`Throughput.paused`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator, Mapping
from typing import IO

from tqdm import tqdm

__all__ = ["Progress", "Throughput", "is_interactive", "format_duration"]

_CI_VARS = ("CI", "GITHUB_ACTIONS", "GITLAB_CI", "BUILDKITE", "JENKINS_URL", "TF_BUILD")


def is_interactive(stream: IO[str] | None = None) -> bool:
    """True when ``stream`` (default stderr) is a terminal and no CI environment is detected."""
    stream = stream or sys.stderr
    if any(os.environ.get(v) for v in _CI_VARS):
        return False
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def format_duration(seconds: float) -> str:
    """``3725.2`` -> ``"1:02:05"``."""
    s = max(0, int(round(seconds)))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Throughput:
    """Images per second over a window of steps, not counting paused time."""

    def __init__(self, clock=time.perf_counter):
        self._clock = clock
        self._start = clock()
        self._paused = 0.0
        self._images = 0

    def add(self, images: int) -> None:
        self._images += images

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        t0 = self._clock()
        try:
            yield
        finally:
            self._paused += self._clock() - t0

    def rate(self, *, reset: bool = True) -> float:
        """Images/s since the last reset (0 before any image)."""
        elapsed = self._clock() - self._start - self._paused
        rate = self._images / elapsed if elapsed > 0 and self._images else 0.0
        if reset:
            self._start, self._paused, self._images = self._clock(), 0.0, 0
        return rate


class Progress:
    """A progress display over steps ``initial .. total``.

    Args:
        total: steps of the run.
        initial: steps already done (resumed runs).
        enabled: False shows nothing at all.
        stream: where to write (default stderr).
        desc: label (the stage name).
        interactive: force bar (True) or lines (False); None: :func:`is_interactive`.
    """

    def __init__(self, total: int, initial: int = 0, *, enabled: bool = True, stream: IO[str] | None = None,
                 desc: str = "train", interactive: bool | None = None):
        self.total, self.step, self.enabled, self.desc = total, initial, enabled, desc
        self._stream = stream or sys.stderr
        self._interactive = is_interactive(self._stream) if interactive is None else interactive
        self._t0, self._step0 = time.perf_counter(), initial
        self._bar = None
        if enabled and self._interactive:
            self._bar = tqdm(total=total, initial=initial, desc=desc, file=self._stream, dynamic_ncols=True, unit="step")

    def eta_s(self) -> float | None:
        done = self.step - self._step0
        if done <= 0:
            return None
        return (time.perf_counter() - self._t0) / done * (self.total - self.step)

    def update(self, step: int, scalars: Mapping[str, float] | None = None, *, epoch: int | None = None) -> None:
        """Advance to ``step`` (steps completed); ``scalars`` (when given) are shown."""
        delta, self.step = step - self.step, step
        if not self.enabled:
            return
        if self._bar is not None:
            if scalars:
                self._bar.set_postfix({k: f"{v:.4g}" for k, v in scalars.items()}, refresh=False)
            self._bar.update(delta)
            return
        if scalars is not None:
            eta = self.eta_s()
            parts = [f"{self.desc} step {step}/{self.total}"]
            if epoch is not None:
                parts.append(f"epoch {epoch}")
            parts += [f"{k} {v:.4g}" for k, v in scalars.items()]
            parts.append(f"ETA {format_duration(eta) if eta is not None else '?'}")
            print(" | ".join(parts), file=self._stream, flush=True)

    def write(self, line: str) -> None:
        """A message that does not break the bar."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(line, file=self._stream)
        else:
            print(line, file=self._stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
