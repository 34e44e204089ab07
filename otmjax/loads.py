"""Load histories: dimensionless factors of time that multiply ``Params.load``.

Each is a small ``eqx.Module`` (static configuration) so a scene can hold it and the step can trace it.
Any callable ``t -> factor`` also works; these add a JSON description for output files.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp


class Ramp(eqx.Module):
    """Linear ramp from 0 to 1 over ``t0`` seconds, then held at 1."""

    t0: float = eqx.field(static=True)

    def __check_init__(self):
        if not self.t0 > 0:
            raise ValueError(f"Ramp t0 = {self.t0!r} must be > 0 s")

    def __call__(self, t):
        return jnp.clip(t / self.t0, 0.0, 1.0)

    def describe(self) -> dict:
        return {"kind": "ramp", "t0": self.t0}


class Step(eqx.Module):
    """Full load from t = 0 on."""

    def __call__(self, t):
        return jnp.ones_like(t)

    def describe(self) -> dict:
        return {"kind": "step", "t0": 0.0}


class SinePulse(eqx.Module):
    """sin(2π f t) for t ≤ duration, then 0 (Breuer / Markert pulse: f = 12.5 Hz, 0.04 s)."""

    frequency: float = eqx.field(static=True)
    duration: float = eqx.field(static=True)

    def __call__(self, t):
        return jnp.where(t <= self.duration, jnp.sin(2.0 * jnp.pi * self.frequency * t), 0.0)

    def describe(self) -> dict:
        return {"kind": "sine_pulse", "frequency": self.frequency, "duration": self.duration, "t0": 0.0}


class Harmonic(eqx.Module):
    """(1 - cos 2π f t)/2, optionally times a linear ramp over ``t_ramp``: a load that oscillates between
    0 and the amplitude and starts smoothly (zero value and rate at t = 0)."""

    frequency: float = eqx.field(static=True)
    t_ramp: float = eqx.field(static=True, default=0.0)

    def __call__(self, t):
        ramp = jnp.clip(t / self.t_ramp, 0.0, 1.0) if self.t_ramp > 0 else 1.0
        return ramp * 0.5 * (1.0 - jnp.cos(2.0 * jnp.pi * self.frequency * t))

    def describe(self) -> dict:
        return {"kind": "harmonic", "frequency": self.frequency, "t0": self.t_ramp}


class Tabulated(eqx.Module):
    """A history given as points (times [s], factors), linear between them and held at the ends: a
    measured load curve. ``Tabulated.from_csv(path)`` reads two columns (a header row is allowed)."""

    times: tuple = eqx.field(static=True)
    values: tuple = eqx.field(static=True)

    def __check_init__(self):
        t = list(self.times)
        if len(t) < 1 or len(t) != len(self.values):
            raise ValueError(f"Tabulated: {len(t)} times and {len(self.values)} values: give as many of each, >= 1")
        bad = [i for i in range(1, len(t)) if not t[i] > t[i - 1]]
        if bad:
            raise ValueError(f"Tabulated: times must increase; time {t[bad[0]]!r} follows {t[bad[0] - 1]!r} "
                             f"(point {bad[0] + 1})")

    def __call__(self, t):
        return jnp.interp(t, jnp.asarray(self.times), jnp.asarray(self.values))

    @classmethod
    def from_csv(cls, path) -> Tabulated:
        import csv

        rows = []
        with open(path, newline="") as f:
            for i, row in enumerate(csv.reader(f), start=1):
                cells = [c.strip() for c in row if c.strip()]
                if not cells:
                    continue
                try:
                    rows.append((float(cells[0]), float(cells[1])))
                except (ValueError, IndexError):
                    if i == 1 and not rows:
                        continue  # a header
                    raise ValueError(f"{path}, row {i}: expected two numbers (time, value), got {row!r}") from None
        try:
            return cls(tuple(r[0] for r in rows), tuple(r[1] for r in rows))
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None

    def describe(self) -> dict:
        return {"kind": "tabulated", "t0": self.times[0], "points": len(self.times)}


def describe(history) -> dict:
    """JSON-able description of a load history (kind and ramp time t0 at least)."""
    if hasattr(history, "describe"):
        return history.describe()
    return {"kind": getattr(history, "__name__", type(history).__name__), "t0": None}
