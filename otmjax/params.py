"""Differentiable parameters of a run: every number a user may calibrate or sweep (SI units)."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .analytic import lame

Scalar = Float[Array, ""]

# (name, lower, upper, lower inclusive, upper inclusive, unit / meaning): the valid range of each field.
_RANGES = {
    "E": (0.0, math.inf, False, False, "Young's modulus of the skeleton [Pa]"),
    "nu": (-1.0, 0.5, False, False, "Poisson's ratio of the skeleton [-]"),
    "n0": (0.0, 1.0, False, False, "initial porosity [-]"),
    "rho_s": (0.0, math.inf, False, False, "density of the solid grains [kg/m^3]"),
    "rho_w": (0.0, math.inf, False, False, "density of the pore water [kg/m^3]"),
    "Kw": (0.0, math.inf, False, False, "bulk modulus of the pore water [Pa]"),
    "k": (0.0, math.inf, False, False, "hydraulic conductivity [m/s]"),
    "tau0": (0.0, math.inf, True, False, "stabilization factor tau0 of alpha = tau0 h/(rho Vc) [-]"),
    "cohesion": (0.0, math.inf, True, False, "Drucker-Prager cohesion c [Pa]"),
    "phi": (0.0, 90.0, True, False, "friction angle [deg]"),
    "psi": (0.0, 90.0, True, False, "dilatancy angle [deg]"),
    "hardening": (-math.inf, math.inf, False, False, "linear hardening modulus H [Pa]"),
    "gamma_lme": (0.0, math.inf, False, False, "LME locality gamma = beta h^2 [-]"),
    "load": (-math.inf, math.inf, False, False, "load amplitude [Pa] (or [m] for imposed displacement)"),
    "g": (0.0, math.inf, False, False, ("gravity acceleration [m/s^2] (it defines kappa = k/(rho_w g), so > 0 "
                                        "even where a scene has no body force)")),
}


class Params(eqx.Module):
    """Material, stabilization and load parameters; every field is a float leaf (jax.grad / vmap act on it).

    Defaults are Table 1 of Navas et al. (2023) (consolidation column); scenes override them.
    """

    E: Scalar = eqx.field(default=4.0e6, converter=jnp.asarray)  # Table 1
    nu: Scalar = eqx.field(default=0.2857, converter=jnp.asarray)  # Table 1
    n0: Scalar = eqx.field(default=0.363, converter=jnp.asarray)  # Table 1
    rho_s: Scalar = eqx.field(default=2700.0, converter=jnp.asarray)  # Table 1
    rho_w: Scalar = eqx.field(default=1000.0, converter=jnp.asarray)  # Table 1
    Kw: Scalar = eqx.field(default=2.2e10, converter=jnp.asarray)  # Table 1, read as 2.2e4 MPa (REFERENCE A.1)
    k: Scalar = eqx.field(default=1.0e-5, converter=jnp.asarray)  # Table 1, hydraulic conductivity
    tau0: Scalar = eqx.field(default=0.5, converter=jnp.asarray)  # not in the paper; see benchmarks/column_study.py tau0
    cohesion: Scalar = eqx.field(default=0.0, converter=jnp.asarray)
    phi: Scalar = eqx.field(default=20.0, converter=jnp.asarray)
    psi: Scalar = eqx.field(default=0.0, converter=jnp.asarray)
    hardening: Scalar = eqx.field(default=0.0, converter=jnp.asarray)
    gamma_lme: Scalar = eqx.field(default=1.8, converter=jnp.asarray)
    load: Scalar = eqx.field(default=100.0, converter=jnp.asarray)  # Table 1 column: Pmax = 100 Pa (REFERENCE A.1)
    g: Scalar = eqx.field(default=9.81, converter=jnp.asarray)

    def __check_init__(self):
        validate(self)

    @property
    def shear_modulus(self):
        return lame(self.E, self.nu)[0]

    @property
    def lame_lambda(self):
        return lame(self.E, self.nu)[1]

    @property
    def constrained_modulus(self):
        """D = λ + 2G (Eq. 14)."""
        return self.lame_lambda + 2.0 * self.shear_modulus

    @property
    def kappa(self):
        """Permeability κ = k / (ρw g) [m^3 s / kg] (Eq. 8, k_rw = 1)."""
        return self.k / (self.rho_w * self.g)

    def replace(self, **changes) -> Params:
        """A copy with the named fields changed (unknown names raise with the list of valid ones)."""
        unknown = sorted(set(changes) - set(field_names()))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; valid names are {field_names()}")
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return {name: float(getattr(self, name)) for name in field_names()}


def field_names() -> list[str]:
    return [f.name for f in dataclasses.fields(Params)]


def _concrete(value):
    try:
        return float(value)
    except (TypeError, jax.errors.ConcretizationTypeError):  # a tracer (jit / grad / vmap): nothing to check
        return None


def validate(params) -> None:
    """Raise ValueError naming the parameter, its value and the valid range for any out-of-range field."""
    for name, (lo, hi, lo_incl, hi_incl, meaning) in _RANGES.items():
        leaf = getattr(params, name)
        if jnp.ndim(leaf) != 0:  # a batched sweep: check every entry
            values = [_concrete(v) for v in jnp.ravel(leaf)]
        else:
            values = [_concrete(leaf)]
        for v in values:
            if v is None:
                continue
            ok_lo = v >= lo if lo_incl else v > lo
            ok_hi = v <= hi if hi_incl else v < hi
            if not (ok_lo and ok_hi and math.isfinite(v)):
                lb = "[" if lo_incl else "("
                ub = "]" if hi_incl else ")"
                raise ValueError(f"parameter {name} = {v!r} is out of range: {meaning} must lie in {lb}{lo}, {hi}{ub}")
    rho_s, rho_w = _concrete(params.rho_s), _concrete(params.rho_w)
    if rho_s is not None and rho_w is not None and jnp.ndim(params.rho_s) == 0 and rho_s <= rho_w:
        # With ü ≈ -∇pw/ρ the fluid-inertia term κρw div ü of the pressure equation is -κ(ρw/ρ)∇²pw against
        # Darcy's κ∇²pw: for ρ ≤ ρw (ρs ≤ ρw) the net diffusion κ(1 - ρw/ρ) is ≤ 0 and pw is not bounded.
        # Measured (terzaghi, ρs = 900): max pw 7650 Pa at 3 s and rising, 4500 for ρs = 1100.
        raise ValueError(
            f"parameter rho_s = {rho_s!r} must exceed rho_w = {rho_w!r}: with grains no denser than the pore water "
            "the u-pw pressure equation loses its Darcy dissipation (the fluid-inertia term k rho_w div(a) "
            "outweighs k lap(pw)) and the pore pressure grows without bound")
    phi, psi = _concrete(params.phi), _concrete(params.psi)
    if phi is not None and psi is not None and jnp.ndim(params.psi) == 0 and psi > phi:
        raise ValueError(f"parameter psi = {psi!r} exceeds phi = {phi!r}: the dilatancy angle must satisfy 0 <= psi <= phi")
