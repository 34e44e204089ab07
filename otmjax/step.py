"""One explicit OTM step, in pieces shared by the integrators (paper §4.1, steps 2-8).

``move`` (steps 2-6: transport, ΔF, F, J, porosity, density, re-map, stress), ``acceleration`` (step 7,
Eq. 31) and ``pressure_rate`` (step 8, Eq. 32 with the chosen stabilization) are pure functions of a
``Model`` (the static scene plus derived static data), ``Params`` and ``State``.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import conditions, plates, regions, upw
from .checks import magnitude_limits
from .conditions import gravity_vector, reaction_force  # noqa: F401 (reaction_force's home was here)
from .lme import cutoff_radius, lme_shape_functions
from .materials._common import jacobian_minus_one, matmul
from .neighbors import CellGrid, neighbor_table
from .params import Params
from .scene import Scene
from .stabilization import Stabilization, dme_alpha, dynamic_weight, wide_gradient
from .state import State


class Model(eqx.Module):
    """A scene with what the step derives from it once: the neighbour grid, probe weights, strategies."""

    scene: Scene
    stabilization: Stabilization = eqx.field(static=True)
    grid: CellGrid = eqx.field(static=True)
    radius: Any  # (P,) per-point neighbour search radius: the LME cut-off of the point's spacing
    probe_N: Any  # (n_probes, K) LME weights of the probes in the initial configuration
    probe_nbr: Any  # (n_probes, K)
    # M of the table read by node (``upw.ByNode``) when the scene never re-maps, else 0 (sums by scatter)
    by_node_width: int = eqx.field(static=True, default=0)
    limits: Any = None  # (|pw|, |u|) beyond which the run is diverging: checks.magnitude_limits


def effective_stress(material, params: Params, H, dF, history):
    """(τ' (P, d, d), history, εᵖ) at the d×d deformation F = I + H reached by ``dF``, from the displacement
    gradient H itself (``Material.stress_h``): in 3-D, or the in-plane block in 2-D."""
    if H.shape[-1] == 2:
        return material.plane_strain_stress_h(params, H, dF, history)
    return material.stress_h(params, H, dF, history)


def beta_of(scene: Scene, params: Params):
    """LME locality β = γ/h² per point (E.1)."""
    return params.gamma_lme / jnp.asarray(scene.point_spacing) ** 2


def build_model(scene: Scene, params: Params, stabilization: Stabilization) -> Model:
    """Derive the static neighbour grid (sized from the initial layout) and the probe weights.

    The capacity K (unless the scene fixes it) is ``scene.capacity_slack`` (default 1.5) × the largest
    neighbour count of the initial layout, room for the layout to deform; overflow is detected and
    reported, never silent. A scene that never searches again (``remap_every`` or ``neighbor_every`` 0)
    keeps the initial table, so gets exactly its largest count. Padded slots carry N = ∇N = 0, so K
    changes cost, not results.
    """
    radius = np.asarray(cutoff_radius(scene.point_spacing, float(params.gamma_lme), scene.lme_tol0))
    capacity = scene.capacity
    table = None
    if capacity is None or not scene.remap_every:
        table = neighbor_table(scene.points, scene.nodes, radius, capacity=None)
    if capacity is None:
        need = int(table.count.max())
        # the search at t = 0 is the only one when the scene never re-maps or never re-searches: no slack
        searches = scene.remap_every > 0 and scene.neighbor_every > 0
        capacity = math.ceil(scene.capacity_slack * need) if searches else need
    # a scene that never re-maps keeps its shape functions: its sums into nodes read the table by node
    width = 0
    if not scene.remap_every:
        listed = np.asarray(table.neighbors)[np.asarray(table.mask)]
        width = int(np.bincount(listed, minlength=scene.n_nodes).max())
    grid = CellGrid.build(scene.nodes, float(radius.max()), capacity=capacity)
    probe_N, probe_nbr = field_weights(scene, params, grid, [p for _, p in scene.probes])
    return Model(scene, stabilization, grid, radius, probe_N, probe_nbr, width, magnitude_limits(scene, params))


def field_weights(scene: Scene, params: Params, grid, positions):
    """(N, neighbours) of the LME shape functions at ``positions`` (in the initial configuration), each
    with the spacing h of its nearest material point: Σ_a N_a pw_a is the pw *field* there (LME does not
    interpolate, so a nodal coefficient is not the field's value at its node)."""
    if len(positions) == 0:
        return jnp.zeros((0, grid.capacity)), jnp.zeros((0, grid.capacity), jnp.int32)
    pos = np.asarray(positions, dtype=float).reshape(len(positions), scene.dim)
    h = _nearest_spacing(scene, pos)
    return _probe_weights(grid, jnp.asarray(pos), jnp.asarray(scene.nodes), h, params.gamma_lme, scene.lme_tol0)


@eqx.filter_jit
def _probe_weights(grid, pos, nodes, h, gamma, tol0):
    """LME weights and neighbours of the probes (compiled once per grid and shapes)."""
    table = grid(pos, nodes, cutoff_radius(h, gamma, tol0))
    shape = lme_shape_functions(pos, nodes, table.neighbors, table.mask, gamma / h**2)
    return shape.N, table.neighbors


def _nearest_spacing(scene, pos):
    d2 = ((pos[:, None, :] - scene.points[None, :, :]) ** 2).sum(-1)
    return jnp.asarray(scene.point_spacing[np.argmin(d2, axis=1)])


def search_neighbors(model: Model, xp, x):
    """(nbr, mask, overflow): the neighbour table of the points ``xp`` among the nodes ``x``."""
    table = model.grid(xp, x, model.radius)
    return table.neighbors, table.mask, table.overflow


def shape_functions(model: Model, params: Params, xp, x, lam, nbr, mask, search: bool):
    """Neighbour table (re-searched when ``search``) and LME functions at ``xp`` (step 5)."""
    if search:
        nbr, mask, overflow = search_neighbors(model, xp, x)
    else:
        overflow = jnp.array(False)
    shape = lme_shape_functions(xp, x, nbr, mask, beta_of(model.scene, params), lam)
    return nbr, mask, shape, overflow


def consistent(model: Model, N, dN, nbr, volume, xi, sweeps=1):
    """(∇N used by the operators, ξ for the next re-map): integration-consistent when the scene gives
    boundary integrals (``upw.consistent_gradients``)."""
    sc = model.scene
    if sc.boundary is None:
        return dN, xi
    boundary = jnp.asarray(sc.boundary, dN.dtype)
    return upw.consistent_gradients(N, dN, nbr, volume, boundary, sc.n_nodes, xi, sweeps)


def node_table(model: Model, N, dN, nbr, mask):
    """(``upw.ByNode``, overflow): the table read by node for a scene that never re-maps, else width 0."""
    if model.by_node_width:
        return upw.by_node(N, dN, nbr, mask, model.scene.n_nodes, model.by_node_width)
    nn, d = model.scene.n_nodes, dN.shape[-1]
    return upw.ByNode(jnp.zeros((nn, 0), jnp.int32), jnp.zeros((nn, 0), N.dtype),
                      jnp.zeros((nn, 0, d), dN.dtype)), jnp.array(False)


def lump_weights(params: Params, rho, n, volume):
    """Per point, what the lumped mass and storage sum with N: (ρV, V n/Kw)."""
    return rho * volume, volume * n / params.Kw


def lumped_matrices(model: Model, params: Params, N, nbr, rho, n, volume, by_node=None):
    """Lumped mass Σ N ρV (Eq. 10) and pressure storage Σ N V/Q (Q = Kw/n, Eq. 7), in one scatter (or one
    reduce read by node, ``by_node``, when the scene keeps its table)."""
    if model.by_node_width:
        return upw.node_sums(by_node, values=lump_weights(params, rho, n, volume))
    weights = jnp.stack(lump_weights(params, rho, n, volume), axis=-1)
    both = upw.scatter(N[..., None] * weights[:, None, :], nbr, model.scene.n_nodes)
    return both[:, 0], both[:, 1]


# Jacobi sweeps for the consistency correction from ξ = 0 at t = 0; one warm-started sweep per re-map after.
XI_COLD_SWEEPS = 16


def initial_state(model: Model, params: Params, dtype=None) -> State:
    """The state at rest at t = 0 with shape functions, zero stress and zero pore pressure."""
    sc = model.scene
    dtype = dtype or jnp.result_type(float)
    x = jnp.asarray(sc.nodes, dtype)
    xp = jnp.asarray(sc.points, dtype)
    nn, d = x.shape
    p = xp.shape[0]
    nbr0 = jnp.zeros((p, model.grid.capacity), jnp.int32)
    nbr, mask, shape, overflow = shape_functions(model, params, xp, x, jnp.zeros((p, d), dtype), nbr0,
                                                 nbr0 > 0, search=True)
    volume = jnp.asarray(sc.volumes, dtype)
    dN, xi = consistent(model, shape.N, shape.dN, nbr, volume, jnp.zeros((nn, d), dtype), XI_COLD_SWEEPS)
    table, wide = node_table(model, shape.N, dN, nbr, mask)
    pp = regions.point_params(sc, params)
    n0 = jnp.broadcast_to(pp.n0, (p,)).astype(dtype)
    rho = n0 * pp.rho_w + (1 - n0) * pp.rho_s
    mass, storage = lumped_matrices(model, pp, shape.N, nbr, rho, n0, volume, table)
    zeros_n = jnp.zeros((nn, d), dtype)
    state = State(
        t=jnp.zeros((), dtype), step=jnp.zeros((), jnp.int32),
        x=x, u=zeros_n, v=zeros_n, a=zeros_n, a_pw=zeros_n, pw=jnp.zeros(nn, dtype),
        pw_rate=jnp.zeros(nn, dtype), mass=mass, storage=storage,
        xp=xp, H=jnp.zeros((p, d, d), dtype), J=jnp.ones(p, dtype), n=n0,
        rho=rho, volume=volume, sigma=jnp.zeros((p, d, d), dtype), history=regions.init_history(sc, params, p, dtype),
        eps_p=jnp.zeros(p, dtype), nbr=nbr, mask=mask, N=shape.N, dN=dN, by_node=table, xi=xi, lam=shape.lam,
        lme_ok=shape.converged, overflow=overflow | wide,
        status=jnp.zeros((), jnp.int32), failed_step=jnp.full((), -1, jnp.int32),
    )
    a, a_pw = acceleration(model, params, state, state.pw, state.t)
    return eqx.tree_at(lambda s: (s.a, s.a_pw), state, (a, a_pw))


def _remap(model: Model, params: Params, s: State, xp, x, volume):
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


def move(model: Model, params: Params, s: State, du, transported=None, lump=True) -> State:
    """Steps 2-6: move nodes and points by Δu, update ΔF, F, J, V, n, ρ, re-map, lump, and the stress.

    ``transported``: (Σ N Δu, Σ Δu ⊗ ∇N) on the shape functions of ``s`` when the caller has them already
    (the leapfrog: dt × v_{k+1/2} and its gradient, from the pressure rate's pass). ``lump=False`` leaves
    the mass and storage of ``s`` for the caller to lump with the forces (``lump_and_accelerate``)."""
    sc = model.scene
    d = sc.dim
    x = s.x + du
    # x_p += Σ Δu_a N_a(x_p,k) and ΔF - I = Σ Δu ⊗ ∇N_a(x_p,k)
    if transported is None:
        with jax.named_scope("transport"):
            transported = upw.value_and_gradient(s.N, s.dN, s.nbr, du)
    dxp, dH = transported
    xp = s.xp + dxp
    H = s.H + dH + matmul(dH, s.H)  # F_{k+1} = ΔF F_k, written for F - I so that float32 keeps small increments
    dF = jnp.eye(d, dtype=du.dtype) + dH
    J = 1.0 + jacobian_minus_one(H)  # as the stress forms it: e = J - 1 from H, without 1 - 1
    volume = J * jnp.asarray(sc.volumes, du.dtype)
    pp = regions.point_params(sc, params)  # the fields some region sets, per point
    n = 1.0 - (1.0 - pp.n0) / J  # step 3
    rho = n * pp.rho_w + (1.0 - n) * pp.rho_s  # step 4, Eq. 5
    with jax.named_scope("remap"):
        nbr, mask, N, dN, xi, lam, ok, overflow = _remap(model, params, s, xp, x, volume)
    with jax.named_scope("lumped"):
        mass, storage = lumped_matrices(model, pp, N, nbr, rho, n, volume, s.by_node) if lump else (
            s.mass, s.storage)
    with jax.named_scope("stress"):
        tau, history, eps_p = regions.stress(sc, params, H, dF, s.history, effective_stress)  # step 6
    sigma = tau / J[:, None, None]
    return eqx.tree_at(
        lambda t: (t.x, t.u, t.xp, t.H, t.J, t.volume, t.n, t.rho, t.nbr, t.mask, t.N, t.dN, t.xi, t.lam,
                   t.lme_ok, t.overflow, t.mass, t.storage, t.sigma, t.history, t.eps_p),
        s,
        (x, s.u + du, xp, H, J, volume, n, rho, nbr, mask, N, dN, xi, lam, ok, overflow, mass, storage,
         sigma, history, eps_p),
    )


def acceleration(model: Model, params: Params, s: State, pw, t):
    """Step 7 (Eq. 31): ü = Ms⁻¹ (f_ext - Σ V (σ' - pw I) ∇N), zero on fixed components.

    Returns (ü, ü_pw) with ü_pw = Ms⁻¹ Σ V pw ∇N the pore-pressure part of ü (zero on fixed components):
    for a smooth pw, ρ ü_pw interpolates -∇pw, the "wide" gradient the projection stabilization uses.
    """
    _, a, a_pw = _accelerate(model, params, s, pw, t, lump=False)
    return a, a_pw


def lump_and_accelerate(model: Model, params: Params, s: State, pw, t):
    """(``s`` with its lumped mass and storage, ü, ü_pw): ``lumped_matrices`` then ``acceleration`` on a
    state that ``move(..., lump=False)`` left unlumped. A scene that never re-maps gets the mass, the
    storage and the forces from one reduce over its table read by node (0.192 → 0.189 µs per point-step
    at 6,400 points, A/B)."""
    return _accelerate(model, params, s, pw, t, lump=True)


@jax.named_scope("acceleration")
def _accelerate(model: Model, params: Params, s: State, pw, t, lump):
    sc = model.scene
    nn, d = s.x.shape
    pw_p = upw.interpolate(s.N, s.nbr, pw)
    if model.by_node_width:  # Σ V σ' ∇N and Σ V pw ∇N (and Σ N ρV, Σ N V n/Kw) read by node, one reduce
        V = s.volume[:, None]
        weights = lump_weights(regions.point_params(sc, params), s.rho, s.n, s.volume) if lump else ()
        sums = upw.node_sums(s.by_node, values=weights, divergences=tuple(V * s.sigma[:, i] for i in range(d)),
                             gradients=(s.volume * pw_p,))
        lumped, f = sums[:len(weights)], sums[len(weights):]
        f_eff, f_pw = jnp.stack(f[:d], axis=-1), jnp.stack(f[d:], axis=-1)
    else:
        if lump:
            lumped = lumped_matrices(model, regions.point_params(sc, params), s.N, s.nbr, s.rho, s.n, s.volume)
        parts = jnp.concatenate([s.sigma, pw_p[:, None, None] * jnp.eye(d, dtype=pw.dtype)], axis=1)  # [σ'; pw I]
        f = upw.nodal_force(s.dN, s.nbr, s.volume, parts, nn)  # one scatter for both parts
        f_eff, f_pw = f[:, :d], f[:, d:]  # Rs and Rpw of Eq. 9
    if lump:
        s = eqx.tree_at(lambda t: (t.mass, t.storage), s, tuple(lumped))
    f_ext = conditions.external_force(sc, params, t, s.mass, pw.dtype)
    fixed = jnp.asarray(sc.fixed)
    inv_m = 1.0 / s.mass[:, None]
    if not sc.plates:
        return s, jnp.where(fixed, 0.0, (f_ext - f_eff + f_pw) * inv_m), jnp.where(fixed, 0.0, f_pw * inv_m)
    net = f_ext - f_eff + f_pw  # each plate's nodes share its normal acceleration
    acc, acc_pw = plates.constrain(sc, t, net, f_pw, s.mass, net * inv_m, f_pw * inv_m)
    return s, jnp.where(fixed, 0.0, acc), jnp.where(fixed, 0.0, acc_pw)


@jax.named_scope("pressure_rate")
def pressure_rate(model: Model, params: Params, s: State, v, a, pw, a_pw, velocity_at_points=False):
    """Step 8 (Eq. 32): dpw/dt at nodes from the weak mass balance, stabilized; zero on drained nodes.

    With ``velocity_at_points``, returns (dpw/dt, (Σ N v, Σ v ⊗ ∇N)): the velocity and its gradient at the
    points, from the same pass over the table, with div v the gradient's trace. The leapfrog's Δu is
    dt v_{k+1/2}, so dt times these is ``move``'s transport: one pass fewer per step, and two nodal columns
    fewer in this one than gathering Δu apart (no re-map 0.168 → 0.165 µs per point-step, A/B).

    S_a ṗ_a = Σ_P V_P [-N_a div v + N_a c_ü div ü + ∇N_a · q], with the storage S_a = Σ_P N_a V_P/Q_P
    (Q = Kw/n, Eq. 7), c_ü = κρw (+ the stabilization's αρ term) and the flux
    q = κ(-∇pw + ρw g) + stabilization terms (see ``otmjax.stabilization``); ``a_pw`` is the pore-
    pressure part of the acceleration for ``pw`` on this geometry (from ``acceleration``).
    """
    sc = model.scene
    stab = model.stabilization
    nn, d = s.x.shape
    wide = (wide_gradient(model, s, pw, a_pw),) if stab.uses_alpha and stab.projection else ()
    if velocity_at_points:
        (velocity,), (grad_pw,), (div_a, *div_wide) = upw.point_sums(  # one pass over the table
            s.N, s.dN, s.nbr, values_and_gradients=(v,), gradients=(pw,), divergences=(a,) + wide)
        div_v = sum(velocity[1][:, i, i] for i in range(d))  # (jnp.trace: a YNNPACK reduce, 180 µs)
    else:
        _, (grad_pw,), (div_v, div_a, *div_wide) = upw.point_sums(
            s.N, s.dN, s.nbr, gradients=(pw,), divergences=(v, a) + wide)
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
        flux = flux - kappa * params.rho_w * upw.interpolate(s.N, s.nbr, a)
        c_acc = 0.0
    else:
        c_acc = params.kappa * params.rho_w
    density = -div_v
    if stab.uses_alpha:
        alpha = dme_alpha(pp, s, jnp.asarray(sc.point_spacing, pw.dtype))
        if stab.sensor_q0:
            alpha = alpha * dynamic_weight(s.mass, v, s.storage, pw, stab.sensor_q0)
        if stab.acc_sign:
            c_acc = c_acc + stab.acc_sign * alpha * s.rho
        if stab.lap_sign:
            flux = flux - stab.lap_sign * alpha[:, None] * grad_pw
        if stab.projection:
            density = density + alpha * s.rho * div_wide[0]
    density = density + c_acc * div_a
    if model.by_node_width:
        source, divergence = upw.node_sums(s.by_node, values=(s.volume * density,),
                                           divergences=(s.volume[:, None] * flux,))
        rhs = source + divergence
    else:
        rhs = upw.weak_source_and_flux(s.N, s.dN, s.nbr, s.volume, density, flux, nn)
    rate = jnp.where(jnp.asarray(sc.drained), 0.0, rhs / s.storage)
    return (rate, velocity) if velocity_at_points else rate
