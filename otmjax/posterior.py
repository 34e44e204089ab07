"""Bayesian calibration (issue 20): posterior samples of the fitted fields by NUTS (``blackjax``, the
optional extra ``otmjax[bayes]``), the gradient of the log posterior taken through whole runs.

With Gaussian noise of known standard deviation σ_s per series (``noise``, as for least squares),

    log p(θ | data) = -½ Σ_s Σ_i ((predicted_si(θ) - observed_si) / σ_s)² + log prior(θ) + const,

in ``calibrate``'s coordinates θ (log value for positive fields, value / |start| for the others). Priors
are written on the fields' values: ``{"k": ("lognormal", median, sigma_log), "tau0": ("uniform", low,
high), "c": ("normal", mean, sd)}``; a field without one gets a prior flat in θ (for a positive field,
flat in log k: the scale-free choice), restricted to its ``bounds``. NUTS samples unbounded coordinates:
a field bounded on both sides as θ = lo + (hi - lo) sigmoid(u), on one side as lo + exp(u) (or hi - exp(u)),
with the log-Jacobian added, so no sample is ever outside its bounds. Why blackjax: NUTS and its step-
size and mass-matrix adaptation (Stan's windows) as pure JAX functions, jittable around our runs.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

PRIORS = ("uniform", "normal", "lognormal")


class Posterior(eqx.Module):
    """What ``sample_posterior`` returns.

    ``samples[name] (n,)``: the fitted field's draws in its units; ``mean``, ``sd``, ``intervals`` (central
    ``level`` interval from the draws' quantiles), ``median``; ``acceptance`` (mean NUTS acceptance
    probability), ``divergences`` (count), ``gradient_evaluations`` (leapfrog steps of NUTS over warm-up
    and sampling: each is one forward and one reverse run), ``wall_time_s``, ``step_size``; ``report``:
    the same in words.
    """

    names: tuple = eqx.field(static=True)
    samples: dict
    mean: dict
    sd: dict
    median: dict
    intervals: dict
    level: float
    acceptance: float
    divergences: int
    gradient_evaluations: int
    wall_time_s: float
    step_size: float
    report: str = eqx.field(static=True)


def check_prior(prior, fit, coords) -> dict:
    """The priors of fitted fields as ``{name: (kind, a, b)}``, refused with the field, the value and what is
    valid."""
    prior = dict(prior or {})  # its names were checked against ``fit`` before the bounds took its uniforms
    for j, name in enumerate(fit):
        if name not in prior:
            continue
        spec = prior[name]
        if not (isinstance(spec, tuple | list) and len(spec) == 3 and spec[0] in PRIORS):
            raise ValueError(f"prior[{name!r}] = {spec!r}: write (kind, a, b) with kind one of {list(PRIORS)}: "
                             "('uniform', low, high), ('normal', mean, sd), ('lognormal', median, sigma_log)")
        kind, a, b = spec[0], float(spec[1]), float(spec[2])
        if kind == "uniform" and not a < b:
            raise ValueError(f"prior[{name!r}] uniform({a:g}, {b:g}): low must be < high")
        if kind in ("normal", "lognormal") and not b > 0:
            raise ValueError(f"prior[{name!r}] {kind}: its spread {b!r} must be > 0")
        if kind == "lognormal" and not a > 0:
            raise ValueError(f"prior[{name!r}] lognormal: its median {a!r} must be > 0")
        if kind == "lognormal" and not coords.log[j]:
            raise ValueError(f"prior[{name!r}] lognormal needs a positive (log-space) field")
        prior[name] = (kind, a, b)
    return prior


def _log_prior_value(kind, a, b, x):
    """log density of the prior in the field's value x (up to a constant)."""
    if kind == "normal":
        return -0.5 * ((x - a) / b) ** 2
    if kind == "lognormal":
        return -0.5 * ((jnp.log(x) - math.log(a)) / b) ** 2 - jnp.log(x)
    return jnp.where((x >= a) & (x <= b), 0.0, -jnp.inf)


class _Unbounded(eqx.Module):
    """θ ↔ the unbounded coordinates u that NUTS samples, per field, with log|dθ/du|."""

    low: tuple = eqx.field(static=True)
    high: tuple = eqx.field(static=True)

    def theta(self, u):
        out, logjac = [], 0.0
        for j, (lo, hi) in enumerate(zip(self.low, self.high)):
            x = u[j]
            if math.isfinite(lo) and math.isfinite(hi):
                out.append(lo + (hi - lo) * jax.nn.sigmoid(x))
                logjac = logjac + math.log(hi - lo) + jax.nn.log_sigmoid(x) + jax.nn.log_sigmoid(-x)
            elif math.isfinite(lo):
                out.append(lo + jnp.exp(x))
                logjac = logjac + x
            elif math.isfinite(hi):
                out.append(hi - jnp.exp(x))
                logjac = logjac + x
            else:
                out.append(x)
        return jnp.stack(out), logjac

    def u(self, theta):
        out = []
        for j, (lo, hi) in enumerate(zip(self.low, self.high)):
            t = float(theta[j])
            if math.isfinite(lo) and math.isfinite(hi):
                f = min(max((t - lo) / (hi - lo), 1e-6), 1 - 1e-6)
                out.append(math.log(f / (1 - f)))
            elif math.isfinite(lo):
                out.append(math.log(max(t - lo, 1e-12)))
            elif math.isfinite(hi):
                out.append(math.log(max(hi - t, 1e-12)))
            else:
                out.append(t)
        return jnp.asarray(out, float)


def sample_posterior(scene, params, data: Mapping, *, fit=("k",), noise: Mapping, prior: Mapping | None = None,
                     bounds: Mapping | None = None, samples: int = 500, warmup: int = 300, seed: int = 0,
                     sim_kwargs: Mapping | None = None, level: float = 0.95, log_space=None) -> Posterior:
    """Posterior samples of the fields ``fit`` of ``params`` given the series ``data`` (as ``calibrate``).

    Arguments:
        data, fit, bounds, sim_kwargs, log_space: as ``calibrate`` (the chain starts at ``params``' values:
            start it at a least-squares fit to shorten the warm-up).
        noise: ``{series: σ}`` the data's noise standard deviation, every series (the likelihood's).
        prior: ``{name: (kind, a, b)}``, see the module docstring; flat in θ within ``bounds`` by default.
        samples, warmup: NUTS draws kept, and warm-up steps (Stan's window adaptation of the step size
            and a diagonal mass matrix). Cost: (warm-up + samples) × the mean tree size gradient
            evaluations, each a forward and a reverse run (``gradient_evaluations`` in the result).
        seed: the PRNG seed.
    """
    try:
        import blackjax
    except ImportError:
        raise ImportError("sample_posterior needs blackjax: pip install 'otmjax[bayes]' (or pip install blackjax)") from None
    from . import kernels, leastsquares
    from .calibrate import _check_data, _check_fit, _Coordinates, interpolate_history, run_setup, series
    from .stabilization import refuse_unused_tau0
    from .sweep import traced_run

    fit = (fit,) if isinstance(fit, str) else tuple(fit)
    _check_fit(fit, scene)
    refuse_unused_tau0(fit, scene, sim_kwargs, "fit")
    observed, t_data = _check_data(scene, data)
    names = tuple(observed)
    if not noise:
        raise ValueError("sample_posterior needs noise={series: σ} for every series: the likelihood's standard deviations")
    leastsquares.check("levenberg-marquardt", noise, names)
    for n_, v in (("samples", samples), ("warmup", warmup)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if n_ == "samples" else 0):
            raise ValueError(f"{n_} = {v!r} must be an integer ≥ {1 if n_ == 'samples' else 0}")
    if not 0 < level < 1:
        raise ValueError(f"level = {level!r} must be in (0, 1)")
    unknown = sorted(set(prior or {}) - set(fit))
    if unknown:
        raise ValueError(f"prior given for {unknown}, which are not fitted (fit = {list(fit)})")
    bounds = dict(bounds or {})
    for name, spec in dict(prior or {}).items():  # a uniform prior bounds its field (samples stay inside)
        if isinstance(spec, tuple | list) and len(spec) == 3 and spec[0] == "uniform" and name not in bounds:
            bounds[name] = (spec[1], spec[2])
    prior = check_prior(prior, fit, _Coordinates.build(params, fit, log_space, bounds))  # before run_setup's dt
    kwargs, coords = run_setup(scene, params, fit, t_data, sim_kwargs, log_space, bounds)
    sigma = {n: float(noise[n]) for n in names}
    to_theta = _Unbounded(tuple(float(x) for x in np.asarray(coords.low)), tuple(float(x) for x in np.asarray(coords.high)))

    def log_posterior(u):
        theta, logjac = to_theta.theta(u)
        res = traced_run(scene, coords.params(params, theta), **kwargs)
        misfit = sum(jnp.sum(((interpolate_history(res.times, series(res, n), t_data[n]) - observed[n]) / sigma[n]) ** 2)
                     for n in names)
        lp = -0.5 * misfit + logjac
        for j, name in enumerate(fit):
            if name in prior:
                x = coords.value(theta, j)
                lp = lp + _log_prior_value(*prior[name], x) + (theta[j] if coords.log[j] else 0.0)  # dx/dθ
        return jnp.where(res.final.status == 0, lp, -jnp.inf)

    @functools.partial(jax.jit, compiler_options=kernels.compiler_options())
    def run(key, u0):
        k_warm, k_draw = jax.random.split(key)
        adapt = blackjax.window_adaptation(blackjax.nuts, log_posterior)
        (state, tuned), warm_info = adapt.run(k_warm, u0, num_steps=warmup)
        kernel = blackjax.nuts(log_posterior, **tuned).step

        def one(state, key):
            state, info = kernel(key, state)
            return state, (state.position, info.acceptance_rate, info.is_divergent, info.num_integration_steps)

        _, draws = jax.lax.scan(one, state, jax.random.split(k_draw, samples))
        return draws, tuned["step_size"], jnp.sum(warm_info.info.num_integration_steps)

    start = time.perf_counter()
    (u, accept, divergent, n_int), step_size, warm_steps = jax.block_until_ready(
        run(jax.random.PRNGKey(seed), to_theta.u(coords.start)))
    wall = time.perf_counter() - start
    theta = jax.vmap(lambda row: to_theta.theta(row)[0])(jnp.asarray(u)).T  # (p, samples)
    draws = {name: np.asarray(coords.value(theta, j)) for j, name in enumerate(fit)}
    q = (0.5 - level / 2, 0.5 + level / 2)
    stats = {name: (float(np.mean(x)), float(np.std(x, ddof=1)) if x.size > 1 else 0.0, float(np.median(x)),
                    tuple(float(v) for v in np.quantile(x, q))) for name, x in draws.items()}
    evaluations = int(warm_steps) + int(np.sum(n_int))
    lines = [f"{name} = {m:.6g} ± {s:.3g} (posterior mean ± sd), median {med:.6g}, {100 * level:g} % interval "
             f"[{iv[0]:.6g}, {iv[1]:.6g}]" for name, (m, s, med, iv) in stats.items()]
    lines.append(f"NUTS: {samples} draws after {warmup} warm-up steps, mean acceptance {float(np.mean(accept)):.2f}, "
                 f"{int(np.sum(divergent))} divergent, {evaluations} gradient evaluations in {wall:.1f} s "
                 f"({1e3 * wall / max(evaluations, 1):.1f} ms each, compilation included)")
    return Posterior(fit, draws, {k: v[0] for k, v in stats.items()}, {k: v[1] for k, v in stats.items()},
                     {k: v[2] for k, v in stats.items()}, {k: v[3] for k, v in stats.items()}, level,
                     float(np.mean(accept)), int(np.sum(divergent)), evaluations, wall, float(step_size),
                     "\n".join(lines))
