"""Least squares for ``calibrate`` (issue 20): Levenberg–Marquardt or Gauss–Newton from ``optimistix`` (the
equinox authors' solvers, made for this) on the weighted residual vector of the data series, and the
linearized confidence at the optimum: covariance, standard errors, intervals, correlations and which
combination of the fitted fields the data determine poorly.

The residual of series s at its data times is r_s = √w_s (predicted − observed) / σ_s, with σ_s the
noise level the user gives (``noise``), else the series' scale × √n_s, so that Σ r² is ``probe_loss``.
The Jacobian is forward mode (one tangent per fitted field: the fitted fields are few). Coordinates are
``calibrate``'s: log(value) for positive fields, value / |start| for the others.
"""

from __future__ import annotations

import hashlib
import math
import statistics

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

METHODS = {"levenberg-marquardt": optx.LevenbergMarquardt, "gauss-newton": optx.GaussNewton}


class Confidence(eqx.Module):
    """The linearized uncertainty of a least-squares fit at its optimum.

    ``covariance (p, p)``: of the optimizer coordinates θ (log values for log-space fields),
    s² (JᵀJ)⁻¹ with s² = Σ r² / (n − p) when the noise is estimated, (JᵀJ)⁻¹ when it is given;
    ``standard_errors[name]``: in the field's units (for a log-space field value × σ_θ, the delta method);
    ``intervals[name] = (low, high)`` at ``level`` (normal quantile; in θ, so a log-space field's interval
    is value × exp(± z σ_θ)); ``correlation (p, p)``; ``eigenvalues`` / ``eigenvectors`` of JᵀJ (ascending:
    the first column is the combination of the θ the data determine worst; a field in a direction whose
    eigenvalue is zero to round-off gets σ = ∞ and an unbounded interval, not the pseudo-inverse's ± 0);
    ``residual_variance`` s² and
    ``dof`` n − p; ``report``: the same in words.
    """

    names: tuple = eqx.field(static=True)
    values: np.ndarray
    covariance: np.ndarray
    standard_errors: dict
    intervals: dict
    correlation: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    residual_variance: float
    dof: int
    level: float
    report: str = eqx.field(static=True)


def confidence(coords, theta, r, jac, noise_given: bool, level: float = 0.95) -> Confidence:
    """``Confidence`` from the residuals ``r (n,)`` and their Jacobian ``jac (n, p)`` at ``theta``."""
    theta, r, jac = np.asarray(theta, float), np.asarray(r, float), np.asarray(jac, float)
    n, p = jac.shape
    dof = n - p
    s2 = float(r @ r) / max(dof, 1)
    jtj = jac.T @ jac
    eigenvalues, eigenvectors = np.linalg.eigh(jtj)
    cov = np.linalg.pinv(jtj) * (1.0 if noise_given else s2)
    # a direction the data do not inform (an eigenvalue at round-off of the largest) has no finite variance:
    # the pseudo-inverse would report it as known exactly (± 0); each field it involves gets σ = ∞
    null = eigenvalues <= 1e-12 * max(float(eigenvalues[-1]), 1e-300)
    undetermined = np.any(np.abs(eigenvectors[:, null]) > 1e-6, axis=1) if np.any(null) else np.zeros(p, bool)
    cov[undetermined, :] = cov[:, undetermined] = np.inf
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore"):
        corr = cov / np.outer(sd, sd) if np.all(sd > 0) else np.full((p, p), np.nan)
    corr[undetermined, :] = corr[:, undetermined] = np.nan
    z = statistics.NormalDist().inv_cdf(0.5 + level / 2)
    names = coords.names
    values = np.array([float(coords.value(jnp.asarray(theta), j)) for j in range(p)])
    errors, intervals = {}, {}
    for j, name in enumerate(names):
        if undetermined[j]:
            errors[name] = math.inf
            intervals[name] = (0.0 if coords.log[j] else -math.inf, math.inf)
        elif coords.log[j]:
            errors[name] = values[j] * sd[j]
            intervals[name] = (values[j] * math.exp(-z * sd[j]), values[j] * math.exp(z * sd[j]))
        else:
            errors[name] = coords.scale[j] * sd[j]
            intervals[name] = (values[j] - z * errors[name], values[j] + z * errors[name])
    lines = [f"{name} = {values[j]:.6g}: not determined by these data (no finite interval)" if undetermined[j] else
             f"{name} = {values[j]:.6g} ± {errors[name]:.3g} (1σ), {100 * level:g} % interval "
             f"[{intervals[name][0]:.6g}, {intervals[name][1]:.6g}]" for j, name in enumerate(names)]
    for i in range(p):
        for j in range(i + 1, p):
            lines.append(f"correlation({names[i]}, {names[j]}) = {corr[i, j]:+.3f}")
    worst = eigenvectors[:, 0]
    combo = " ".join(f"{c:+.2f}·{'log ' if coords.log[j] else ''}{names[j]}" for j, c in enumerate(worst))
    ratio = eigenvalues[-1] / eigenvalues[0] if eigenvalues[0] > 0 else math.inf
    lines.append(f"JᵀJ eigenvalues {', '.join(f'{e:.3g}' for e in eigenvalues)} (ratio {ratio:.3g}); the "
                 f"worst-determined combination is {combo}" + (": not identifiable from these data" if ratio > 1e8
                                                              else ""))
    lines.append(f"residual variance {s2:.4g} on {dof} degrees of freedom" + (
        " (noise given: ≈ 1 when the model and the noise levels fit)" if noise_given else " (noise estimated from it)"))
    return Confidence(tuple(names), values, cov, errors, intervals, corr, eigenvalues, eigenvectors, s2, dof,
                      level, "\n".join(lines))


def _key(*parts) -> str:
    digest = hashlib.sha256()
    for part in parts:
        digest.update(part.tobytes() if isinstance(part, np.ndarray) else repr(part).encode())
    return digest.hexdigest()


_PROGRAMS: dict = {}  # compiled solve and Jacobian programs, by problem: repeated fits (noise studies) reuse them


HUBER = 1.345  # the Huber threshold in noise standard deviations (95 % efficiency for Gaussian noise)


def huber(r, c: float = HUBER):
    """Residuals whose squares sum to the Huber loss 2ρ(r): r where |r| ≤ c, sign(r) √(2c|r| − c²) beyond
    (continuous with its derivative at ±c), so a least-squares solver minimizes the robust loss."""
    a = jnp.abs(r)
    return jnp.where(a <= c, r, jnp.sign(r) * jnp.sqrt(jnp.maximum(2 * c * a - c * c, 0.0)))


def programs(scene, params, coords, names, t_data, sigma, kwargs, method, rtol, atol, steps, robust=None):
    """(solve(θ0, observed) -> (θ, steps, converged), residuals_and_jacobian(θ, observed) -> (r, J, predicted,
    status)), jitted once per problem (``params`` the values of the fields not fitted, static for the run:
    γ sizes the neighbour table): the start and the data values are arguments."""
    from .calibrate import interpolate_history, series
    from .scene import fingerprint
    from .sweep import traced_run

    key = _key(fingerprint(scene), scene.t_end, sorted(params.as_dict().items()), coords.names, coords.log, coords.scale, np.asarray(coords.low),
               np.asarray(coords.high), names, *(np.asarray(t_data[n]) for n in names), tuple(sigma[n] for n in names),
               sorted(kwargs.items()), method, rtol, atol, steps, robust)
    if key in _PROGRAMS:
        return _PROGRAMS[key]

    def residuals(theta, observed):
        res = traced_run(scene, coords.params(params, coords.project(theta)), **kwargs)
        predicted = {n: interpolate_history(res.times, series(res, n), t_data[n]) for n in names}
        r = jnp.concatenate([(predicted[n] - observed[n]) / sigma[n] for n in names])
        return (huber(r) if robust == "huber" else r), (predicted, res.final.status)

    @jax.jit
    def solve(theta0, observed):
        solver = METHODS[method](rtol=rtol, atol=atol)
        sol = optx.least_squares(residuals, solver, theta0, args=observed, has_aux=True,
                                 max_steps=steps, throw=False)
        return coords.project(sol.value), sol.stats["num_steps"], sol.result == optx.RESULTS.successful

    @jax.jit
    def residuals_and_jacobian(theta, observed):
        def with_r(t):
            r, (predicted, status) = residuals(t, observed)
            return r, (r, predicted, status)

        jac, (r, predicted, status) = jax.jacfwd(with_r, has_aux=True)(theta)
        return r, jac, predicted, status

    _PROGRAMS[key] = (solve, residuals_and_jacobian)
    return _PROGRAMS[key]


def check(method, noise, names, robust=None) -> None:
    """The method, the noise levels and the robust loss, before any compute."""
    if method != "adam" and method not in METHODS:
        raise ValueError(f"method = {method!r}: valid methods are ['adam', {', '.join(map(repr, METHODS))}]")
    if method == "adam" and (noise or robust):
        raise ValueError("noise and robust apply to the least-squares methods (method='levenberg-marquardt' or "
                         "'gauss-newton'); Adam minimizes `loss`")
    if robust not in (None, "huber"):
        raise ValueError(f"robust = {robust!r}: None (least squares) or 'huber'")
    noise = dict(noise or {})
    if robust and not noise:
        raise ValueError("robust='huber' needs the noise levels (noise={series: σ}): its threshold is "
                         f"{HUBER} σ")
    unknown = sorted(set(noise) - set(names))
    if unknown:
        raise ValueError(f"noise names series {unknown} that are not in data (its series: {sorted(names)})")
    if noise and set(noise) != set(names):
        raise ValueError(f"noise gives levels for {sorted(noise)}: give one for every series ({sorted(names)}) or none")
    for n, v in noise.items():
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and v > 0):
            raise ValueError(f"noise[{n!r}] = {v!r} must be a standard deviation > 0 in the series' units")


def fit(scene, params, coords, observed, t_data, kwargs, *, weights, noise, method, steps, tol, level, robust=None):
    """``calibrate``'s least-squares path: (CalibrationResult fields) with ``confidence`` at the optimum."""
    import time

    from .calibrate import CalibrationResult

    names = tuple(observed)
    noise = dict(noise or {})
    check(method, noise, names, robust)
    w = dict(weights or {})
    sigma = {}
    for n in names:
        obs = np.asarray(observed[n])
        base = float(noise[n]) if noise else max(float(np.max(np.abs(obs))), 1e-300) * math.sqrt(obs.size)
        sigma[n] = base / math.sqrt(w.get(n, 1.0))
    tol = 1e-8 if tol is None else tol
    solve, res_jac = programs(scene, params, coords, names, t_data, sigma, kwargs, method, tol, tol, steps, robust)
    start = time.perf_counter()
    theta0 = coords.project(coords.start)
    r0, _, predicted0, _ = res_jac(theta0, observed)
    theta, n_steps, ok = solve(theta0, observed)
    r, jac, predicted, status = res_jac(theta, observed)
    wall = time.perf_counter() - start
    report = None
    if int(status):
        from .checks import check_name

        report = f"the run at the optimum ({coords.describe(theta)}) failed the {check_name(status)} check"
    elif not bool(ok):
        report = f"{method} stopped after {int(n_steps)} steps without meeting its tolerance {tol:g}"
    conf = confidence(coords, theta, r, jac, bool(noise), level)
    loss = lambda r: float(jnp.sum(r**2))  # Σ r²: probe_loss without given noise
    history = {name: np.array([float(coords.value(theta0, j)), float(coords.value(theta, j))])
               for j, name in enumerate(coords.names)}
    norms = np.array([float(jnp.linalg.norm(jac.T @ r)) * 2.0])
    info = {"t_end": kwargs["t_end"], "dt": kwargs["dt"], "steps_run": int(n_steps), "best_step": 1,
            "wall_time_s": wall, "log_space": coords.log_names, "method": method, "robust": robust}
    as_np = lambda d: {k: np.asarray(v) for k, v in d.items()}
    return CalibrationResult(coords.params(params, theta), np.array([loss(r0), loss(r)]), norms, history,
                             as_np(predicted), as_np(predicted0), coords.names, report, info, conf)
