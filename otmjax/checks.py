"""The health checks of a run: in the graph every step (``State.status``, so they hold under jit, grad and
vmap), and on the host between chunks with a sentence saying what failed and where."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import neighbors as _neighbors
from .regions import point_params

# State.status: 0 while every check holds, else 1 + the index of the first check that failed (sticky);
# State.failed_step is the step at which it failed (-1 while status is 0).
CHECKS = ("non-finite", "magnitude", "pores closed", "neighbour overflow", "LME")


def check_name(status) -> str | None:
    """The name of the check a ``State.status`` code stands for (None for 0: no check failed)."""
    status = int(status)
    return None if status == 0 else CHECKS[status - 1]


def magnitude_limits(scene, params):
    """|pw| [Pa] and |u| [m] beyond which a run is diverging: 1e6 × the largest pressure the scene can drive
    (the traction amplitude |load|, the overburden ρ g H under gravity, the stiffness D + Kw/n0 times an
    imposed strain, at least 1e-6 D) and 10 × the domain size. JAX scalars: traced params give traced
    limits (not differentiated)."""
    from .regions import scalar_views

    size = float(np.ptp(scene.nodes, axis=0).max())
    scales = []
    for p in scalar_views(scene, jax.lax.stop_gradient(params)):  # the largest over the regions
        load = jnp.abs(p.load)
        scales.append(1e-6 * p.constrained_modulus)
        if np.any(scene.traction) or (scene.load_tractions is not None and np.any(scene.load_tractions)):
            scales.append(load)
        if scene.plates:  # a plate's force over the domain's size: a pressure
            scales.append(max(abs(plate.force) for plate in scene.plates) / size)
        if scene.gravity:
            scales.append((p.n0 * p.rho_w + (1 - p.n0) * p.rho_s) * p.g * size)
        if scene.prescribed is not None:
            scales.append((p.constrained_modulus + p.Kw / p.n0) * load
                          * float(np.abs(scene.prescribed).max()) / size)
        for motion in scene.motions:  # a prescribed displacement's strain over the domain, times the moduli
            scales.append((p.constrained_modulus + p.Kw / p.n0)
                          * max(abs(v) for v in motion.displacement if v is not None) / size)
    return 1e6 * jnp.max(jnp.stack([jnp.asarray(s, float) for s in scales])), 10.0 * size


def update_status(model, params, s):
    """``s`` with ``status`` / ``failed_step`` set if it is the first state to fail a check (the same checks,
    in the same order, as ``host_check``; reductions only, ~1 % of a step). The magnitude limits are the
    model's (``build_model``: the scene's arrays are traced inside the step)."""
    pw_limit, u_limit = model.limits
    s_ = jax.lax.stop_gradient(s)  # the checks are not differentiated (reduce_and has no derivative rule)
    pw_max = jnp.max(jnp.abs(s_.pw))  # four reductions and scalar logic (an optimization barrier here cost
    u_max = jnp.max(jnp.sum(s_.u * s_.u, axis=-1))  # 70 us a step: it copied the fields)
    failed = jnp.stack([
        ~(jnp.isfinite(pw_max) & jnp.isfinite(u_max)),  # max propagates NaN; inf stays inf
        (pw_max > pw_limit) | (u_max > u_limit**2),
        _pores_closed(s_.J, point_params(model.scene, params).n0),
        s_.overflow,
        ~jnp.all(s_.lme_ok),
    ])
    first = s.status == 0
    code = jnp.where(jnp.any(failed), jnp.argmax(failed).astype(jnp.int32) + 1, 0)
    return eqx.tree_at(lambda q: (q.status, q.failed_step), s,
                       (jnp.where(first, code, s.status),
                        jnp.where(first & (code > 0), s.step, s.failed_step)))


def _pores_closed(J, n0):
    """J ≤ 1 − n0 anywhere (n0 a scalar, or per point in a scene with regions)."""
    return jnp.min(J) <= 1.0 - n0 if jnp.ndim(n0) == 0 else jnp.any(J <= 1.0 - n0)


class Failure(NamedTuple):
    """A failed host check: its name, a sentence, and where (``{"node" or "point": index, "x0", "x"}``)."""

    check: str  # one of CHECKS
    message: str
    where: dict


def _where(kind: str, index: int, x0, x) -> dict:
    return {kind: int(index), "x0": np.asarray(x0)[index].tolist(), "x": np.asarray(x)[index].tolist()}


def host_check(model, params, s) -> Failure | None:
    """The first check the state ``s`` fails, with where, or None (numpy, on the host)."""
    sc = model.scene
    pw, u = np.asarray(s.pw), np.asarray(s.u)
    finite = np.isfinite(pw) & np.isfinite(u).all(-1)
    if not finite.all():
        a = int(np.argmax(~finite))
        return Failure("non-finite", f"pore pressure or displacement is not finite at node {a} "
                       f"(initially at {sc.nodes[a].tolist()})", _where("node", a, sc.nodes, s.x))
    pw_limit, u_limit = (float(v) for v in model.limits)  # the run's, from build_model
    a = int(np.argmax(np.abs(pw)))
    if abs(pw[a]) > pw_limit:
        return Failure("magnitude", f"|pw| = {abs(pw[a]):.4g} Pa at node {a} (initially at "
                       f"{sc.nodes[a].tolist()}) exceeds 1e6 x the pressure scale of the scene = "
                       f"{pw_limit:.4g} Pa: the run is diverging", _where("node", a, sc.nodes, s.x))
    u_norm = np.linalg.norm(u, axis=-1)
    a = int(np.argmax(u_norm))
    if u_norm[a] > u_limit:
        return Failure("magnitude", f"|u| = {u_norm[a]:.4g} m at node {a} (initially at "
                       f"{sc.nodes[a].tolist()}) exceeds 10 x the domain size = {u_limit:.4g} m: the run is "
                       "diverging", _where("node", a, sc.nodes, s.x))
    J = np.asarray(s.J)
    limit = np.broadcast_to(1.0 - np.asarray(point_params(sc, params).n0, float), J.shape)
    if np.any(J <= limit):
        p = int(np.argmin(J - limit))
        return Failure("pores closed", f"J = {J[p]:.4g} <= 1 - n0 = {limit[p]:.4g} (pores closed or inverted) "
                       f"at point {p} (x = {np.asarray(s.xp)[p].tolist()})", _where("point", p, sc.points, s.xp))
    if bool(s.overflow):
        table = model.grid(s.xp, s.x, model.radius)
        p = int(np.argmax(np.asarray(table.count)))
        try:
            _neighbors.check(table)
            detail = "the table overflowed earlier in the run"
        except _neighbors.NeighborCapacityError as err:
            detail = str(err)
        return Failure("neighbour overflow", f"neighbour capacity overflow: {detail}",
                       _where("point", p, sc.points, s.xp))
    ok = np.asarray(s.lme_ok)
    if not np.all(ok):
        p = int(np.argmin(ok))
        return Failure("LME", f"LME Newton did not converge at point {p} "
                       f"(x = {np.asarray(s.xp)[p].tolist()}): it left the node cloud?",
                       _where("point", p, sc.points, s.xp))
    return None
