"""The one benchmark harness every script in benchmarks/ uses: timing, machine metadata, JSON results, --help.

- ``timed(fn, *args)``: jit-compile once, then the median of repeated runs (compile time apart);
- ``wall(fn, *args)``: the median wall time of a callable that is already compiled;
- ``stopwatch()``: a one-shot clock, for what is not a median of repeats (a first call, a whole script);
- ``load_average()``, ``machine()``: what else ran on the machine, and what the machine is;
- ``write_results(name, payload)``: ``benchmarks/results/<name>.json`` with ``machine()`` in front;
- ``parser(__doc__)``: the script's argument parser, its docstring as ``--help``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

RESULTS = Path(__file__).parent / "results"


def stopwatch():
    """A clock started now: calling it returns the seconds since (one-shot timings, not medians)."""
    start = time.perf_counter()
    return lambda: time.perf_counter() - start


def timed(fn, *args, repeats: int = 5):
    """(compile seconds, median run seconds, all run seconds, output) of ``jax.jit(fn)`` on ``args``, compiled
    with the options our top-level programs use (``otmjax.kernels.compiler_options()``)."""
    from otmjax.kernels import compiler_options

    clock = stopwatch()
    compiled = jax.jit(fn, compiler_options=compiler_options()).lower(*args).compile()
    compile_s = clock()
    out = jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        clock = stopwatch()
        jax.block_until_ready(compiled(*args))
        runs.append(clock())
    return compile_s, float(np.median(runs)), runs, out


def wall(fn, *args, repeats: int = 5) -> float:
    """Median seconds of ``repeats`` calls ``fn(*args)``, each waiting for its output (block_until_ready).

    No warm-up here: ``fn`` is a plain callable already compiled (call it once before). ``repeats=1`` is
    one timed call, for scripts that alternate variants call by call."""
    runs = []
    for _ in range(repeats):
        clock = stopwatch()
        jax.block_until_ready(fn(*args))
        runs.append(clock())
    return float(np.median(runs))


def load_average() -> list[float]:
    """The 1-, 5- and 15-minute load averages now: other work on the machine inflates every timing."""
    return list(os.getloadavg())


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine() -> dict:
    """What measured a result, and when: CPU model, logical cores, OS, Python, jax/jaxlib, JAX's default
    backend and device kind, whether x64 is on, the load average now and an ISO date."""
    import jaxlib

    return {
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "x64": bool(jax.config.read("jax_enable_x64")),
        "load_average": load_average(),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }


def _plain(x):
    """JSON for what json cannot write: NumPy/JAX values as numbers or lists, anything else as text."""
    return x.tolist() if hasattr(x, "tolist") else str(x)


def write_results(name: str, payload: dict, *, directory=None) -> Path:
    """Write ``{"machine": machine(), **payload}`` (indent 1) to ``<directory>/<name>.json``, the directory
    (default benchmarks/results/) created if needed; a ``"machine"`` dict in ``payload`` adds to or
    overrides machine()'s keys. Returns the path."""
    folder = RESULTS if directory is None else Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    payload = dict(payload)
    meta = machine() | payload.pop("machine", {})
    path = folder / f"{name}.json"
    path.write_text(json.dumps({"machine": meta, **payload}, indent=1, default=_plain) + "\n")
    return path


def parser(description: str | None) -> argparse.ArgumentParser:
    """An argument parser whose ``--help`` prints ``description`` (the module's ``__doc__``) as written."""
    return argparse.ArgumentParser(description=description,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
