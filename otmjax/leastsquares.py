"""Least squares for ``calibrate`` (issue 20): Levenberg–Marquardt or Gauss–Newton from ``optimistix`` (the
equinox authors' solvers, made for this) on the weighted residual vector of the data series, and the
linearized confidence at the optimum: covariance, standard errors, intervals, correlations and which
combination of the fitted fields the data determine poorly.

The residual of series s at its data times is r_s = √w_s (predicted − observed) / σ_s, with σ_s the
noise level the user gives (``noise``), else the series' scale × √n_s, so that Σ r² is ``probe_loss``.
Coordinates are ``calibrate``'s: log(value) for positive fields, value / |start| for the others.

The Jacobian (n residuals × p fields) is forward mode unless p > ``REVERSE_COST`` × n (``forward_mode``): one run
carrying p tangents (``streamed_jacobian``: memory independent of the run's length); else reverse mode (the
run checkpointed, √T memory), n backward passes batched, whatever p is. It is materialized in the solver's
state, where the confidence reads it at the optimum: no extra run.

The host drives optimistix's solver one step (one evaluation) at a time, so it sees every iterate. Without
a given dt each evaluation runs at its own bound (``adjoint.Bounded``, as Adam's), compiled for the steps the
start and the upper bounds need; a step whose trial point asks for more (a start below the truth, no upper
bound) is taken again, from the same solver state, in a program compiled for 1.5 × what it asked, up to
``GROWTH`` × what is compiled (a wilder trial point is rejected: LM's trust region shrinks).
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

from . import kernels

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


_PROGRAMS: dict = {}  # compiled init and step programs, by problem: repeated fits (noise studies) reuse them


GROWTH = 4  # a trial point asking for more than 4× the steps compiled is rejected, not compiled for

HUBER = 1.345  # the Huber threshold in noise standard deviations (95 % efficiency for Gaussian noise)


# What one backward pass (a residual's, or a loss's gradient) costs in forward-mode tangents: measured on a 16-layer
# column (32 points, ~4,000 steps, benchmarks/gradient_modes.py): 16 tangents 2.1-2.6 s per evaluation, one
# cotangent 0.60 s, four 2.15-2.23 s (so ~4 tangents each, the reverse/forward ratio of bench_adjoint). Forward
# mode then wins below p = 4 n, reverse above: the count of fields against residuals alone (p > n) chose reverse for
# 16 fields and 4 residuals, no faster than forward, and would pick it where it costs ~3x more (5 fields, 4 residuals).
REVERSE_COST = 4


def forward_mode(gradient: str, n_fields: int, n_outputs: int) -> bool:
    """Whether derivatives of ``n_outputs`` outputs (residuals, or 1 for a loss) with respect to ``n_fields``
    fields are taken in forward mode: ``gradient`` "forward" or "reverse" says so; "auto" picks the cheaper by
    the measured cost, p tangents against ``REVERSE_COST`` × n backward passes (ties: forward, whose memory is
    independent of the run's length)."""
    if gradient == "auto":
        return n_fields <= REVERSE_COST * n_outputs
    return gradient == "forward"


def huber(r, c: float = HUBER):
    """Residuals whose squares sum to the Huber loss 2ρ(r): r where |r| ≤ c, sign(r) √(2c|r| − c²) beyond
    (continuous with its derivative at ±c), so a least-squares solver minimizes the robust loss."""
    a = jnp.abs(r)
    return jnp.where(a <= c, r, jnp.sign(r) * jnp.sqrt(jnp.maximum(2 * c * a - c * c, 0.0)))


def _zero_tangent(x):
    x = jnp.asarray(x)
    return jnp.zeros_like(x) if jnp.issubdtype(x.dtype, jnp.inexact) else np.zeros(x.shape, jax.dtypes.float0)


def streamed_jacobian(residuals):
    """``residuals(θ, args) -> (r, aux)`` with its JVP taken as J(θ)·dθ, J (n, p) from one run carrying p
    forward-mode tangents (``vmap`` of ``jvp``: the primal run shared, memory independent of its length).
    ``jax.jacrev`` or ``jax.linearize`` of the result (optimistix's ``jac="bwd"`` / ``"fwd"``) then costs that
    one run and keeps J only (of the bare run, linearize keeps every step's intermediates and jacrev pays a
    backward pass per residual). ``aux`` is not differentiated (zero tangents)."""

    @jax.custom_jvp
    def wrapped(theta, args):
        return residuals(theta, args)

    @wrapped.defjvp
    def wrapped_jvp(primals, tangents):
        theta, args = primals

        def tangent(v):
            return jax.jvp(lambda t: residuals(t, args), (theta,), (v,), has_aux=True)

        r, slopes, aux = jax.vmap(tangent, out_axes=(None, 0, None))(jnp.eye(theta.size, dtype=theta.dtype))
        return (r, aux), (slopes.T @ tangents[0], jax.tree_util.tree_map(_zero_tangent, aux))

    return wrapped


def programs(scene, params, coords, names, t_data, sigma, kwargs, method, rtol, atol, robust=None, *,
             jac="fwd", max_steps=None, factor=0.8):
    """(init(θ0, observed) -> state, step(θ, state, observed) -> (θ, state, done, result), held, asked): the
    solver's start and one step, jitted once per problem (``params`` the values of the fields not fitted,
    static for the run: γ sizes the neighbour table; the start and the data values are arguments). The
    host drives the steps: it sees every iterate, and a step whose trial point asked for more steps than
    are held is taken again in a program compiled for them, from the same state.

    ``jac``: "fwd" (``streamed_jacobian``) or "bwd" (reverse mode). ``max_steps``: None runs every iterate at
    ``kwargs["dt"]``; else each at ``factor`` × its own bound (``adjoint.Bounded``) up to ``held`` ≥
    ``max_steps`` steps (whole chunks), and ``asked`` (a host list) collects the iterates θ whose bound
    asked for more."""
    from .adjoint import Bounded, Checkpointed
    from .calibrate import interpolate_history, series
    from .scene import fingerprint
    from .sweep import traced_run

    key = _key(fingerprint(scene), scene.t_end, sorted(params.as_dict().items()), coords.names, coords.log, coords.scale, np.asarray(coords.low),
               np.asarray(coords.high), names, *(np.asarray(t_data[n]) for n in names), tuple(sigma[n] for n in names),
               sorted(kwargs.items()), method, rtol, atol, robust, jac, max_steps, factor)
    if key in _PROGRAMS:
        return _PROGRAMS[key]
    run_kwargs, asked, held = dict(kwargs), [], None
    if max_steps:  # compiled for one chunk more than it holds: a run that takes it asked for more than held
        block = math.isqrt(max_steps) or 1
        held = -(-max_steps // block) * block
        run_kwargs.update(dt=kwargs["t_end"] / (held + block), adjoint=Bounded(block=block, dt_factor=factor))
    elif jac == "bwd":
        run_kwargs.setdefault("adjoint", Checkpointed())  # reverse mode in √T memory

    @jax.jit  # traced once: the solver's init and step, the Jacobians and the start all call it
    def residuals(theta, observed):
        res = traced_run(scene, coords.params(params, coords.project(theta)), **run_kwargs)
        predicted = {n: interpolate_history(res.times, series(res, n), t_data[n]) for n in names}
        r = jnp.concatenate([(predicted[n] - observed[n]) / sigma[n] for n in names])
        r = huber(r) if robust == "huber" else r
        if max_steps:  # a run above what is held is no evaluation: rejected, and the host told where
            over = res.final.step > held
            jax.debug.callback(lambda o, t: asked.append(np.asarray(t)) if o else None, over, theta)
            r = jnp.where(over, jnp.nan, r)
        return r, (predicted, res.final.status, res.final.step)

    # the solver's Jacobian materialized ("bwd" in optimistix's terms: J as an array in its state): by reverse
    # mode, or from the forward tangents of ``streamed_jacobian`` (whose transpose is Jᵀ, J computed forward)
    fn = streamed_jacobian(residuals) if jac == "fwd" else residuals
    solver, options, tags = METHODS[method](rtol=rtol, atol=atol), {"jac": "bwd"}, frozenset()

    @kernels.jit
    def init(theta0, observed):
        f_struct, aux_struct = jax.eval_shape(fn, theta0, observed)
        return solver.init(fn, theta0, observed, options, f_struct, aux_struct, tags)

    @kernels.jit
    def step(theta, state, observed):
        """One solver step (one evaluation at ``state.y_eval``): (accepted θ, state, done, result)."""
        theta, state, _ = solver.step(fn, theta, observed, options, state, tags)
        done, result = solver.terminate(fn, theta, observed, options, state, tags)
        return theta, state, done, result

    _PROGRAMS[key] = (init, step, held, asked)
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


def fit(scene, params, coords, observed, t_data, kwargs, *, weights, noise, method, steps, tol, level, robust=None,
        gradient="auto", per_iterate=False, factor=0.8):
    """``calibrate``'s least-squares path: (CalibrationResult fields) with ``confidence`` at the optimum.
    ``gradient``: "forward", "reverse" or "auto" (``forward_mode``: forward up to ``REVERSE_COST`` × the residuals' fields);
    ``per_iterate``: each iterate at ``factor`` × its own bound (dt not given), else at ``kwargs["dt"]``."""
    import time

    from .calibrate import CalibrationResult, _steps_needed

    names = tuple(observed)
    noise = dict(noise or {})
    check(method, noise, names, robust)
    # forward mode costs a tangent per field, reverse mode a backward pass (~REVERSE_COST tangents) per residual
    n_residuals = sum(int(np.asarray(observed[n]).size) for n in names)
    jac = "fwd" if forward_mode(gradient, len(coords.names), n_residuals) else "bwd"
    w = dict(weights or {})
    sigma = {}
    for n in names:
        obs = np.asarray(observed[n])
        base = float(noise[n]) if noise else max(float(np.max(np.abs(obs))), 1e-300) * math.sqrt(obs.size)
        sigma[n] = base / math.sqrt(w.get(n, 1.0))
    tol = 1e-8 if tol is None else tol
    t_end = kwargs["t_end"]
    max_steps = max(1, math.ceil(t_end / kwargs["dt"] - 1e-9)) if per_iterate else None

    def compiled(max_steps):
        return programs(scene, params, coords, names, t_data, sigma, kwargs, method, tol, tol, robust, jac=jac,
                        max_steps=max_steps, factor=factor)

    steps_needed = None
    start = time.perf_counter()
    theta = coords.project(coords.start)
    init, step, held, asked = compiled(max_steps)
    state = init(theta, observed)
    caps, thetas, losses, norms, dts, walls = [held], [], [], [], [], []
    evaluations, done, result = 0, False, None
    while not done and evaluations < steps + 1:  # the start, then up to ``steps`` trial points
        clock = time.perf_counter()
        asked.clear()
        new_theta, new_state, done, result = step(theta, state, observed)
        done = bool(done) or not bool(result == optx.RESULTS.successful)  # (waits for the step)
        if per_iterate and asked:  # its trial point asked for more steps than held: again, with them
            steps_needed = steps_needed or _steps_needed(scene, params, kwargs, factor)
            trial = coords.project(jnp.asarray(asked[-1]))
            need = steps_needed(coords.params(params, trial))
            if need <= GROWTH * held:
                init, step, held, asked = compiled(math.ceil(1.5 * max(need, held)))  # grows, whatever the host says
                caps.append(held)
                done = False
                continue
            if method == "gauss-newton":  # it takes every step: a NaN one too
                raise ValueError(f"gauss-newton's trial point {coords.describe(trial)} asks for {need} steps, more than {GROWTH}× the "
                                 f"{held} compiled: give the field an upper bound (bounds=) or use "
                                 "method='levenberg-marquardt', whose trust region rejects such a step")
            # a wild trial point (its run > GROWTH × held steps): not compiled for; its NaN residuals are rejected
        evaluations += 1
        accepted = evaluations == 1 or bool(new_state.num_accepted_steps > state.num_accepted_steps)
        theta, state = new_theta, new_state
        if accepted:  # the history holds the accepted iterates: the start, then each improvement (LM)
            thetas.append(np.asarray(coords.project(theta)))  # the solver's θ may lie past a bound: its run's
            r, J = state.f_info.residual, state.f_info.jac.as_matrix()
            losses.append(float(jnp.sum(r**2)))  # Σ r²: probe_loss without given noise
            norms.append(2.0 * float(jnp.linalg.norm(J.T @ r)))
            dts.append(t_end / int(state.aux[2]) if per_iterate else kwargs["dt"])
            walls.append(time.perf_counter() - clock)
            if evaluations == 1:
                predicted0 = state.aux[0]
    ok = done and bool(result == optx.RESULTS.successful)
    theta = coords.project(theta)  # what the runs used (the residuals read the projected θ)
    r, J = state.f_info.residual, state.f_info.jac.as_matrix()
    predicted, status = state.aux[0], state.aux[1]
    wall = time.perf_counter() - start
    report = None
    if int(status):
        from .checks import check_name

        report = f"the run at the optimum ({coords.describe(theta)}) failed the {check_name(status)} check"
    elif not ok:
        report = f"{method} stopped after {evaluations - 1} steps without meeting its tolerance {tol:g}"
    conf = confidence(coords, theta, r, J, bool(noise), level)
    history = {name: np.array([float(coords.value(jnp.asarray(t), j)) for t in thetas])
               for j, name in enumerate(coords.names)}
    info = {"t_end": t_end, "dt": dts[-1], "steps_run": evaluations - 1, "best_step": len(losses) - 1,
            "wall_time_s": wall, "log_space": coords.log_names, "method": method, "robust": robust,
            "gradient": "forward" if jac == "fwd" else "reverse", "dt_per_iterate": per_iterate,
            "dt_history": tuple(dts) if per_iterate else (), "iterate_wall_s": tuple(walls),
            "max_steps": caps[-1], "compilations": len(caps)}
    as_np = lambda d: {k: np.asarray(v) for k, v in d.items()}
    return CalibrationResult(coords.params(params, theta), np.array(losses), np.array(norms), history, as_np(predicted),
                             as_np(predicted0), coords.names, report, info, conf)
