"""``SaveAt``: what a run records, and when (after diffrax's ``SaveAt``)."""

from __future__ import annotations

import numbers
from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np


class SaveAt(eqx.Module):
    """What ``simulate`` records.

    Arguments:
        times: times [s] of the full snapshots (node and point fields; ``Result.snapshots``); None: the
            scene's, and always the end time.
        every: record the probes (and ``fn``) every this many steps, and at the last step.
        fn: ``fn(model, params, state) -> pytree`` of arrays recorded beside the probes, in the graph, at
            the same steps (``Result.saved``: each leaf with a leading time axis). It sees the state
            after the step, so a reaction force (``otmjax.reaction_force``), the effective stress
            (``lambda m, p, s: s.sigma``) or any function of them is recorded without restarts, and is
            differentiable: a calibration loss can read it.

    ``simulate(snapshot_times=..., record_every=...)`` are shorthands for ``SaveAt(times=..., every=...)``.
    """

    times: tuple | None = eqx.field(static=True, default=None, converter=lambda t: t if t is None else tuple(float(x) for x in t))
    every: int = eqx.field(static=True, default=1)
    fn: Callable | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        every = self.every
        if isinstance(every, bool) or not (isinstance(every, numbers.Integral) and every >= 1):
            raise ValueError(f"SaveAt(every={every!r}): every must be a whole number of steps >= 1")
        if self.fn is not None and not callable(self.fn):
            raise ValueError(f"SaveAt(fn={self.fn!r}): fn must be a function (model, params, state) -> pytree")


def resolve(saveat, snapshot_times, record_every) -> SaveAt:
    """The run's ``SaveAt`` from ``simulate``'s arguments (``saveat`` or its two shorthands, not both)."""
    if saveat is None:
        if isinstance(record_every, bool) or not (isinstance(record_every, numbers.Integral) and record_every >= 1):
            raise ValueError(f"record_every = {record_every!r} must be a whole number of steps >= 1")
        times = None if snapshot_times is None else tuple(float(t) for t in snapshot_times)
        return SaveAt(times=times, every=int(record_every))
    if not isinstance(saveat, SaveAt):
        raise ValueError(f"saveat = {saveat!r} must be an otmjax.SaveAt")  # noqa: TRY004 (a bad input, as every other)
    if snapshot_times is not None or record_every != 1:
        raise ValueError("pass saveat=SaveAt(times=..., every=...) or snapshot_times= / record_every=, not both")
    return saveat


def leaf_names(tree) -> list[str]:
    """The names of a pytree's leaves as HDF5 paths: ``{"reaction": x}`` -> ``reaction``, a bare array ->
    ``value``, tuples by index (``0``, ``1``)."""
    names = []
    for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]:
        parts = [str(getattr(k, "key", getattr(k, "idx", getattr(k, "name", k)))) for k in path]
        names.append("/".join(parts) or "value")
    return names


def check_fn(saveat: SaveAt, model, params, state) -> None:
    """Evaluate ``saveat.fn`` abstractly on the first state: a function that fails, or returns something
    other than arrays, is reported before the first step (ValueError naming it)."""
    if saveat.fn is None:
        return
    name = getattr(saveat.fn, "__name__", repr(saveat.fn))
    try:
        out = jax.eval_shape(saveat.fn, model, params, state)
    except Exception as err:  # any failure of user code: reported with its name, before the run
        raise ValueError(f"SaveAt(fn={name}) fails on the initial state: {type(err).__name__}: {err}") from err
    bad = [leaf for leaf in jax.tree_util.tree_leaves(out) if not isinstance(leaf, jax.ShapeDtypeStruct)]
    if bad:
        raise ValueError(f"SaveAt(fn={name}) must return a pytree of arrays; it returned {out!r}")
    names = leaf_names(out)
    clash = sorted({n for n in names if names.count(n) > 1 or not n.strip("/") or "//" in n})
    if clash:  # they name the /saved datasets of the HDF5 file
        raise ValueError(f"SaveAt(fn={name}) returns leaves whose names clash or are empty as HDF5 paths: {clash}")


def last_recorded_on(model, params, rec, state, fn):
    """``rec`` with its last row recorded anew on ``state`` whole (the chunks compute ``SaveAt.fn`` and the
    reactions only on the cadence and at their ends, ``adjoint.record``)."""
    fresh = _record_now(model, params, state, SaveAt(fn=fn))
    return jax.tree_util.tree_map(lambda r, f: np.concatenate([np.asarray(r)[:-1], np.asarray(f)[None]]), rec, fresh)


@eqx.filter_jit
def _record_now(model, params, state, save):
    from .adjoint import record

    return record(model, params, state, save)


def thin(rec, step, every, last):
    """The records of steps step+1 .. step+len(rec) (global step numbers: a resumed run keeps the cadence
    of the run it continues) that fall on the cadence ``every`` (and the run's last step ``last``, so a
    history always ends where the run did)."""
    if every == 1:
        return rec
    count = rec[0].shape[0]
    index = np.arange(step + 1, step + count + 1)
    keep = np.nonzero((index % every == 0) | (index == last))[0]
    return jax.tree_util.tree_map(lambda r: r[keep], rec)
