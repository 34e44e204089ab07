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
    # per-region values {region: {field: value}} (``otmjax.regions``), named "field@region" elsewhere
    regions: dict = eqx.field(default_factory=dict, converter=lambda r: _convert_regions(r))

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
        """A copy with the named fields changed; ``"k@clay"`` (``replace(**{"k@clay": 1e-8})``) sets a
        region's value. Unknown names raise with the list of valid ones."""
        changes = dict(changes)
        plain = {"regions": changes.pop("regions")} if "regions" in changes else {}  # all regions at once
        regions = {r: dict(v) for r, v in plain.get("regions", self.regions).items()}
        for name, value in changes.items():
            field, region = _check_name(name)
            if region is None:
                plain[name] = value
            else:  # (no comparison with the old value: under grad it would compare primals)
                regions.setdefault(region, {})[field] = value
                plain["regions"] = regions
        return dataclasses.replace(self, **plain)

    def get(self, name: str):
        """The value named ``"k"`` or ``"k@clay"`` (a region without its own value takes the scene-wide one)."""
        field, region = _check_name(name)
        if region is None:
            return getattr(self, field)
        return self.regions.get(region, {}).get(field, getattr(self, field))

    def names(self) -> list[str]:
        """Every settable name: the fields, then each region's own values as "field@region"."""
        return field_names() + [f"{f}@{r}" for r, values in self.regions.items() for f in values]

    def as_dict(self) -> dict[str, float]:
        return {name: float(self.get(name)) for name in self.names()}


def field_names() -> list[str]:
    """The scene-wide fields (``regions``, which holds per-region values, is not one)."""
    return [f.name for f in dataclasses.fields(Params) if f.name != "regions"]


def _check_name(name: str) -> tuple[str, str | None]:
    from .regions import REGION_FIELDS, split_name

    field, region = split_name(name)
    if field not in field_names():
        raise ValueError(f"unknown parameter(s) [{name!r}]; valid names are {field_names()} "
                         f"(or 'field@region' for a region's own value)")
    if region is not None and field not in REGION_FIELDS:
        raise ValueError(f"parameter {name!r}: {field} is the scene's, not a region's; a region may set "
                         f"{list(REGION_FIELDS)}")
    return field, region


def _convert_regions(regions) -> dict:
    if not isinstance(regions, dict):
        raise TypeError(f"Params.regions must be a dict {{region: {{field: value}}}}, got {type(regions).__name__}")
    out = {}
    for region, values in regions.items():
        if not isinstance(values, dict):
            raise TypeError(f"Params.regions[{region!r}] must be a dict {{field: value}}, got {values!r}")
        for field in values:
            _check_name(f"{field}@{region}")
        out[str(region)] = {f: jnp.asarray(v) for f, v in values.items()}
    return out


def _concrete(value):
    try:
        return float(value)
    except (TypeError, jax.errors.ConcretizationTypeError):  # a tracer (jit / grad / vmap): nothing to check
        return None


def validate(params) -> None:
    """Raise ValueError naming the parameter, its value and the valid range for any out-of-range field
    (a region's own values too, and each region's combination: ρs > ρw, ψ ≤ φ)."""
    from .regions import region_params

    for name, (lo, hi, lo_incl, hi_incl, meaning) in _RANGES.items():
        _check_value(name, getattr(params, name), lo, hi, lo_incl, hi_incl, meaning)
    _check_combinations(params, "")
    for region, values in params.regions.items():
        for field, leaf in values.items():
            _check_value(f"{field}@{region}", leaf, *_RANGES[field])
        if values:
            _check_combinations(region_params(params, region), f"@{region}")


def _check_value(name, leaf, lo, hi, lo_incl, hi_incl, meaning) -> None:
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


def _check_combinations(params, at: str) -> None:
    """ρs > ρw and ψ ≤ φ; ``at`` is "" or "@region" (the names in the message)."""
    rho_s, rho_w = _concrete(params.rho_s), _concrete(params.rho_w)
    if rho_s is not None and rho_w is not None and jnp.ndim(params.rho_s) == 0 and rho_s <= rho_w:
        # With ü ≈ -∇pw/ρ the fluid-inertia term κρw div ü of the pressure equation is -κ(ρw/ρ)∇²pw against
        # Darcy's κ∇²pw: for ρ ≤ ρw (ρs ≤ ρw) the net diffusion κ(1 - ρw/ρ) is ≤ 0 and pw is not bounded.
        # Measured (terzaghi, ρs = 900): max pw 7650 Pa at 3 s and rising, 4500 for ρs = 1100.
        raise ValueError(
            f"parameter rho_s{at} = {rho_s!r} must exceed rho_w = {rho_w!r}: with grains no denser than the "
            "pore water the u-pw pressure equation loses its Darcy dissipation (the fluid-inertia term "
            "k rho_w div(a) outweighs k lap(pw)) and the pore pressure grows without bound")
    phi, psi = _concrete(params.phi), _concrete(params.psi)
    if phi is not None and psi is not None and jnp.ndim(params.psi) == 0 and psi > phi:
        raise ValueError(f"parameter psi{at} = {psi!r} exceeds phi{at} = {phi!r}: the dilatancy angle must "
                         "satisfy 0 <= psi <= phi")
