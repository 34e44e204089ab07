"""Runs across processes and hosts with ``jax.distributed`` (issue 20): the engine is JAX's own.

Every process runs the same script and calls ``jax.distributed.initialize()`` first (on SLURM, Open MPI
or Kubernetes it reads the cluster's environment; elsewhere pass ``coordinator_address="host0:1234",
num_processes=N, process_id=i``). Then:

- ``sweep`` / ``sensitivities`` shard their batch over ``jax.devices()``, the devices of every process,
  and give every process all members' records (``multihost_utils.process_allgather``);
- ``multistart`` (here) spreads the starts of a calibration over the processes, each fitting its share,
  and gives every process every start's result and the best.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import numpy as np


def multistart(scene, params, data: Mapping, starts: Sequence[Mapping], **calibrate_kwargs) -> dict:
    """``calibrate`` from each start of ``starts`` (``{field: value}``, the other fields from ``params``),
    start i on process i mod ``jax.process_count()``.

    Returns ``{"fitted" (n_starts, n_fit), "loss" (n_starts,), "best": index, "best_params": Params,
    "fit": names, "local": {index: CalibrationResult}}`` on every process: the table from all processes
    (the last loss of each fit: the least-squares methods' Σ r², Adam's best loss), ``local`` the full
    results of this process's own starts.
    """
    from .calibrate import calibrate

    starts = [dict(s) for s in starts]
    if not starts:
        raise ValueError("multistart needs at least one start")
    fit = calibrate_kwargs.get("fit", ("k", "tau0"))
    fit = (fit,) if isinstance(fit, str) else tuple(fit)
    n, me = jax.process_count(), jax.process_index()
    table = np.full((len(starts), len(fit) + 1), np.nan)
    local = {}
    for i, start in enumerate(starts):
        if i % n != me:
            continue
        res = calibrate(scene, params.replace(**start), data, **calibrate_kwargs)
        local[i] = res
        table[i] = [float(res.params.get(name)) for name in fit] + [float(np.min(res.loss_history))]
    if n > 1:  # each row was filled by one process, NaN on the others: gather and keep the filled ones
        from jax.experimental import multihost_utils

        rows = np.asarray(multihost_utils.process_allgather(table))  # (processes, n_starts, n_fit + 1)
        table = np.array([rows[i % n, i] for i in range(len(starts))])
    losses = table[:, -1]
    best = int(np.nanargmin(losses))
    best_params = params.replace(**dict(zip(fit, (float(x) for x in table[best, :-1]))))
    return {"fitted": table[:, :-1], "loss": losses, "best": best, "best_params": best_params, "fit": fit,
            "local": local}
