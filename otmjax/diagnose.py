"""Diagnosis of a failed chunk on the host: replay it step by step to the first failed check, say where
and why, and whether a stale time step is the likely cause."""

from __future__ import annotations

import numpy as np

from . import analytic
from . import checks as _checks
from .adjoint import _advance
from .regions import point_params


def diagnose(integ, model, params, chunk_start, state, rec, failure, step0, dt, capacity):
    """(state where it failed, records to keep of the chunk, diverged_at, report) for a chunk whose last
    state failed ``failure``: the first bad record, then the replay finds the first failed check."""
    if int(state.status):  # the step where a check first failed in the graph
        k_bad = int(state.failed_step) - step0
        diverged_at = {"step": step0 + k_bad, "t": float(rec[0][k_bad - 1])}
    else:
        diverged_at = _first_bad(rec, step0, float(model.limits[0]))
    found = _replay(integ, model, params, chunk_start, dt, diverged_at["step"] - step0, capacity)
    if found is not None:  # the first check that failed, on the state where it failed
        failure, k, bad, last_good = found
        diverged_at = {"step": step0 + k, "t": float(rec[0][k - 1])}  # the chunk's clock (the replay's differs by round-off)
        state = bad
    if found is None and int(state.status):  # the graph saw which check failed first; the host only the end
        failure = _checks.Failure(_checks.check_name(state.status), failure.message, failure.where)
    diverged_at.update(check=failure.check, **failure.where)
    report = (f"diverged at step {diverged_at['step']}, t = {diverged_at['t']:.6g} s: "
              f"{failure.check} check failed: {failure.message}")
    hint = _stale_dt_hint(model, params, chunk_start if found is None else last_good, dt)
    if hint:
        report += f". {hint}"
    if found is None:  # no single replayed step failed its checks: the state is the chunk's last, so are
        k = len(rec[0])  # the records (they agree with Result.final; the report names the first bad record)
    return state, k, diverged_at, report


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
        failure = _checks.host_check(model, params, state)
        if failure is not None:
            return failure, k, state, before
    return None


def _stale_dt_hint(model, params, s, dt) -> str:
    """A sentence when dt exceeds the CFL bound of the deformed state s (compaction stiffens and shrinks)."""
    J, n = np.asarray(s.J), np.asarray(s.n)
    if not (np.all(np.isfinite(J)) and np.all(J > 0) and np.all(n > 0)):
        return ""
    pp = point_params(model.scene, params)  # per point in a scene with regions
    vc = analytic.p_wave_speed(*(np.asarray(getattr(pp, f), float) for f in ("E", "nu")), n,
                               *(np.asarray(getattr(pp, f), float) for f in ("rho_s", "rho_w", "Kw")))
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
