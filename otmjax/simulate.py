"""``simulate``: the pure step scanned over time in chunks, with probes, snapshots and checks.

Set-up (``_plan``: inputs checked, model built, dt and the chunks chosen) is apart from the loop
(``_loop``): the adjoint policy runs each chunk (``adjoint.py``), ``SaveAt`` says what is recorded
(``saveat.py``), the checks run in the graph and on the host (``checks.py``, ``diagnose.py``).
"""

from __future__ import annotations

import math
import time as _time
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import adjoint as _adjoints
from . import checks as _checks
from . import integrators as _integrators
from . import neighbors as _neighbors
from . import progress as _progress
from . import regions
from . import saveat as _saveat
from . import stabilization as _stabilization
from .diagnose import diagnose
from .io import Checkpoint
from .params import Params
from .params import validate as _validate_params
from .runcontrol import Interrupts, warn_predicted_wall, warn_run_length
from .scene import Scene
from .state import State
from .step import Model, build_model, node_field
from .step import rest_state as _rest_state
from .timestep import choose_time_step


class Result(eqx.Module):
    """What a run recorded. A pytree: ``jax.grad`` of a function of ``probes`` flows back to Params.

    ``times (n,)``; ``probes[name] = {"pw": (n,), "u": (n, d)}`` at every recorded step;
    ``snapshots``: list of dicts (t, nodes_x, nodes_u, nodes_pw (the pw field at the nodes),
    nodes_pw_coefficients (the LME coefficients: the state's pw), points_x, points_pw, points_sigma_eff
    and points_sigma_total (P, d, d) [Pa, tension positive], points_J, points_eps_p); ``final``: the last
    ``State`` (pass it as ``simulate(initial_state=...)`` to go on);
    ``info``: run metadata (dt, n_steps, t_start, first_step, wall time, integrator, stabilization and,
    for ``auto``, stabilization_choice (what it chose and why), diverged_at, report); ``saved``: what
    ``SaveAt(fn=...)`` recorded at the same steps as ``times``;
    ``plates[name] = {"displacement": (n,), "force": (n,)}`` of each rigid plate (``otmjax.plates``;
    under displacement control, ``otmjax.conditions.Motion``); ``reactions[name] (n, d)``: the force of
    the soil on each named constrained boundary (``Scene.supports``) on its constrained components.
    """

    times: Any
    probes: dict
    snapshots: list
    final: State
    info: dict = eqx.field(static=True)
    saved: Any = ()
    plates: dict = eqx.field(default_factory=dict)  # {plate: {"displacement": (n,), "force": (n,)}}
    reactions: dict = eqx.field(default_factory=dict)  # {support: (n, d)}

    @property
    def status(self):
        """0 if every check held at every step, else 1 + the index in ``checks.CHECKS`` of the first that
        failed (``final.failed_step`` says when). An array: it holds under jit, grad and vmap."""
        return self.final.status

    def raise_if_diverged(self) -> Result:
        """``SimulationDiverged`` (its report, this result as ``.result``) if a check failed; else self."""
        if self.info.get("diverged_at") is not None or int(self.final.status):
            raise SimulationDiverged(self.info.get("report") or _status_report(self.final), self)
        return self


class SimulationDiverged(RuntimeError):
    """A run whose checks failed, raised with ``throw=True`` or by ``Result.raise_if_diverged`` (by default
    a diverged run returns what it recorded). ``.result`` holds that ``Result``."""

    def __init__(self, message: str, result: Result | None = None):
        super().__init__(message)
        self.result = result


def _status_report(s: State) -> str:
    return (f"diverged at step {int(s.failed_step)}: {_checks.check_name(s.status)} check failed "
            "(run it outside jit/grad/vmap for where)")


def _throw_in_graph(res: Result) -> Result:
    """``res`` with its records (times, probes, saved) guarded by ``eqx.error_if``: using any of them raises
    if a check failed (an unused guard is dead code to XLA, so each record carries one)."""
    msgs = [f"otmjax: the run diverged: the {name} check failed (at step Result.final.failed_step; "
            "simulate(..., throw=False) returns the run to look at)" for name in _checks.CHECKS]
    failed = res.final.status != 0
    index = jnp.maximum(res.final.status - 1, 0)
    guarded = eqx.branched_error_if((res.times, res.probes, res.saved, res.plates, res.reactions), failed, index,
                                    msgs)
    return eqx.tree_at(lambda r: (r.times, r.probes, r.saved, r.plates, r.reactions), res, guarded)


def _snapshot(model, s: State) -> dict:
    pw_p = model.stencil(s).interpolate(s.pw)
    return {
        "t": float(s.t), "nodes_x": np.asarray(s.x), "nodes_u": np.asarray(s.u),
        # the field projected onto the nodes (``step.node_field``: what a nodal plot shows) and the LME
        # coefficients (the state's pw)
        "nodes_pw": np.asarray(node_field(model, s)), "nodes_pw_coefficients": np.asarray(s.pw),
        "points_x": np.asarray(s.xp), "points_pw": np.asarray(pw_p),
        # Cauchy stresses (tension positive) [Pa]: effective σ' and total σ = σ' − pw I
        "points_sigma_eff": np.asarray(s.sigma),
        "points_sigma_total": np.asarray(s.sigma - pw_p[:, None, None] * jnp.eye(s.sigma.shape[-1], dtype=s.pw.dtype)),
        "points_J": np.asarray(s.J), "points_eps_p": np.asarray(s.eps_p),
    }


def _is_traced(tree) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


def _check_inputs(scene: Scene, params: Params, dtype) -> None:
    """Host checks before anything is built: parameter ranges, the material law's own, the dtype."""
    _validate_params(params)  # again: a Params edited with eqx.tree_at skips __check_init__
    try:
        regions.check(scene, params)  # regions the scene has; each region's law on its parameters
        scene.material.validate(params)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        pass  # parameters traced by jit / grad / vmap: their values are not on the host
    if dtype is None:
        return
    name = np.dtype(dtype).name
    if name not in ("float32", "float64"):
        raise ValueError(f"dtype = {name} is not supported; valid dtypes are float32 and float64")
    if name == "float64" and not jax.config.read("jax_enable_x64"):
        raise ValueError(
            "dtype = float64 requested while jax_enable_x64 is off (JAX would compute in float32); call "
            "jax.config.update('jax_enable_x64', True) at start-up, or pass dtype=float32"
        )


def _check_capacity(model: Model, xp, x) -> None:
    """NeighborCapacityError, naming the capacity needed, when the table cannot hold the nodes within the
    LME cut-off of points at ``xp`` among nodes at ``x``."""
    try:
        _neighbors.check(model.grid(jnp.asarray(xp), jnp.asarray(x), model.radius))
    except _neighbors.NeighborCapacityError as err:
        raise _neighbors.NeighborCapacityError(
            f"scene {model.scene.name!r} (capacity = {model.scene.capacity}): {err}") from None


def _check_resume(model: Model, params: Params, state: State) -> None:
    """A state to resume from has every leaf in the shape and dtype this scene needs, and room for its
    neighbours."""
    want = jax.eval_shape(lambda: _rest_state(model, params, state.x.dtype))
    got_leaves, got_def = jax.tree_util.tree_flatten_with_path(state)
    want_leaves, want_def = jax.tree_util.tree_flatten_with_path(want)
    if got_def != want_def:
        raise ValueError("initial_state does not fit this scene: its pytree differs (another material law?)")
    for (path, got), (_, need) in zip(got_leaves, want_leaves, strict=True):
        if (got.shape, got.dtype) != (need.shape, need.dtype):
            raise ValueError(f"initial_state{jax.tree_util.keystr(path)} is {got.dtype}{list(got.shape)}; "
                             f"this scene needs {need.dtype}{list(need.shape)}")
    if not _is_traced(state.status) and int(state.status):
        raise ValueError(f"initial_state diverged at step {int(state.failed_step)} ({_checks.check_name(state.status)} "
                         "check failed): resume from a state saved before it")
    if not _is_traced(state.overflow) and bool(state.overflow):
        _check_capacity(model, state.xp, state.x)


def simulate(
    scene: Scene,
    params: Params,
    *,
    t_end: float | None = None,
    dt: float | None = None,
    dt_factor: float = 0.8,
    integrator="leapfrog",
    stabilization=_stabilization.DEFAULT,
    snapshot_times=None,
    chunk: int = 2000,
    adjoint=None,
    progress=False,
    check_cfl: bool = True,
    dtype=None,
    initial_state=None,
    allow_changes=False,
    record_every: int = 1,
    warn_steps: int | None = 10**7,
    catch_interrupts: bool = True,
    throw: bool = False,
    saveat: _saveat.SaveAt | None = None,
) -> Result:
    """Run ``scene`` with ``params`` from rest (or ``initial_state``) to ``t_end`` (default ``scene.t_end``).

    Arguments:
        dt: time step [s]; default ``dt_factor`` × the CFL bound h_min/Vc (Eq. 14). A dt above the bound
            is refused before the first step unless ``check_cfl=False``. The step is adjusted down so
            that a whole number of steps ends exactly at t_end.
        integrator: "leapfrog" (default, stable undrained) or "predictor-corrector" (the paper's), or an
            integrator object. stabilization: "auto" (default: ``stabilization.choose`` per scene and
            integrator, its reason in ``info["stabilization_choice"]``: none on elastic scenes whose layout
            passes the inf-sup test, the local projection where a law is plastic or the layout fails),
            "adaptive", "plastic", "local", "local-linear", "projection", "stable-pairing", "dme", "none"
            (``otmjax.stabilization``). Probes read pw from the material points (the scene's
            ``probe_reading``, default "points"), or as the field Σ N_a pw_a where it is "field".
        saveat: ``SaveAt(times, every, fn)``: snapshot times, record cadence and a function of the state
            recorded beside the probes (``Result.saved``); ``snapshot_times`` and ``record_every`` are
            shorthands for its first two.
        snapshot_times: times at which node/point fields are saved (default: the scene's, plus t_end).
        chunk: steps per compiled chunk (a while loop of traced length, or a ``lax.scan`` when
            differentiating); checks and progress run between chunks.
        adjoint: the time-loop policy (``adjoint.py``): ``Plain()`` (default) or ``Checkpointed(chunk)`` /
            "checkpointed" for reverse mode with memory ~ √steps.
        progress: True (``progress.TextProgress()``: steps, steps/s and ETA on stderr), False, or a
            ``progress.ProgressMeter``. Host runs update it between chunks; traced runs (jit / grad /
            vmap) from the graph every ``meter.every`` steps.
        dtype: float dtype of the state (default: float64 when x64 is enabled); float64 with x64 off is
            refused.
        initial_state: a ``State`` to resume from (``Result.final`` or ``io.load_state``), or an
            ``io.Checkpoint`` (``io.load_checkpoint``): time and step counter go on from it and ``t_end`` is
            the absolute end time. A checkpoint is checked against the scene, params and dtype (a
            ValueError lists the differences unless ``allow_changes`` is True or names them) and restores
            its dt; with a bare State pass the first run's ``info["dt"]`` as ``dt`` for a continuation
            identical to an uninterrupted run.
        record_every: record the probes every this many steps (and at the last step): the records'
            memory is n_steps / record_every.
        warn_steps: a ``LongRunWarning`` before the first step when the run has more steps (None: never),
            and another after the first chunk with the wall time predicted from it.
        catch_interrupts: Ctrl-C (SIGINT) or SIGTERM stops the run at the next chunk boundary and returns
            what was computed, ``info["interrupted"]`` set; a second one aborts (main thread, host runs).
        throw: raise ``SimulationDiverged`` if a check fails (under jit / grad / vmap: ``eqx.error_if`` on
            the records, naming the check); by default a diverged run returns what it recorded, its
            ``status`` (``Result.status``, ``final.failed_step``) saying which check failed and when.
    Bad input (parameter ranges, the material law's own checks, dtype, dt above the CFL bound, neighbour
    capacity) raises ValueError (``NeighborCapacityError`` for the capacity) before the first step.
    Returns:
        ``Result``. A run that goes unstable (non-finite or absurdly large pw or u, J <= 1 - n0, neighbour
        overflow, LME non-convergence) stops at the first bad chunk, keeping what it recorded (and a
        snapshot of the bad state); ``info["diverged_at"]`` holds the step, time, failed check and where
        (node or point index, initial and current position), and ``info["report"]`` says it in a sentence.
        The records (``times``, ``probes``, ``info["steps_run"]``) of a diverged or interrupted run end
        where it stopped.
    """
    _check_inputs(scene, params, dtype)
    save = _saveat.resolve(saveat, snapshot_times, record_every)
    with Interrupts(catch_interrupts and not _is_traced(params)) as stop:  # from here: set-up compiles too
        plan = _plan(scene, params, t_end, dt, dt_factor, integrator, stabilization, save, chunk, adjoint,
                     check_cfl, dtype, initial_state, allow_changes, warn_steps, _progress.get(progress))
        res = _loop(plan, stop)
    if throw:
        return _throw_in_graph(res) if plan.traced else res.raise_if_diverged()
    return res


class _Run(NamedTuple):
    """A run as set up: everything the loop needs, checked."""

    scene: Scene
    params: Params
    model: Model
    integ: Any
    stab: Any
    save: _saveat.SaveAt
    state: State  # the first state
    t0: float
    dt: float
    dt_crit: float | None
    dt_diff: float | None
    n_steps: int
    chunk: int
    capacity: int  # the host path's record buffers: one compilation whatever n_steps
    snap_steps: list
    traced: bool
    runner: Any
    meter: _progress.ProgressMeter
    warn_steps: int | None
    stab_choice: str | None = None  # why ``auto`` chose ``stab``


def _plan(scene, params, t_end, dt, dt_factor, integrator, stabilization, save, chunk, adjoint, check_cfl,
          dtype, initial_state, allow_changes, warn_steps, meter) -> _Run:
    """Check the inputs that need the model, build it and the first state, and choose dt and the chunks."""
    integ, adjoint = _integrators.get(integrator), _adjoints.get(adjoint)
    t_end = float(scene.t_end if t_end is None else t_end)
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end = {t_end!r} must be > 0 s and finite")
    # after the cheap checks: auto's inf-sup test builds the layout's model
    stab, stab_choice = (_stabilization.choose(scene, integ) if stabilization == _stabilization.AUTO
                         else (_stabilization.get(stabilization, scene, integ), None))
    if isinstance(initial_state, Checkpoint):
        initial_state.check(scene, params, dtype or jnp.result_type(float), allow_changes=allow_changes)
        if dt is None and initial_state.dt is not None:
            dt = initial_state.dt  # the saved run's step: the continuation equals an uninterrupted run
        initial_state = initial_state.state
    t0 = 0.0 if initial_state is None else float(initial_state.t)
    if not t_end > t0:
        raise ValueError(f"t_end = {t_end!r} s must be after the initial state's t = {t0!r} s")
    traced = _is_traced(params)
    model = build_model(scene, params, stab)
    if initial_state is None:
        if scene.capacity is not None:  # else build_model sized the table from this very layout
            _check_capacity(model, scene.points, scene.nodes)
        state = _rest_state(model, params, dtype)
    else:
        _check_resume(model, params, initial_state)
        state = initial_state
    _saveat.check_fn(save, model, params, state)
    if not traced:  # a first state that fails a check (a point outside the nodes, ...) would fail at step 0
        failure = _checks.host_check(model, params, state)
        if failure is not None:
            raise ValueError(f"the initial state fails the {failure.check} check: {failure.message}")
    dt, dt_crit, dt_diff = choose_time_step(model, params, state, dt, dt_factor, check_cfl)
    damping = getattr(integ, "damping", None)
    if damping is not None and check_cfl:
        damping.check_time_step(scene, params, dt, dt_crit)
    n_steps = max(1, math.ceil((t_end - t0) / dt - 1e-9))
    if abs(n_steps * dt - (t_end - t0)) > 1e-9 * (t_end - t0):  # keep a dt that already fits: restarts match
        dt = (t_end - t0) / n_steps
    chunk = adjoint.chunk_length(n_steps, chunk)
    # the chunks compute SaveAt.fn and the reactions on the steps the loop keeps (by global step number),
    # which they can tell only from a concrete first step
    every = save.every if not _is_traced(state.step) else 1
    # the host path's record buffers: ``chunk`` rows (one compilation for every run up to it), no more
    # than the run needs when ``chunk`` is larger (traced_run's unbounded chunk, run on concrete values)
    capacity = max(1, min(int(chunk), max(n_steps, 2000)))
    n_records = -(-n_steps // save.every)
    saved = jax.eval_shape(lambda s: _adjoints.record(model, params, s, save), state)
    warn_run_length(n_steps, n_records * sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree_util.tree_leaves(saved)),
                    dt, warn_steps)
    snaps_req = sorted(set(scene.snapshot_times if save.times is None else save.times) | {t_end})
    snap_steps = sorted({round((ts - t0) / dt) for ts in snaps_req if t0 - 0.5 * dt < ts <= t_end + 0.5 * dt})
    in_graph = meter if traced and meter.enabled else None  # traced runs call the meter from the graph
    runner = adjoint.runner(traced, capacity, _saveat.SaveAt(fn=save.fn, every=every), in_graph, chunk=chunk)
    return _Run(scene, params, model, integ, stab, save, state, t0, dt, dt_crit, dt_diff, n_steps,
                max(1, min(int(adjoint.loop_length(n_steps, chunk, traced)), n_steps)), capacity, snap_steps, traced,
                runner, meter, warn_steps, stab_choice)


def _loop(run: _Run, stop) -> Result:
    """Run the chunks: host checks, snapshots, progress and interrupts between them (host runs only)."""
    state, n_steps, every = run.state, run.n_steps, run.save.every
    first_step = int(state.step) if not _is_traced(state.step) else 0
    records, snapshots = [], []
    if 0 in run.snap_steps:
        snapshots.append(_snapshot(run.model, state))
    step, report, diverged_at, interrupted = 0, None, None, None
    meter, start = run.meter, _time.perf_counter()
    meter.start(first_step, n_steps, run.t0, run.dt)
    while step < n_steps:
        n = min(run.chunk, min([s for s in run.snap_steps if s > step], default=n_steps) - step)
        chunk_start = state
        state, rec = run.runner(run.integ, run.model, run.params, state, run.dt, n)
        if not run.traced:
            rec = jax.tree_util.tree_map(np.asarray, rec)  # host memory: the device buffers are freed
            failure = _checks.host_check(run.model, run.params, state)
            if failure is None and int(state.status):  # a check failed within the chunk and held again at its end
                failure = _checks.Failure(_checks.check_name(state.status), "a check failed within the chunk", {})
            if failure is not None:
                state, k, diverged_at, report = diagnose(run.integ, run.model, run.params, chunk_start, state, rec,
                                                         failure, first_step + step, run.dt, run.capacity)
                kept = _saveat.thin(jax.tree_util.tree_map(lambda r, k=k: r[:k], rec), first_step + step, every,
                             first_step + step + k)
                if (first_step + step + k) % every:  # off the cadence: its fn and reactions were not computed
                    kept = _saveat.last_recorded_on(run.model, run.params, kept, state, run.save.fn)
                records.append(kept)
                step += k
                snapshots.append(_snapshot(run.model, state))
                break
        records.append(_saveat.thin(rec, first_step + step, every, first_step + n_steps))
        step += n
        if run.traced:  # snapshots, progress and interrupts are the host's
            continue
        if step in run.snap_steps:
            snapshots.append(_snapshot(run.model, state))
        meter.update(first_step + step)
        if step == n:  # the first chunk: how long the whole run will take
            warn_predicted_wall(n_steps, step, _time.perf_counter() - start, run.warn_steps)
        if stop.signal is not None and step < n_steps:
            interrupted = {"step": first_step + step, "t": float(state.t), "signal": stop.signal}
            report = (f"interrupted by {stop.signal} at step {first_step + step}, t = {float(state.t):.6g} s "
                      f"({step}/{n_steps} steps of this run): the records end there")
            if (first_step + step) % every:  # the records end where the run stopped, off the cadence or not
                records.append(jax.tree_util.tree_map(lambda r: r[-1:], rec))
            if step not in run.snap_steps:
                snapshots.append(_snapshot(run.model, state))
            break
    if not run.traced:
        meter.close()
    wall = _time.perf_counter() - start
    info = {
        "scene": run.scene.name, "dt": run.dt, "dt_crit": run.dt_crit, "dt_diffusion": run.dt_diff,
        "n_steps": n_steps, "steps_run": step, "t_start": run.t0, "first_step": first_step, "record_every": every,
        "wall_time_s": wall, "integrator": run.integ.name, "stabilization": run.stab.name,
        **({"stabilization_choice": run.stab_choice} if run.stab_choice else {}),
        **({"damping": run.integ.damping.describe()} if getattr(run.integ, "damping", None) is not None else {}),
        "diverged_at": diverged_at, "interrupted": interrupted, "report": report,
    }
    return _result(run.scene, records, snapshots, state, info)


def _result(scene, records, snapshots, state, info) -> Result:
    """The ``Result`` of the chunks' records (t, probe pw, probe u, saved) concatenated along time."""
    times, pw, u, saved, plates, reactions = jax.tree_util.tree_map(lambda *r: jnp.concatenate(r), *records)
    probes = {name: {"pw": pw[:, i], "u": u[:, i]} for i, (name, _) in enumerate(scene.probes)}
    return Result(times, probes, snapshots, state, info, saved, plates, reactions)
