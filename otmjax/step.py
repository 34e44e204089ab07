"""One explicit OTM step (paper §4.1), assembled from its physics: the model a scene builds once, and the
state at rest.

Data flows ``kinematics.move`` (steps 2-6: transport, ΔF, F, J, n, ρ, re-map, stress) →
``momentum.accelerate`` (step 7, Eq. 31, with the lumped mass of Eq. 10) → ``mass_balance.pressure_rate``
(step 8, Eq. 32, with the chosen stabilization); the integrators (``otmjax.integrators``) order them.
Each reads the point-node sums through the model's ``Stencil`` (``otmjax.stencil``).
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import regions
from .checks import magnitude_limits
from .conditions import reaction_force  # noqa: F401 (reaction_force's home was here)
from .kinematics import (  # noqa: F401 (the step's parts, for integrators of your own)
    XI_COLD_SWEEPS,
    beta_of,
    consistent,
    effective_stress,
    move,
    node_table,
    shape_functions,
)
from .lme import cutoff_radius, lme_shape_functions
from .mass_balance import pressure_rate  # noqa: F401
from .momentum import accelerate, lumped_matrices  # noqa: F401
from .neighbors import CellGrid, neighbor_table
from .params import Params
from .scene import Scene
from .stabilization import Stabilization
from .state import State
from .stencil import NodeStencil, Stencil


class Model(eqx.Module):
    """A scene with what the step derives from it once: the neighbour grid, probe weights, strategies."""

    scene: Scene
    stabilization: Stabilization = eqx.field(static=True)
    grid: CellGrid = eqx.field(static=True)
    radius: Any  # (P,) per-point neighbour search radius: the LME cut-off of the point's spacing
    probe_N: Any  # (n_probes, K) LME weights of the probes in the initial configuration
    probe_nbr: Any  # (n_probes, K)
    # (n_probes, M) the probes' pw from the material points (``point_field_weights``): weights and points,
    # where the scene reads them so (``Scene.probe_reading == "points"``), else None
    probe_W: Any = None
    probe_points: Any = None
    # M of the table read by node (``NodeStencil``) when the scene never re-maps, else 0 (sums by scatter)
    by_node_width: int = eqx.field(static=True, default=0)
    limits: Any = None  # (|pw|, |u|) beyond which the run is diverging: checks.magnitude_limits
    # region of each node (that of its nearest material point; ``regions.Labels``), None without regions
    node_region: Any = eqx.field(static=True, default=None)

    def stencil(self, s: State) -> Stencil:
        """The stencil of the state's shape functions, in the implementation this scene was built with:
        read by node when it keeps its table, else summed by scatter."""
        if self.by_node_width:
            return NodeStencil(s.nbr, s.mask, s.N, s.dN, self.scene.n_nodes, s.by_node)
        return Stencil(s.nbr, s.mask, s.N, s.dN, self.scene.n_nodes)


READINGS = ("field", "points")  # Scene.probe_reading


def check_reading(read, name="probe_reading") -> str:
    """``read`` if it is one of ``READINGS``, else a ValueError naming ``name``, the value and the valid ones."""
    if read not in READINGS:
        raise ValueError(f"{name} = {read!r}: valid readings are {list(READINGS)}")
    return read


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
    check_reading(scene.probe_reading)
    probe_W = probe_points = None
    if scene.probe_reading == "points" and scene.probes:  # no probes: nothing to read, the same program as "field"
        probe_W, probe_points = (jnp.asarray(a) for a in point_field_weights(scene, [p for _, p in scene.probes]))
    node_region = _node_regions(scene) if stabilization.local else None  # only the local strategy reads it
    return Model(scene, stabilization, grid, radius, probe_N, probe_nbr, probe_W=probe_W, probe_points=probe_points,
                 by_node_width=width, limits=magnitude_limits(scene, params), node_region=node_region)


def _node_regions(scene: Scene, block: int = 256):
    """The region of each node's nearest material point (``Model.node_region``), in blocks of nodes."""
    if scene.point_region is None:
        return None
    nodes, points = np.asarray(scene.nodes), np.asarray(scene.points)
    nearest = np.concatenate([((points[None] - nodes[i:i + block, None]) ** 2).sum(-1).argmin(1)
                              for i in range(0, len(nodes), block)])
    return regions.as_labels(np.asarray(scene.point_region)[nearest])


def node_field(model: Model, s: State):
    """(Nn,) the nodal pw a run reports: the field at the points projected onto the nodes (lumped L²,
    Σ_P N_a V pw_P / Σ_P N_a V), the drained nodes at their 0.

    Not the coefficients pw_a (the state's): LME does not interpolate, and they carry the equal-order mode
    (a two-node checkerboard: ±11.6 / −2.9 MPa under the strip footing, whose field at the points stays
    within 0.01–5.2 MPa) that the momentum equation, which reads pw at the points, does not see. Nor the
    field at the nodes' positions: the mode is zero at the points but not at the nodes (half its amplitude
    there: 8.1 MPa on the footing). The projection is exact for a linear field where the centroid of
    V N_a is x_a (the interior of a uniform layout)."""
    st = model.stencil(s)
    pw_p = st.interpolate(s.pw)
    weighted, weight = st.node_sums(values=(s.volume * pw_p, s.volume))
    return jnp.where(jnp.asarray(model.scene.drained), 0.0, weighted / weight)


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


def point_field_weights(scene: Scene, positions, block: int = 256):
    """(W, points), each (Q, M): the pw field at ``positions`` (initial configuration) read from the material
    points, Σ_j W_qj pw(P_qj): a least-squares quadratic fit through the M nearest points (twice the
    quadratic's terms: 12 in 2-D), weighted exp(-(r/h)²) with h the nearest point's spacing (moving least
    squares; a term the points cannot tell from the others, as x² on a column two points wide, is left out,
    so fields up to quadratic in the directions they span are read exactly). A position on a drained node
    reads 0. Host (numpy), once per scene: the weights follow the points.

    Why from the points and not Σ_a N_a pw_a: the momentum equation reads pw at the points only, and between
    them the LME coefficients carry the equal-order mode, which is zero at the points (issue 18). Measured
    on unstabilized runs against the refined unstabilized run's points: the strip footing's probe A at 0.1 s
    reads 2.276 MPa (h/4: 2.257) from the points and 1.067 through the coefficients; the paper's column at
    the centre line's node depths, max error 0.041 / 0.39 Pa at 0.05 / 0.5 s from the points against
    0.31 / 2.0 through the coefficients (and 0.20 / 0.91 for the adaptive stabilization's coefficients).
    Its cost: a fit is not exact where the field is not quadratic over ~2 h; the two-layer consolidation
    (tests/test_regions.py) reads 1.1–1.3 % of the load off the analytic value at 0.25 m (a node
    below the drained top) at 1–2 s, where the unstabilized coefficients read 0.3–0.4 %; linear fits read 3–4 %."""
    pos = np.asarray(positions, dtype=float).reshape(-1, scene.dim)
    points = np.asarray(scene.points, dtype=float)
    d = scene.dim
    terms = [()] + [(i,) for i in range(d)] + [(i, j) for i in range(d) for j in range(i, d)]
    m = min(len(points), 2 * len(terms))
    W, idx = np.zeros((len(pos), m)), np.zeros((len(pos), m), np.int32)
    nodes, drained = np.asarray(scene.nodes), np.asarray(scene.drained)
    for start in range(0, len(pos), block):
        q = pos[start:start + block]
        d2 = ((q[:, None] - points[None]) ** 2).sum(-1)
        near = np.argsort(d2, axis=1)[:, :m]
        idx[start:start + len(q)] = near
        h = np.asarray(scene.point_spacing)[near[:, 0]]
        far = np.sqrt(d2[np.arange(len(q)), near[:, 0]]) > 3.0 * h
        if far.any():
            raise ValueError(f"position {tuple(float(v) for v in q[np.argmax(far)])} is more than 3 spacings from any material point: "
                             "pw cannot be read there from the points (probe_reading='points'); move it into the body")
        for i, (x, nb) in enumerate(zip(q, near)):
            r2 = np.take(d2[i], nb)
            sw = np.sqrt(np.exp(-(r2 - r2.min()) / h[i] ** 2))  # the nearest point weighs 1: a relative rank test
            dx = (points[nb] - x) / h[i]
            columns = [sw]  # the constant always (its coefficient is the value read)
            for t in terms[1:]:  # linear, quadratic: each kept only if the points tell it from the others
                col = np.prod(dx[:, list(t)], axis=1) * sw
                if np.linalg.matrix_rank(np.column_stack(columns + [col]), tol=1e-8 * m) > len(columns):
                    columns.append(col)
            W[start + i] = np.linalg.pinv(np.column_stack(columns))[0] * sw  # the fit's value at x
        if drained.any():
            on_drained = ((q[:, None] - nodes[drained][None]) ** 2).sum(-1).min(1) < (1e-9 * h) ** 2
            W[start:start + len(q)][on_drained] = 0.0
    return W, idx


def _nearest_spacing(scene, pos):
    d2 = ((pos[:, None, :] - scene.points[None, :, :]) ** 2).sum(-1)
    return jnp.asarray(scene.point_spacing[np.argmin(d2, axis=1)])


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
    zeros_n = jnp.zeros((nn, d), dtype)
    state = State(
        t=jnp.zeros((), dtype), step=jnp.zeros((), jnp.int32),
        x=x, u=zeros_n, v=zeros_n, a=zeros_n, a_pw=zeros_n, pw=jnp.zeros(nn, dtype),
        pw_rate=jnp.zeros(nn, dtype), mass=jnp.zeros(nn, dtype), storage=jnp.zeros(nn, dtype),
        xp=xp, H=jnp.zeros((p, d, d), dtype), J=jnp.ones(p, dtype), n=n0,
        rho=rho, volume=volume, sigma=jnp.zeros((p, d, d), dtype), history=regions.init_history(sc, params, p, dtype),
        eps_p=jnp.zeros(p, dtype), nbr=nbr, mask=mask, N=shape.N, dN=dN, by_node=table, xi=xi, lam=shape.lam,
        lme_ok=shape.converged, overflow=overflow | wide,
        status=jnp.zeros((), jnp.int32), failed_step=jnp.full((), -1, jnp.int32),
    )
    state, a, a_pw = accelerate(model, params, state, state.pw, state.t)
    return eqx.tree_at(lambda s: (s.a, s.a_pw), state, (a, a_pw))


def rest_state(model: Model, params: Params, dtype=None) -> State:
    """``initial_state`` compiled, once per scene configuration and params structure, for the host's set-up
    (``simulate``, ``auto``'s layout test, the time-step bounds, the stability harness): op by op it
    recompiled every op for each new shape (a 4 m two-layer column at 0.25 m: 15.1 s eagerly, 3.8 s
    compiled, the same state to round-off). ``dtype`` is normalised first, so every caller (with or
    without it, as a numpy or a JAX type) shares one compilation."""
    return _compiled_rest_state(model, params, np.dtype(dtype or jnp.result_type(float)))


@eqx.filter_jit
def _compiled_rest_state(model, params, dtype):
    return initial_state(model, params, dtype)
