"""``adjoint``: the policies' names and errors, and ``make_step`` for loops of one's own."""

import math

import jax
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.adjoint import Checkpointed, Plain, get, make_step, probe_values


def test_policies_by_name_and_bad_ones_refused():
    assert isinstance(get(None), Plain) and isinstance(get("checkpointed"), Checkpointed)
    assert get("checkpointed").chunk_length(10_000, 2000) == 100  # √steps
    with pytest.raises(ValueError, match=r"valid names are \['bounded', 'checkpointed', 'plain'\]"):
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


@pytest.mark.slow  # ~20 s; calibrate's default test runs through Bounded in the default suite
def test_bounded_takes_each_runs_own_dt_in_one_program():
    # k = 1e-2 and 1e-1 m/s on the calibration column (Kw = 1e7): the diffusion bound sets dt (0.72 and
    # 0.095 ms against CFL 1.26 ms), so a run compiled for 2,000 steps takes ~210 and ~1,580 of them
    from otmjax.loads import Ramp
    from otmjax.scenes.column import terzaghi_params
    from otmjax.sweep import time_step, traced_run

    params = terzaghi_params().replace(Kw=1e7)
    scene = scenes.column(params, height=2.0, width=0.5, spacing=0.25, probe_depths=(0.5, 1.0),
                          load_history=Ramp(0.05), name="bounded-column")
    t_end, cap = 0.15, 2000
    run = jax.jit(lambda k: traced_run(scene, params.replace(k=k), t_end=t_end, dt=t_end / cap,
                                       adjoint=otmjax.Bounded(block=20)))
    for k in (1e-2, 1e-1):
        res = run(k)
        steps = int(res.final.step)
        bound = time_step(scene, [params.replace(k=k)], {})  # 0.8 × the smaller bound, on the host
        # simulate's step count at that bound: the same dt, not one rounded down to whole chunks of 20 steps
        # (the power iteration is the host's, so equal to round-off)
        assert steps == math.ceil(t_end / bound - 1e-9) and steps % 20, (k, steps, bound)
        assert abs(float(res.final.t) - t_end) < 1e-12
        fixed = traced_run(scene, params.replace(k=k), t_end=t_end, dt=t_end / steps)
        for name, rec in fixed.probes.items():  # the same run as one at that dt (measured ≤ 2.3e-11 Pa apart)
            np.testing.assert_allclose(np.asarray(res.probes[name]["pw"][:steps]), np.asarray(rec["pw"]),
                                       rtol=1e-9, atol=1e-9)
        assert np.all(np.diff(np.asarray(res.times)) > 0)  # skipped chunks' records go on past t_end
    assert run._cache_size() == 1  # one compilation for both
    # the gradient through the masked steps of the last chunk is that of the run at that dt (the masked steps
    # keep the state: their derivative is the identity; the reviewer measured 1.7e-16 relative apart)
    k = 1e-2
    steps = int(run(k).final.step)

    def total(k, bounded):
        kw = {"dt": t_end / cap, "adjoint": otmjax.Bounded(block=20)} if bounded else {"dt": t_end / steps}
        res = traced_run(scene, params.replace(k=k), t_end=t_end, **kw)
        return sum(jax.numpy.sum(rec["pw"][:steps]) for rec in res.probes.values())

    grads = [float(jax.jit(jax.grad(lambda k, b=b: total(k, b)))(k)) for b in (True, False)]
    assert grads[0] == pytest.approx(grads[1], rel=1e-9), grads
