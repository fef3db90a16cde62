"""What a person watching a run sees: a tqdm bar on a terminal, plain lines elsewhere.

Under CI, in DVC logs or in a pipe, a bar would print thousands of carriage-return frames; there
:class:`Progress` writes plain lines instead (step, epoch, the latest loss terms, lr, images/s,
ETA), timed by the clock, not by the step count: a run is never silent for longer than
``every_s`` (10 s by default), whether a step takes 10 ms or 3 s, and the last step always gets
a line. A line goes out after the step whose successor would end past the deadline, so with
steady steps shorter than ``every_s`` the gaps stay within it; a step longer than ``every_s``
gets a line of its own. ``bar=False`` (``train.progress: false``) keeps the lines on a terminal too.
:class:`Throughput` measures images/s over the steps themselves: validation and checkpoint writing
are excluded with :meth:`Throughput.paused`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping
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
        enabled: False shows nothing at all (the processes other than process 0).
        bar: a tqdm bar where the stream is interactive; False: plain lines there too.
        every_s: longest silence between plain lines, in seconds; None: no plain lines.
        stream: where to write (default stderr).
        desc: label (the stage name).
        interactive: force a terminal (True) or not (False); None: :func:`is_interactive`.
        clock: seconds, monotonic (tests pass a fake one).
    """

    def __init__(
        self,
        total: int,
        initial: int = 0,
        *,
        enabled: bool = True,
        bar: bool = True,
        every_s: float | None = 10.0,
        stream: IO[str] | None = None,
        desc: str = "train",
        interactive: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.total, self.step, self.enabled, self.desc = total, initial, enabled, desc
        self._stream = stream or sys.stderr
        self._interactive = is_interactive(self._stream) if interactive is None else interactive
        self._clock = clock
        self._t0, self._step0 = clock(), initial
        self._every_s = every_s
        self._last_line = self._last_update = self._t0
        self._shown: Mapping[str, float] = {}
        self._epoch: int | None = None
        self._bar = None
        if enabled and bar and self._interactive:
            self._bar = tqdm(
                total=total, initial=initial, desc=desc, file=self._stream, dynamic_ncols=True, unit="step"
            )

    def eta_s(self) -> float | None:
        done = self.step - self._step0
        if done <= 0:
            return None
        return (self._clock() - self._t0) / done * (self.total - self.step)

    def update(self, step: int, scalars: Mapping[str, float] | None = None, *, epoch: int | None = None) -> None:
        """Advance to ``step`` (steps completed); ``scalars`` (when given) are shown from now on."""
        delta, self.step = step - self.step, step
        if not self.enabled:
            return
        if self._bar is not None:
            if scalars:
                self._bar.set_postfix({k: f"{v:.4g}" for k, v in scalars.items()}, refresh=False)
            self._bar.update(delta)
            return
        if scalars is not None:
            self._shown = dict(scalars)
        if epoch is not None:
            self._epoch = epoch
        now = self._clock()
        last_step_s, self._last_update = now - self._last_update, now
        if self._every_s is None:
            return
        # the next step would end past the deadline: this is the last step end before it
        if step >= self.total or now + last_step_s >= self._last_line + self._every_s:
            self._last_line = now
            eta = self.eta_s()
            parts = [f"{self.desc} step {step}/{self.total}"]
            if self._epoch is not None:
                parts.append(f"epoch {self._epoch}")
            parts += [f"{k} {v:.4g}" for k, v in self._shown.items()]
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
