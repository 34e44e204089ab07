"""Robust runs: instability reports that keep the record, restarts, progress under grad, float32."""

import json
import subprocess
import sys
import textwrap

import h5py
import jax
import numpy as np
import pytest

import otmjax
from otmjax import cli, scenes
from otmjax.io import load_state, read_h5, save_state, write_h5
from otmjax.loads import Step

STEPS = 80  # the base run: a step load on a 2 m column, 80 steps of 0.8 x the CFL bound, chunks of 40


def base_scene():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", load_history=Step())
    return scene, params, 0.8 * otmjax.critical_time_step(scene, params)


@pytest.fixture(scope="module")
def base():
    scene, params, dt = base_scene()
    return otmjax.simulate(scene, params, t_end=STEPS * dt, dt=dt, chunk=40, snapshot_times=(0.0, 40 * dt))


def diverging_run():
    """The paper's predictor-corrector without stabilization, undrained (k = 1e-12), at 0.9 x CFL (unstable,
    REFERENCE E.4 item 1): the pw grows ~x1.25 per step from step ~100, passes the magnitude limit
    (1e6 x the 100 Pa load) at step ~115 and is NaN by step ~135. 125 steps end in between."""
    scene, params = scenes.get("consolidation", height=2.0, spacing=0.25, k=1e-12)
    t_end = 125 * 0.9 * otmjax.critical_time_step(scene, params)
    options = ["--integrator", "predictor-corrector", "--stabilization", "none", "--dt-factor", "0.9"]
    return scene, params, t_end, options


def test_divergence_is_reported_before_nan_and_the_record_kept(tmp_path):
    scene, params, t_end, _ = diverging_run()
    res = otmjax.simulate(scene, params, t_end=t_end, dt_factor=0.9, integrator="predictor-corrector",
                          stabilization="none")
    at = res.info["diverged_at"]
    # the records end where the run stopped (they went on to t_end, with NaN, on the landed main)
    assert at["check"] == "magnitude" and 100 < at["step"] == res.info["steps_run"] < 125
    assert len(res.times) == at["step"] and at["t"] == float(res.times[-1])
    assert 0 <= at["node"] < scene.n_nodes and at["x0"] == scene.nodes[at["node"]].tolist()
    report = res.info["report"]
    assert f"step {at['step']}" in report and f"node {at['node']}" in report
    assert "magnitude check failed" in report
    pw = np.asarray(res.probes["z=1"]["pw"])
    assert np.all(np.isfinite(pw)) and np.isfinite(np.asarray(res.final.pw)).all()  # caught before NaN
    path = tmp_path / "diverged.h5"
    write_h5(path, res, params=params, scene=scene)
    back = read_h5(path)
    assert back.attrs["diverged_at"] == at and back.attrs["report"] == report
    np.testing.assert_array_equal(back.probes["z=1"]["pw"], pw)
    assert back.snapshots[-1]["t"] == float(res.final.t)  # the bad state is kept to look at


def test_the_checks_run_in_the_graph_and_throw_raises_where_asked(tmp_path):
    """Errors as a policy (issue 17): the state carries the first failed check and its step (State.status),
    computed in the graph at every step, so it holds under jit, grad and vmap where no host check runs; on
    the landed main a traced run had no status and throw= did not exist. The reference is the host's numpy
    check after every step (the replay)."""
    from otmjax.checks import CHECKS
    from otmjax.simulate import SimulationDiverged
    from otmjax.sweep import traced_run

    scene, params, t_end, _ = diverging_run()
    kwargs = {"t_end": t_end, "dt_factor": 0.9, "integrator": "predictor-corrector", "stabilization": "none"}
    host = otmjax.simulate(scene, params, **kwargs)
    at = host.info["diverged_at"]
    assert CHECKS[int(host.status) - 1] == at["check"] and int(host.final.failed_step) == at["step"]
    with pytest.raises(SimulationDiverged, match=f"diverged at step {at['step']}") as caught:
        otmjax.simulate(scene, params, **kwargs, throw=True)
    assert caught.value.result.info["diverged_at"] == at
    kwargs["dt"] = host.info["dt"]  # traced runs take dt explicitly (as sweeps and calibrate do)

    def run(load, throw=False):
        return traced_run(scene, params.replace(load=load), **kwargs, throw=throw)

    final = jax.jit(lambda load: run(load).final)(params.load)
    assert (int(final.status), int(final.failed_step)) == (int(host.status), at["step"])
    with pytest.raises(ValueError, match=f"initial_state diverged at step {at['step']}"):
        otmjax.simulate(scene, params, **(kwargs | {"t_end": 2 * t_end}), initial_state=host.final)


@pytest.mark.slow  # 35 s cold: four more compilations (vmap, throw under jit and vmap)
def test_the_checks_hold_under_vmap_and_throw_raises_from_jit_and_vmap():
    from otmjax.sweep import traced_run

    scene, params, t_end, _ = diverging_run()
    kwargs = {"t_end": t_end, "dt_factor": 0.9, "integrator": "predictor-corrector", "stabilization": "none"}
    host = otmjax.simulate(scene, params, **kwargs)
    at = host.info["diverged_at"]
    kwargs["dt"] = host.info["dt"]

    def run(load, throw=False):
        return traced_run(scene, params.replace(load=load), **kwargs, throw=throw)

    # vmap: a member without load stays at rest (the unstable modes are never excited): status 0
    loads = np.array([0.0, float(params.load)])
    finals = jax.jit(jax.vmap(lambda load: run(load).final))(loads)
    np.testing.assert_array_equal(finals.status, [0, int(host.status)])
    np.testing.assert_array_equal(finals.failed_step, [-1, at["step"]])
    with pytest.raises(Exception, match=f"the {at['check']} check failed"):  # eqx.error_if under jit + vmap
        jax.block_until_ready(jax.jit(jax.vmap(lambda load: run(load, throw=True).times))(loads))
    assert np.all(np.asarray(jax.jit(lambda load: run(load, throw=True).times)(0.0)) > 0)  # a good run passes
    with pytest.raises(Exception, match=f"the {at['check']} check failed"):  # every record is guarded
        jax.block_until_ready(jax.jit(lambda load: run(load, throw=True).probes["z=1"]["pw"])(params.load))


def test_cli_exits_non_zero_and_writes_a_diverged_run(tmp_path, capsys):
    _, _, t_end, options = diverging_run()  # the same run as above: compiled once
    out = tmp_path / "run.h5"
    sets = ["--set", "height=2.0", "--set", "spacing=0.25", "--set", "k=1e-12"]
    files = ["--out", str(out), "--xdmf", "--quiet"]
    code = cli.main(["run", "consolidation", *sets, *options, "--t-end", repr(t_end), *files])
    assert code == 1
    captured = capsys.readouterr()
    assert captured.err.count("diverged at step") == 1  # the report once (it was printed twice)
    assert ": diverged" in captured.out and "/125 steps" in captured.out
    with h5py.File(out) as f:
        assert json.loads(f.attrs["diverged_at"])["check"] == "magnitude"
    assert read_h5(out).attrs["diverged_at"]["step"] > 100
    assert out.with_suffix(".xdmf").exists() and out.with_suffix(".nodes.xdmf").exists()


def test_restart_continues_exactly(tmp_path, base):
    scene, params, dt = base_scene()
    first = otmjax.simulate(scene, params, t_end=40 * dt, dt=dt, chunk=40)
    path = tmp_path / "state.h5"
    save_state(path, first.final, scene_name=scene.name, params=params, info=first.info)
    state = load_state(path)
    resumed = otmjax.simulate(scene, params, t_end=STEPS * dt, dt=dt, chunk=40, initial_state=state)
    assert resumed.info["dt"] == base.info["dt"] and int(resumed.final.step) == STEPS
    assert resumed.info["first_step"] == 40 and resumed.info["t_start"] == float(first.final.t)
    np.testing.assert_array_equal(np.asarray(resumed.times), np.asarray(base.times)[40:])
    for field in ("pw", "u"):
        ref = np.asarray(getattr(base.final, field))
        got = np.asarray(getattr(resumed.final, field))
        # same dt, same chunk length, same operations: round-off at most (it is bitwise equal on CPU)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_progress_prints_between_chunks(base, capsys):
    scene, params, dt = base_scene()
    otmjax.simulate(scene, params, t_end=STEPS * dt, dt=dt, chunk=40, progress=True)
    err = capsys.readouterr().err
    assert f"step {STEPS}/{STEPS}" in err and "steps/s" in err and "ETA" in err


@pytest.mark.slow  # ~30 s; the jit progress test and the gradient tests cover both halves
def test_grad_with_progress(capsys):
    scene, params, dt = base_scene()

    def probe_pw(k):
        res = otmjax.simulate(scene, params.replace(k=k), t_end=40 * dt, dt=dt, chunk=40, progress=True)
        return res.probes["z=1"]["pw"][-1]

    k = 1e-5
    grad = float(jax.grad(probe_pw)(k))
    # traced: the meter is called from the graph (on the landed main nothing was printed under grad)
    assert "step 40/40" in capsys.readouterr().err
    h = 1e-3 * k
    fd = (float(probe_pw(k + h)) - float(probe_pw(k - h))) / (2 * h)
    assert grad != 0.0
    # central difference error O(h^2) on a smooth response, plus round-off 1e-16 |pw| / h
    assert grad == pytest.approx(fd, rel=1e-5)


def test_float32_end_to_end(tmp_path, base):
    # float32 has to be enabled before JAX starts, so it runs in a fresh interpreter with x64 off; it also
    # checks that asking for float64 there is refused.
    script = textwrap.dedent(f"""
        import jax, numpy as np
        jax.config.update("jax_enable_x64", False)
        import otmjax
        from otmjax import scenes
        from otmjax.loads import Step
        params = otmjax.Params()
        scene = scenes.column(params, height=2.0, spacing=0.25, name="t", load_history=Step())
        dt = {base.info["dt"]!r}
        try:
            otmjax.simulate(scene, params, t_end=1e-3, dtype="float64")
            raise SystemExit("float64 with x64 off was not refused")
        except ValueError as err:
            assert "jax_enable_x64 is off" in str(err), err
        res = otmjax.simulate(scene, params, t_end={STEPS} * dt, dt=dt, chunk=40)
        assert res.info["diverged_at"] is None
        assert all(leaf.dtype.itemsize <= 4 for leaf in jax.tree_util.tree_leaves(res.final))
        np.save({str(tmp_path / "pw32.npy")!r}, np.stack([np.asarray(r["pw"]) for r in res.probes.values()]))
    """)
    subprocess.run([sys.executable, "-c", script], check=True, timeout=120)
    pw32 = np.load(tmp_path / "pw32.npy")
    assert pw32.dtype == np.float32
    pw64 = np.stack([np.asarray(r["pw"]) for r in base.probes.values()])
    rel = np.abs(pw32 - pw64).max() / np.abs(pw64).max()
    # The state carries H = F - I, so the ~1e-9 strain increments survive, and the elastic laws form b - I
    # and J - 1 from H (Material.stress_h): float32's 1.2e-7 resolution of 1 no longer rounds a 2e-5 strain.
    # Measured 1.1e-5 (float32's eps is 6e-8 per operation over 80 steps); 3.4e-3 on the landed main (F = I + H
    # formed for the stress), 61 % with F in the state. The bound leaves 10x room for another CPU's rounding.
    assert rel < 1e-4, rel


def test_resuming_a_checkpoint_restores_dt_and_equals_the_uninterrupted_run(tmp_path, base):
    # on the landed main a restart without dt picked another step (pw off by 2e-6 ... 1.8e-3 relative)
    from otmjax.io import load_checkpoint

    scene, params, dt = base_scene()
    first = otmjax.simulate(scene, params, t_end=40 * dt, dt=dt, chunk=40)
    path = tmp_path / "state.h5"
    save_state(path, first.final, scene=scene, params=params, info=first.info)
    resumed = otmjax.simulate(scene, params, t_end=STEPS * dt, chunk=40, initial_state=load_checkpoint(path))
    assert resumed.info["dt"] == base.info["dt"]
    ref = np.asarray(base.final.pw)  # same dt and chunks: equal to round-off (bitwise on CPU)
    np.testing.assert_allclose(np.asarray(resumed.final.pw), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    with pytest.raises(ValueError, match="does not match this run: k: 1e-05 in the file"):
        otmjax.simulate(scene, params.replace(k=2e-5), t_end=STEPS * dt, initial_state=load_checkpoint(path))


def test_cli_saves_and_resumes_a_state(tmp_path):
    state, out = tmp_path / "s.h5", tmp_path / "r.h5"
    assert cli.main(["run", "terzaghi", "--t-end", "0.004", "--save-state", str(state), "--quiet"]) == 0
    assert cli.main(["run", "terzaghi", "--t-end", "0.008", "--resume", str(state), "--out", str(out),
                     "--quiet"]) == 0
    back = read_h5(out)
    assert back.attrs["first_step"] > 0 and abs(back.time[-1] - 0.008) < 1e-12
    assert cli.main(["run", "terzaghi", "--t-end", "0.008", "--resume", str(state), "--set", "k=2e-3",
                     "--quiet"]) == 2
