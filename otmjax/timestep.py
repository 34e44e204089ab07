"""Time-step bounds of the explicit scheme: the wave (CFL, Eq. 14) and the pore-pressure diffusion bounds."""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import analytic, upw
from .params import Params
from .scene import Scene


def critical_time_step(scene: Scene, params: Params) -> float:
    """CFL bound h_min/Vc (Eq. 14) at the initial porosity."""
    vc = analytic.p_wave_speed(float(params.E), float(params.nu), float(params.n0), float(params.rho_s),
                               float(params.rho_w), float(params.Kw))
    return scene.h_min / float(vc)


def diffusion_time_step(model, params: Params, state, iterations: int = 40) -> float:
    """Forward-Euler bound 2/λ_max of the explicit pore-pressure diffusion, measured on the discretization.

    λ_max of S⁻¹ Σ V ∇N·(κ + α)∇N (the Darcy Laplacian plus the compact α-Laplacian that the
    stabilization adds, α = τ0 h/(ρVc)), by power iteration on the initial state's operators. High
    permeability (k ≳ 1e-3 m/s) or a compact LME (large γ) can make it stricter than the CFL bound.
    """
    from .step import dme_alpha

    sc = model.scene
    stab = model.stabilization
    coeff = params.kappa + 0.0 * state.n
    if stab.lap_sign > 0:
        coeff = coeff + dme_alpha(params, state, jnp.asarray(sc.point_spacing, state.pw.dtype))
    free = ~jnp.asarray(sc.drained)
    p0 = jnp.where(free, jnp.asarray(np.random.default_rng(0).standard_normal(sc.n_nodes)), 0.0)
    lam = float(_power_iteration(coeff, state.N, state.dN, state.nbr, state.volume, state.storage, free, p0,
                                 iterations))
    return math.inf if lam == 0.0 else 2.0 / lam


@partial(jax.jit, static_argnums=(8,))
def _power_iteration(coeff, N, dN, nbr, volume, storage, free, p, iterations):
    """Largest eigenvalue of p ↦ S⁻¹ Σ V ∇N·coeff ∇p (free nodes), compiled once per layout shape."""

    def apply(p):
        flux = coeff[:, None] * upw.gradient(dN, nbr, p)
        lap = upw.weak_source_and_flux(N, dN, nbr, volume, 0.0 * coeff, flux, p.shape[0])
        return jnp.where(free, lap / storage, 0.0)

    def body(_, carry):
        p, _ = carry
        q = apply(p)
        norm_q = jnp.linalg.norm(q)
        return jnp.where(norm_q > 0, q / norm_q, q), norm_q / jnp.linalg.norm(p)

    return jax.lax.fori_loop(0, iterations, body, (p / jnp.linalg.norm(p), jnp.zeros((), p.dtype)))[1]
