"""Explicit time integrators as strategies: ``integrator.step(model, params, state, dt) -> state``."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp

from .conditions import has_prescribed, prescribed_displacement
from .kinematics import move
from .mass_balance import pressure_rate
from .momentum import accelerate


def _fix(model, v):
    return jnp.where(jnp.asarray(model.scene.fixed), 0.0, v)


def _constrain(model, params, s, du, t1, dt):
    """Δu and velocity on constrained components: they move to the prescribed displacement at t1."""
    sc = model.scene
    if not has_prescribed(sc):
        return du, None
    fixed = jnp.asarray(sc.fixed)
    du = jnp.where(fixed, prescribed_displacement(sc, params, t1) - s.u, du)
    return du, jnp.where(fixed, du / dt, 0.0)


class PredictorCorrector(eqx.Module):
    """The paper's explicit Newmark predictor-corrector (§4.1, γ = θ = 0.5, β = 0).

    The pressure rate uses the predicted velocity v* and the new acceleration ü_{k+1}; pw is advanced
    by the trapezoid. REFERENCE E.4 item 1: unstable in the undrained limit without stabilization.
    """

    name: str = eqx.field(static=True, default="predictor-corrector")

    def step(self, model, params, s, dt):
        t1 = s.t + dt
        du, v_fixed = _constrain(model, params, s, dt * s.v + 0.5 * dt**2 * s.a, t1, dt)  # step 1
        v_star = s.v + 0.5 * dt * s.a
        if v_fixed is not None:
            v_star = jnp.where(jnp.asarray(model.scene.fixed), v_fixed, v_star)
        pw_star = s.pw + 0.5 * dt * s.pw_rate
        g = move(model, params, s, du)  # steps 2-6
        g, a1, a1_pw = accelerate(model, params, g, pw_star, t1)  # step 7 (with the lumped mass of step 4)
        rate1 = pressure_rate(model, params, g, v_star, a1, pw_star, a1_pw)  # step 8
        v1 = _fix(model, v_star + 0.5 * dt * a1) if v_fixed is None else jnp.where(
            jnp.asarray(model.scene.fixed), v_fixed, v_star + 0.5 * dt * a1)
        return eqx.tree_at(  # step 9
            lambda t: (t.t, t.step, t.v, t.a, t.a_pw, t.pw, t.pw_rate),
            g,
            (t1, s.step + 1, v1, a1, a1_pw, pw_star + 0.5 * dt * rate1, rate1),
        )


class Leapfrog(eqx.Module):
    """Staggered leapfrog: v at half steps, u and pw at whole steps, pressure rate from v_{k+1/2}.

    ``state.v`` holds v_{k-1/2}. Undrained, it is exactly the leapfrog of the undrained wave equation and
    so stable up to the CFL bound (REFERENCE E.4 item 4). ``damping``: None (default) or a policy of
    ``otmjax.damping`` (``Rayleigh``, ``Local``) for quasi-static problems.
    """

    name: str = eqx.field(static=True, default="leapfrog")
    damping: Any = eqx.field(static=True, default=None)

    def step(self, model, params, s, dt):
        t1 = s.t + dt
        v_new = s.v + dt * s.a if self.damping is None else self.damping.velocity(s.v, s.a, dt)
        du, v_fixed = _constrain(model, params, s, dt * v_new, t1, dt)
        v_half = _fix(model, v_new) if v_fixed is None else jnp.where(jnp.asarray(model.scene.fixed), v_fixed, v_new)
        # The pressure rate's pass over the table also gives v_{k+1/2} and its gradient at the points, on
        # the shape functions of s: dt times them transports the points, for Δu = dt v_{k+1/2} (exactly
        # where nothing is prescribed, as v and ü are zero on fixed components; to round-off where the
        # components are prescribed, v = Δu/dt).
        rate, (v_p, L) = pressure_rate(model, params, s, v_half, s.a, s.pw, s.a_pw, velocity_at_points=True)
        pw1 = s.pw + dt * rate
        g = move(model, params, s, du, (dt * v_p, dt * L))
        viscous = None if self.damping is None else self.damping.viscous_stress(model.scene, params, L)
        if viscous is None:
            g, a1, a1_pw = accelerate(model, params, g, pw1, t1)
        else:  # the stiffness-proportional stress joins σ' in the forces only, not in the state
            forces, a1, a1_pw = accelerate(model, params, eqx.tree_at(lambda t: t.sigma, g, g.sigma + viscous), pw1, t1)
            g = eqx.tree_at(lambda t: (t.mass, t.storage), g, (forces.mass, forces.storage))
        return eqx.tree_at(
            lambda t: (t.t, t.step, t.v, t.a, t.a_pw, t.pw, t.pw_rate), g, (t1, s.step + 1, v_half, a1, a1_pw, pw1, rate)
        )


INTEGRATORS = {"predictor-corrector": PredictorCorrector(), "leapfrog": Leapfrog()}


def get(name):
    """Look an integrator up by name (or pass one through)."""
    if not isinstance(name, str):
        return name
    try:
        return INTEGRATORS[name]
    except KeyError:
        raise ValueError(f"unknown integrator {name!r}; valid names are {sorted(INTEGRATORS)}") from None
