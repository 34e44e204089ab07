"""``calibrate``: fit Params to measured pore-pressure histories by gradient descent through whole runs.

The loss compares simulated probe histories, interpolated onto the data times, with the data; its
gradient with respect to the fitted fields comes from forward mode (a few fields) or reverse mode through
``simulate`` (jitted once and reused across optimizer steps); ``optax`` takes the steps. Positive fields
are optimized in log space, the others in units of their starting value, so one learning rate suits all.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import kernels, leastsquares
from . import stabilization as _stabilization
from .adjoint import Bounded, bounded_steps
from .checks import check_name
from .params import _RANGES, Params, field_names
from .params import _check_name as check_parameter_name
from .regions import split_name
from .scene import Scene
from .series import QUANTITIES, RECORDS, interpolate_history, read_series_csv, series  # noqa: F401 (its API)
from .series import check_data as _check_data
from .sweep import _SIMULATE_DEFAULTS, run_stabilization, time_step, traced_run
from .timestep import critical_time_step

# Fields the CFL bound h/Vc depends on: fitting one needs a fixed dt (the bound would move under the fit).
CFL_FIELDS = ("E", "nu", "n0", "rho_s", "rho_w", "Kw")
# Adam's gradient by forward mode up to this many fitted fields (``gradient="auto"``): a loss is one output, so
# ``leastsquares.forward_mode``'s rule with n = 1. Measured (benchmarks/gradient_modes.py, 16-layer column, Adam's
# iterations after compiling): 1 field 0.195 s forward against 0.86 reverse, 4 fields 0.58 against 0.80,
# 16 fields 2.44 against 0.78.
FORWARD_FIELDS = leastsquares.REVERSE_COST
# Fields that fix static data of the run (the neighbour table is sized from gamma_lme): not fittable.
STATIC_FIELDS = ("gamma_lme",)


class CalibrationResult(eqx.Module):
    """What ``calibrate`` returns.

    ``params``: the fitted Params (the best iterate: lowest loss seen); ``loss_history (m,)`` and
    ``grad_norm_history (m,)``: loss and the gradient norm in optimizer coordinates at each evaluated
    iterate (m = steps + 1 unless stopped early); ``param_history[name] (m,)``: the fitted values;
    ``predicted[probe]`` / ``predicted_start[probe]``: the simulated pw at the data times with the fitted /
    starting values; ``report``: why the loop stopped early (non-finite loss), else None; ``info``: dt,
    t_end, steps run, best step, wall time; ``confidence``: ``leastsquares.Confidence`` at the optimum
    (least-squares methods: covariance, standard errors, intervals, correlations, identifiability). With
    a least-squares method ``params`` is the solver's last accepted iterate and the histories hold the
    accepted iterates: the start, then each step that lowered the loss (Levenberg–Marquardt: the last is
    the lowest) or every step (Gauss–Newton, which accepts each one).
    """

    params: Params
    loss_history: np.ndarray
    grad_norm_history: np.ndarray
    param_history: dict
    predicted: dict
    predicted_start: dict
    fit: tuple = eqx.field(static=True)
    report: str | None = eqx.field(static=True)
    info: dict = eqx.field(static=True)
    confidence: object = None  # leastsquares.Confidence (least-squares methods)

    def summary(self, start=None) -> dict:
        """The fit as plain JSON-able values (what ``otmjax calibrate --out fit.json`` writes)."""
        out = {"fit": list(self.fit), "fitted": {name: float(self.params.get(name)) for name in self.fit},
               "loss_history": np.asarray(self.loss_history).tolist(),
               "grad_norm_history": np.asarray(self.grad_norm_history).tolist(),
               "param_history": {name: np.asarray(h).tolist() for name, h in self.param_history.items()},
               "report": self.report, "method": self.info.get("method", "adam")}
        if start is not None:
            out["start"] = {name: float(start.get(name)) for name in self.fit}
        conf = self.confidence
        if conf is not None:
            out["confidence"] = {"level": conf.level, "standard_errors": dict(conf.standard_errors),
                                 "intervals": dict(conf.intervals), "correlation": conf.correlation.tolist(),
                                 "eigenvalues": conf.eigenvalues.tolist(), "dof": conf.dof,
                                 "residual_variance": conf.residual_variance}
        return out

    def write_h5(self, path, *, start=None, overwrite: bool = False) -> None:
        """Write the fit to an HDF5 file (whole or not at all): attributes fit, method, report; /fitted and
        /start/<name>; /loss_history, /param_history/<name>, /dt_history (each iterate at its own dt: Adam's
        iterates, least squares' accepted ones); /predicted/<series>; and with ``confidence``
        /confidence/{covariance, correlation, eigenvalues, eigenvectors} (θ coordinates, the fitted fields in
        the ``fit`` order), /confidence/standard_errors/<name>, /confidence/intervals/<name> (low, high),
        attributes level, dof, residual_variance, report."""
        import h5py

        from .io import atomic_path

        with atomic_path(path, overwrite=overwrite) as tmp, h5py.File(tmp, "w") as f:
            f.attrs.update({"kind": "otmjax-calibration", "fit": list(self.fit), "report": self.report or "",
                            "method": self.info.get("method", "adam")})
            for name in self.fit:
                f[f"fitted/{name}"] = float(self.params.get(name))
                if start is not None:
                    f[f"start/{name}"] = float(start.get(name))
                f[f"param_history/{name}"] = np.asarray(self.param_history[name])
            f["loss_history"] = np.asarray(self.loss_history)
            if len(self.info.get("dt_history", ())):  # each iterate's dt (Adam, dt not given: its own bound)
                f["dt_history"] = np.asarray(self.info["dt_history"])
            for series_name, values in self.predicted.items():
                f[f"predicted/{series_name}"] = np.asarray(values)
            conf = self.confidence
            if conf is not None:
                g = f.create_group("confidence")
                g.attrs.update({"level": conf.level, "dof": conf.dof, "residual_variance": conf.residual_variance,
                                "report": conf.report})
                for key in ("covariance", "correlation", "eigenvalues", "eigenvectors"):
                    g[key] = np.asarray(getattr(conf, key))
                for name in self.fit:
                    g[f"standard_errors/{name}"] = float(conf.standard_errors[name])
                    g[f"intervals/{name}"] = np.asarray(conf.intervals[name], float)


def default_optimizer() -> optax.GradientTransformation:
    """Adam, lr 0.2 in log space (a 10× error is 12 steps away), b1 = 0.5: measured on a column fit of k
    from 10× off, b1 = 0.9 (lr 0.1) rings around the optimum for > 80 steps, b1 = 0.5 stays within 1 % from
    step 20 on."""
    return optax.adam(0.2, b1=0.5)


def probe_loss(predicted: Mapping, observed: Mapping, weights: Mapping | None = None):
    """Σ over series of weight × the mean squared misfit, each series scaled by its largest |value|
    (dimensionless: pw and settlement curves add up; weights default to 1)."""
    total = 0.0
    for name, obs in observed.items():
        scale = max(float(np.max(np.abs(obs))), 1e-300)
        total = total + (weights or {}).get(name, 1.0) * jnp.mean(((predicted[name] - obs) / scale) ** 2)
    return total


def calibrate(
    scene: Scene,
    params: Params,
    data: Mapping,
    *,
    fit=("k",),
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    bounds: Mapping | None = None,
    log_space=None,
    loss: Callable | None = None,
    sim_kwargs: Mapping | None = None,
    tol: float | None = None,
    weights: Mapping | None = None,
    method: str = "adam",
    noise: Mapping | None = None,
    level: float = 0.95,
    robust: str | None = None,
    gradient: str = "auto",
) -> CalibrationResult:
    """Fit the fields ``fit`` of ``params`` so that ``scene``'s probe histories match ``data``.

    Arguments:
        data: ``{series: (times [s], values)}`` reference curves, a series named by its probe: ``"z=1"``
            (pw [Pa]), ``"top:settlement"`` (−u_y or −u_z [m], downward positive), ``"top:ux"`` ...; a rigid
            plate's ``"plate:top:force"`` or ``"plate:top:displacement"``; a constrained boundary's reaction
            ``"reaction:base:y"`` (``Result.reactions``); the simulated history is linearly interpolated
            onto these times (exact at the run's step times).
        fit: names of Params fields to fit, ``"k@clay"`` for a region's own value (unknown names raise
            with the valid list); default ``("k",)``. ``"tau0"`` only where the run's stabilization adds α.
        weights: ``{series: weight}`` for the default loss (1 where not given).
        optimizer: an ``optax`` transformation (default ``default_optimizer()``), applied in optimizer
            coordinates: log(value) for ``log_space`` fields, value / |start| for the others.
        steps: optimizer steps (the loss is evaluated steps + 1 times; least squares: trial points after
            the start, accepted or not).
        bounds: ``{name: (low, high)}`` in parameter units, either end None for open; iterates are
            projected onto them after each step (the start too).
        log_space: fields optimized in log space (default: the fitted fields whose valid range is
            positive and whose start is > 0).
        loss: ``loss(predicted, observed) -> scalar``, both ``{probe name: pw at the data times}``
            (default ``probe_loss``).
        sim_kwargs: passed to ``simulate`` (dt, integrator, stabilization, ...); ``t_end`` defaults
            to the last data time. Without ``dt``, Adam's iterates each run at ``dt_factor`` × their own
            bound (``adjoint.Bounded``: a larger k or τ0 lowers the diffusion bound), compiled once for
            the steps the start and the upper bounds need (again, for more, only if an iterate without an
            upper bound needs more; ``info["dt_history"]``, ``info["compilations"]``); so do the
            least-squares methods' (a trial point asking for more than compiled is evaluated again, from
            the same solver state, in a program compiled for 1.5 × that, up to 4× what is compiled; a
            wilder one is rejected; ``dt_history`` holds each accepted iterate's dt). Fitting a field the CFL
            bound depends on (E, nu, n0, rho_s, rho_w, Kw) needs an explicit ``dt``.
        tol: stop early once an optimizer step moves no coordinate by more than ``tol`` (a relative
            change of the value: coordinates are log values or values in units of the start); for the
            least-squares methods their relative and absolute tolerance (default 1e-8).
        method: "adam" (``optimizer``, ``steps`` steps) or "levenberg-marquardt" / "gauss-newton"
            (``optimistix`` on the weighted residuals, at most ``steps`` steps; ``loss`` and
            ``optimizer`` do not apply), which also return ``confidence``.
        noise: ``{series: σ}`` the data's noise standard deviation per series (least squares): the
            residuals are scaled by it and the covariance is (JᵀJ)⁻¹; without it the noise is estimated
            from the residuals (s² (JᵀJ)⁻¹, series scaled as in ``probe_loss``).
        level: the confidence level of ``confidence.intervals``.
        robust: "huber" (least squares, with ``noise``): the Huber loss, quadratic within 1.345 σ and
            linear beyond, so outliers pull the fit less (the covariance then is the Gauss-Newton one
            of the robust residuals).
        gradient: how the gradient (Adam) or the Jacobian (least squares) is computed: "forward" (one
            forward-mode tangent per fitted field, memory independent of the run's length), "reverse"
            (reverse mode, checkpointed; least squares pays one backward pass per residual, batched), or
            "auto" (default): by the measured cost (``leastsquares.forward_mode``: a backward pass costs ~4
            tangents), forward for up to ``FORWARD_FIELDS`` = 4 fields (Adam) or up to 4 × the residuals
            (least squares).
    Returns:
        ``CalibrationResult``.
    """
    fit = (fit,) if isinstance(fit, str) else tuple(fit)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps = {steps!r} must be an integer ≥ 0 (optimizer steps after the start)")
    _check_fit(fit, scene)
    _stabilization.refuse_unused_tau0(fit, scene, sim_kwargs, "fit")
    observed, t_data = _check_data(scene, data)
    if method != "adam" or noise or robust:
        leastsquares.check(method, noise, tuple(observed), robust)
    unknown = sorted(set(weights or {}) - set(observed))
    if unknown:
        raise ValueError(f"weights name series {unknown} that are not in data (its series: {sorted(observed)})")
    per_iterate = "dt" not in (sim_kwargs or {})  # then each iterate's run takes its own dt
    factor = (sim_kwargs or {}).get("dt_factor", _SIMULATE_DEFAULTS["dt_factor"])
    kwargs, coords = run_setup(scene, params, fit, t_data, sim_kwargs, log_space, bounds)
    if gradient not in ("auto", "forward", "reverse"):
        raise ValueError(f"gradient = {gradient!r}: use 'auto', 'forward' or 'reverse'")
    if method != "adam":
        return leastsquares.fit(scene, params, coords, observed, t_data, kwargs, weights=weights, noise=noise,
                                method=method, steps=steps, tol=tol, level=level, robust=robust, gradient=gradient,
                                per_iterate=per_iterate, factor=factor)
    loss = loss or (lambda predicted, observed: probe_loss(predicted, observed, weights))
    optimizer = optimizer or default_optimizer()
    forward = leastsquares.forward_mode(gradient, len(fit), 1)

    def compile_iterate(max_steps):
        """One compiled program: loss, gradient, optimizer step, projection. With ``max_steps`` (dt not
        given) each iterate's run takes dt from its own bound (``adjoint.Bounded``: simulate's dt), in chunks of
        ~√max_steps steps, up to ``max_steps`` steps: an iterate needing a tenth of the steps costs about a tenth."""
        run_kwargs = dict(kwargs)
        if max_steps:
            run_kwargs.update(dt=kwargs["t_end"] / max_steps, adjoint=Bounded(block=math.isqrt(max_steps) or 1,
                                                                              dt_factor=factor))

        def objective(theta):
            res = traced_run(scene, coords.params(params, theta), **run_kwargs)
            predicted = {name: interpolate_history(res.times, series(res, name), t_data[name]) for name in observed}
            return loss(predicted, observed), (predicted, res.final.status, res.final.failed_step, res.final.step)

        if forward:
            def value_and_grad(theta):  # one tangent per field: the primal run is shared, not batched
                def tangent(v):
                    return jax.jvp(objective, (theta,), (v,), has_aux=True)

                value, slopes, aux = jax.vmap(tangent, out_axes=(None, 0, None))(jnp.eye(theta.size, dtype=theta.dtype))
                return (value, aux), slopes
        else:
            value_and_grad = jax.value_and_grad(objective, has_aux=True)

        @functools.partial(jax.jit, compiler_options=kernels.compiler_options())
        def iterate(theta, opt_state):
            (value, (predicted, status, failed_step, n)), grad = value_and_grad(theta)
            updates, opt_state = optimizer.update(grad, opt_state, theta)
            return (value, predicted, grad, coords.project(optax.apply_updates(theta, updates)), opt_state,
                    (status, failed_step), n)

        return iterate

    start = time.perf_counter()
    trace = _descend(compile_iterate, coords, optimizer, steps, tol, kwargs, scene, params, per_iterate, factor)
    wall = time.perf_counter() - start
    losses = np.array(trace["losses"])
    best = int(np.argmin(losses)) if losses.size else 0
    best_theta = trace["thetas"][best] if losses.size else coords.start
    history = {name: np.array([float(coords.value(t, j)) for t in trace["thetas"]]) for j, name in enumerate(fit)}
    info = {"t_end": kwargs["t_end"], "dt": trace["dts"][best] if trace["dts"] else kwargs["dt"],
            "steps_run": len(losses) - 1, "best_step": best, "wall_time_s": wall, "log_space": coords.log_names,
            "dt_per_iterate": per_iterate, "dt_history": tuple(trace["dts"]), "max_steps": trace["max_steps"],
            "iterate_wall_s": tuple(trace["walls"]), "gradient": "forward" if forward else "reverse",
            "compilations": trace["compilations"]}
    return CalibrationResult(coords.params(params, jnp.asarray(best_theta)), losses, np.array(trace["norms"]),
                             history, trace["best_predicted"], trace["start_predicted"], fit, trace["report"], info)


def run_setup(scene, params, fit, t_data, sim_kwargs, log_space, bounds):
    """(simulate's keyword arguments, ``_Coordinates``) of a fit: t_end defaults to the last data time (data
    past it refused), fitting a field the CFL bound depends on needs ``dt``, and dt is chosen concretely,
    before the jit, at the start and at the fitted fields' upper bounds."""
    kwargs = dict(sim_kwargs or {})
    last = max(float(t[-1]) for t in t_data.values())
    kwargs.setdefault("t_end", last)
    if last > kwargs["t_end"] * (1 + 1e-9):
        raise ValueError(f"data extend to t = {last:.6g} s, past the run's t_end = {kwargs['t_end']:.6g} s")
    moves_cfl = sorted(name for name in fit if split_name(name)[0] in CFL_FIELDS)
    if "dt" not in kwargs and moves_cfl:
        raise ValueError(f"fitting {moves_cfl} moves the CFL bound: pass "
                         f"sim_kwargs={{'dt': ...}} (the bound at the start is {critical_time_step(scene, params):.4g} s)")
    coords = _Coordinates.build(params, fit, log_space, bounds)
    kwargs["dt"] = time_step(scene, [params, coords.upper_params(params)], kwargs)
    return kwargs, coords


def _descend(compile_iterate, coords, optimizer, steps, tol, kwargs, scene, params, per_iterate, factor) -> dict:
    """The optimizer loop: losses, gradient norms, iterates θ and their runs' dt at each evaluated iterate,
    the predicted curves at the start and at the best iterate, and a report if it stopped on a run that
    failed a check (``State.status``: its step and check named) or a non-finite loss.

    With ``per_iterate`` the program is compiled for the steps the start and the upper bounds need
    (``run_setup``'s dt); an iterate whose run took all of them may have needed more (a bound not given):
    its bound is then measured on the host and, if it asks for more, the program is compiled again for
    1.5 × that and the iterate evaluated again."""
    t_end = kwargs["t_end"]
    max_steps = max(1, math.ceil(t_end / kwargs["dt"] - 1e-9)) if per_iterate else None
    iterate = compile_iterate(max_steps)
    if per_iterate:
        steps_needed = _steps_needed(scene, params, kwargs, factor)
    theta = coords.project(coords.start)
    opt_state = optimizer.init(theta)
    out = {"losses": [], "norms": [], "thetas": [], "dts": [], "walls": [], "start_predicted": {},
           "best_predicted": {}, "report": None, "compilations": 1}
    i = 0
    while i <= steps:
        clock = time.perf_counter()
        value, predicted, grad, new_theta, new_state, (status, failed_step), n = iterate(theta, opt_state)
        n = int(n)  # waits for the iterate
        if per_iterate and n >= max_steps:  # at the cap: did this iterate's bound ask for more?
            need = steps_needed(coords.params(params, jnp.asarray(theta)))
            if need > max_steps:
                max_steps = math.ceil(1.5 * need)
                iterate = compile_iterate(max_steps)
                out["compilations"] += 1
                continue
        dt = t_end / n if per_iterate else kwargs["dt"]
        value, grad = float(value), np.asarray(grad)
        if int(status):  # even where the loss is finite: it is the loss of a run that went wrong
            out["report"] = (f"the run at optimizer step {i} ({coords.describe(theta)}) diverged at step "
                             f"{int(failed_step)}, t = {int(failed_step) * dt:.6g} s: the {check_name(status)} "
                             "check failed; tighten bounds or lower the learning rate")
            break
        if not (math.isfinite(value) and np.all(np.isfinite(grad))):
            out["report"] = (f"non-finite loss or gradient at step {i} ({coords.describe(theta)}): the run went "
                             "unstable there; tighten bounds or lower the learning rate")
            break
        predicted = {name: np.asarray(pw) for name, pw in predicted.items()}
        if i == 0:
            out["start_predicted"] = predicted
        if not out["losses"] or value < min(out["losses"]):
            out["best_predicted"] = predicted
        out["losses"].append(value)
        out["norms"].append(float(np.linalg.norm(grad)))
        out["thetas"].append(np.asarray(theta))
        out["dts"].append(dt)
        out["walls"].append(time.perf_counter() - clock)
        if i == steps or (tol is not None and i > 0 and np.max(np.abs(out["thetas"][-1] - out["thetas"][-2])) < tol):
            break
        theta, opt_state = new_theta, new_state
        i += 1
    out["max_steps"] = max_steps
    return out


def _steps_needed(scene, params, kwargs, factor):
    """``params -> steps`` a run at dt_factor × its bound needs (``adjoint.Bounded``'s choice, on the host):
    the model and first state built once (only k and τ0 move the bound here)."""
    from .step import build_model, rest_state

    model = build_model(scene, params, run_stabilization(scene, kwargs))
    state, dt_crit = rest_state(model, params), critical_time_step(scene, params)

    def steps(p):
        return int(bounded_steps(model, p, state, kwargs["t_end"], 2**30, factor, dt_crit)[1])

    return steps


def _check_fit(fit, scene):
    unknown = [name for name in fit if split_name(name)[0] not in field_names()]
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} in fit; valid names are {field_names()} "
                         "(or 'field@region' for a region's own value)")
    for name in fit:
        _, region = split_name(name)
        if region is not None:
            if region not in scene.regions:
                raise ValueError(f"fit names {name!r}, but scene {scene.name!r} has no region {region!r} "
                                 f"(its regions: {list(scene.regions) or 'none'})")
            check_parameter_name(name)  # a field a region may set (Params' own check and message)
    if ("load" in fit and (scene.plates or scene.motions) and not np.any(scene.traction)
            and scene.load_tractions is None and scene.prescribed is None):
        raise ValueError(f"fit names 'load', but scene {scene.name!r} is loaded by plates, whose forces are the "
                         "scene's numbers (otmjax.plates, otmjax.conditions): load moves nothing")
    static = [name for name in fit if split_name(name)[0] in STATIC_FIELDS]
    if static:
        raise ValueError(f"{static} cannot be fitted: it sizes the neighbour table, which is static for a run")
    if not fit or len(set(fit)) != len(fit):
        raise ValueError(f"fit = {fit!r} must name each field to fit once")


class _Coordinates(eqx.Module):
    """The map between optimizer coordinates θ and the fitted Params fields, with the bounds in θ."""

    names: tuple = eqx.field(static=True)
    log: tuple = eqx.field(static=True)  # per field: optimized as log(value)?
    scale: tuple = eqx.field(static=True)  # per linear field: value = θ·scale
    start: jax.Array
    low: jax.Array
    high: jax.Array

    @classmethod
    def build(cls, params, fit, log_space, bounds):
        bounds = dict(bounds or {})
        unknown = sorted(set(bounds) - set(fit))
        if unknown:
            raise ValueError(f"bounds given for {unknown}, which are not fitted (fit = {list(fit)})")
        x0 = [float(params.get(name)) for name in fit]
        if log_space is None:
            log = tuple(_RANGES[split_name(name)[0]][0] == 0.0 and v > 0 for name, v in zip(fit, x0))
        else:
            log_space = (log_space,) if isinstance(log_space, str) else tuple(log_space)
            log = tuple(name in log_space for name in fit)
            bad = [name for name, lg, v in zip(fit, log, x0) if lg and not v > 0]
            if bad:
                raise ValueError(f"log-space field(s) {bad} must start > 0")
        scale = tuple(1.0 if lg else (abs(v) or 1.0) for lg, v in zip(log, x0))
        start, low, high = [], [], []
        for name, lg, s, v in zip(fit, log, scale, x0):
            lo, hi = bounds.get(name, (None, None))
            if lo is not None and hi is not None and not lo < hi:
                raise ValueError(f"bounds[{name!r}] = {(lo, hi)!r}: low must be < high")
            if lg and lo is not None and not lo > 0:
                raise ValueError(f"bounds[{name!r}] low = {lo!r} must be > 0 for a log-space field")
            to = (lambda x: math.log(x)) if lg else (lambda x, s=s: x / s)
            start.append(to(v))
            low.append(-math.inf if lo is None else to(lo))
            high.append(math.inf if hi is None else to(hi))
        arr = lambda xs: jnp.asarray(xs, dtype=float)
        return cls(tuple(fit), log, scale, arr(start), arr(low), arr(high))

    @property
    def log_names(self):
        return [name for name, lg in zip(self.names, self.log) if lg]

    def project(self, theta):
        return jnp.clip(theta, self.low, self.high)

    def value(self, theta, j):
        return jnp.exp(theta[j]) if self.log[j] else theta[j] * self.scale[j]

    def upper_params(self, params):
        """``params`` with each fitted field at its upper bound, where one is given (a stricter dt bound)."""
        high = np.asarray(self.high)
        return self.params(params, jnp.where(np.isfinite(high), high, self.start))

    def params(self, params, theta):
        return params.replace(**{name: self.value(theta, j) for j, name in enumerate(self.names)})

    def describe(self, theta):
        return ", ".join(f"{name} = {float(self.value(theta, j)):.4g}" for j, name in enumerate(self.names))
