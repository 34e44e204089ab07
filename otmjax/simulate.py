"""``simulate``: the pure step scanned over time in chunks, with probes, snapshots and checks."""

from __future__ import annotations

import math
import numbers
import sys
import time as _time
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import analytic
from . import integrators as _integrators
from . import neighbors as _neighbors
from . import stabilization as _stabilization
from .io import Checkpoint
from .params import Params
from .params import validate as _validate_params
from .runcontrol import Interrupts, format_duration, warn_run_length
from .scene import Scene
from .state import State
from .step import Model, build_model
from .step import initial_state as _initial_state
from .timestep import critical_time_step, diffusion_time_step


class Checkpointed(eqx.Module):
    """Reverse mode with each chunk under ``jax.checkpoint``: memory ~ chunks·state + chunk·residuals,
    i.e. ~√steps when ``chunk ≈ √steps`` (the default when passed as ``adjoint="checkpointed"``)."""

    chunk: int | None = eqx.field(static=True, default=None)


class Plain(eqx.Module):
    """Reverse mode straight through the scan: memory grows like the number of steps."""


class Result(eqx.Module):
    """What a run recorded. A pytree: ``jax.grad`` of a function of ``probes`` flows back to Params.

    ``times (n,)``; ``probes[name] = {"pw": (n,), "u": (n, d)}`` at every recorded step;
    ``snapshots``: list of dicts (t, nodes_x, nodes_u, nodes_pw, points_x, points_pw, points_J,
    points_eps_p); ``final``: the last ``State`` (pass it as ``simulate(initial_state=...)`` to go on);
    ``info``: run metadata (dt, n_steps, t_start, first_step, wall time, integrator, stabilization,
    diverged_at, report).
    """

    times: Any
    probes: dict
    snapshots: list
    final: State
    info: dict = eqx.field(static=True)


class SimulationDiverged(RuntimeError):
    """Raised only by ``Result.raise_if_diverged``; a diverged run returns what it recorded."""


def _probe_values(model: Model, s: State):
    pw = jnp.einsum("qk,qk->q", model.probe_N, s.pw[model.probe_nbr])
    u = jnp.einsum("qk,qkd->qd", model.probe_N, s.u[model.probe_nbr])
    return pw, u


def _snapshot(model, s: State) -> dict:
    from .upw import interpolate

    return {
        "t": float(s.t), "nodes_x": np.asarray(s.x), "nodes_u": np.asarray(s.u), "nodes_pw": np.asarray(s.pw),
        "points_x": np.asarray(s.xp), "points_pw": np.asarray(interpolate(s.N, s.nbr, s.pw)),
        "points_J": np.asarray(s.J), "points_eps_p": np.asarray(s.eps_p),
    }


def _clock(s: State, t0, step0, dt) -> State:
    """The time of ``s`` as t0 + (steps since step0) × dt: accumulated step by step, t drifted by ~n·eps·t
    (float32 ended the column at 7.517 s instead of 7.5)."""
    return eqx.tree_at(lambda q: q.t, s, t0 + (s.step - step0).astype(t0.dtype) * dt)


def _run_chunk(integrator, model, params, state, dt, n):
    def body(s, _):
        s = _clock(integrator.step(model, params, s, dt), state.t, state.step, dt)
        return s, (s.t,) + _probe_values(model, s)

    return jax.lax.scan(body, state, None, length=n)


_jit_chunk = eqx.filter_jit(_run_chunk)


def _run_chunk_dynamic(integrator, model, params, state, dt, n, capacity: int):
    """``n`` steps (a traced count, ≤ ``capacity``): one compilation serves every chunk length.

    The records fill the first n rows of (capacity, …) buffers. A while loop, so not reverse-mode
    differentiable: used when nothing is traced; ``_run_chunk`` (a scan) otherwise.
    """
    rec0 = jax.eval_shape(lambda s: (s.t,) + _probe_values(model, s), state)
    buf = jax.tree_util.tree_map(lambda r: jnp.zeros((capacity,) + r.shape, r.dtype), rec0)

    def body(i, carry):
        s, buf = carry
        s = _clock(integrator.step(model, params, s, dt), state.t, state.step, dt)
        rec = (s.t,) + _probe_values(model, s)
        return s, jax.tree_util.tree_map(lambda b, r: b.at[i].set(r), buf, rec)

    return jax.lax.fori_loop(0, n, body, (state, buf))


_jit_dynamic_chunk = eqx.filter_jit(_run_chunk_dynamic)


def _advance(integrator, model, params, state, dt, n, capacity):
    """(state after n steps, records) on the host path: compiled once per capacity, whatever n and dt (both
    traced; dt in the state's dtype, so a float32 run stays float32)."""
    state, buf = _jit_dynamic_chunk(integrator, model, params, state, jnp.asarray(dt, state.t.dtype),
                                    jnp.asarray(n, jnp.int32), capacity)
    return state, jax.tree_util.tree_map(lambda b: b[:n], buf)


@eqx.filter_jit
def _rest_state(model, params, dtype):
    """The state at rest, compiled once per scene shape (op by op it took ~1 s of every call's set-up)."""
    return _initial_state(model, params, dtype)


def _is_traced(tree) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


class Failure(NamedTuple):
    """A failed host check: its name, a sentence, and where (``{"node" or "point": index, "x0", "x"}``)."""

    check: str  # "non-finite", "magnitude", "pores closed", "neighbour overflow" or "LME"
    message: str
    where: dict


def _check_inputs(scene: Scene, params: Params, dtype) -> None:
    """Host checks before anything is built: parameter ranges, the material law's own, the dtype."""
    _validate_params(params)  # again: a Params edited with eqx.tree_at skips __check_init__
    try:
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
    if not _is_traced(state.overflow) and bool(state.overflow):
        _check_capacity(model, state.xp, state.x)


def _magnitude_limits(scene: Scene, params: Params) -> tuple[float, float]:
    """|pw| [Pa] and |u| [m] beyond which a run is diverging: 1e6 × the largest pressure the scene can drive
    (the traction amplitude |load|, the overburden ρ g H under gravity, the stiffness D + Kw/n0 times an
    imposed strain, at least 1e-6 D) and 10 × the domain size."""
    size = float(np.ptp(scene.nodes, axis=0).max())
    load = abs(float(params.load))
    n0, D = float(params.n0), float(params.constrained_modulus)
    scales = [1e-6 * D, load if np.any(scene.traction) else 0.0]
    if scene.gravity:
        scales.append((n0 * float(params.rho_w) + (1 - n0) * float(params.rho_s)) * float(params.g) * size)
    if scene.prescribed is not None:
        scales.append((D + float(params.Kw) / n0) * load * float(np.abs(scene.prescribed).max()) / size)
    return 1e6 * max(scales), 10.0 * size


def _where(kind: str, index: int, x0, x) -> dict:
    return {kind: int(index), "x0": np.asarray(x0)[index].tolist(), "x": np.asarray(x)[index].tolist()}


def _check(model: Model, params: Params, s: State) -> Failure | None:
    """Host-side check of a chunk's last state: the first failed check, or None."""
    sc = model.scene
    pw, u = np.asarray(s.pw), np.asarray(s.u)
    finite = np.isfinite(pw) & np.isfinite(u).all(-1)
    if not finite.all():
        a = int(np.argmax(~finite))
        return Failure("non-finite", f"pore pressure or displacement is not finite at node {a} "
                       f"(initially at {sc.nodes[a].tolist()})", _where("node", a, sc.nodes, s.x))
    pw_limit, u_limit = _magnitude_limits(model.scene, params)
    a = int(np.argmax(np.abs(pw)))
    if abs(pw[a]) > pw_limit:
        return Failure("magnitude", f"|pw| = {abs(pw[a]):.4g} Pa at node {a} (initially at "
                       f"{sc.nodes[a].tolist()}) exceeds 1e6 x the pressure scale of the scene = "
                       f"{pw_limit:.4g} Pa: the run is diverging",
                       _where("node", a, sc.nodes, s.x))
    u_norm = np.linalg.norm(u, axis=-1)
    a = int(np.argmax(u_norm))
    if u_norm[a] > u_limit:
        return Failure("magnitude", f"|u| = {u_norm[a]:.4g} m at node {a} (initially at "
                       f"{sc.nodes[a].tolist()}) exceeds 10 x the domain size = {u_limit:.4g} m: the run is "
                       "diverging",
                       _where("node", a, sc.nodes, s.x))
    J = np.asarray(s.J)
    limit = 1.0 - float(params.n0)
    if np.any(J <= limit):
        p = int(np.argmin(J))
        return Failure("pores closed", f"J = {J[p]:.4g} <= 1 - n0 = {limit:.4g} (pores closed or inverted) "
                       f"at point {p} (x = {np.asarray(s.xp)[p].tolist()})",
                       _where("point", p, sc.points, s.xp))
    if bool(s.overflow):
        table = model.grid(s.xp, s.x, model.radius)
        p = int(np.argmax(np.asarray(table.count)))
        try:
            _neighbors.check(table)
            detail = "the table overflowed earlier in the run"
        except _neighbors.NeighborCapacityError as err:
            detail = str(err)
        return Failure("neighbour overflow", f"neighbour capacity overflow: {detail}",
                       _where("point", p, sc.points, s.xp))
    ok = np.asarray(s.lme_ok)
    if not np.all(ok):
        p = int(np.argmin(ok))
        return Failure("LME", f"LME Newton did not converge at point {p} "
                       f"(x = {np.asarray(s.xp)[p].tolist()}): it left the node cloud?",
                       _where("point", p, sc.points, s.xp))
    return None


def _time_step_bounds(model, params, state):
    """(CFL bound, diffusion bound) where they can be evaluated on the host (None when traced)."""
    try:  # concrete whenever the stiffness, porosity and densities are (e.g. differentiating k or tau0)
        dt_crit = critical_time_step(model.scene, params)
    except jax.errors.ConcretizationTypeError:
        dt_crit = None
    try:
        dt_diff = diffusion_time_step(model, params, state)
    except jax.errors.ConcretizationTypeError:
        dt_diff = None
    return dt_crit, dt_diff


def simulate(
    scene: Scene,
    params: Params,
    *,
    t_end: float | None = None,
    dt: float | None = None,
    dt_factor: float = 0.8,
    integrator="leapfrog",
    stabilization="adaptive",
    snapshot_times=None,
    chunk: int = 2000,
    adjoint=None,
    progress: bool = False,
    check_cfl: bool = True,
    dtype=None,
    initial_state=None,
    allow_changes=False,
    record_every: int = 1,
    warn_steps: int | None = 10**7,
    catch_interrupts: bool = True,
) -> Result:
    """Run ``scene`` with ``params`` from rest (or ``initial_state``) to ``t_end`` (default ``scene.t_end``).

    Arguments:
        dt: time step [s]; default ``dt_factor`` × the CFL bound h_min/Vc (Eq. 14). A dt above the bound
            is refused before the first step unless ``check_cfl=False``. The step is adjusted down so
            that a whole number of steps ends exactly at t_end.
        integrator: "leapfrog" (default, stable undrained) or "predictor-corrector" (the paper's), or an
            integrator object. stabilization: "adaptive" (default), "projection", "stable-pairing", "dme", "none".
        snapshot_times: times at which node/point fields are saved (default: the scene's, plus t_end).
        chunk: steps per compiled chunk (a while loop of traced length, or a ``lax.scan`` when
            differentiating); checks and progress run between chunks.
        adjoint: ``Plain()`` or ``Checkpointed(chunk)`` / "checkpointed" for reverse mode.
        progress: print steps/s and ETA to stderr between chunks.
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
        warn_steps: a ``LongRunWarning`` before the first step when the run has more steps (None: never).
        catch_interrupts: Ctrl-C (SIGINT) or SIGTERM stops the run at the next chunk boundary and returns
            what was computed, ``info["interrupted"]`` set; a second one aborts (main thread, host runs).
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
    with Interrupts(catch_interrupts and not _is_traced(params)) as stop:  # from here: set-up compiles too
        return _simulate(scene, params, t_end, dt, dt_factor, integrator, stabilization, snapshot_times, chunk,
                         adjoint, progress, check_cfl, dtype, initial_state, allow_changes, record_every,
                         warn_steps, stop)


def _simulate(scene, params, t_end, dt, dt_factor, integrator, stabilization, snapshot_times, chunk, adjoint,
              progress, check_cfl, dtype, initial_state, allow_changes, record_every, warn_steps, stop):
    integ = _integrators.get(integrator)
    stab = _stabilization.get(stabilization)
    t_end = float(scene.t_end if t_end is None else t_end)
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end = {t_end!r} must be > 0 s and finite")
    if isinstance(record_every, bool) or not (isinstance(record_every, numbers.Integral) and record_every >= 1):
        raise ValueError(f"record_every = {record_every!r} must be a whole number of steps >= 1")
    record_every = int(record_every)
    if isinstance(initial_state, Checkpoint):
        initial_state.check(scene, params, dtype or jnp.result_type(float), allow_changes=allow_changes)
        if dt is None and initial_state.dt is not None:
            dt = initial_state.dt  # the saved run's step: the continuation equals an uninterrupted run
        initial_state = initial_state.state
    t0 = 0.0 if initial_state is None else float(initial_state.t)
    if not t_end > t0:
        raise ValueError(f"t_end = {t_end!r} s must be after the initial state's t = {t0!r} s")
    adjoint = _adjoint(adjoint)
    traced = _is_traced(params)
    model = build_model(scene, params, stab)
    if initial_state is None:
        if scene.capacity is not None:  # else build_model sized the table from this very layout
            _check_capacity(model, scene.points, scene.nodes)
        state = _rest_state(model, params, dtype)
    else:
        _check_resume(model, params, initial_state)
        state = initial_state
    dt_crit, dt_diff = _time_step_bounds(model, params, state)
    if dt is None:
        if dt_crit is None:
            raise ValueError("pass dt explicitly when differentiating with respect to stiffness or densities")
        if not 0 < dt_factor:
            raise ValueError(f"dt_factor = {dt_factor!r} must be > 0")
        dt = dt_factor * min(dt_crit, dt_diff or math.inf)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt = {dt!r} must be a finite time step > 0 s")
    if check_cfl and dt_crit is not None and dt > dt_crit:
        raise ValueError(
            f"dt = {dt:.4g} s exceeds the CFL bound h/Vc = {dt_crit:.4g} s (Eq. 14, h = {scene.h_min:g} m); "
            "use a smaller dt or dt_factor < 1"
        )
    if check_cfl and dt_diff is not None and dt > dt_diff:
        raise ValueError(
            f"dt = {dt:.4g} s exceeds the pore-pressure diffusion bound 2/λ_max = {dt_diff:.4g} s (Darcy flow "
            f"with k = {float(params.k):.3g} m/s plus the stabilization's α-Laplacian); use a smaller dt"
        )
    n_steps = max(1, math.ceil((t_end - t0) / dt - 1e-9))
    if abs(n_steps * dt - (t_end - t0)) > 1e-9 * (t_end - t0):  # keep a dt that already fits: restarts match
        dt = (t_end - t0) / n_steps
    if isinstance(adjoint, Checkpointed):
        chunk = adjoint.chunk or max(1, int(math.sqrt(n_steps)))
    capacity = max(1, int(chunk))  # the host path's record buffers: one compilation whatever n_steps
    chunk = max(1, min(int(chunk), n_steps))
    n_records = -(-n_steps // record_every)
    warn_run_length(n_steps, n_records * (1 + len(scene.probes) * (1 + scene.dim)) * state.x.dtype.itemsize, dt,
                    warn_steps)

    first_step = 0 if initial_state is None else int(initial_state.step)
    snaps_req = sorted(set(scene.snapshot_times if snapshot_times is None else snapshot_times) | {t_end})
    snap_steps = sorted({round((ts - t0) / dt) for ts in snaps_req if t0 - 0.5 * dt < ts <= t_end + 0.5 * dt})

    if traced:  # scans: reverse mode needs a static trip count
        runner = _jit_checkpointed_chunk if isinstance(adjoint, Checkpointed) else _jit_chunk
    else:  # one compilation for every chunk length (snapshots and the last chunk cut chunks short)
        def runner(integ_, model_, params_, state_, dt_, n_):
            return _advance(integ_, model_, params_, state_, dt_, n_, capacity)

    records, snapshots = [], []
    if 0 in snap_steps:
        snapshots.append(_snapshot(model, state))
    step, report, diverged_at, interrupted = 0, None, None, None
    meter = _Progress(progress and not traced, n_steps, t0, dt)
    while step < n_steps:
        next_snap = min([s for s in snap_steps if s > step], default=n_steps)
        n = min(chunk, next_snap - step)
        chunk_start = state
        state, rec = runner(integ, model, params, state, dt, n)
        if not traced:
            rec = jax.tree_util.tree_map(np.asarray, rec)  # host memory: the device buffers are freed
            failure = _check(model, params, state)
            if failure is not None:
                state, k, diverged_at, report = _diagnose(integ, model, params, chunk_start, state, rec,
                                                          failure, first_step + step, dt, capacity)
                records.append(_thin(jax.tree_util.tree_map(lambda r, k=k: r[:k], rec), step, record_every, step + k))
                step += k
                snapshots.append(_snapshot(model, state))
                break
        records.append(_thin(rec, step, record_every, n_steps))
        step += n
        if traced:  # snapshots, progress and interrupts are the host's
            continue
        if step in snap_steps:
            snapshots.append(_snapshot(model, state))
        meter.update(step)
        if stop.signal is not None and step < n_steps:
            interrupted = {"step": first_step + step, "t": float(state.t), "signal": stop.signal}
            report = (f"interrupted by {stop.signal} at step {first_step + step}, t = {float(state.t):.6g} s "
                      f"({step}/{n_steps} steps of this run): the records end there")
            if step % record_every:  # the records end where the run stopped, off the cadence or not
                records.append(jax.tree_util.tree_map(lambda r: r[-1:], rec))
            if step not in snap_steps:
                snapshots.append(_snapshot(model, state))
            break
    wall = meter.close()

    times = jnp.concatenate([r[0] for r in records])
    pw = jnp.concatenate([r[1] for r in records])
    u = jnp.concatenate([r[2] for r in records])
    probes = {name: {"pw": pw[:, i], "u": u[:, i]} for i, (name, _) in enumerate(scene.probes)}
    info = {
        "scene": scene.name, "dt": dt, "dt_crit": dt_crit, "dt_diffusion": dt_diff, "n_steps": n_steps, "steps_run": step,
        "t_start": t0, "first_step": first_step, "record_every": record_every,
        "wall_time_s": wall, "integrator": integ.name, "stabilization": stab.name,
        "diverged_at": diverged_at, "interrupted": interrupted, "report": report,
    }
    return Result(times, probes, snapshots, state, info)


def _adjoint(adjoint):
    """``adjoint`` as a policy object (None: ``Plain()``; "plain" / "checkpointed" by name)."""
    if adjoint is None:
        return Plain()
    if isinstance(adjoint, str):
        names = {"plain": Plain, "checkpointed": Checkpointed}
        if adjoint not in names:
            raise ValueError(f"adjoint = {adjoint!r} is not an adjoint; valid names are {sorted(names)} "
                             "(or pass Plain() / Checkpointed(chunk))")
        return names[adjoint]()
    if not isinstance(adjoint, (Plain, Checkpointed)):  # ValueError, as every bad input: the CLI reports it
        raise ValueError(f"adjoint = {adjoint!r} is not an adjoint; pass Plain(), "  # noqa: TRY004
                         "Checkpointed(chunk), 'plain' or 'checkpointed'")
    return adjoint


def _thin(rec, step, every, last):
    """The records of steps step+1 .. step+len(rec) that fall on the cadence ``every`` (and the run's last
    step ``last``, so a history always ends where the run did)."""
    if every == 1:
        return rec
    count = rec[0].shape[0]
    index = np.arange(step + 1, step + count + 1)
    keep = np.nonzero((index % every == 0) | (index == last))[0]
    return jax.tree_util.tree_map(lambda r: r[keep], rec)


def _diagnose(integ, model, params, chunk_start, state, rec, failure, step0, dt, capacity):
    """(state where it failed, records to keep of the chunk, diverged_at, report) for a chunk whose last
    state failed ``failure``: the first bad record, then the replay finds the first failed check."""
    diverged_at = _first_bad(rec, step0, _magnitude_limits(model.scene, params)[0])
    found = _replay(integ, model, params, chunk_start, dt, diverged_at["step"] - step0, capacity)
    if found is not None:  # the first check that failed, on the state where it failed
        failure, k, bad, last_good = found
        diverged_at = {"step": step0 + k, "t": float(rec[0][k - 1])}  # the chunk's clock (the replay's differs by round-off)
        state = bad
    diverged_at.update(check=failure.check, **failure.where)
    report = (f"diverged at step {diverged_at['step']}, t = {diverged_at['t']:.6g} s: "
              f"{failure.check} check failed: {failure.message}")
    hint = _stale_dt_hint(model, params, chunk_start if found is None else last_good, dt)
    if hint:
        report += f". {hint}"
    if found is None:  # no single replayed step failed its checks: the state is the chunk's last, so are
        k = len(rec[0])  # the records (they agree with Result.final; the report names the first bad record)
    return state, k, diverged_at, report


class _Progress:
    """Steps, simulated time, steps/s and a human ETA on one stderr line, at most once a second."""

    def __init__(self, enabled, n_steps, t0, dt):
        self.enabled, self.n_steps, self.t0, self.dt = enabled, n_steps, t0, dt
        self.start = self.last = _time.perf_counter()

    def update(self, step):
        now = _time.perf_counter()
        if self.enabled and (now - self.last > 1.0 or step == self.n_steps):
            rate = step / (now - self.start)
            eta = format_duration((self.n_steps - step) / rate)
            print(f"\r  step {step:,}/{self.n_steps:,}  t = {self.t0 + step * self.dt:.4g} s  {rate:,.0f} steps/s  "
                  f"ETA {eta}   ", end="", file=sys.stderr, flush=True)
            self.last = now

    def close(self) -> float:
        if self.enabled:
            print(file=sys.stderr)
        return _time.perf_counter() - self.start


def _checkpointed_chunk(integrator, model, params, state, dt, n):
    fn = jax.checkpoint(lambda p, s: _run_chunk(integrator, model, p, s, dt, n))
    return fn(params, state)


_jit_checkpointed_chunk = eqx.filter_jit(_checkpointed_chunk)


REPLAY_WINDOW = 64  # steps before the first bad record re-run one at a time to find the first failed check


def _replay(integrator, model, params, state, dt, k_bad, capacity):
    """Re-run a failed chunk from its first state and check after each of the ``REPLAY_WINDOW`` steps up to
    the first bad record (step k_bad of the chunk): (failure, step in chunk, state, the state before), or
    None.

    The chunk's last state is usually all NaN, which hides *why* (pores closed, neighbour overflow, LME)
    and where; the check that fails first on the replayed states says it.
    """
    lead = max(k_bad - REPLAY_WINDOW, 0)
    if lead:
        state = _advance(integrator, model, params, state, dt, lead, capacity)[0]
    for k in range(lead + 1, k_bad + 1):
        before, state = state, _advance(integrator, model, params, state, dt, 1, capacity)[0]
        failure = _check(model, params, state)
        if failure is not None:
            return failure, k, state, before
    return None


def _stale_dt_hint(model, params, s, dt) -> str:
    """A sentence when dt exceeds the CFL bound of the deformed state s (compaction stiffens and shrinks)."""
    J, n = np.asarray(s.J), np.asarray(s.n)
    if not (np.all(np.isfinite(J)) and np.all(J > 0) and np.all(n > 0)):
        return ""
    vc = analytic.p_wave_speed(float(params.E), float(params.nu), n, float(params.rho_s), float(params.rho_w),
                               float(params.Kw))
    h = np.asarray(model.scene.point_spacing) * J ** (1.0 / model.scene.dim)
    bound = float(np.min(h / vc))
    if dt <= bound:
        return ""
    return (f"dt = {dt:.4g} s exceeds the CFL bound of the deformed state, {bound:.4g} s (the bound is checked "
            "at t = 0; compaction shrinks h and raises Kw/n): use a smaller dt or dt_factor")


def _first_bad(rec, step0, pw_limit):
    """Step and time of the first record of a chunk (its first step is step0 + 1) whose probe pw is
    non-finite or beyond ``pw_limit``; else the chunk's last step."""
    t = np.asarray(rec[0])
    pw = np.asarray(rec[1]).reshape(len(t), -1)
    bad = ~(np.abs(pw) <= pw_limit).all(axis=1)  # NaN compares False: bad
    k = int(np.argmax(bad)) if bad.any() else len(t) - 1
    return {"step": step0 + k + 1, "t": float(t[k])}
