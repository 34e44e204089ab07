"""``otmjax.sweep``: batched Params, vmapped runs equal to single runs, sensitivities, sharding over devices."""

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.loads import Ramp
from otmjax.scenes.column import terzaghi_params
from otmjax.sweep import batch_params, batched_fields, members, sensitivities, sweep

# The calibration column (27 nodes, 16 points, Kw = 1e7 Pa), 60 steps: long enough for drainage and
# the ramp's waves to make pw depend on k and τ0, short enough to keep the test quick.
BASE = terzaghi_params().replace(Kw=1e7)
SCENE = scenes.column(BASE, height=2.0, width=0.5, spacing=0.25, probe_depths=(0.5, 1.0, 2.0),
                      load_history=Ramp(0.05), name="sweep-column")
T_END = 0.06
KS = (5e-4, 1e-3, 2e-3, 1e-3 * (1 + 1e-4), 1e-3 * (1 - 1e-4), 1e-3)
TAUS = (0.5, 0.5, 0.5, 0.5, 0.5, 0.25)
BATCH = batch_params(BASE, mode="zip", k=KS, tau0=TAUS)
STAB = "adaptive"  # τ0 scales its α (auto runs this elastic column unstabilized, where τ0 is refused)


@pytest.fixture(scope="module")
def swept():
    return sweep(SCENE, BATCH, t_end=T_END, stabilization=STAB)


def test_batch_params_grid_and_zip():
    grid = batch_params(BASE, k=[1e-4, 1e-3, 1e-2], tau0=[0.1, 0.5])
    assert batched_fields(grid) == (["k", "tau0"], 6)
    np.testing.assert_array_equal(np.asarray(grid.k).reshape(3, 2), [[1e-4] * 2, [1e-3] * 2, [1e-2] * 2])
    np.testing.assert_array_equal(np.asarray(grid.tau0).reshape(3, 2)[0], [0.1, 0.5])  # last field fastest
    assert float(members(grid)[5].k) == 1e-2 and float(members(grid)[5].E) == float(BASE.E)
    with pytest.raises(ValueError, match="one length"):
        batch_params(BASE, mode="zip", k=[1e-4, 1e-3], tau0=[0.5])
    with pytest.raises(ValueError, match="valid names"):
        batch_params(BASE, permeability=[1e-4])
    with pytest.raises(ValueError, match="out of range"):
        batch_params(BASE, k=[1e-4, -1e-3])
    with pytest.raises(ValueError, match="static"):
        batched_fields(batch_params(BASE, gamma_lme=[1.8, 2.0]))
    with pytest.raises(ValueError, match="no batched field"):
        sweep(SCENE, BASE)


def test_sweep_members_equal_single_runs(swept):
    assert swept.probes["z=1"]["pw"].shape == (len(KS), swept.info["n_steps"])
    assert swept.info["diverged"] == [] and swept.info["n_steps"] >= 50
    res = otmjax.simulate(SCENE, BASE.replace(k=KS[5], tau0=TAUS[5]), t_end=T_END, dt=swept.info["dt"],
                          stabilization=STAB)
    for name in swept.probes:
        # the same arithmetic batched: agreement to round-off (vmap may reorder reductions)
        np.testing.assert_allclose(np.asarray(swept.probes[name]["pw"][5]), np.asarray(res.probes[name]["pw"]),
                                   rtol=1e-10, atol=1e-9 * float(BASE.load))
    np.testing.assert_allclose(np.asarray(swept.times), np.asarray(res.times), rtol=1e-12)
    # τ0 changes pw (else the sensitivity test below would be vacuous): by > 0.1 % of the load here
    assert np.max(np.abs(np.asarray(swept.probes["z=0.5"]["pw"][5] - swept.probes["z=0.5"]["pw"][1]))) > 5.0


def test_sensitivities_match_differences_of_the_sweep(swept):
    sens = sensitivities(SCENE, batch_params(BASE, mode="zip", k=KS[:2], tau0=TAUS[:2]), wrt=("k", "tau0"),
                         t_end=T_END, dt=swept.info["dt"], stabilization=STAB)
    for name in swept.probes:
        # the primal of the forward-mode pass is the run itself (round-off, as above)
        np.testing.assert_allclose(np.asarray(sens.probes[name]["pw"]), np.asarray(swept.probes[name]["pw"][:2]),
                                   rtol=1e-10, atol=1e-9 * float(BASE.load))
        fd = (swept.probes[name]["pw"][3] - swept.probes[name]["pw"][4]) / (2e-4 * KS[1])
        exact = sens.sensitivities[name]["k"][1]
        # central difference at relative step 1e-4 of a smooth history: O(h²) + round-off, ≪ 1e-5
        assert float(jnp.max(jnp.abs(fd - exact))) < 1e-5 * float(jnp.max(jnp.abs(exact))), name
    assert sens.sensitivities["z=1"]["tau0"].shape == (2, sens.info["n_steps"])


_SHARDED = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    sys.path.insert(0, {tests!r})
    import test_sweep as t
    from otmjax.sweep import sweep
    res = sweep(t.SCENE, t.BATCH, t_end=t.T_END, stabilization=t.STAB)
    np.save({out!r}, np.asarray(res.probes["z=1"]["pw"]))
    print(json.dumps({{"device_count": jax.device_count(), "devices": res.info["devices"]}}))
""")


@pytest.mark.slow
def test_sweep_shards_the_batch_over_simulated_host_devices(swept, tmp_path):
    # ~30 s: a fresh process compiles the sweep again
    out = tmp_path / "pw.npy"
    code = _SHARDED.format(tests=os.path.dirname(__file__), out=str(out))
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    assert info == {"device_count": 4, "devices": 4}  # 6 members padded to 8, two per device
    # the same arithmetic on another partition of the batch: round-off
    np.testing.assert_allclose(np.load(out), np.asarray(swept.probes["z=1"]["pw"]), rtol=1e-10,
                               atol=1e-9 * float(BASE.load))


@pytest.mark.slow  # ~28 s on 2 cores; test_robust checks the in-graph status and its naming in the default suite
def test_a_diverging_member_is_named_with_its_step_and_values():
    # DME as printed (-alpha on both terms) is unstable for tau0 > 0 (rho = 1.60 per step at CFL 0.8,
    # test_stability) and equals no stabilization at tau0 = 0: one member of two diverges. The checks run
    # in the graph (State.status); on the landed main info said only "diverged": [1] once pw was NaN, then
    # the first probe record beyond the limit, steps after a node passed it.
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", probe_depths=(0.5, 1.0))
    batch = otmjax.batch_params(params, tau0=[0.0, 0.5])
    dt = 0.8 * otmjax.critical_time_step(scene, params)
    swept = otmjax.sweep(scene, batch, t_end=400 * dt, dt=dt, stabilization="dme")
    (at,) = swept.info["diverged_at"]
    assert at["member"] == 1 and at["params"] == {"tau0": 0.5} and swept.info["diverged"] == [1]
    # the reference: the host's numpy checks after every step of the same member run alone
    host = otmjax.simulate(scene, params.replace(tau0=0.5), t_end=400 * dt, dt=dt, stabilization="dme")
    ref = host.info["diverged_at"]
    assert (at["step"], at["check"]) == (ref["step"], ref["check"]) and 0 < at["step"] < 400
    assert at["t"] == pytest.approx(at["step"] * dt, rel=1e-9)
    assert f"member 1 (tau0=0.5) diverged at step {at['step']}" in swept.info["report"]
    assert f"{ref['check']} check failed" in swept.info["report"]
