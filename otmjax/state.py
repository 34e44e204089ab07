"""The evolving state of a run: nodal fields, material-point fields and the current shape functions."""

from __future__ import annotations

from typing import Any

import equinox as eqx
from jaxtyping import Array, Bool, Float, Int


class State(eqx.Module):
    """Fixed-shape arrays carried by ``lax.scan`` (SI units).

    Nodes (Nn): ``x`` positions, ``u`` displacement, ``v`` velocity (for the leapfrog integrator the
    half-step velocity v_{k-1/2}), ``a`` acceleration (``a_pw`` its pore-pressure part), ``pw`` pore pressure (compression
    positive), ``pw_rate``, lumped ``mass`` and ``storage``. Points (P): ``xp`` positions, ``H = F - I`` (the deformation
    gradient less the identity: per-step increments ~1e-9 would round away in float32 against I), ``J = det F``, ``n`` porosity,
    ``rho`` mixture density, ``volume``, ``sigma`` effective Cauchy stress (in-plane block, tension
    positive), ``history`` material history, ``eps_p`` equivalent plastic strain. Shape functions at
    ``xp``: ``nbr``/``mask`` neighbour table, ``N``, ``dN`` (integration-consistent when the scene allows, ``stencil.consistent_gradients``), the same table read by node ``by_node`` (width 0 unless the scene never re-maps), LME multipliers ``lam`` and ``lme_ok``. The run's health: ``status`` and ``failed_step``
    (``checks.update_status``), carried so that a diverged run is named under jit, grad and vmap too.
    """

    t: Float[Array, ""]
    step: Int[Array, ""]
    x: Float[Array, "nodes dim"]
    u: Float[Array, "nodes dim"]
    v: Float[Array, "nodes dim"]
    a: Float[Array, "nodes dim"]
    a_pw: Float[Array, "nodes dim"]  # pore-pressure part of a
    pw: Float[Array, " nodes"]
    pw_rate: Float[Array, " nodes"]
    mass: Float[Array, " nodes"]  # lumped mixture mass Σ N ρV
    storage: Float[Array, " nodes"]  # lumped storage Σ N V/Q
    xp: Float[Array, "points dim"]
    H: Float[Array, "points dim dim"]  # displacement gradient F - I (kept apart from I: float32 resolves it)
    J: Float[Array, " points"]
    n: Float[Array, " points"]
    rho: Float[Array, " points"]
    volume: Float[Array, " points"]
    sigma: Float[Array, "points dim dim"]
    history: Any
    eps_p: Float[Array, " points"]
    nbr: Int[Array, "points K"]
    mask: Bool[Array, "points K"]
    N: Float[Array, "points K"]
    dN: Float[Array, "points K dim"]
    by_node: Any  # kernels.ByNode: the table read by node, for the sums into nodes of a scene that never re-maps
    xi: Float[Array, "nodes dim"]  # integration-consistency multipliers (warm start, like lam)
    lam: Float[Array, "points dim"]
    lme_ok: Bool[Array, " points"]
    overflow: Bool[Array, ""]
    status: Int[Array, ""]  # 0, or 1 + the index in checks.CHECKS of the first check that failed (sticky)
    failed_step: Int[Array, ""]  # the step at which it failed (-1 while status is 0)

    @property
    def F(self):
        """Deformation gradient F = I + H (P, d, d)."""
        import jax.numpy as jnp

        return self.H + jnp.eye(self.H.shape[-1], dtype=self.H.dtype)
