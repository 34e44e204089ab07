"""Least-squares calibration (issue 20): the linearized confidence against the textbook straight-line fit,
Levenberg–Marquardt from 10× off on the calibration column, interval coverage over noise realizations,
the CLI's report, and bad input refused."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from otmjax import cli
from otmjax.calibrate import _Coordinates, calibrate
from otmjax.leastsquares import confidence
from otmjax.params import Params


def test_confidence_is_the_textbook_straight_line_fit():
    """For y = a + b x + ε the slope's standard error is s / √Σ(x − x̄)², s² = RSS / (n − 2), and
    corr(a, b) = −x̄ / √(mean x²) (Draper & Smith §1): ``confidence`` from r and J of that linear model, in
    linear coordinates (fields in units of their start: here 1), must give them to round-off."""
    rng = np.random.default_rng(3)
    x = np.linspace(0.0, 4.0, 30)
    y = 1.0 + 0.5 * x + 0.1 * rng.standard_normal(x.size)
    jac = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(jac, y, rcond=None)
    r = jac @ coef - y
    coords = _Coordinates.build(Params(load=1.0, tau0=1.0), ("load", "tau0"), (), None)  # linear, scale 1
    conf = confidence(coords, coef, r, jac, noise_given=False)
    s = np.sqrt(r @ r / (x.size - 2))
    assert conf.dof == 28 and conf.residual_variance == pytest.approx(s**2, rel=1e-12)
    assert conf.standard_errors["tau0"] == pytest.approx(s / np.sqrt(np.sum((x - x.mean()) ** 2)), rel=1e-10)
    assert conf.correlation[0, 1] == pytest.approx(-x.mean() / np.sqrt(np.mean(x**2)), rel=1e-10)
    lo, hi = conf.intervals["tau0"]
    assert (hi - lo) / 2 == pytest.approx(1.959964 * conf.standard_errors["tau0"], rel=1e-6)
    # noise given (σ = 1 in r's units): the covariance is (JᵀJ)⁻¹ itself
    given = confidence(coords, coef, r, jac, noise_given=True)
    np.testing.assert_allclose(given.covariance, np.linalg.inv(jac.T @ jac), rtol=1e-12)
    # a log-space field: the interval is value × exp(± z σ_θ)
    coords_log = _Coordinates.build(Params(k=2.0), ("k",), None, None)
    one = confidence(coords_log, np.array([np.log(2.0)]), np.array([0.0, 0.0]), np.array([[1.0], [1.0]]), True)
    assert one.intervals["k"] == pytest.approx((2.0 * np.exp(-1.959964 / np.sqrt(2)), 2.0 * np.exp(1.959964 / np.sqrt(2))),
                                               rel=1e-6)
    assert "worst-determined combination" in one.report


def test_a_field_the_data_do_not_inform_has_no_finite_interval():
    # Reference: a model whose second field does not enter it (a zero Jacobian column, as τ0 in a run
    # without stabilization). Its variance is infinite, not the pseudo-inverse's 0 (measured before this
    # check: "tau0 = 0.3 ± 0 (1σ)"); the first field's is the one-field fit's, 1/Σx².
    x = np.linspace(1.0, 2.0, 10)
    jac = np.column_stack([x, np.zeros_like(x)])
    coords = _Coordinates.build(Params(k=1e-3, tau0=0.3), ("k", "tau0"), None, None)  # both log-space
    conf = confidence(coords, np.log([1e-3, 0.3]), 0.01 * np.ones_like(x), jac, noise_given=True)
    assert conf.standard_errors["tau0"] == np.inf and conf.intervals["tau0"] == (0.0, np.inf)
    assert conf.standard_errors["k"] == pytest.approx(1e-3 / np.sqrt(np.sum(x**2)), rel=1e-12)
    assert np.isnan(conf.correlation[0, 1])
    assert "tau0 = 0.3: not determined by these data" in conf.report and "not identifiable" in conf.report


@pytest.fixture(scope="module")
def column():
    from test_calibrate import DT, SCENE, T_END, TRUE

    from otmjax.sweep import traced_run

    jax.config.update("jax_enable_x64", True)
    res = jax.jit(lambda k: traced_run(SCENE, TRUE.replace(k=k), t_end=T_END, dt=DT))(TRUE.k)
    data = {name: (np.asarray(res.times), np.asarray(rec["pw"])) for name, rec in res.probes.items()}
    return SCENE, TRUE, data


@pytest.mark.slow  # 26 s: the data (16 s) and the fit (10 s) of a 150-step run and its tangent
def test_levenberg_marquardt_recovers_k_from_ten_times_off_in_ten_steps(column):
    from test_calibrate import DT

    scene, true, data = column
    # at the data's dt (each iterate at its own would differ from it by discretization error, not round-off)
    result = calibrate(scene, true.replace(k=true.k / 10), data, fit=("k",), steps=10, method="levenberg-marquardt",
                       bounds={"k": (1e-5, 3e-3)}, sim_kwargs={"dt": DT})
    # the bar: 1 % in ≤ 10 iterations (measured: 0.14 % after 8, 1e-8 after 10; Adam needs 11 steps
    # to reach 1 % and 20 to stay there, tests/test_calibrate.py)
    assert float(result.params.k) == pytest.approx(float(true.k), rel=0.01)
    assert result.info["steps_run"] <= 10 and result.confidence is not None
    # noiseless data: the estimated noise, so the standard error, vanishes (round-off of the run)
    assert result.confidence.standard_errors["k"] < 1e-6 * float(true.k)


def _diffusion_column(k=1e-2):
    """The calibration column at ``k`` [m/s] (default 1e-2, where the diffusion bound sets dt: 0.98 ms at the
    truth unstabilized, the default here, 0.72 ms with ``adaptive``'s α-Laplacian; 0.095 ms at 10× the truth;
    the CFL bound is 1.26 ms), and its pw at the three probes."""
    from test_calibrate import SCENE, T_END, TRUE

    from otmjax.sweep import time_step, traced_run

    jax.config.update("jax_enable_x64", True)
    true = TRUE.replace(k=k)
    dt = time_step(SCENE, [true], {})
    res = jax.jit(lambda k: traced_run(SCENE, true.replace(k=k), t_end=T_END, dt=dt))(true.k)
    return SCENE, true, {name: (np.asarray(res.times), np.asarray(rec["pw"])) for name, rec in res.probes.items()}


@pytest.mark.slow  # 27 s: the data, the fit (11 s) and the host's bound at each accepted iterate
def test_levenberg_marquardt_runs_each_iterate_at_its_own_time_step():
    """From 10× the true k (its bound 7.5× below the truth's): the start runs at its own bound, the iterates
    at theirs (the same program, compiled once), so the fit costs what each iterate needs, not the start's
    1,600 steps every time (before: every run at the start's dt, 47.6 s for the fit against 11.2 s now,
    and -0.18 % off instead of -0.03 %: the data were made at the truth's dt). Figures measured with
    adaptive, the default until session 20; unstabilized the bounds differ (not re-measured)."""
    from otmjax.calibrate import _steps_needed
    from otmjax.sweep import time_step

    scene, true, data = _diffusion_column()
    start = true.replace(k=1e-1)
    fit = calibrate(scene, start, data, fit=("k",), steps=10, method="levenberg-marquardt",
                    bounds={"k": (1e-3, 1e-1)})
    dts = fit.info["dt_history"]
    assert len(dts) == len(fit.loss_history) == len(fit.param_history["k"]) >= 3  # every accepted iterate
    bound = time_step(scene, [start], {})
    t_end = fit.info["t_end"]  # the start at its bound, in simulate's step count (round-off: host power iteration)
    assert dts[0] == pytest.approx(t_end / math.ceil(t_end / bound - 1e-9), rel=1e-12)
    assert dts[-1] > 5 * dts[0] and fit.info["compilations"] == 1
    needed = _steps_needed(scene, true, {"t_end": fit.info["t_end"]}, 0.8)  # steps at 0.8 × a run's bound
    for k, dt in zip(fit.param_history["k"], dts):  # no accepted run above its own bound
        assert round(fit.info["t_end"] / dt) >= needed(true.replace(k=float(k)))
    assert np.all(np.diff(fit.loss_history) < 0)  # accepted = lowered the loss
    # the bar: 1 % from 10× off in ≤ 10 iterations (measured with adaptive: -0.025 % after 8)
    assert float(fit.params.k) == pytest.approx(1e-2, rel=0.01) and fit.info["steps_run"] <= 10


@pytest.mark.slow  # 35 s: two compilations
def test_a_trial_point_asking_for_more_steps_than_compiled_is_taken_again_with_them():
    """From 10× below the truth (k = 3e-2 m/s) without an upper bound: the program holds the start's 149
    steps (CFL-bound dt), the truth needs 459 (its diffusion bound; at k = 1e-2 unstabilized, the default, it
    needs 153, which the start's program holds: only adaptive's α-Laplacian made it 209). The trial point
    that asks for more is taken again, from the same solver state, in a program compiled for it (before:
    every run at the start's dt, above the truth's bound). No accepted run is above its own bound, and k is
    found as from above."""
    from otmjax.calibrate import _steps_needed

    scene, true, data = _diffusion_column(k=3e-2)
    fit = calibrate(scene, true.replace(k=3e-3), data, fit=("k",), steps=10, method="levenberg-marquardt")
    assert fit.info["compilations"] >= 2
    needed = _steps_needed(scene, true, {"t_end": fit.info["t_end"]}, 0.8)
    for k, dt in zip(fit.param_history["k"], fit.info["dt_history"]):
        assert round(fit.info["t_end"] / dt) >= needed(true.replace(k=float(k)))
    assert float(fit.params.k) == pytest.approx(3e-2, rel=0.01) and fit.report is None  # the bar, 1 %


@pytest.mark.slow  # 58 s cold (16 s warm): two programs (forward, reverse) and the differences' run
def test_forward_and_reverse_jacobians_agree_with_central_differences():
    """The least-squares Jacobian J (residuals × fields) by forward mode (one run carrying a tangent per
    field) and by reverse mode (a backward pass per residual, checkpointed) against central differences of
    the residuals (step 1e-4 in θ: truncation ~1e-8 relative, round-off ~1e-10), for two fields, k (log) and
    the load (linear), on 4 data times of one probe at a fixed dt."""
    from test_calibrate import DT, SCENE, TRUE

    from otmjax import leastsquares
    from otmjax.calibrate import run_setup
    from otmjax.sweep import traced_run

    jax.config.update("jax_enable_x64", True)
    t = np.array([0.03, 0.06, 0.1, 0.15])
    res = traced_run(SCENE, TRUE, t_end=0.15, dt=DT)
    observed = {"z=1": jnp.asarray(np.interp(t, np.asarray(res.times), np.asarray(res.probes["z=1"]["pw"])) * 1.1)}
    start = TRUE.replace(k=2e-3)
    kwargs, coords = run_setup(SCENE, start, ("k", "load"), {"z=1": t}, {"dt": DT}, None, None)
    sigma = {"z=1": 3.0}
    theta = coords.project(coords.start)
    jacobians = {}
    for jac in ("fwd", "bwd"):
        init, step, _, _ = leastsquares.programs(SCENE, start, coords, ("z=1",), {"z=1": t}, sigma, kwargs,
                                                 "levenberg-marquardt", 1e-8, 1e-8, jac=jac)
        _, state, _, _ = step(theta, init(theta, observed), observed)
        jacobians[jac] = np.asarray(state.f_info.jac.as_matrix())

    @jax.jit
    def residuals(th):
        run = traced_run(SCENE, coords.params(start, th), **kwargs)
        return (jnp.interp(t, run.times, run.probes["z=1"]["pw"]) - observed["z=1"]) / 3.0

    h = 1e-4
    fd = np.column_stack([(residuals(theta + h * e) - residuals(theta - h * e)) / (2 * h) for e in np.eye(2)])
    scale = np.max(np.abs(fd))
    assert np.max(np.abs(jacobians["fwd"] - jacobians["bwd"])) < 1e-10 * scale
    assert np.max(np.abs(jacobians["fwd"] - fd)) < 1e-6 * scale


@pytest.mark.slow  # 120 s: 20 fits reusing one compiled solve and Jacobian
def test_the_95_percent_interval_of_k_covers_the_truth_in_85_to_100_percent_of_noise_realizations(column):
    """Synthetic data with Gaussian noise σ = 1 % of the load, given to the fit: over 20 realizations the
    95 % interval of k holds the true k in 85-100 % of them (the issue's bar; the binomial spread of 20
    draws at 95 % is ±5 %), and the intervals' mean half-width matches the spread of the estimates
    (within 35 %: the sample standard deviation of 20 draws is itself uncertain by ~16 %)."""
    scene, true, data = column
    rng = np.random.default_rng(11)
    sigma = 0.01 * float(true.load)
    hits, estimates, widths = 0, [], []
    for _ in range(20):
        noisy = {n: (t, v + sigma * rng.standard_normal(v.shape)) for n, (t, v) in data.items()}
        fit = calibrate(scene, true.replace(k=true.k / 3), noisy, fit=("k",), steps=30, method="levenberg-marquardt",
                        noise={n: sigma for n in data}, tol=1e-6)
        lo, hi = fit.confidence.intervals["k"]
        hits += lo <= float(true.k) <= hi
        estimates.append(float(fit.params.k))
        widths.append(fit.confidence.standard_errors["k"])
    assert 17 <= hits <= 20, hits
    assert np.mean(widths) == pytest.approx(np.std(estimates, ddof=1), rel=0.35)


def _small_column():
    """A column and data that name its probes: enough for input checks, which refuse before any compute."""
    from otmjax import scenes

    scene, true = scenes.get("terzaghi", height=1.0, spacing=0.5, probe_depths=(0.5, 1.0))
    return scene, true, {name: (np.array([0.05, 0.1]), np.array([1.0, 2.0])) for name, _ in scene.probes}


def test_a_bad_method_or_noise_is_refused():
    scene, true, data = _small_column()
    with pytest.raises(ValueError, match="valid methods are"):
        calibrate(scene, true, data, fit=("k",), method="newton")
    with pytest.raises(ValueError, match="noise names series"):
        calibrate(scene, true, data, fit=("k",), method="gauss-newton", noise={"z=9": 1.0})
    with pytest.raises(ValueError, match="give one for every series"):
        calibrate(scene, true, data, fit=("k",), method="gauss-newton", noise={"z=1": 1.0})
    with pytest.raises(ValueError, match="must be a standard deviation > 0"):
        calibrate(scene, true, data, fit=("k",), method="gauss-newton", noise=dict.fromkeys(data, -1.0))
    with pytest.raises(ValueError, match="steps = -1 must be an integer"):
        calibrate(scene, true, data, fit=("k",), method="levenberg-marquardt", steps=-1)


@pytest.mark.slow  # 15 s
def test_an_optimum_past_a_bound_is_reported_at_the_bound(column):
    """The truth (k = 1e-3) above the upper bound 5e-4: the solver's θ may step past it (the runs read the
    projected θ, so the loss there is the bound's), but what is reported is what was run: k at the bound,
    every accepted iterate inside (found in review: the host-driven loop reported the raw θ, k = 5.08e-4)."""
    from test_calibrate import DT

    scene, true, data = column
    fit = calibrate(scene, true.replace(k=1e-4), data, fit=("k",), steps=10, method="levenberg-marquardt",
                    bounds={"k": (1e-5, 5e-4)}, sim_kwargs={"dt": DT})
    assert float(fit.params.k) == pytest.approx(5e-4, rel=1e-12)
    assert np.all(fit.param_history["k"] <= 5e-4 * (1 + 1e-12))


@pytest.mark.slow  # 50 s: the CLI's fit from a CSV with the least-squares report
def test_the_cli_prints_and_writes_the_intervals(column, tmp_path, capsys):
    _scene, true, data = column
    times = data["z=1"][0]
    lines = ["t," + ",".join(data)] + [",".join([repr(float(t))] + [repr(float(data[n][1][i])) for n in data])
                                       for i, t in enumerate(times)]
    (tmp_path / "d.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "fit.json"
    from test_calibrate import DT, OPTIONS

    sets = [f"--set={k}={v}" for k, v in (("height", OPTIONS["height"]), ("width", OPTIONS["width"]),
                                           ("spacing", OPTIONS["spacing"]), ("Kw", float(true.Kw)))]
    code = cli.main(["calibrate", "terzaghi", *sets, "--set=probe_depths=(0.5, 1.0, 2.0)", "--data",
                     str(tmp_path / "d.csv"), "--fit", "k", "--start", f"k={float(true.k) / 5}", "--method",
                     "levenberg-marquardt", "--steps", "12", "--dt", repr(DT), "--out", str(out)])
    text = capsys.readouterr().out
    assert code in (0, 1) and "95 % interval" in text
    summary = json.loads(out.read_text())
    assert summary["method"] == "levenberg-marquardt" and "k" in summary["confidence"]["intervals"]


@pytest.mark.slow  # 110 s: 32 LM steps through 3,484-step runs and their three tangents
def test_levenberg_marquardt_recovers_three_layers_k_and_names_the_worst_determined():
    """Three 1 m layers (k 1e-4 / 3e-4 / 1e-3 m/s top down) on a drained-top column, pw at six depths and
    the settlement of a run at the true values; each k from 3× off (two in the wrong direction). Each to
    1 % (measured: 1e-12 after 32 steps; after 15 the bottom layer's k was still 69 % off), and the
    identifiability report names the bottom layer as the worst determined (it drains through the two
    above: JᵀJ eigenvalue ratio 2.4e4, its eigenvector 1.00·log k@c)."""
    import otmjax
    from otmjax import scenes

    jax.config.update("jax_enable_x64", True)
    depths = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    scene, params = scenes.get("terzaghi", height=3.0, layers=(("a", 1.0), ("b", 1.0), ("c", 1.0)),
                               probe_depths=(0.0,) + depths, width=0.5, spacing=0.25)
    true = params.replace(**{"k@a": 1e-4, "k@b": 3e-4, "k@c": 1e-3})
    res = otmjax.simulate(scene, true, t_end=1.5, stabilization="none")
    t = np.linspace(0.05, 1.5, 30)
    data = {f"z={z:g}": (t, np.interp(t, res.times, res.probes[f"z={z:g}"]["pw"])) for z in depths}
    data["z=0:settlement"] = (t, np.interp(t, res.times, -res.probes["z=0"]["u"][:, 1]))
    start = true.replace(**{"k@a": 3e-4, "k@b": 1e-4, "k@c": 3e-4})
    fit = calibrate(scene, start, data, fit=("k@a", "k@b", "k@c"), steps=40, method="levenberg-marquardt",
                    sim_kwargs={"stabilization": "none"})
    for name in ("k@a", "k@b", "k@c"):
        assert float(fit.params.get(name)) == pytest.approx(float(true.get(name)), rel=0.01), name
    worst = np.abs(fit.confidence.eigenvectors[:, 0])
    assert int(np.argmax(worst)) == 2 and worst[2] > 0.9


def test_auto_takes_the_cheaper_mode_by_the_measured_cost_of_a_backward_pass():
    """``gradient="auto"``: p tangents against REVERSE_COST × n backward passes. Measured on a 16-layer column
    (benchmarks/gradient_modes.py): 16 fields and 4 residuals cost about the same either way (2.3-2.55 s per
    evaluation forward, 2.15-2.23 reverse), 16 and 1 residual 2.1-2.4 s forward against 0.60 reverse; Adam (one
    output) 16 fields 2.44 s forward against 0.78 reverse, 4 fields 0.58 against 0.80. The rule before (reverse
    once p > n) would take reverse for 5 fields and 4 residuals at ~3x the cost."""
    from otmjax.calibrate import FORWARD_FIELDS
    from otmjax.leastsquares import REVERSE_COST, forward_mode

    assert REVERSE_COST == FORWARD_FIELDS == 4
    assert forward_mode("auto", 5, 4) and forward_mode("auto", 16, 4) and not forward_mode("auto", 17, 4)
    assert forward_mode("auto", 4, 1) and not forward_mode("auto", 5, 1)  # Adam: a loss is one output
    assert forward_mode("forward", 100, 1) and not forward_mode("reverse", 1, 100)


@pytest.mark.slow  # 81 s on 2 cores (shared): a field per row of points (8 layers), 8 tangents per run
def test_a_k_for_every_row_of_points_is_recovered_by_levenberg_marquardt():
    """A per-point k profile: a 2 m column at 0.25 m cut into 8 layers, one per row of points, k_i = 1e-3
    (1 + 0.5 sin i) m/s; pw at each row's depth at 10 times (80 residuals: ``auto`` takes the forward
    Jacobian, 8 tangents); every k from 2e-3 m/s (up to 3x off). Each to 0.1 % (a twin experiment: the truth
    is the reference; measured on the 16-row version of benchmarks/gradient_modes.py: 9e-6 after 20
    steps, while Adam with its reverse-mode gradient was 57 % off at the bottom after 120)."""
    import otmjax
    from otmjax import scenes

    jax.config.update("jax_enable_x64", True)
    depths = tuple(0.125 + 0.25 * i for i in range(8))
    names = tuple(f"k@L{i}" for i in range(8))
    scene, params = scenes.get("terzaghi", height=2.0, layers=tuple((f"L{i}", 0.25) for i in range(8)),
                               probe_depths=depths, width=0.5, spacing=0.25)
    k_true = 1e-3 * (1 + 0.5 * np.sin(np.arange(8)))
    true = params.replace(**dict(zip(names, k_true)))
    res = otmjax.simulate(scene, true, t_end=0.5, stabilization="none")
    t = np.linspace(0.05, 0.5, 10)
    data = {f"z={z:g}": (t, np.interp(t, res.times, res.probes[f"z={z:g}"]["pw"])) for z in depths}
    fit = calibrate(scene, true.replace(**{n: 2e-3 for n in names}), data, fit=names, steps=30,
                    method="levenberg-marquardt", bounds={n: (1e-4, 4e-3) for n in names},
                    sim_kwargs={"stabilization": "none"})
    assert fit.info["gradient"] == "forward"
    got = np.array([float(fit.params.get(n)) for n in names])
    np.testing.assert_allclose(got, k_true, rtol=1e-3)


def test_a_fit_with_its_confidence_is_written_to_hdf5_and_json(tmp_path):
    import h5py

    from otmjax.calibrate import CalibrationResult

    coords = _Coordinates.build(Params(k=2e-4, tau0=0.5), ("k", "tau0"), None, None)
    theta = np.log([2e-4, 0.5])
    jac = np.array([[1.0, 0.2], [0.3, 1.0], [0.5, 0.5]])
    conf = confidence(coords, theta, np.array([0.01, -0.02, 0.01]), jac, noise_given=False)
    fitted = Params(k=2e-4, tau0=0.5)
    result = CalibrationResult(fitted, np.array([1.0, 1e-3]), np.array([0.1]), {"k": np.array([1e-3, 2e-4]),
                               "tau0": np.array([0.25, 0.5])}, {"z=1": np.array([1.0, 2.0])}, {}, ("k", "tau0"), None,
                               {"method": "levenberg-marquardt"}, conf)
    result.write_h5(tmp_path / "fit.h5", start=Params(k=1e-3, tau0=0.25))
    with h5py.File(tmp_path / "fit.h5") as f:
        assert f.attrs["method"] == "levenberg-marquardt" and list(f.attrs["fit"]) == ["k", "tau0"]
        assert f["fitted/k"][()] == 2e-4 and f["start/tau0"][()] == 0.25
        np.testing.assert_array_equal(f["confidence/covariance"][()], conf.covariance)
        np.testing.assert_allclose(f["confidence/intervals/k"][()], conf.intervals["k"], rtol=1e-15)
        assert f["confidence"].attrs["dof"] == 1 and "worst-determined" in f["confidence"].attrs["report"]
    text = json.dumps(result.summary(Params(k=1e-3, tau0=0.25)))  # plain values only
    back = json.loads(text)
    assert back["confidence"]["standard_errors"]["k"] == pytest.approx(conf.standard_errors["k"], rel=1e-15)
    assert back["start"] == {"k": 1e-3, "tau0": 0.25}


def test_the_huber_residuals_square_to_the_huber_loss():
    from otmjax.leastsquares import HUBER, huber

    r = np.array([-5.0, -HUBER, -0.3, 0.0, 0.7, HUBER, 2.0, 40.0])
    rho = np.where(np.abs(r) <= HUBER, 0.5 * r**2, HUBER * (np.abs(r) - 0.5 * HUBER))  # Huber (1964)
    np.testing.assert_allclose(np.asarray(huber(r)) ** 2, 2 * rho, rtol=1e-14, atol=1e-15)
    slope = jax.vmap(jax.grad(lambda x: huber(x)))(jnp.array([HUBER - 1e-7, HUBER + 1e-7]))
    np.testing.assert_allclose(slope, 1.0, atol=1e-6)  # C¹ at the threshold
    SCENE, TRUE, data = _small_column()
    with pytest.raises(ValueError, match="needs the noise levels"):
        calibrate(SCENE, TRUE, data, fit=("k",), method="levenberg-marquardt", robust="huber")
    with pytest.raises(ValueError, match="apply to the least-squares methods"):
        calibrate(SCENE, TRUE, data, fit=("k",), noise=dict.fromkeys(data, 1.0))


@pytest.mark.slow  # 95 s: a least-squares and a Huber fit
def test_huber_keeps_k_where_outliers_bias_least_squares(column):
    """Noise σ = 1 % of the load and 8 spikes of 30 σ in one series: least squares is pulled 6.1 % off with
    an interval that excludes the truth; Huber stays within 0.5 % (measured 0.15 %) and its interval holds
    the truth."""
    scene, true, data = column
    rng = np.random.default_rng(5)
    sigma = 0.01 * float(true.load)
    noisy = {n: (t, v + sigma * rng.standard_normal(v.shape)) for n, (t, v) in data.items()}
    t, v = noisy["z=1"]
    v = v.copy()
    v[rng.choice(len(v), 8, replace=False)] += 30 * sigma
    noisy["z=1"] = (t, v)
    fits = {robust: calibrate(scene, true.replace(k=true.k / 3), noisy, fit=("k",), steps=30,
                              method="levenberg-marquardt", noise=dict.fromkeys(data, sigma), tol=1e-6, robust=robust)
            for robust in (None, "huber")}
    k = float(true.k)
    assert abs(float(fits[None].params.k) / k - 1) > 0.03
    assert float(fits["huber"].params.k) == pytest.approx(k, rel=0.005)
    lo, hi = fits["huber"].confidence.intervals["k"]
    assert lo <= k <= hi
