"""Progress meters as a policy (after diffrax's ``AbstractProgressMeter``): ``simulate(progress=...)`` takes
True / False or a meter. Host runs update it between chunks; under jit, grad or vmap the time loop calls it
from the graph (``jax.debug.callback``) every ``every`` steps, so a traced run shows progress too."""

from __future__ import annotations

import sys
import time

from .runcontrol import format_duration


class ProgressMeter:
    """A meter: ``start(first_step, n_steps, t0, dt)``, ``update(step)`` (the absolute step count reached),
    ``close()``. ``every`` (steps between in-graph updates of a traced run; None: ~1 % of the run) and
    ``enabled`` are read by the loop. Subclass it for a GUI or a log."""

    enabled = True
    every: int | None = None

    def start(self, first_step: int, n_steps: int, t0: float, dt: float) -> None:
        self.first_step, self.n_steps, self.t0, self.dt = first_step, n_steps, t0, dt
        self.begin = time.perf_counter()
        self.seen = first_step

    def update(self, step: int) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def from_graph(self, step) -> None:
        """The in-graph callback: a traced run calls it with the step reached (under vmap once per member:
        repeats are dropped; a step not after the last one seen starts a new run, e.g. the next call)."""
        step = int(step)
        if not hasattr(self, "seen") or step <= self.first_step or step < self.seen:
            self.begin, self.seen = time.perf_counter(), self.first_step
        if step > self.seen:
            self.seen = step
            self.update(step)
            if step - self.first_step >= self.n_steps:
                self.close()


class NoProgress(ProgressMeter):
    """Nothing shown (``progress=False``)."""

    enabled = False

    def update(self, step: int) -> None:
        pass


class TextProgress(ProgressMeter):
    """Steps, simulated time, steps/s and a human ETA on one stderr line, at most once per ``interval`` s."""

    def __init__(self, interval: float = 1.0, every: int | None = None, stream=None):
        if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every < 1):
            raise ValueError(f"TextProgress(every={every!r}): every must be a whole number of steps >= 1, or None")
        self.interval, self.every, self.stream = interval, every, stream

    def start(self, first_step, n_steps, t0, dt):
        super().start(first_step, n_steps, t0, dt)
        self.last = self.begin
        self.shown = False

    def update(self, step):
        now = time.perf_counter()
        done = step - self.first_step
        if now - self.last > self.interval or done >= self.n_steps:
            rate = done / max(now - self.begin, 1e-9)
            eta = format_duration((self.n_steps - done) / rate) if rate > 0 else "?"
            print(f"\r  step {done:,}/{self.n_steps:,}  t = {self.t0 + done * self.dt:.4g} s  {rate:,.0f} steps/s  "
                  f"ETA {eta}   ", end="", file=self.stream or sys.stderr, flush=True)
            self.last, self.shown = now, True

    def close(self):
        if self.shown:
            print(file=self.stream or sys.stderr)
            self.shown = False


def get(progress) -> ProgressMeter:
    """``progress`` as a meter: True -> ``TextProgress()``, False / None -> ``NoProgress()``, or a meter."""
    if progress is None or progress is False:
        return NoProgress()
    if progress is True:
        return TextProgress()
    if not isinstance(progress, ProgressMeter):
        raise ValueError(f"progress = {progress!r} must be True, False or an otmjax.progress.ProgressMeter")  # noqa: TRY004
    return progress
