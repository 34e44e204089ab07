"""``sweep``: one run per member of a batch of Params, as ``jax.vmap`` of ``simulate``, sharded over devices.

A batched Params has some leaves with a leading batch axis (``batch_params`` builds one); the other
leaves stay scalars and are closed over, so they remain concrete (the neighbour table and CFL bound
are computed from them once). All members share one time step, so their histories line up. With
several devices the batch is split across them (``NamedSharding`` over a 1-D mesh ``"batch"``); the same
code runs on one CPU, on N simulated host devices, on GPUs.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Float

from . import kernels
from . import stabilization as _stabilization
from .params import Params, field_names
from .regions import split_name
from .scene import Scene
from .simulate import simulate
from .step import build_model, rest_state
from .timestep import critical_time_step, diffusion_time_step

_SIMULATE_DEFAULTS = {name: p.default for name, p in inspect.signature(simulate).parameters.items()}


class SweepResult(eqx.Module):
    """What ``sweep`` / ``sensitivities`` return.

    ``params``: the batch (B members); ``times (n,)``; ``probes[name] = {"pw": (B, n), "u": (B, n, d)}``;
    ``sensitivities[name][field] (B, n)``: d pw / d field (or d pw / d log field), None from ``sweep``;
    ``info``: dt, n_steps, batch size, devices used, diverged members (``diverged``: indices of the members
    that failed a check of ``checks.CHECKS`` at some step; ``diverged_at``: member, first failed step, its
    time, the check and the member's swept values; ``report``: that in a sentence), compile_s (trace and
    compile) and run_s (the batched run) [s].
    """

    params: Params
    times: Float[Array, " steps"]
    probes: dict
    sensitivities: dict | None
    info: dict = eqx.field(static=True)


def batch_params(params: Params, *, mode: str = "grid", **values) -> Params:
    """A batched Params: the named fields take the given values, the others stay scalars.

    ``mode="grid"``: every combination (B = product of the lengths; the first field varies slowest, so
    ``result.probes[name]["pw"].reshape(len(a), len(b), -1)`` indexes [i_a, i_b]). ``mode="zip"``: the
    i-th values together (all of one length B).
    """
    if not values:
        raise ValueError("batch_params needs at least one field=values")
    arrays = {name: np.atleast_1d(np.asarray(v, dtype=float)) for name, v in values.items()}
    if mode == "grid":
        combos = np.array(list(itertools.product(*arrays.values())), dtype=float)
        columns = {name: combos[:, j] for j, name in enumerate(arrays)}
    elif mode == "zip":
        lengths = {name: len(a) for name, a in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"mode='zip' needs values of one length, got {lengths}")
        columns = arrays
    else:
        raise ValueError(f"mode = {mode!r}; valid modes are 'grid' and 'zip'")
    return params.replace(**{name: jnp.asarray(c) for name, c in columns.items()})


def batched_fields(params: Params) -> tuple[list[str], int]:
    """The names of the leaves with a leading batch axis and the batch size B (they must agree); a region's
    value is named "k@clay"."""
    sizes = {name: jnp.shape(params.get(name)) for name in params.names()}
    names = [name for name, shape in sizes.items() if len(shape) > 0]
    if not names:
        raise ValueError("params has no batched field: build one with batch_params(params, k=[...])")
    bad = {name: sizes[name] for name in names if len(sizes[name]) != 1}
    lengths = {sizes[name][0] for name in names}
    if bad or len(lengths) != 1:
        raise ValueError(f"batched fields must be 1-D of one length, got {({n: sizes[n] for n in names})}")
    if "gamma_lme" in names:
        raise ValueError("gamma_lme sizes the neighbour table, which is static: sweep it with a Python loop")
    return names, lengths.pop()


def members(params: Params) -> list[Params]:
    """The batch as a list of scalar Params."""
    names, size = batched_fields(params)
    return [params.replace(**{name: params.get(name)[i] for name in names}) for i in range(size)]


def time_step(scene: Scene, params_list, sim_kwargs: dict) -> float:
    """One dt for every member, as ``simulate`` would choose it for the most demanding one: ``dt`` if
    given, else ``dt_factor`` × the smaller of the CFL bound (Eq. 14, smallest over the members) and the
    pore-pressure diffusion bound (at the largest k and τ0 of the batch, which only raise it, when they are
    all that varies; else per member). Removes ``dt`` and ``dt_factor`` from ``sim_kwargs``."""
    dt = sim_kwargs.pop("dt", None)
    factor = sim_kwargs.pop("dt_factor", _SIMULATE_DEFAULTS["dt_factor"])
    if dt is not None:
        return float(dt)
    if not factor > 0:
        raise ValueError(f"dt_factor = {factor!r} must be > 0")
    params_list = list(params_list)
    names = list(dict.fromkeys(n for p in params_list for n in p.names()))
    varying = {name for name in names if len({float(p.get(name)) for p in params_list}) > 1}
    if {split_name(name)[0] for name in varying} <= {"k", "tau0", "load"}:  # k@clay too: the largest of each
        raise_ = [name for name in names if split_name(name)[0] in ("k", "tau0")]
        params_list = [params_list[0].replace(**{name: max(float(p.get(name)) for p in params_list)
                                                 for name in raise_})]
    stab = run_stabilization(scene, sim_kwargs)
    bound = min(critical_time_step(scene, p) for p in params_list)
    for p in params_list:
        model = build_model(scene, p, stab)
        bound = min(bound, diffusion_time_step(model, p, rest_state(model, p)))
    return factor * bound


def run_stabilization(scene: Scene, sim_kwargs: dict):
    """The strategy a run of ``scene`` with ``sim_kwargs`` uses (simulate's defaults where not given)."""
    return _stabilization.get(sim_kwargs.get("stabilization", _SIMULATE_DEFAULTS["stabilization"]), scene,
                              sim_kwargs.get("integrator", _SIMULATE_DEFAULTS["integrator"]))


def traced_run(scene: Scene, params: Params, **sim_kwargs):
    """``simulate`` for use inside ``jax.jit``: what does not depend on traced fields (neighbour table,
    probe weights, ...) is evaluated at trace time, as ``simulate`` expects; pass ``dt``. Without a
    checkpointed adjoint the run is one scan (no host checks run under a trace anyway): the chunks of
    simulate's host loop would each be inlined into the compiled program."""
    save = sim_kwargs.get("saveat")
    if save is None:
        sim_kwargs = {"snapshot_times": ()} | sim_kwargs
    elif save.times is None:  # no snapshots by default: they are the host's
        sim_kwargs = sim_kwargs | {"saveat": dataclasses.replace(save, times=())}
    sim_kwargs = {"chunk": 1 << 62} | sim_kwargs
    with jax.ensure_compile_time_eval():
        return simulate(scene, params, **sim_kwargs)


_STATUS = "__status__"  # the members' (State.status, State.failed_step), beside their probe records


def _member_run(scene, base, probes, sim_kwargs):
    """leaves -> (times, {probe: {"pw", "u"}, _STATUS: (status, failed step)}) for one member whose fields
    ``leaves`` are traced."""

    def run(leaves):
        res = traced_run(scene, base.replace(**leaves), **sim_kwargs)
        records = {name: res.probes[name] for name in probes}
        return res.times, records | {_STATUS: (res.final.status, res.final.failed_step)}

    return run


def _prepare(scene, params_batch, probes, sim_kwargs):
    names, size = batched_fields(params_batch)
    _stabilization.refuse_unused_tau0(names, scene, sim_kwargs, "the batch")
    valid = [name for name, _ in scene.probes]
    probes = valid if probes is None else list(probes)
    unknown = sorted(set(probes) - set(valid))
    if unknown:
        raise ValueError(f"unknown probe(s) {unknown}; scene {scene.name!r} has probes {valid}")
    kwargs = dict(sim_kwargs)
    batch = members(params_batch)
    kwargs["dt"] = time_step(scene, batch, kwargs)
    return names, size, probes, batch[0], kwargs


def _run_batched(fn, leaves: dict, size: int, devices):
    """``jax.jit(jax.vmap(fn))`` on ``leaves`` (each (B,)), split over ``devices`` when there are several:
    the batch is padded to a multiple of the device count (repeating the last member), then trimmed.
    Returns (outputs, timing: devices, compile_s (trace + compile), run_s)."""
    devices = list(jax.devices() if devices is None else devices)
    pad = (-size) % len(devices)
    if len(devices) > 1:
        leaves = {k: jnp.concatenate([v, jnp.repeat(v[-1:], pad)]) for k, v in leaves.items()}
        leaves = jax.device_put(leaves, NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch")))
    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(fn), compiler_options=kernels.compiler_options()).lower(leaves).compile()
    middle = time.perf_counter()
    out = jax.block_until_ready(compiled(leaves))
    if jax.process_count() > 1:  # jax.distributed: each process ran its devices' shard; every one gets all
        from jax.experimental import multihost_utils

        out = multihost_utils.process_allgather(out, tiled=True)
    timing = {"devices": len(devices), "processes": jax.process_count(), "compile_s": middle - start,
              "run_s": time.perf_counter() - middle}
    return (jax.tree_util.tree_map(lambda x: x[:size], out) if pad else out), timing


def sweep(scene: Scene, params_batch: Params, *, probes=None, devices=None, **sim_kwargs) -> SweepResult:
    """Run ``scene`` once per member of ``params_batch`` (vmapped, one compiled program).

    Arguments:
        params_batch: Params whose swept fields have a leading batch axis (``batch_params``).
        probes: probe names to record (default: all of the scene's).
        devices: devices to shard the batch over (default ``jax.devices()``).
        sim_kwargs: passed to ``simulate`` (t_end, dt or dt_factor, integrator, stabilization, ...);
            dt is common to the batch: by default ``dt_factor`` × the smallest member's CFL bound.
    Returns:
        ``SweepResult`` with ``probes[name]["pw"] (B, n)``. A member that went unstable has its index,
        step and failed check in ``info["diverged"]`` / ``info["diverged_at"]`` (checked in the graph).
    """
    names, size, probes, base, kwargs = _prepare(scene, params_batch, probes, sim_kwargs)
    leaves = {name: jnp.asarray(params_batch.get(name)) for name in names}
    (times, records), timing = _run_batched(_member_run(scene, base, probes, kwargs), leaves, size, devices)
    info = _info(kwargs, times[0], records, size, timing, params_batch)
    return SweepResult(params_batch, times[0], records, None, info)


def sensitivities(scene: Scene, params_batch: Params, *, wrt=("k",), log: bool = False, probes=None,
                  devices=None, **sim_kwargs) -> SweepResult:
    """Probe histories and their derivatives d pw / d field for every member (vmap of ``jax.jacfwd``).

    Forward mode: one tangent per field of ``wrt``, so the cost is ~(1 + len(wrt)) runs per member and
    the memory that of a forward run. ``log=True`` gives d pw / d log field = field · d pw / d field.
    Returns a ``SweepResult`` with ``sensitivities[probe][field] (B, n)`` [Pa per unit of the field].
    """
    wrt = (wrt,) if isinstance(wrt, str) else tuple(wrt)
    unknown = sorted(name for name in wrt if split_name(name)[0] not in field_names())
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} in wrt; valid names are {field_names()} "
                         "(or 'field@region')")
    _stabilization.refuse_unused_tau0(wrt, scene, sim_kwargs, "wrt")
    names, size, probes, base, kwargs = _prepare(scene, params_batch, probes, sim_kwargs)
    leaves = {name: jnp.broadcast_to(jnp.asarray(params_batch.get(name)), (size,))
              for name in dict.fromkeys(names + list(wrt))}
    run = _member_run(scene, base, probes, kwargs)

    def member(fields):
        def pw_of(x):
            times, rec = run({**fields, **{name: x[j] for j, name in enumerate(wrt)}})
            pw = {name: rec[name]["pw"] for name in probes}
            return pw, (times, rec)

        x = jnp.stack([fields[name] for name in wrt])
        jac, (times, rec) = jax.jacfwd(pw_of, has_aux=True)(x)
        scale = x if log else jnp.ones_like(x)
        sens = {p: {name: jac[p][:, j] * scale[j] for j, name in enumerate(wrt)} for p in probes}
        return times, rec, sens

    (times, records, sens), timing = _run_batched(member, leaves, size, devices)
    info = _info(kwargs, times[0], records, size, timing, params_batch) | {"wrt": wrt, "log": log}
    return SweepResult(params_batch, times[0], records, sens, info)


def _info(kwargs, times, records, size, timing, params_batch):
    """Run metadata, with every member that diverged named with its step and the check that failed: the
    checks ran in the graph at every step of every member (``State.status``)."""
    from .checks import check_name

    status, failed_step = (np.asarray(a) for a in records.pop(_STATUS))
    diverged_at, batch = [], members(params_batch)
    for i in np.nonzero(status)[0]:
        step = int(failed_step[i])
        values = {name: float(batch[i].get(name)) for name in batched_fields(params_batch)[0]}
        diverged_at.append({"member": int(i), "step": step, "t": step * kwargs["dt"],  # members start at rest
                            "check": check_name(status[i]), "params": values})
    report = "; ".join(f"member {d['member']} ({', '.join(f'{k}={v:.4g}' for k, v in d['params'].items())}) "
                       f"diverged at step {d['step']}, t = {d['t']:.6g} s: {d['check']} check failed"
                       for d in diverged_at) or None
    return {"dt": kwargs["dt"], "n_steps": int(times.shape[0]), "batch": size,
            "diverged": [d["member"] for d in diverged_at], "diverged_at": diverged_at, "report": report} | timing
