"""Damping for quasi-static problems, off by default: ``Leapfrog(damping=...)``.

A dynamic solver reaches a quasi-static (consolidation) state only after its waves have died out; damping
gets there sooner at the price of a bias while the response is still dynamic. Two policies:

- ``Rayleigh(mass=α_M, stiffness=β_K)``: the damping force -(α_M M + β_K K) v. The mass part is applied
  semi-implicitly in the leapfrog's velocity update, v_{k+1/2} = ((1 - α_M dt/2) v_{k-1/2} + dt ü)/(1 +
  α_M dt/2), stable for any α_M; the stiffness part as a viscous stress β_K (λ tr D I + 2 G D) with D the
  rate of deformation of v_{k+1/2} (the elastic tangent applied to the strain rate: exactly β_K K v in the
  linear range). A mode of angular frequency ω gets the damping ratio ξ = α_M/(2ω) + β_K ω/2: the mass
  part damps the slow modes, the stiffness part the fast (grid) ones. ``Rayleigh.from_ratio(ξ, f1, f2)``
  gives ξ at both frequencies [Hz], as geotechnical codes take it.
- ``Local(factor)``: Cundall's local non-viscous damping (FLAC, Anura3D): each nodal out-of-balance force
  is reduced by ``factor`` × its magnitude against the velocity, ü_damped = ü - factor |ü| sign(v), per
  component. It damps every frequency alike (the same fraction of each cycle's energy, whatever ω) and
  vanishes at equilibrium (ü = 0), so it does not bias a steady state; FLAC's default factor is 0.8.
  Its sign(v) makes a run piecewise smooth in the parameters: gradients through it agree with central
  differences to ~1e-3 (8e-4 measured for d/dk on a column), against ~1e-7 with ``Rayleigh``; calibrate with
  the latter.

The stiffness part shortens the stable step: a mode of frequency ω with damping ratio ξ needs
ω dt ≤ 2 (√(1 + ξ²) - ξ); ``Rayleigh.check_time_step`` refuses a dt beyond (``simulate`` calls it).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from . import regions
from .analytic import constrained_modulus
from .materials import lame_constants


class Rayleigh(eqx.Module):
    """Mass- and stiffness-proportional damping, α_M [1/s] and β_K [s] (module docstring)."""

    mass: float = eqx.field(static=True, default=0.0)
    stiffness: float = eqx.field(static=True, default=0.0)

    def __check_init__(self):
        for name in ("mass", "stiffness"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"Rayleigh damping: {name} = {value!r} must be a finite number ≥ 0")

    @classmethod
    def from_ratio(cls, ratio: float, f1: float, f2: float) -> Rayleigh:
        """The damping giving the ratio ξ = ``ratio`` at the frequencies f1 < f2 [Hz] (and less between)."""
        if not (0 < ratio < 1):
            raise ValueError(f"Rayleigh damping: ratio = {ratio!r} must be in (0, 1)")
        if not (0 < f1 < f2 and math.isfinite(f2)):
            raise ValueError(f"Rayleigh damping: need 0 < f1 < f2 [Hz], got f1 = {f1!r}, f2 = {f2!r}")
        w1, w2 = 2 * math.pi * f1, 2 * math.pi * f2
        return cls(mass=2 * ratio * w1 * w2 / (w1 + w2), stiffness=2 * ratio / (w1 + w2))

    def describe(self) -> str:
        return f"rayleigh(mass={self.mass:g} 1/s, stiffness={self.stiffness:g} s)"

    def velocity(self, v, a, dt):
        """v_{k+1/2} from v_{k-1/2} and ü_k with the mass part (semi-implicit)."""
        if not self.mass:
            return v + dt * a
        c = 0.5 * self.mass * dt
        return ((1 - c) * v + dt * a) / (1 + c)

    def viscous_stress(self, scene, params, L):
        """β_K (λ tr D I + 2 G D) at the points from the velocity gradient L (P, d, d); None without it."""
        if not self.stiffness:
            return None
        pp = regions.point_params(scene, params)
        G, lam, _ = lame_constants(pp.E, pp.nu)
        D = 0.5 * (L + jnp.swapaxes(L, -1, -2))
        trace = jnp.trace(D, axis1=-2, axis2=-1)
        eye = jnp.eye(L.shape[-1], dtype=L.dtype)
        lam, G = (jnp.reshape(x, (-1, 1, 1)) if jnp.ndim(x) else x for x in (lam, G))
        return self.stiffness * (lam * trace[:, None, None] * eye + 2 * G * D)

    def check_time_step(self, scene, params, dt: float, dt_crit: float) -> None:
        """Refuse a dt beyond the leapfrog's bound with the stiffness part. The viscous stress is the
        skeleton's: with r = sqrt(D / (D + Kw/n)) = V_dry / Vc, the drained modes reach ω = r ω_max with
        ξ = β_K r ω_max / 2 and the undrained ones ω_max with ξ = β_K r² ω_max / 2 (ω_max = 2/dt_crit); each
        needs ω dt ≤ 2 (√(1 + ξ²) - ξ)."""
        if not self.stiffness or dt_crit is None:
            return
        r = 1.0
        if not params.regions:
            d = float(constrained_modulus(float(params.E), float(params.nu)))
            r = math.sqrt(d / (d + float(params.Kw) / float(params.n0)))
        w = 2 / dt_crit
        bound = min(2 * (math.sqrt(1 + xi**2) - xi) / omega
                    for omega, xi in ((r * w, self.stiffness * r * w / 2), (w, self.stiffness * r * r * w / 2)))
        if dt > bound:
            raise ValueError(
                f"dt = {dt:.4g} s exceeds the leapfrog's bound with stiffness damping β_K = {self.stiffness:g} s "
                f"({bound:.4g} s: the damping ratio at the skeleton's highest frequency is "
                f"{self.stiffness * r * w / 2:.3g}); use a smaller dt_factor or β_K")


class Local(eqx.Module):
    """Cundall's local non-viscous damping (module docstring); ``factor`` in [0, 1)."""

    factor: float = eqx.field(static=True, default=0.8)

    def __check_init__(self):
        if not (isinstance(self.factor, (int, float)) and 0 <= self.factor < 1):
            raise ValueError(f"local damping: factor = {self.factor!r} must be in [0, 1)")

    def describe(self) -> str:
        return f"local(factor={self.factor:g})"

    def velocity(self, v, a, dt):
        """v_{k+1/2} = v_{k-1/2} + dt (ü - factor |ü| sign(v_{k-1/2})), per component."""
        return v + dt * (a - self.factor * jnp.abs(a) * jnp.sign(v))

    def viscous_stress(self, scene, params, L):
        return None

    def check_time_step(self, scene, params, dt: float, dt_crit: float) -> None:
        return None
