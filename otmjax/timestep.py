"""Time-step bounds of the explicit scheme: the wave (CFL, Eq. 14) and the pore-pressure diffusion bounds."""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import analytic, regions
from .params import Params
from .scene import Scene
from .stencil import Stencil


def critical_time_step(scene: Scene, params: Params) -> float:
    """CFL bound min over points of h/Vc (Eq. 14) at the initial porosity (per region's parameters)."""
    pp = regions.point_params(scene, params)
    vc = analytic.p_wave_speed(*(np.asarray(getattr(pp, f), float) for f in ("E", "nu", "n0", "rho_s", "rho_w", "Kw")))
    return float(np.min(scene.point_spacing / vc))


def diffusion_time_step(model, params: Params, state, iterations: int = 40) -> float:
    """Forward-Euler bound 2/λ_max of the explicit pore-pressure diffusion, measured on the discretization.

    λ_max of S⁻¹ Σ V ∇N·(κ + α)∇N (the Darcy Laplacian plus the compact α-Laplacian that the
    stabilization adds, α = τ0 h/(ρVc)), by power iteration on the initial state's operators. High
    permeability (k ≳ 1e-3 m/s) or a compact LME (large γ) can make it stricter than the CFL bound.
    """
    lam = float(diffusion_eigenvalue(model, params, state, iterations))
    return math.inf if lam == 0.0 else 2.0 / lam


def diffusion_eigenvalue(model, params: Params, state, iterations: int = 40):
    """``diffusion_time_step``'s λ_max as a JAX scalar: traceable, so a traced k or τ0 gives a traced bound
    (``adjoint.Bounded`` chooses each run's dt from it in the graph). Not differentiated: a step count."""
    sc = model.scene
    pp = regions.point_params(sc, params)
    coeff = pp.kappa + 0.0 * state.n + model.stabilization.laplacian_coefficient(model, pp, state)
    free = ~jnp.asarray(sc.drained)
    p0 = jnp.where(free, jnp.asarray(np.random.default_rng(0).standard_normal(sc.n_nodes)), 0.0)
    return jax.lax.stop_gradient(_power_iteration(coeff, Stencil(state.nbr, state.mask, state.N, state.dN, sc.n_nodes),
                                                  state.volume, state.storage, free, p0, iterations))


@partial(jax.jit, static_argnums=(6,))
def _power_iteration(coeff, stencil, volume, storage, free, p, iterations):
    """Largest eigenvalue of p ↦ S⁻¹ Σ V ∇N·coeff ∇p (free nodes), compiled once per layout shape."""

    def apply(p):
        lap = stencil.node_sums(divergences=((volume * coeff)[:, None] * stencil.gradient(p),))[0]
        return jnp.where(free, lap / storage, 0.0)

    def body(_, carry):
        p, _ = carry
        q = apply(p)
        norm_q = jnp.linalg.norm(q)
        return jnp.where(norm_q > 0, q / norm_q, q), norm_q / jnp.linalg.norm(p)

    return jax.lax.fori_loop(0, iterations, body, (p / jnp.linalg.norm(p), jnp.zeros((), p.dtype)))[1]


def bounds_if_concrete(model, params, state):
    """(CFL bound, diffusion bound) where they can be evaluated on the host (None when traced)."""
    try:  # concrete whenever the stiffness, porosity and densities are (e.g. differentiating k or tau0)
        dt_crit = critical_time_step(model.scene, params)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        dt_crit = None
    try:
        dt_diff = diffusion_time_step(model, params, state)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        dt_diff = None
    return dt_crit, dt_diff


def choose_time_step(model, params, state, dt, dt_factor: float = 0.8, check_cfl: bool = True):
    """(dt, CFL bound, diffusion bound): ``dt_factor`` × the smaller bound when ``dt`` is None, else ``dt``
    checked against both (ValueError naming the bound it exceeds, unless ``check_cfl`` is False)."""
    dt_crit, dt_diff = bounds_if_concrete(model, params, state)
    if dt is None:
        if dt_crit is None:
            raise ValueError("pass dt explicitly when differentiating with respect to stiffness or densities")
        if not 0 < dt_factor:
            raise ValueError(f"dt_factor = {dt_factor!r} must be > 0")
        dt = dt_factor * min(dt_crit, dt_diff or math.inf)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt = {dt!r} must be a finite time step > 0 s")
    if check_cfl and dt_crit is not None and dt > dt_crit:
        raise ValueError(
            f"dt = {dt:.4g} s exceeds the CFL bound h/Vc = {dt_crit:.4g} s (Eq. 14, h = {model.scene.h_min:g} m); "
            "use a smaller dt or dt_factor < 1"
        )
    if check_cfl and dt_diff is not None and dt > dt_diff:
        raise ValueError(
            f"dt = {dt:.4g} s exceeds the pore-pressure diffusion bound 2/λ_max = {dt_diff:.4g} s (Darcy flow "
            f"with k up to {max(float(p.k) for p in regions.scalar_views(model.scene, params)):.3g} m/s plus the stabilization's α-Laplacian); use a smaller dt"
        )
    return dt, dt_crit, dt_diff
