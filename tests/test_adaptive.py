"""The adaptive stabilization's weight W = tanh(K / (q0 U_w)) (otmjax.stabilization.dynamic_weight)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.stabilization import ADAPTIVE, PROJECTION, Stabilization, dynamic_weight

GRADED = ((3.0, 0.5), (1.0, 0.25))


def test_weight_matches_its_definition_and_is_zero_and_smooth_at_rest():
    rng = np.random.default_rng(0)
    mass, storage = rng.uniform(1, 2, 7), rng.uniform(1e-11, 2e-11, 7)
    v, pw = rng.standard_normal((7, 2)) * 1e-6, rng.standard_normal(7) * 100
    kinetic = 0.5 * np.sum(mass[:, None] * v**2)
    stored = 0.5 * np.sum(storage * pw**2)
    # an independent evaluation of the formula in numpy: equal to round-off
    assert abs(float(dynamic_weight(mass, v, storage, pw, 0.01)) - np.tanh(kinetic / (0.01 * stored))) < 1e-14
    zero = jnp.zeros((7, 2))
    assert float(dynamic_weight(mass, zero, storage, jnp.zeros(7), 0.01)) == 0.0
    g = jax.grad(lambda v_: dynamic_weight(mass, v_, storage, pw, 0.01))(zero)
    assert np.all(np.isfinite(np.asarray(g)))
    # forward mode at rest (v = 0, pw = 0), as sweep.sensitivities differentiates from the first step
    _, tangent = jax.jvp(lambda v_, p_: dynamic_weight(mass, v_, storage, p_, 0.01), (zero, jnp.zeros(7)),
                         (jnp.ones((7, 2)), jnp.ones(7)))
    assert float(tangent) == 0.0


@pytest.mark.slow  # ~30 s
def test_full_during_waves():
    # At 0.05 s the column rings with the undrained waves the stabilization exists for: K ~ U_w, W ≈ 1
    # (measured 1.0). Its fading in consolidation (W < 0.1 at 7.5 s) is checked by the slow 7.5 s run
    # in test_column.py.
    scene, params = scenes.get("consolidation", height=4.0, spacing=GRADED)
    s = otmjax.simulate(scene, params, t_end=0.05, stabilization="adaptive").final  # its own run, not the default's
    assert float(dynamic_weight(s.mass, s.v, s.storage, s.pw, ADAPTIVE.sensor_q0)) > 0.9


def test_adaptive_with_weight_one_is_the_projection():
    # with q0 → 0 the weight is tanh(∞) = 1 as soon as anything moves: identical to the projection to round-off
    scene, params = scenes.get("consolidation", height=4.0, spacing=GRADED)
    full = Stabilization("adaptive", ADAPTIVE.lap_sign, ADAPTIVE.acc_sign, ADAPTIVE.projection, sensor_q0=1e-300)
    a = otmjax.simulate(scene, params, t_end=0.01, stabilization=full)
    b = otmjax.simulate(scene, params, t_end=0.01, stabilization=PROJECTION)
    scale = float(np.max(np.abs(np.asarray(b.final.pw))))
    assert float(np.max(np.abs(np.asarray(a.final.pw) - np.asarray(b.final.pw)))) <= 1e-10 * scale
