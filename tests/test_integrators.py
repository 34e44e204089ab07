"""The integrators (``otmjax.integrators``): the leapfrog's fused pass against its plain form. Their
stability is ``tests/test_stability.py``'s (spectral radius of the linearized step), their accuracy the
verification tests' (Terzaghi, the wave pulse)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from otmjax import scenes
from otmjax.integrators import get as get_integrator
from otmjax.stabilization import get as get_stabilization
from otmjax.step import build_model, initial_state
from otmjax.timestep import critical_time_step


def _plain_leapfrog_step(model, params, s, dt):
    """The leapfrog written plainly: Δu transported by ``move`` itself, the pressure rate with the
    divergence of v from its own sums."""
    from otmjax.integrators import _constrain
    from otmjax.kinematics import move
    from otmjax.mass_balance import pressure_rate
    from otmjax.momentum import accelerate

    fixed = jnp.asarray(model.scene.fixed)
    t1 = s.t + dt
    du, v_fixed = _constrain(model, params, s, dt * (s.v + dt * s.a), t1, dt)
    v_half = jnp.where(fixed, 0.0 if v_fixed is None else v_fixed, s.v + dt * s.a)
    rate = pressure_rate(model, params, s, v_half, s.a, s.pw, s.a_pw)
    g = move(model, params, s, du)
    g, a1, _ = accelerate(model, params, g, s.pw + dt * rate, t1)
    return g, a1, s.pw + dt * rate


@pytest.mark.slow  # ~45 s on 2 cores
def test_the_leapfrog_matches_its_plain_form_with_prescribed_displacements():
    # The leapfrog takes the transport from the pressure rate's pass as dt × (v_{k+1/2} at the points, its
    # gradient). Reference: the plain step above. On the vertical cut
    # (prescribed strip nodes, where Δu = dt (Δu/dt) only to round-off), from a state 5 steps in, re-mapping
    # and not: same formulas, sums in another order, so agreement to round-off (bar 1e-12 relative).
    for remap_every in (1, 0):
        scene, params = scenes.get("vertical-cut", cells=4, strip=2.5, points_per_cell=1, snapshot_times=(),
                                   remap_every=remap_every)
        model = build_model(scene, params, get_stabilization("adaptive"))
        dt = 0.5 * critical_time_step(scene, params)
        step = jax.jit(lambda s, m=model, p=params, h=dt: get_integrator("leapfrog").step(m, p, s, h))
        state = initial_state(model, params)
        for _ in range(5):
            state = step(state)
        fast = step(state)
        g, a1, pw1 = jax.jit(lambda s, m=model, p=params, h=dt: _plain_leapfrog_step(m, p, s, h))(state)
        assert float(np.abs(np.asarray(g.u)).max()) > 0 and float(np.abs(np.asarray(pw1)).max()) > 0
        for got, ref in ((fast.xp - state.xp, g.xp - state.xp), (fast.H, g.H), (fast.sigma, g.sigma),
                         (fast.mass, g.mass), (fast.storage, g.storage), (fast.a, a1), (fast.pw, pw1)):
            scale = float(np.abs(np.asarray(ref)).max())
            assert scale > 0 and float(np.abs(np.asarray(got - ref)).max()) <= 1e-12 * scale
