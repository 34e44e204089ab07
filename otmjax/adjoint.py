"""Adjoint policies: they own the compiled time loop of a chunk of steps, and so how reverse mode
differentiates it (after diffrax's ``AbstractAdjoint``). ``simulate`` runs chunks between host checks;
each chunk is one call of ``adjoint.runner(...)``.

Plain: one ``lax.scan`` per chunk (reverse mode stores every step's residuals). Checkpointed: each chunk
under ``jax.checkpoint`` (memory ~ √steps). Outside reverse mode (nothing traced) both run the same
``fori_loop`` of traced length, compiled once whatever the chunk lengths.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from . import checks as _checks
from . import conditions as _conditions
from . import kernels as _kernels
from . import plates as _plates
from . import stabilization as _stabilization
from .saveat import SaveAt


def _clock(s, t0, step0, dt):
    """The time of ``s`` as t0 + (steps since step0) × dt: accumulated step by step, t drifted by ~n·eps·t
    (float32 ended the column at 7.517 s instead of 7.5)."""
    return eqx.tree_at(lambda q: q.t, s, t0 + (s.step - step0).astype(t0.dtype) * dt)


def probe_values(model, s):
    """(pw (Q,), u (Q, d)) at the scene's probes: the fields interpolated with the probes' LME weights, or pw
    read from the material points around each where the scene asks (``Scene.probe_reading``)."""
    if model.probe_W is None:
        pw = jnp.einsum("qk,qk->q", model.probe_N, s.pw[model.probe_nbr])
    else:
        pts = model.probe_points
        pw = jnp.einsum("qm,qm->q", model.probe_W, jnp.einsum("qmk,qmk->qm", s.N[pts], s.pw[s.nbr[pts]]))
    u = jnp.einsum("qk,qkd->qd", model.probe_N, s.u[model.probe_nbr])
    return pw, u


def record(model, params, s, save: SaveAt | None, last=None):
    """One record: (t, probe pw, probe u, ``save.fn``'s pytree or (), the plates' displacement and force,
    the supports' reactions). With ``save.every`` > 1 and ``last()`` the chunk's last step, ``fn`` and the
    reactions (a pass over the neighbour table each) are computed only on the steps the host keeps (on
    the cadence, and the chunk's last), zeros on the others, which ``saveat.thin`` drops."""
    def extra(s):
        saved = () if save is None or save.fn is None else save.fn(model, params, s)
        return saved, _conditions.records(model, params, s)

    shapes = jax.eval_shape(extra, s)
    if save is None or save.every == 1 or last is None or not jax.tree_util.tree_leaves(shapes):
        saved, (reactions, moved) = extra(s)
    else:
        due = (s.step % save.every == 0) | (s.step == last())
        saved, (reactions, moved) = jax.lax.cond(
            due, extra, lambda s: jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes), s)
    return (s.t, *probe_values(model, s), saved, {**_plates.records(model.scene, s), **moved}, reactions)


def _one_step(integrator, model, params, s, start, dt):
    """One step of the loop, checking the state it starts from: read from the loop's carry, the checks have
    no producer for XLA to fuse into them (checking the new state duplicated part of the step into the
    reductions: +12 % a step without re-mapping). The loop checks its last state after it (``_checked``)."""
    s = _checks.update_status(model, params, s)
    return _clock(integrator.step(model, params, s, dt), start.t, start.step, dt)


def _checked(model, params, out):
    """(state, records) with the state checked: the last state of a chunk, which no step started from."""
    s, rec = out
    return _checks.update_status(model, params, s), rec


def _run_chunk(integrator, model, params, state, dt, n, save=None, meter=None, remat_steps=False):
    """``n`` steps (static) as a ``lax.scan``: (state, records), each record stacked along the steps.

    With a ``meter`` (``progress.ProgressMeter``), scans of ``meter.every`` steps inside a scan over them,
    the meter called from the graph after each: progress under jit / grad / vmap without a branch per step.
    """

    def body(s, _):
        s = _one_step(integrator, model, params, s, state, dt)
        return s, record(model, params, s, save, lambda: state.step + n)

    if remat_steps:
        body = jax.checkpoint(body, prevent_cse=False, policy=_kernels.STEP_REMAT_POLICY)
    every = 0 if meter is None else meter.every or max(1, getattr(meter, "n_steps", n) // 100)
    if not every or every >= n:
        out = _checked(model, params, jax.lax.scan(body, state, None, length=n))
        if meter is not None:  # at least at the chunk's end
            jax.debug.callback(meter.from_graph, out[0].step)
        return out

    def block(s, _):
        s, rec = jax.lax.scan(body, s, None, length=every)
        jax.debug.callback(meter.from_graph, s.step)
        return s, rec

    blocks, rest = divmod(n, every)
    s, rec = jax.lax.scan(block, state, None, length=blocks)
    rec = jax.tree_util.tree_map(lambda r: r.reshape((blocks * every,) + r.shape[2:]), rec)
    if rest:
        s, tail = jax.lax.scan(body, s, None, length=rest)
        rec = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), rec, tail)
        jax.debug.callback(meter.from_graph, s.step)
    return _checked(model, params, (s, rec))


_jit_chunk = _kernels.jit(_run_chunk)


def _checkpointed_chunk(integrator, model, params, state, dt, n, save=None, meter=None):
    """A chunk under ``jax.checkpoint``, each step in it too: reverse mode keeps the chunk's states, not each
    step's residuals (the 1,600-point column's vjp of 100 steps: 11.0 → 6.5 ms a step without re-mapping,
    19.1 → 16.0 re-mapped; 16 points: unchanged)."""
    fn = jax.checkpoint(lambda p, s: _run_chunk(integrator, model, p, s, dt, n, save, meter, remat_steps=True))
    return fn(params, state)


def _checkpointed_blocks(integrator, model, params, state, dt, n, block, save=None, meter=None):
    """``n`` steps as ⌊n/block⌋ checkpointed chunks of ``block`` steps in one ``lax.scan``, then the rest: one
    program whatever the number of chunks (as separate calls under ``jax.jit`` each chunk was inlined: 100
    chunks of the 16-point column took over 20 minutes and 7.7 GB to compile)."""
    blocks, rest = divmod(n, block)
    s, rec = state, None
    if blocks:
        s, rec = jax.lax.scan(lambda s, _: _checkpointed_chunk(integrator, model, params, s, dt, block, save, meter),
                              s, None, length=blocks)
        rec = jax.tree_util.tree_map(lambda r: r.reshape((blocks * block,) + r.shape[2:]), rec)
    if rest:
        s, tail = _checkpointed_chunk(integrator, model, params, s, dt, rest, save, meter)
        rec = tail if rec is None else jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), rec, tail)
    return s, rec


_jit_checkpointed_blocks = _kernels.jit(_checkpointed_blocks)


def _run_chunk_dynamic(integrator, model, params, state, dt, n, capacity: int, save=None):
    """``n`` steps (a traced count, ≤ ``capacity``): one compilation serves every chunk length.

    The records fill the first n rows of (capacity, …) buffers. A while loop, so not reverse-mode
    differentiable: used when nothing is traced.
    """
    rec0 = jax.eval_shape(lambda s: record(model, params, s, save), state)
    buf = jax.tree_util.tree_map(lambda r: jnp.zeros((capacity,) + r.shape, r.dtype), rec0)

    def body(i, carry):
        s, buf = carry
        s = _one_step(integrator, model, params, s, state, dt)
        return s, jax.tree_util.tree_map(lambda b, r: b.at[i].set(r), buf, record(model, params, s, save,
                                                                                   lambda: state.step + n))

    return _checked(model, params, jax.lax.fori_loop(0, n, body, (state, buf)))


_jit_dynamic_chunk = _kernels.jit(_run_chunk_dynamic)


def _advance(integrator, model, params, state, dt, n, capacity, save=None):
    """(state after n steps, records) on the host path: compiled once per capacity, whatever n and dt (both
    traced; dt in the state's dtype, so a float32 run stays float32)."""
    state, buf = _jit_dynamic_chunk(integrator, model, params, state, jnp.asarray(dt, state.t.dtype),
                                    jnp.asarray(n, jnp.int32), capacity, save)
    return state, jax.tree_util.tree_map(lambda b: b[:n], buf)


class AbstractAdjoint(eqx.Module):
    """A policy for the time loop. ``chunk_length`` picks the steps per compiled chunk; ``runner`` returns
    ``run(integrator, model, params, state, dt, n) -> (state, records)`` for one chunk."""

    def chunk_length(self, n_steps: int, chunk: int) -> int:
        return chunk

    def loop_length(self, n_steps: int, chunk: int, traced: bool) -> int:
        """The steps of each call of the runner (``simulate``'s host loop checks and reports between calls)."""
        return chunk

    def runner(self, traced: bool, capacity: int, save: SaveAt | None, meter=None, chunk: int | None = None) -> Callable:
        """The chunk runner; ``meter`` (traced runs) is called from the graph as the steps go; ``chunk`` is
        ``chunk_length``'s answer."""
        raise NotImplementedError

    @staticmethod
    def _host_runner(capacity, save):
        def run(integrator, model, params, state, dt, n):
            return _advance(integrator, model, params, state, dt, n, capacity, save)

        return run


class Plain(AbstractAdjoint):
    """Reverse mode straight through the scan: memory grows like the number of steps."""

    def runner(self, traced, capacity, save, meter=None, chunk=None):
        if not traced:
            return self._host_runner(capacity, save)
        return lambda integ, model, params, state, dt, n: _jit_chunk(integ, model, params, state, dt, n, save, meter)


class Checkpointed(AbstractAdjoint):
    """Reverse mode with each chunk under ``jax.checkpoint``: memory ~ chunks·state + chunk·residuals,
    i.e. ~√steps when ``chunk ≈ √steps`` (the default when passed as ``adjoint="checkpointed"``)."""

    chunk: int | None = eqx.field(static=True, default=None)

    def chunk_length(self, n_steps, chunk):
        return self.chunk or max(1, int(math.sqrt(n_steps)))

    def loop_length(self, n_steps, chunk, traced):
        return n_steps if traced else chunk  # traced: the runner scans over the checkpointed chunks itself

    def runner(self, traced, capacity, save, meter=None, chunk=None):
        if not traced:
            return self._host_runner(capacity, save)
        block = chunk or self.chunk or 1

        def run(integ, model, params, state, dt, n):
            return _jit_checkpointed_blocks(integ, model, params, state, dt, n, block, save, meter)

        return run


def critical_bound(model, params) -> float:
    """The CFL bound on the host: ``Bounded`` moves dt with the diffusion bound only."""
    from .timestep import critical_time_step

    try:
        return critical_time_step(model.scene, params)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        raise ValueError("Bounded chooses dt in the graph from the diffusion bound only: the CFL bound's fields "
                         "(E, nu, n0, rho_s, rho_w, Kw) must not be traced; pass a fixed dt to fit them") from None


def bounded_steps(model, params, state, t_span, capacity, dt_factor, dt_crit):
    """(steps to run, steps the bound asks for, dt) of a ``Bounded`` run over ``t_span`` seconds: dt_factor ×
    the smaller of the CFL bound ``dt_crit`` and the diffusion bound at these params (traced), the step count
    as ``simulate`` rounds it (dt = t_span / steps) and capped at ``capacity`` steps. JAX scalars; not
    differentiated (a step count)."""
    from .timestep import diffusion_eigenvalue

    lam = diffusion_eigenvalue(model, params, state)
    bound = dt_factor * jnp.minimum(dt_crit, jnp.where(lam > 0, 2.0 / jnp.where(lam > 0, lam, 1.0), jnp.inf))
    needed = jnp.ceil(t_span / bound - 1e-9).astype(jnp.int32)
    steps = jnp.clip(needed, 1, capacity)
    return steps, needed, jnp.asarray(t_span / steps, state.t.dtype)


def _bounded_run(integrator, model, params, state, dt_cap, n, block, dt_factor, dt_crit, save=None):
    """The ``Bounded`` run: ``n`` steps' worth of chunks of ``block`` steps in one scan; the first chunks, as
    many as this call's steps fill, run (checkpointed; the last one's steps past the run's end leave the
    state as it is), the others are skipped (``lax.cond``): their records repeat the last one with the
    clock going on past the end, so interpolating in time reads the run."""
    capacity = -(-n // block)
    steps, _, dt = bounded_steps(model, params, state, n * dt_cap, n, dt_factor, dt_crit)
    blocks = -(-steps // block)

    def chunk(p, s0):
        def body(s, k):  # a step past the run's end keeps the state: the run takes ``steps`` steps, not blocks
            # (a branch, not a select over the state: the select cost 1.5x a step on a 640-point column)
            new = jax.lax.cond(s.step - state.step < steps, lambda s: _one_step(integrator, model, p, s, s0, dt),
                               lambda s: s, s)
            rec = record(model, p, new, save)
            return new, (s0.t + (k + 1).astype(s0.t.dtype) * dt, *rec[1:])  # the step's clock, as _clock's

        step = jax.checkpoint(body, prevent_cse=False, policy=_kernels.STEP_REMAT_POLICY)
        return _checked(model, p, jax.lax.scan(step, s0, jnp.arange(block)))

    def run(s, i):
        return jax.checkpoint(chunk)(params, s)

    def hold(s, i):
        rec = record(model, params, s, save)
        rec = jax.tree_util.tree_map(lambda r: jnp.broadcast_to(r, (block,) + jnp.shape(r)), rec)
        times = s.t + dt * (i * block - steps + jnp.arange(1, block + 1, dtype=s.t.dtype))
        return s, (times, *rec[1:])

    s, rec = jax.lax.scan(lambda s, i: jax.lax.cond(i < blocks, run, hold, s, i), state, jnp.arange(capacity))
    return s, jax.tree_util.tree_map(lambda r: r.reshape((capacity * block,) + r.shape[2:]), rec)


_jit_bounded_run = _kernels.jit(_bounded_run)


class Bounded(AbstractAdjoint):
    """dt chosen in the graph at each run's parameters, without recompiling: for fits whose iterates move
    the diffusion bound (k, τ0; ``calibrate`` uses it when no dt is given). The run is compiled for
    ``max_steps`` (pass ``dt = t_span / max_steps`` to ``simulate``: the smallest dt it may take) as chunks
    of ``block`` steps; each run takes dt_factor × its own bound, its step count rounded as ``simulate``
    rounds it (so its dt is simulate's), and skips the chunks it does not need, so a run needing a tenth of
    the steps costs about a tenth. Reverse mode as ``Checkpointed(block)``. Traced runs only; ``final.step``
    is the steps it took, and ``bounded_steps`` says how many the bound asked for (more than the capacity:
    dt above the bound).
    """

    block: int | None = eqx.field(static=True, default=None)
    dt_factor: float = eqx.field(static=True, default=0.8)

    def chunk_length(self, n_steps, chunk):
        return self.block or max(1, math.isqrt(n_steps))

    def loop_length(self, n_steps, chunk, traced):
        return n_steps

    def runner(self, traced, capacity, save, meter=None, chunk=None):
        if not traced:
            raise ValueError("Bounded is for traced runs (jit / grad: calibrate); a concrete run chooses its "
                             "own dt (dt=None)")
        if save is not None and save.every != 1:
            raise ValueError("Bounded records every step (SaveAt(every=1))")
        block = chunk or self.chunk_length(0, None)

        def run(integ, model, params, state, dt, n):
            return _jit_bounded_run(integ, model, params, state, dt, n, block, self.dt_factor,
                                    critical_bound(model, params), save)

        return run


ADJOINTS = {"plain": Plain, "checkpointed": Checkpointed, "bounded": Bounded}


def get(adjoint) -> AbstractAdjoint:
    """``adjoint`` as a policy object (None: ``Plain()``; "plain" / "checkpointed" by name)."""
    if adjoint is None:
        return Plain()
    if isinstance(adjoint, str):
        if adjoint not in ADJOINTS:
            raise ValueError(f"adjoint = {adjoint!r} is not an adjoint; valid names are {sorted(ADJOINTS)} "
                             "(or pass Plain() / Checkpointed(chunk))")
        return ADJOINTS[adjoint]()
    if not isinstance(adjoint, AbstractAdjoint):  # ValueError, as every bad input: the CLI reports it
        raise ValueError(f"adjoint = {adjoint!r} is not an adjoint; pass Plain(), "  # noqa: TRY004
                         "Checkpointed(chunk), 'plain' or 'checkpointed'")
    return adjoint


def make_step(scene, params, *, integrator="leapfrog", stabilization=_stabilization.DEFAULT, dtype=None):
    """``(init, step)`` for a loop of your own (as jax-md's ``simulate.nve``): ``init()`` is the state at rest,
    ``step(state, dt)`` the state one step later, health checks included (``state.status``). Both pure
    and jittable; ``step.model`` is the built model (probe weights, neighbour grid) for reading fields, and
    ``step.run(state, dt, n) -> (state, records)`` the jitted loop ``simulate`` compiles: ``n`` (static)
    steps in one ``lax.scan``, recording time and probes at each (what ``benchmarks/`` time). Build them
    inside a differentiated function to differentiate with respect to ``params``."""
    from . import integrators as _integrators
    from .step import build_model, initial_state

    integ = _integrators.get(integrator)
    model = build_model(scene, params, _stabilization.get(stabilization, scene, integ))

    def init():
        return initial_state(model, params, dtype)

    def step(state, dt):
        return _checks.update_status(model, params, _one_step(integ, model, params, state, state, dt))

    def run(state, dt, n):
        return _jit_chunk(integ, model, params, state, dt, n)

    step.model = model
    step.run = run
    return init, step
