"""Stability harness: spectral radius of the linearized explicit step (REFERENCE.md E.4).

The step is a map of the evolving state z = (u, v, ü, ü_pw, pw, ṗw, x_p, F - I) of a small column, with the shape
functions and stress recomputed from positions and F so that they are functions of z. ``jax.jacfwd``
of that map at rest gives the amplification matrix; its largest eigenvalue modulus (numpy) is the
spectral radius ρ: ρ > 1 means some mode grows every step, whatever the load.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import integrators as _integrators
from . import regions
from . import stabilization as _stabilization
from .kinematics import (
    XI_COLD_SWEEPS,
    consistent,
    effective_stress,
    node_table,
    porous_state,
    shape_functions,
)
from .momentum import lumped_matrices
from .params import Params
from .scene import Scene
from .step import build_model, initial_state
from .timestep import critical_time_step

_EVOLVING = ("u", "v", "a", "a_pw", "pw", "pw_rate", "xp", "H")


def step_jacobian(scene: Scene, params: Params, *, integrator="leapfrog", stabilization="none", cfl=0.5):
    """The amplification matrix d z_{k+1} / d z_k of one step at rest, dt = cfl × h_min/Vc.

    The adaptive stabilization is linearized fully on (W = 1): at rest its weight is 0, and its stable
    window is that of the operator it scales.
    """
    integ = _integrators.get(integrator)
    model = build_model(scene, params, _stabilization.get(stabilization).fully_on())
    s0 = initial_state(model, params)
    dt = cfl * critical_time_step(scene, params)
    z0, unravel = ravel_pytree({k: getattr(s0, k) for k in _EVOLVING})
    X = jnp.asarray(scene.nodes, z0.dtype)

    def as_state(z):
        f = unravel(z)
        x = X + f["u"]
        _, _, shape, _ = shape_functions(model, params, f["xp"], x, s0.lam, s0.nbr, s0.mask, search=False)
        F = f["H"] + jnp.eye(scene.dim, dtype=f["H"].dtype)
        J, volume, n, rho = porous_state(scene, params, f["H"], z0.dtype)  # the step's own steps 2-4
        dN, _ = consistent(model, shape.N, shape.dN, s0.nbr, volume, s0.xi, XI_COLD_SWEEPS)
        table, _ = node_table(model, shape.N, dN, s0.nbr, s0.mask)
        s = s0.__class__(**{
            **{k: getattr(s0, k) for k in s0.__dataclass_fields__},
            **f, "x": x, "N": shape.N, "dN": dN, "by_node": table, "J": J, "n": n, "rho": rho, "volume": volume})
        mass, storage = lumped_matrices(model.stencil(s), regions.point_params(scene, params), rho, n, volume)
        tau, _, _ = regions.stress(scene, params, f["H"], F, s0.history, effective_stress)
        return eqx.tree_at(lambda t: (t.mass, t.storage, t.sigma), s, (mass, storage, tau / J[:, None, None]))

    def flat_step(z):
        s1 = integ.step(model, params, as_state(z), dt)
        return ravel_pytree({k: getattr(s1, k) for k in _EVOLVING})[0]

    return np.asarray(jax.jacfwd(flat_step)(z0))


def spectral_radius(scene: Scene, params: Params, *, integrator="leapfrog", stabilization="none", cfl=0.5):
    """Largest |eigenvalue| of the linearized step (see ``step_jacobian``)."""
    jac = step_jacobian(scene, params, integrator=integrator, stabilization=stabilization, cfl=cfl)
    return float(np.max(np.abs(np.linalg.eigvals(jac))))
