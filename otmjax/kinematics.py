"""Kinematics of one explicit step (paper §4.1, steps 2-6): move nodes and points by Δu, update ΔF, F, J,
volume, porosity and density, re-map the neighbours and the LME shape functions, and return the stress.

``move`` is the step's part; ``porous_state`` (J, V, n, ρ from F) and ``shape_functions`` are also what the
stability harness (``otmjax.stability``) linearizes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from . import kernels, regions
from .lme import lme_shape_functions
from .materials._common import jacobian_minus_one
from .params import Params
from .state import State
from .stencil import Stencil, consistent_gradients

# Jacobi sweeps for the consistency correction from ξ = 0 at t = 0; one warm-started sweep per re-map after.
XI_COLD_SWEEPS = 16


def effective_stress(material, params: Params, H, dF, history):
    """(τ' (P, d, d), history, εᵖ) at the d×d deformation F = I + H reached by ``dF``, from the displacement
    gradient H itself (``Material.stress_h``): in 3-D, or the in-plane block in 2-D."""
    if H.shape[-1] == 2:
        return material.plane_strain_stress_h(params, H, dF, history)
    return material.stress_h(params, H, dF, history)


def beta_of(scene, params: Params):
    """LME locality β = γ/h² per point (E.1)."""
    return params.gamma_lme / jnp.asarray(scene.point_spacing) ** 2


def porous_state(scene, params: Params, H, dtype):
    """Steps 2-4 from F = I + H: (J, V = J V0, porosity n = 1 - (1 - n0)/J, density ρ = n ρw + (1 - n) ρs,
    Eq. 5), with the per-point fields of the scene's regions."""
    J = 1.0 + jacobian_minus_one(H)  # as the stress forms it: e = J - 1 from H, without 1 - 1
    volume = J * jnp.asarray(scene.volumes, dtype)
    pp = regions.point_params(scene, params)
    n = 1.0 - (1.0 - pp.n0) / J
    return J, volume, n, n * pp.rho_w + (1.0 - n) * pp.rho_s


def search_neighbors(model, xp, x):
    """(nbr, mask, overflow): the neighbour table of the points ``xp`` among the nodes ``x``."""
    table = model.grid(xp, x, model.radius)
    return table.neighbors, table.mask, table.overflow


def shape_functions(model, params: Params, xp, x, lam, nbr, mask, search: bool):
    """Neighbour table (re-searched when ``search``) and LME functions at ``xp`` (step 5)."""
    if search:
        nbr, mask, overflow = search_neighbors(model, xp, x)
    else:
        overflow = jnp.array(False)
    shape = lme_shape_functions(xp, x, nbr, mask, beta_of(model.scene, params), lam)
    return nbr, mask, shape, overflow


def consistent(model, N, dN, nbr, volume, xi, sweeps=1):
    """(∇N used by the operators, ξ for the next re-map): integration-consistent when the scene gives
    boundary integrals (``stencil.consistent_gradients``)."""
    sc = model.scene
    if sc.boundary is None:
        return dN, xi
    boundary = jnp.asarray(sc.boundary, dN.dtype)
    return consistent_gradients(Stencil(nbr, None, N, dN, sc.n_nodes), volume, boundary, xi, sweeps)


def node_table(model, N, dN, nbr, mask):
    """(``kernels.ByNode``, overflow): the table read by node for a scene that never re-maps, else width 0."""
    if model.by_node_width:
        return kernels.by_node(N, dN, nbr, mask, model.scene.n_nodes, model.by_node_width)
    nn, d = model.scene.n_nodes, dN.shape[-1]
    return kernels.ByNode(jnp.zeros((nn, 0), jnp.int32), jnp.zeros((nn, 0), N.dtype),
                          jnp.zeros((nn, 0, d), dN.dtype)), jnp.array(False)


def _remap(model, params: Params, s: State, xp, x, volume):
    """Step 5 at the scene's cadence: (nbr, mask, N, ∇N, ξ, λ, converged, overflow) at the new positions.

    Only the neighbour search sits in a ``cond`` on the search cadence; the LME and the consistency
    correction follow it, traced once instead of once per branch (half the compiled code, same speed).
    """
    sc = model.scene

    def searched(_):
        with jax.named_scope("search"):
            nb, mk, ov = search_neighbors(model, xp, x)
        return nb, mk, s.overflow | ov

    def kept(_):
        return s.nbr, s.mask, s.overflow

    def remap(_):
        every_search = sc.remap_every * sc.neighbor_every
        if sc.neighbor_every == 0:
            nb, mk, ov = kept(None)
        elif every_search == 1:
            nb, mk, ov = searched(None)
        else:
            nb, mk, ov = jax.lax.cond((s.step + 1) % every_search == 0, searched, kept, None)
        with jax.named_scope("lme"):
            _, _, shape, _ = shape_functions(model, params, xp, x, s.lam, nb, mk, search=False)
        with jax.named_scope("consistency"):
            dn, xi = consistent(model, shape.N, shape.dN, nb, volume, s.xi)
        return nb, mk, shape.N, dn, xi, shape.lam, shape.converged, ov

    def keep(_):
        return s.nbr, s.mask, s.N, s.dN, s.xi, s.lam, s.lme_ok, s.overflow

    if not sc.remap_every:
        return keep(None)
    if sc.remap_every == 1:
        return remap(None)
    return jax.lax.cond((s.step + 1) % sc.remap_every == 0, remap, keep, None)


def move(model, params: Params, s: State, du, transported=None) -> State:
    """Steps 2-6: move nodes and points by Δu, update ΔF, F, J, V, n, ρ, re-map, and the stress.

    ``transported``: (Σ N Δu, Σ Δu ⊗ ∇N) on the shape functions of ``s`` when the caller has them already
    (the leapfrog: dt × v_{k+1/2} and its gradient, from the pressure rate's pass). The lumped mass and
    storage of the new configuration are the momentum step's (``momentum.accelerate``)."""
    sc = model.scene
    d = sc.dim
    x = s.x + du
    # x_p += Σ Δu_a N_a(x_p,k) and ΔF - I = Σ Δu ⊗ ∇N_a(x_p,k)
    if transported is None:
        with jax.named_scope("transport"):
            transported = model.stencil(s).at_points(values_and_gradients=(du,))[0][0]
    dxp, dH = transported
    xp = s.xp + dxp
    H = s.H + dH + kernels.matmul(dH, s.H)  # F_{k+1} = ΔF F_k, written for F - I: float32 keeps small increments
    dF = jnp.eye(d, dtype=du.dtype) + dH
    J, volume, n, rho = porous_state(sc, params, H, du.dtype)
    with jax.named_scope("remap"):
        nbr, mask, N, dN, xi, lam, ok, overflow = _remap(model, params, s, xp, x, volume)
    with jax.named_scope("stress"):
        tau, history, eps_p = regions.stress(sc, params, H, dF, s.history, effective_stress)  # step 6
    sigma = tau / J[:, None, None]
    return eqx.tree_at(
        lambda t: (t.x, t.u, t.xp, t.H, t.J, t.volume, t.n, t.rho, t.nbr, t.mask, t.N, t.dN, t.xi, t.lam,
                   t.lme_ok, t.overflow, t.sigma, t.history, t.eps_p),
        s,
        (x, s.u + du, xp, H, J, volume, n, rho, nbr, mask, N, dN, xi, lam, ok, overflow, sigma, history, eps_p),
    )
