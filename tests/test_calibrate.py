"""``otmjax.calibrate``: recovery of k (and τ0) from synthetic probe histories, input checks, bounds, CLI."""

import json
import math

import h5py
import jax
import numpy as np
import pytest

import otmjax
from otmjax import cli, critical_time_step, scenes, simulate
from otmjax.calibrate import _Coordinates, calibrate
from otmjax.loads import Ramp
from otmjax.scenes.column import terzaghi_params
from otmjax.sweep import time_step, traced_run

# The gradient tests' column (27 nodes, 16 points), run for 150 steps: k = 1e-3 m/s, Kw = 1e7 Pa give
# c_v = 1.7 m²/s, so drainage reaches the 0.5 m probe within the run and the ringing after the 0.05 s
# ramp decays at a rate set by k: k is well identified from a short run.
TRUE = terzaghi_params().replace(Kw=1e7)
OPTIONS = {"height": 2.0, "width": 0.5, "spacing": 0.25, "probe_depths": (0.5, 1.0, 2.0), "load_history": Ramp(0.05)}
SCENE = scenes.column(TRUE, name="calibration-column", **OPTIONS)
T_END = 0.15
DT = time_step(SCENE, [TRUE], {})


@pytest.fixture(scope="module")
def data():
    res = jax.jit(lambda k: traced_run(SCENE, TRUE.replace(k=k), t_end=T_END, dt=DT))(TRUE.k)
    return {name: (np.asarray(res.times), np.asarray(rec["pw"])) for name, rec in res.probes.items()}


def test_recovers_k_from_ten_times_off(data):
    start = TRUE.replace(k=TRUE.k / 10)
    result = calibrate(SCENE, start, data, fit=("k",), steps=40, bounds={"k": (1e-5, 3e-3)})
    # the bar; measured -4.8e-4 when each run's steps were rounded up to whole chunks (its dt 0.96 ms
    # against the data's 1.01; with sim_kwargs={"dt": DT}: 6.8e-6); now each at simulate's step count
    assert abs(float(result.params.k) / float(TRUE.k) - 1) < 0.01, result.param_history["k"]
    k = result.param_history["k"]
    assert np.all((k >= 1e-5) & (k <= 3e-3))  # every iterate stayed within the bounds
    assert result.loss_history[result.info["best_step"]] < 1e-4 * result.loss_history[0]
    assert result.report is None and result.info["log_space"] == ["k"]


@pytest.mark.slow
def test_recovers_k_and_tau0_together():
    # τ0 scales α, which acts on the short-wavelength content: the 0.05 s ramp makes waves ring, so τ0 is
    # identifiable here (Gauss-Newton eigenvalues 4.8 and 0.084: the valley is 57× flatter than steep).
    # With a stabilization that uses it: auto runs this elastic column unstabilized, where τ0 is refused
    res = jax.jit(lambda k: traced_run(SCENE, TRUE.replace(k=k), t_end=T_END, dt=DT, stabilization="adaptive"))(TRUE.k)
    data = {name: (np.asarray(res.times), np.asarray(rec["pw"])) for name, rec in res.probes.items()}
    start = TRUE.replace(k=TRUE.k / 10, tau0=TRUE.tau0 / 10)
    result = calibrate(SCENE, start, data, fit=("k", "tau0"), steps=150, sim_kwargs={"stabilization": "adaptive"})
    assert abs(float(result.params.k) / float(TRUE.k) - 1) < 0.01  # measured 3e-4
    assert abs(float(result.params.tau0) / float(TRUE.tau0) - 1) < 0.05  # the bar; measured 1e-3


def test_tau0_is_refused_where_the_run_adds_no_alpha(data):
    # auto runs this elastic column unstabilized: τ0 would move nothing (a zero gradient), so naming it is
    # an error that says why and what to pass, before any run (the same for sweeps and sensitivities)
    with pytest.raises(ValueError, match=r"fit names 'tau0', but stabilization 'none' adds no α.*no plastic law"):
        calibrate(SCENE, TRUE, data, fit=("k", "tau0"), sim_kwargs={"stabilization": "auto"})
    with pytest.raises(ValueError, match=r"the batch names 'tau0', but stabilization 'none'"):
        otmjax.sweep(SCENE, otmjax.batch_params(TRUE, tau0=[0.25, 0.5]), t_end=T_END, stabilization="none")


def test_unknown_field_raises_with_the_valid_names(data):
    with pytest.raises(ValueError, match="valid names are .*'tau0'"):
        calibrate(SCENE, TRUE, data, fit=("k", "permeability"))
    with pytest.raises(ValueError, match="gamma_lme"):
        calibrate(SCENE, TRUE, data, fit=("gamma_lme",))


def test_unknown_probe_and_cfl_field_raise():
    with pytest.raises(ValueError, match="has probes"):
        calibrate(SCENE, TRUE, {"z=7": ([0.1], [1.0])})
    with pytest.raises(ValueError, match="CFL bound"):
        calibrate(SCENE, TRUE, {"z=1": ([0.1], [1.0])}, fit=("E",))
    with pytest.raises(ValueError, match="not fitted"):
        calibrate(SCENE, TRUE, {"z=1": ([0.1], [1.0])}, fit=("k",), bounds={"tau0": (0.1, 1.0)})


def test_bounds_are_projections_in_optimizer_coordinates():
    coords = _Coordinates.build(TRUE, ("k", "load"), None, {"k": (2e-3, None), "load": (None, 7500.0)})
    assert coords.log == (True, False)  # k > 0 in log space; the load (any sign) in units of its start
    theta = coords.project(np.array([np.log(1e-4), 2.0]))
    assert np.isclose(float(coords.value(theta, 0)), 2e-3)  # below the low bound: projected onto it
    assert np.isclose(float(coords.value(theta, 1)), 7500.0)  # 2 × 5 kPa, above the high bound: projected
    with pytest.raises(ValueError, match="must be > 0"):
        _Coordinates.build(TRUE, ("k",), None, {"k": (0.0, 1.0)})


def _write_data(path, data, dt):
    """A file as io.write_h5 lays it out (time, probes/<name>/pw, attributes), from the synthetic data."""
    with h5py.File(path, "w") as f:
        f.attrs["dt"] = dt
        f.attrs["params"] = json.dumps(TRUE.as_dict())
        f["time"] = next(iter(data.values()))[0]
        for name, (_, pw) in data.items():
            f[f"probes/{name}/pw"] = pw


def test_cli_rejects_an_unknown_field(tmp_path, data, capsys):
    path = tmp_path / "data.h5"
    _write_data(path, data, DT)
    assert cli.main(["calibrate", "terzaghi", "--data", str(path), "--fit", "k,kappa"]) == 2
    assert "valid names are" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_calibrates_from_an_h5_file(tmp_path, capsys):
    # the registered terzaghi scene shrunk with --set to the column above (its own 2 s ramp: quasi-static)
    overrides = {"height": 2.0, "width": 0.5, "spacing": 0.25, "probe_depths": (0.5, 1.0, 2.0), "Kw": 1e7}
    scene, params = scenes.get("terzaghi", **overrides)
    res = jax.jit(lambda k: traced_run(scene, params.replace(k=k), t_end=0.3, dt=DT))(params.k)
    path, out = tmp_path / "data.h5", tmp_path / "fit.json"
    _write_data(path, {name: (np.asarray(res.times), np.asarray(r["pw"])) for name, r in res.probes.items()}, DT)
    argv = ["calibrate", "terzaghi", "--data", str(path), "--fit", "k", "--start", "k=3e-4", "--steps", "40",
            "--bounds", "k=1e-5:3e-3", "--out", str(out)] + [f"--set={k}={v!r}" for k, v in overrides.items()]
    assert cli.main(argv) == 0
    assert "recorded with 0.001" in capsys.readouterr().out
    summary = json.loads(out.read_text())
    assert abs(summary["fitted"]["k"] / 1e-3 - 1) < 0.01  # as above, from 3.3× off


@pytest.mark.slow  # ~40 s on 2 cores; test_sweep and test_robust check the in-graph status in the default suite
def test_an_iterate_whose_run_diverges_is_named_with_its_step_and_check():
    # DME as printed is unstable for tau0 > 0 (rho = 1.60 per step at CFL 0.8, test_stability): the first
    # iterate's run diverges. The checks run in the graph under grad (State.status); on the landed main the
    # loop stopped on "non-finite loss" and did not say where the run failed (or ran on, had the loss been
    # finite). The reference: the host's numpy checks after every step of the same run.
    params = TRUE.replace(tau0=0.5)
    dt = 0.8 * critical_time_step(SCENE, params)
    t_end = 400 * dt
    host = simulate(SCENE, params, t_end=t_end, dt=dt, stabilization="dme")
    ref = host.info["diverged_at"]
    assert ref is not None and ref["step"] < 400
    times = np.asarray(host.times[:50])
    data = {"z=0.5": (times, np.asarray(host.probes["z=0.5"]["pw"][:50]))}
    result = calibrate(SCENE, params, data, fit=("tau0",), steps=3,
                       sim_kwargs={"dt": dt, "t_end": t_end, "stabilization": "dme"})
    assert result.info["steps_run"] == -1  # it stopped at the first evaluation
    assert (f"the run at optimizer step 0 (tau0 = 0.5) diverged at step {ref['step']}, "
            f"t = {ref['step'] * dt:.6g} s: the {ref['check']} check failed") in result.report


@pytest.mark.slow  # ~25 s: 20 Adam iterations, the first runs 1,600 steps
def test_each_iterate_runs_at_its_own_time_step():
    # k = 1e-2 m/s: the diffusion bound sets dt (0.72 ms at the truth, 0.095 ms at a start 10× high), so the
    # start's dt would cost 7.5× the steps the truth needs in every iteration
    true = TRUE.replace(k=1e-2)
    dt = time_step(SCENE, [true], {})
    res = jax.jit(lambda k: traced_run(SCENE, true.replace(k=k), t_end=T_END, dt=dt))(true.k)
    data = {name: (np.asarray(res.times), np.asarray(rec["pw"])) for name, rec in res.probes.items()}
    fit = calibrate(SCENE, true.replace(k=1e-1), data, fit=("k",), steps=20, bounds={"k": (1e-3, 1e-1)})
    dts = fit.info["dt_history"]
    start_bound = time_step(SCENE, [true.replace(k=1e-1)], {})
    # the start at its bound, in simulate's step count (the power iteration is the host's: round-off)
    assert dts[0] == pytest.approx(T_END / math.ceil(T_END / start_bound - 1e-9), rel=1e-12)
    # the fitted iterate at its own, ~7× larger (the truth's bound)
    assert dts[fit.info["best_step"]] > 5 * dts[0]
    assert fit.info["compilations"] == 1  # compiled once, for the start's 1,600 steps
    # data at dt = 0.72 ms, the fit's runs at 0.64: measured -0.04 % after 30 iterations (-0.19 % with the
    # start's dt fixed); 1 % is the bar
    assert abs(float(fit.params.k) / 1e-2 - 1) < 0.01, fit.param_history["k"]
