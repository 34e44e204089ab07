"""Bayesian calibration (issue 20): NUTS posterior of k through whole runs against the linearized
least-squares interval where the model is near-linear, the bounded-coordinate transform against finite
differences, and bad input refused before any compute."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from otmjax.posterior import _Unbounded, sample_posterior

pytest.importorskip("blackjax")


def test_the_bounded_transform_stays_inside_and_its_log_jacobian_is_the_derivative():
    # Reference: central differences of θ(u) (h = 1e-6: error ~1e-12 on these O(1) slopes), for a field
    # bounded on both sides, on one side each way, and not at all; θ(u(θ)) = θ to round-off.
    t = _Unbounded((-2.0, 1.0, -np.inf, -np.inf), (3.0, np.inf, 0.5, np.inf))
    u = jnp.asarray([0.3, -1.2, 0.7, 2.0])
    theta, logjac = t.theta(u)
    assert -2 < float(theta[0]) < 3 and float(theta[1]) > 1 and float(theta[2]) < 0.5
    np.testing.assert_allclose(np.asarray(t.theta(t.u(theta))[0]), np.asarray(theta), rtol=1e-12, atol=1e-12)
    h = 1e-6
    slopes = [(float(t.theta(u.at[j].add(h))[0][j]) - float(t.theta(u.at[j].add(-h))[0][j])) / (2 * h) for j in range(4)]
    assert float(logjac) == pytest.approx(float(np.sum(np.log(np.abs(slopes)))), abs=1e-8)


def test_bad_priors_and_settings_are_refused_before_any_run():
    from otmjax import scenes

    scene, params = scenes.get("terzaghi", height=1.0, spacing=0.5, probe_depths=(0.5,))
    data = {"z=0.5": (np.array([0.01, 0.02]), np.array([1.0, 2.0]))}
    noise = {"z=0.5": 0.1}
    cases = [
        ({"noise": None}, "needs noise"),
        ({"noise": noise, "prior": {"E": ("normal", 1e7, 1e6)}}, r"prior given for \['E'\]"),
        ({"noise": noise, "prior": {"k": ("beta", 1, 2)}}, "kind one of"),
        ({"noise": noise, "prior": {"k": ("lognormal", -1.0, 0.5)}}, "median -1.0 must be > 0"),
        ({"noise": noise, "prior": {"k": ("uniform", 2e-5, 1e-5)}}, "low must be < high"),
        ({"noise": noise, "samples": 0}, "samples = 0 must be an integer"),
        ({"noise": noise, "level": 1.5}, "level = 1.5"),
        ({"noise": {"z=9": 0.1}}, "not in data"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message):
            sample_posterior(scene, params, data, fit=("k",), **kwargs)


@pytest.fixture(scope="module")
def noisy_column():
    from test_calibrate import DT, SCENE, T_END, TRUE

    from otmjax.sweep import traced_run

    res = jax.jit(lambda k: traced_run(SCENE, TRUE.replace(k=k), t_end=T_END, dt=DT))(TRUE.k)
    sigma = 0.01 * float(TRUE.load)
    rng = np.random.default_rng(5)
    data = {n: (np.asarray(res.times), np.asarray(r["pw"]) + sigma * rng.standard_normal(res.times.shape))
            for n, r in res.probes.items()}
    return SCENE, TRUE, data, {n: sigma for n in data}


@pytest.mark.slow  # ~130 s: the least-squares fit (40 s) and 600 NUTS steps through 150-step runs (90 s)
def test_the_posterior_agrees_with_the_linearized_interval_where_the_model_is_near_linear(noisy_column):
    # 447 data of noise 1 % of the load: the posterior of log k is narrow (σ ≈ 0.0095), over which pw is
    # linear in log k, so the Laplace approximation (the LM covariance) is the posterior. Measured: the
    # posterior's sd of k 0.984 × the LM standard error, its mean 0.06 standard errors from the LM
    # optimum; the bar: within 20 %. NUTS itself: acceptance ≈ 0.9, no divergence.
    from otmjax.calibrate import calibrate

    scene, true, data, noise = noisy_column
    fit = calibrate(scene, true.replace(k=true.k / 3), data, fit=("k",), steps=30, method="levenberg-marquardt",
                    noise=noise, tol=1e-8)
    post = sample_posterior(scene, fit.params, data, fit=("k",), noise=noise, samples=400, warmup=200)
    se = fit.confidence.standard_errors["k"]
    assert post.sd["k"] == pytest.approx(se, rel=0.2)
    assert abs(post.mean["k"] - float(fit.params.k)) < 0.2 * se
    assert post.divergences == 0 and post.acceptance > 0.6
    lo, hi = post.intervals["k"]
    assert lo < float(true.k) < hi
