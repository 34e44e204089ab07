"""What a long run needs on the host between chunks: Ctrl-C as a request to stop, a human ETA, a
run-length estimate before the first step."""

from __future__ import annotations

import math
import signal
import sys
import threading
import warnings


class LongRunWarning(UserWarning):
    """A run whose step count or predicted wall time is above the threshold the caller set."""


def format_duration(seconds: float) -> str:
    """``seconds`` as people read it: "0.4 s", "42 s", "5 min 12 s", "3 h 05 min", "12 d 4 h"."""
    if not math.isfinite(seconds):
        return "unknown"
    if seconds < 10:
        return f"{seconds:.1f} s"
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    if s < 86400:
        return f"{s // 3600} h {(s % 3600) // 60:02d} min"
    return f"{s // 86400} d {(s % 86400) // 3600} h"


def format_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000.0
    return f"{n:.3g} TB"


def warn_run_length(n_steps: int, record_bytes: int, dt: float, warn_steps: int | None) -> None:
    """A ``LongRunWarning`` before the first step when the run has more than ``warn_steps`` steps."""
    if warn_steps is not None and n_steps > warn_steps:
        warnings.warn(LongRunWarning(
            f"this run has {n_steps:,} steps of dt = {dt:.4g} s (warn_steps = {warn_steps:,}); its records take "
            f"{format_bytes(record_bytes)} (record_every= thins them). A stiffer water (Kw) or a finer layout "
            "shortens dt; pass warn_steps=None to silence this"), stacklevel=4)


def warn_predicted_wall(n_steps: int, done: int, elapsed: float, warn_steps: int | None) -> None:
    """After a long run's first chunk (``done`` steps in ``elapsed`` s, compilation included): a
    ``LongRunWarning`` with the wall time predicted from it, an upper bound (the next chunks compile
    nothing)."""
    if warn_steps is None or n_steps <= warn_steps or done >= n_steps or done <= 0:
        return
    warnings.warn(LongRunWarning(
        f"predicted wall time from the first chunk ({done:,} steps in {format_duration(elapsed)}, compiling "
        f"included): at most {format_duration(elapsed * n_steps / done)} for the {n_steps:,} steps; Ctrl-C stops "
        "at the next chunk and keeps what was computed"), stacklevel=4)


class Interrupts:
    """SIGINT / SIGTERM turned into a request to stop at the next chunk boundary; a second one aborts.

    A context manager, active only in the main thread (elsewhere signals cannot be caught): ``signal``
    is the name of the first signal received, or None. Raising out of XLA's compilation on Ctrl-C
    crashed the interpreter (segfault, JAX 0.10); with the flag, compilation finishes and the run
    stops cleanly after its first chunk.
    """

    def __init__(self, enabled: bool = True):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signal: str | None = None
        self._previous = {}

    def _handle(self, signum, frame):
        if self.signal is not None:  # the second: abort now
            self._restore()
            raise KeyboardInterrupt
        self.signal = signal.Signals(signum).name
        print(f"\n{self.signal}: stopping at the end of this chunk and keeping what was computed "
              "(again to abort)", file=sys.stderr, flush=True)

    def __enter__(self):
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _restore(self):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def __exit__(self, *exc):
        self._restore()
        return False
