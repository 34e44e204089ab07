"""``adjoint``: the policies' names and errors, and ``make_step`` for loops of one's own."""

import jax
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.adjoint import Checkpointed, Plain, get, make_step, probe_values


def test_policies_by_name_and_bad_ones_refused():
    assert isinstance(get(None), Plain) and isinstance(get("checkpointed"), Checkpointed)
    assert get("checkpointed").chunk_length(10_000, 2000) == 100  # √steps
    with pytest.raises(ValueError, match=r"valid names are \['checkpointed', 'plain'\]"):
        get("foo")


@pytest.mark.slow  # ~45 s; make_step wraps the step every simulate test runs
def test_a_loop_of_ones_own_over_make_step_gives_simulates_numbers():
    scene, params = scenes.get("consolidation", height=2.0, spacing=0.25)
    res = otmjax.simulate(scene, params, t_end=0.01, snapshot_times=())
    dt, n = res.info["dt"], res.info["n_steps"]
    init, step = make_step(scene, params)

    @jax.jit
    def run(state):
        return jax.lax.fori_loop(0, n, lambda i, s: step(s, dt), state)

    final = run(init())
    # the same step functions; t accumulated (simulate: t0 + k dt) differs by round-off only, so do the
    # fields at most by the same relative order
    np.testing.assert_allclose(np.asarray(final.pw), np.asarray(res.final.pw), rtol=1e-9, atol=1e-12 * float(params.load))
    pw, _ = probe_values(step.model, final)
    np.testing.assert_allclose(np.asarray(pw), [float(r["pw"][-1]) for r in res.probes.values()], rtol=1e-9,
                               atol=1e-12 * float(params.load))
    assert int(final.status) == 0 and int(final.step) == n
