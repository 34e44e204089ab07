"""Mass balance of one explicit step (paper §4.1 step 8, Eq. 32): the pore-pressure rate at the nodes from
the weak mass balance, with the terms of the scene's stabilization (``otmjax.stabilization``).

    S_a ṗ_a = Σ_P V_P [-N_a div v + N_a c_ü div ü + ∇N_a · q],

with the storage S_a = Σ_P N_a V_P/Q_P (Q = Kw/n, Eq. 7), c_ü = κρw and the Darcy flux
q = κ(-∇pw + ρw g); the stabilization adds to c_ü, q and the source. Zero on drained nodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import kernels, regions
from .conditions import gravity_vector
from .params import Params
from .state import State


@jax.named_scope("pressure_rate")
def pressure_rate(model, params: Params, s: State, v, a, pw, a_pw, velocity_at_points=False):
    """dpw/dt (Nn,) at the velocity ``v``, acceleration ``a`` and pore pressure ``pw`` on the geometry of
    ``s``; ``a_pw`` is the pore-pressure part of the acceleration for ``pw`` (``momentum.accelerate``).

    With ``velocity_at_points``, returns (dpw/dt, (Σ N v, Σ v ⊗ ∇N)): the velocity and its gradient at the
    points from the same pass over the stencil (div v is the gradient's trace). The leapfrog's Δu is
    dt v_{k+1/2}, so dt times these is ``kinematics.move``'s transport, one pass fewer per step.
    """
    sc = model.scene
    stab = model.stabilization
    st = model.stencil(s)
    d = sc.dim
    extra = stab.extra_divergences(model, s, pw, a_pw)  # fields whose divergence a strategy adds
    if velocity_at_points:
        (velocity,), (grad_pw,), (div_a, *div_extra) = st.at_points(
            values_and_gradients=(v,), gradients=(pw,), divergences=(a,) + extra)
        div_v = kernels.trace(velocity[1])
    else:
        _, (grad_pw,), (div_v, div_a, *div_extra) = st.at_points(gradients=(pw,), divergences=(v, a) + extra)
    pp = regions.point_params(sc, params)  # κ (and α's moduli) per point where regions set them
    kappa_p = pp.kappa
    kappa = kappa_p[:, None] if jnp.ndim(kappa_p) else kappa_p
    flux = -kappa * grad_pw
    if sc.gravity:
        flux = flux + kappa * params.rho_w * gravity_vector(params, d, pw.dtype)
    if jnp.ndim(kappa_p):
        # κ jumps between regions: the fluid-inertia part -κρw ü of the Darcy flux in weak form, ∇N·(-κρw ü),
        # as Galerkin u-p codes write it. The paper's N κρw div ü drops ρw ü·∇κ at the jump; on a clay-over-
        # sand column that drove a growing oscillation (error 10 → 180 Pa from 1 to 4 s at h = 0.25 m;
        # with this form below 12 Pa and bounded, tests/test_regions.py).
        flux = flux - kappa * params.rho_w * st.interpolate(a)
        c_acc = 0.0
    else:
        c_acc = params.kappa * params.rho_w
    density = -div_v
    c_acc, flux, density = stab.add_terms(model, pp, s, v, pw, grad_pw, div_extra, c_acc, flux, density)
    density = density + c_acc * div_a
    rhs = st.weak_form(s.volume * density, s.volume[:, None] * flux)
    rate = jnp.where(jnp.asarray(sc.drained), 0.0, rhs / s.storage)
    return (rate, velocity) if velocity_at_points else rate
