"""``SaveAt``: a function of the state recorded in the run (reaction forces without restarts), its cadence,
its gradient, and bad input refused before the first step."""

import jax
import numpy as np
import pytest

from otmjax import SaveAt, reaction_force, scenes, simulate
from otmjax.stabilization import get as get_stabilization
from otmjax.step import build_model
from otmjax.sweep import traced_run

# The coarse vertical cut (4 x 4 cells), the strip pushed down at dt = 1 ms: a scene with prescribed nodes.
SCENE, PARAMS = scenes.get("vertical-cut", cells=4, strip=2.5, points_per_cell=1, snapshot_times=())
DT = 1e-3


def final_reaction(t_end, params=PARAMS):
    """The reference as it was done before SaveAt: a run that ends at t_end, then the reaction of its final
    state (benchmarks/scenes_2d.py ran such segments one after another)."""
    res = simulate(SCENE, params, t_end=t_end, dt=DT)
    return np.asarray(reaction_force(build_model(SCENE, params, get_stabilization(res.info["stabilization"])),
                                     params, res.final))


@pytest.mark.slow  # ~30 s; test_the_saved_reaction_is_differentiable records it by default
def test_the_reaction_is_recorded_at_every_record_step_as_separate_runs_give_it():
    res = simulate(SCENE, PARAMS, t_end=0.1, dt=DT, saveat=SaveAt(every=10, fn=reaction_force))
    saved = np.asarray(res.saved)
    assert saved.shape == (10, 2) and len(res.times) == 10
    np.testing.assert_allclose(np.asarray(res.times), DT * np.arange(10, 101, 10), rtol=1e-12)
    assert saved[-1, 1] > 0  # the strip is pushed down: the soil pushes back up
    for t_end, row in ((0.05, 4), (0.1, 9)):
        # the same steps in the same compiled loop: equal to round-off (measured: bit for bit)
        np.testing.assert_allclose(saved[row], final_reaction(t_end), rtol=1e-12, atol=1e-9 * abs(saved[-1, 1]))


@pytest.mark.slow  # ~75 s on 2 cores (reverse mode through the cut); test_plastic_gradients (slow) and the saveat records tests
def test_the_saved_reaction_is_differentiable():
    def saved_force(c):
        res = traced_run(SCENE, PARAMS.replace(cohesion=c), t_end=0.05, dt=DT, saveat=SaveAt(fn=reaction_force))
        return res.saved[-1, 1]

    c0 = float(PARAMS.cohesion)
    grad = float(jax.jit(jax.grad(saved_force))(c0))
    h = 1e-5 * c0  # central differences: truncation ~1e-10 relative, rounding ~1e-16 |R| / h (test_plastic_gradients)
    fd = (final_reaction(0.05, PARAMS.replace(cohesion=c0 + h))[1]
          - final_reaction(0.05, PARAMS.replace(cohesion=c0 - h))[1]) / (2 * h)
    assert abs(grad - fd) <= 1e-4 * abs(fd) + 1e-12, (grad, fd)


def test_saveat_refuses_bad_input_before_the_first_step():
    with pytest.raises(ValueError, match="every must be a whole number"):
        SaveAt(every=0)
    with pytest.raises(ValueError, match="fn must be a function"):
        SaveAt(fn=3)
    with pytest.raises(ValueError, match="not both"):
        simulate(SCENE, PARAMS, t_end=0.01, dt=DT, saveat=SaveAt(), record_every=2)
    with pytest.raises(ValueError, match=r"SaveAt\(fn=bad\) fails on the initial state: AttributeError"):
        def bad(model, params, state):
            return state.no_such_field

        simulate(SCENE, PARAMS, t_end=0.01, dt=DT, saveat=SaveAt(fn=bad))


@pytest.mark.slow  # ~28 s on 2 cores (a cut run through the CLI); SaveAt's reaction is checked by the tests above
def test_the_cli_writes_the_reaction_history_of_a_scene_with_prescribed_nodes(tmp_path):
    # on the landed main the CLI rebuilt the model after the run to print the final reaction, and the file
    # had no reaction at all
    from otmjax import cli
    from otmjax.io import read_h5

    out = tmp_path / "cut.h5"
    code = cli.main(["run", "vertical-cut", "--set", "cells=4", "--set", "strip=2.5", "--set", "points_per_cell=1",
                     "--t-end", "0.05", "--dt", repr(DT), "--out", str(out), "--quiet"])
    assert code == 0
    back = read_h5(out)
    assert back.saved["reaction"].shape == (len(back.time), 2)
    np.testing.assert_allclose(back.saved["reaction"][-1], final_reaction(0.05), rtol=1e-12)


def test_snapshot_times_as_an_array_and_twice():
    # SaveAt was a static jit argument holding the times as given: an array failed on the second call
    times = np.linspace(0.01, 0.02, 2)
    for _ in range(2):
        res = simulate(SCENE, PARAMS, t_end=0.02, dt=DT, saveat=SaveAt(times=times))
        assert [round(s["t"], 9) for s in res.snapshots] == [0.01, 0.02]


def test_fn_on_a_sparse_cadence_is_what_every_step_records_at_the_kept_steps_and_resumes_on_it():
    """The chunks compute ``fn`` only on the kept steps (``adjoint.record``): off-cadence chunk ends (chunk
    = 13, every = 5) and a resumed run give the values a record of every step has, at the same global
    steps (a resumed run keeps the cadence of the run it continues)."""
    jax.config.update("jax_enable_x64", True)
    full = simulate(SCENE, PARAMS, t_end=40 * DT, dt=DT, chunk=13, saveat=SaveAt(fn=reaction_force))
    sparse = simulate(SCENE, PARAMS, t_end=40 * DT, dt=DT, chunk=13, saveat=SaveAt(every=5, fn=reaction_force))
    steps = np.arange(5, 41, 5)
    np.testing.assert_array_equal(np.asarray(sparse.times), np.asarray(full.times)[steps - 1])
    np.testing.assert_allclose(np.asarray(sparse.saved), np.asarray(full.saved)[steps - 1], rtol=1e-12, atol=1e-9)
    assert np.abs(np.asarray(sparse.saved)).min() > 0  # computed on every kept step, none left at zero
    head = simulate(SCENE, PARAMS, t_end=12 * DT, dt=DT, chunk=13, saveat=SaveAt(every=5, fn=reaction_force))
    rest = simulate(SCENE, PARAMS, t_end=40 * DT, dt=DT, chunk=13, initial_state=head.final,
                    saveat=SaveAt(every=5, fn=reaction_force))
    np.testing.assert_allclose(np.asarray(rest.times), np.asarray(full.times)[np.arange(15, 41, 5) - 1], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(rest.saved), np.asarray(full.saved)[np.arange(15, 41, 5) - 1], rtol=1e-9,
                               atol=1e-6)


def test_a_diverged_run_records_fn_on_its_last_state_off_the_cadence():
    import jax.numpy as jnp
    from test_robust import diverging_run

    scene, params, t_end, _ = diverging_run()
    res = simulate(scene, params, t_end=t_end, dt_factor=0.9, integrator="predictor-corrector", stabilization="none",
                   saveat=SaveAt(every=7, fn=lambda m, p, s: jnp.max(jnp.abs(s.pw))))
    assert res.info["diverged_at"]["step"] % 7  # its last record is off the cadence
    assert float(res.saved[-1]) == float(jnp.max(jnp.abs(res.final.pw))) > 0
