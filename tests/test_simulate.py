"""End-to-end checks of the explicit u-pw solver on small columns (short runs, default suite)."""

import h5py
import numpy as np
import pytest

import otmjax
from otmjax import analytic, scenes
from otmjax.io import read_h5, write_h5
from otmjax.loads import Ramp, Step
from otmjax.plotting import depth_profile
from otmjax.scenes.column import terzaghi_params


def small_column(**kw):
    """A 1 m wide column at uniform 0.25 m spacing, Table 1 parameters unless overridden."""
    opts = {"spacing": 0.25, "height": kw.pop("height", 4.0), "name": "column-test"}
    params = kw.pop("params", otmjax.Params())
    opts.update(kw)
    return scenes.column(params, **opts), params


def test_rest_stays_at_rest():
    # no load and no gravity: nothing drives the column, so every field stays zero to round-off
    scene, params = small_column(height=2.0)
    params = params.replace(load=0.0)
    res = otmjax.simulate(scene, params, t_end=2e-3)
    s = res.final
    assert np.abs(np.asarray(s.u)).max() < 1e-15
    assert np.abs(np.asarray(s.pw)).max() < 1e-9  # Pa; the load scale elsewhere is 100 Pa
    assert np.abs(np.asarray(s.J) - 1).max() < 1e-15


def test_the_compiled_state_at_rest_is_the_state_built_op_by_op():
    # Reference: initial_state run eagerly. rest_state (what simulate and the host's set-up use) is the same
    # function compiled, so every field agrees to round-off: XLA's fusion reorders sums, ~1e-16 relative
    # (3e-14 Pa-scale absolute measured on a layered column), far below 1e-12 of each field's scale.
    import jax

    from otmjax.stabilization import get
    from otmjax.step import build_model, initial_state, rest_state

    scene, params = small_column(height=2.0)
    model = build_model(scene, params, get("adaptive", scene))
    eager, compiled = initial_state(model, params), rest_state(model, params)
    assert jax.tree_util.tree_structure(eager) == jax.tree_util.tree_structure(compiled)
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(eager), jax.tree_util.tree_leaves(compiled),
                            strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, jax.tree_util.keystr(path)
        scale = max(1.0, float(np.abs(a).max())) if a.size else 1.0
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * scale, err_msg=jax.tree_util.keystr(path))


def test_undrained_front_travels_at_p_wave_speed():
    # A step load on an (almost) undrained column sends a pressure front down at Vc (Eq. 14). The front
    # is the time the pw at a probe first reaches half the undrained value q·Q/(D+Q); its speed between
    # two probes 4 m apart must match Vc within 2 % (the bar).
    params = otmjax.Params(k=1e-12)
    scene, params = small_column(height=12.0, params=params, load_history=Step(), probe_depths=(4.0, 8.0))
    vc = analytic.p_wave_speed(4e6, 0.2857, 0.363, 2700, 1000, 2.2e10)
    res = otmjax.simulate(scene, params, t_end=2.0e-3, dt_factor=0.5)
    Q, D = 2.2e10 / 0.363, float(params.constrained_modulus)
    half = 0.5 * 100.0 * Q / (D + Q)
    t = np.asarray(res.times)
    arrival = []
    for name in ("z=4", "z=8"):
        pw = np.asarray(res.probes[name]["pw"])
        i = int(np.argmax(pw >= half))
        arrival.append(np.interp(half, pw[i - 1 : i + 1], t[i - 1 : i + 1]))
    speed = 4.0 / (arrival[1] - arrival[0])
    assert abs(speed / vc - 1) < 0.02, speed


def test_dt_above_cfl_is_refused_with_the_bound():
    scene, params = small_column(height=2.0)
    bound = otmjax.critical_time_step(scene, params)
    with pytest.raises(ValueError, match="CFL bound") as err:
        otmjax.simulate(scene, params, t_end=1e-3, dt=1.01 * bound)
    assert f"{bound:.4g}" in str(err.value)


def test_short_terzaghi_column_matches_analytic():
    # D.1 parameters on a 2 m column: c_v = 3.09 m^2/s, so at t = 0.5 s T_v = 0.39 (well consolidated).
    # A load ramp over 0.1 s (23 wave transits) leaves dynamic content of ~1 % (E.4 item 4 saw 3-6 % on a
    # 10 m column with the same ramp); 3 % relative L2 is the bar here, the 10 m run in benchmarks/ reaches the 1 % one.
    params = terzaghi_params()
    scene, params = small_column(height=2.0, params=params, load_history=Ramp(0.1))
    res = otmjax.simulate(scene, params, t_end=0.5)
    depth, pw = depth_profile(scene, res.snapshots[-1])
    ref = scenes.terzaghi_reference(scene, params, depth, 0.5)
    err = np.linalg.norm(pw - ref) / np.linalg.norm(ref)
    assert err < 0.03, err


def test_h5_roundtrip(tmp_path):
    scene, params = small_column(height=2.0)
    res = otmjax.simulate(scene, params, t_end=1e-3, snapshot_times=(5e-4,))
    path = tmp_path / "run.h5"
    write_h5(path, res, params=params, scene=scene)
    back = read_h5(path)
    assert back.attrs["scene"] == "column-test"
    assert back.attrs["params"]["E"] == float(params.E)
    assert back.attrs["load"] == {"kind": "ramp", "t0": 7.5, "amplitude": 100.0}
    np.testing.assert_array_equal(back.time, np.asarray(res.times))
    np.testing.assert_array_equal(back.probes["z=1"]["pw"], np.asarray(res.probes["z=1"]["pw"]))
    assert len(back.snapshots) == 2 and abs(back.snapshots[0]["t"] - 5e-4) <= res.info["dt"]  # nearest step
    with h5py.File(path) as f:
        assert f["snapshots/1/points/J"].shape == (scene.n_points,)


def test_diffusion_bound_sets_dt_and_refuses_above_it():
    # k = 1e-2 m/s on the Table 1 column: Darcy flow is so fast that forward Euler on the pore pressure
    # needs dt below 2/λ_max of the discrete diffusion, far under the CFL bound. The default dt obeys it
    # and the run stays finite; a dt at the CFL bound is refused, naming the diffusion bound.
    scene, params = small_column(height=2.0, params=otmjax.Params(k=1e-2))
    res = otmjax.simulate(scene, params, t_end=2e-3)
    assert res.info["dt_diffusion"] < 0.1 * res.info["dt_crit"]
    assert res.info["dt"] <= 0.8 * res.info["dt_diffusion"] * (1 + 1e-9)
    assert res.info["diverged_at"] is None
    with pytest.raises(ValueError, match="diffusion bound"):
        otmjax.simulate(scene, params, t_end=2e-3, dt=0.5 * res.info["dt_crit"])


def test_snapshots_hold_the_effective_and_total_stress_and_the_total_carries_the_load():
    """1-D equilibrium, quasi-static (ramp over 2 s): the total vertical stress at every point equals minus
    the applied pressure, whatever share pw takes; σ = σ' − pw I at the points."""
    import jax

    jax.config.update("jax_enable_x64", True)
    scene, params = scenes.get("terzaghi", height=2.0, spacing=0.25)
    res = otmjax.simulate(scene, params, t_end=0.5, snapshot_times=(0.5,))
    snap = res.snapshots[-1]
    q = float(params.load) * float(scene.load_history(snap["t"]))
    eye = np.eye(2)
    np.testing.assert_allclose(snap["points_sigma_total"],
                               snap["points_sigma_eff"] - snap["points_pw"][:, None, None] * eye, atol=1e-9 * q)
    # within 2 % of the load (inertia of the ramp, LME integration near the top; measured 0.27 %); pw
    # carries most of it at this time (σ'_yy is 71 % of the load off), so σ' alone would fail this
    np.testing.assert_allclose(snap["points_sigma_total"][:, 1, 1], -q, atol=0.02 * q)
    assert np.abs(snap["points_sigma_eff"][:, 1, 1] + q).max() > 0.3 * q
