"""Momentum balance of one explicit step (paper §4.1 step 7, Eqs. 9-10, 31): the lumped mass and storage of
the current configuration, the internal forces and the nodal acceleration ü."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import conditions, plates, regions
from .params import Params
from .state import State


def lump_weights(params: Params, rho, n, volume):
    """Per point, what the lumped mass and storage sum with N: (ρV, V n/Kw)."""
    return rho * volume, volume * n / params.Kw


def lumped_matrices(stencil, params: Params, rho, n, volume):
    """Lumped mass Σ N ρV (Eq. 10) and pressure storage Σ N V/Q (Q = Kw/n, Eq. 7); ``params`` per point."""
    return stencil.node_sums(values=lump_weights(params, rho, n, volume))


@jax.named_scope("acceleration")
def accelerate(model, params: Params, s: State, pw, t):
    """(``s`` with its lumped mass and storage, ü, ü_pw): Eq. 31, ü = Ms⁻¹ (f_ext - Σ V (σ' - pw I) ∇N),
    zero on fixed components, with Ms and the storage lumped on the configuration of ``s`` (Eq. 10).

    ü_pw = Ms⁻¹ Σ V pw ∇N is the pore-pressure part of ü (zero on fixed components): for a smooth pw,
    ρ ü_pw interpolates -∇pw, the "wide" gradient the projection stabilization uses.
    """
    sc = model.scene
    st = model.stencil(s)
    V = s.volume
    pw_p = st.interpolate(pw)
    weights = lump_weights(regions.point_params(sc, params), s.rho, s.n, V)
    # Eq. 9: Rs = Σ V σ' ∇N and Rpw = Σ V pw ∇N, summed with the lumped matrices
    mass, storage, f_eff, f_pw = st.node_sums(values=weights, divergences=(V[:, None, None] * s.sigma,),
                                              gradients=(V * pw_p,))
    s = eqx.tree_at(lambda t: (t.mass, t.storage), s, (mass, storage))
    f_ext = conditions.external_force(sc, params, t, mass, pw.dtype)
    fixed = jnp.asarray(sc.fixed)
    inv_m = 1.0 / mass[:, None]
    net = f_ext - f_eff + f_pw
    if not sc.plates:
        return s, jnp.where(fixed, 0.0, net * inv_m), jnp.where(fixed, 0.0, f_pw * inv_m)
    # each plate's nodes share its normal acceleration
    acc, acc_pw = plates.constrain(sc, t, net, f_pw, mass, net * inv_m, f_pw * inv_m)
    return s, jnp.where(fixed, 0.0, acc), jnp.where(fixed, 0.0, acc_pw)
