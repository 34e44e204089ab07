"""Gradients of a probe-history loss through a whole run (≥ 10³ steps, LME re-mapped every step) against
central finite differences, forward mode, and checkpointed reverse mode."""

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.loads import Ramp
from otmjax.scenes.column import terzaghi_params
from otmjax.sweep import time_step, traced_run

# A 2 m column at 0.25 m (27 nodes, 16 points) with the D.1 set but Kw = 1e7 Pa (Q ≈ D, so consolidation
# takes ~10³ CFL steps: c_v = 1.7 m²/s, T_v = 0.45 at t_end); load ramped over 0.05 s, so waves ring too.
PARAMS = terzaghi_params().replace(Kw=1e7)
SCENE = scenes.column(PARAMS, height=2.0, width=0.5, spacing=0.25, probe_depths=(0.5, 1.0, 2.0),
                      load_history=Ramp(0.05), name="grad-column", remap_every=1)
T_END = 1.05
DT = time_step(SCENE, [PARAMS], {})  # fixed, so that E (which moves the CFL bound) is differentiable
FIELDS = ("k", "tau0", "E")
STAB = "adaptive"  # τ0 scales its α (auto would run this elastic column unstabilized: dL/dτ0 = 0)
X0 = jnp.ones(len(FIELDS))  # the loss is a function of multipliers of the base values: FD steps are relative
# Relative FD steps (coarse, fine) per field, from a scan over 1e-3 … 3e-5 of FD − exact: E's truncation error
# is large (the wave phase after 10³ steps depends on E; the probes reading the points, the default: 3.8e-4 at
# 1e-3, falling as h²: 3.5e-5 at 3e-4, 3.9e-6 at 1e-4, 9.7e-7 at 5e-5; read as the field it was half that);
# dL/dτ0 is only ~1 % of L, so round-off in L shows sooner as the step shrinks (1e-7 at 3e-5).
FD_STEPS = {"k": (1e-3, 3e-4), "tau0": (1e-3, 3e-4), "E": (1e-4, 5e-5)}


def _reference():
    n = math.ceil(T_END / DT - 1e-9)  # simulate's step count
    times = T_END / n * np.arange(1, n + 1)
    depth = {name: float(name.split("=")[1]) for name, _ in SCENE.probes}
    return {name: np.array([scenes.terzaghi_reference(SCENE, PARAMS, z, t) for t in times])
            for name, z in depth.items()}


REF = _reference()  # Terzaghi's ramp solution at the probes: a smooth target the dynamic run does not match


PLAIN = otmjax.Plain()


def loss(x, adjoint=PLAIN, run=traced_run):
    """Σ_probes Σ_t (pw(t) − ref(t))² [Pa²] for Params with k, tau0, E scaled by x (``traced_run`` for use
    under jit, ``otmjax.simulate`` eagerly)."""
    params = PARAMS.replace(**{name: x[i] * getattr(PARAMS, name) for i, name in enumerate(FIELDS)})
    res = run(SCENE, params, t_end=T_END, dt=DT, adjoint=adjoint, snapshot_times=(), stabilization=STAB)
    return sum(jnp.sum((res.probes[name]["pw"] - ref) ** 2) for name, ref in REF.items())


@pytest.fixture(scope="module")
def jvp():
    return jax.jit(lambda x, v: jax.jvp(loss, (x,), (v,)))


@pytest.fixture(scope="module")
def plain_grad():
    return jax.jit(jax.grad(loss))(X0)


def test_run_is_long_and_remapped():
    assert SCENE.remap_every == 1  # LME re-mapped every step (asked for: the column default is 20)
    assert len(REF["z=1"]) >= 1000, len(REF["z=1"])


def test_reverse_mode_matches_central_differences(jvp, plain_grad):
    for i, name in enumerate(FIELDS):
        e = jnp.zeros(len(FIELDS)).at[i].set(1.0)
        coarse, fine = (
            (float(jvp(X0 + h * e, e)[0]) - float(jvp(X0 - h * e, e)[0])) / (2 * h) for h in FD_STEPS[name]
        )
        # the FD has converged: its two steps agree well inside the bar below (measured ≤ 7.6e-6)
        assert abs(coarse - fine) < 3e-5 * abs(fine), (name, coarse, fine)
        # the bar; measured 7.5e-7 (k), 3.5e-7 (τ0), 9.7e-7 (E)
        assert abs(float(plain_grad[i]) - fine) < 1e-4 * abs(fine), (name, float(plain_grad[i]), fine)


def test_forward_mode_matches_reverse_mode(jvp, plain_grad):
    for i, name in enumerate(FIELDS):
        tangent = float(jvp(X0, jnp.zeros(len(FIELDS)).at[i].set(1.0))[1])
        # both are exact derivatives of one program; they differ only in round-off (measured ≤ 9e-11)
        assert abs(tangent - float(plain_grad[i])) < 1e-9 * abs(float(plain_grad[i])), (name, tangent)


def test_checkpointed_reverse_mode_matches_plain(plain_grad):
    # two checkpointed chunks of 520 steps under jit, in one scan: each chunk keeps only its input state and
    # recomputes its steps on the way back (chunks and a rest: the slow eager test below)
    grad = jax.jit(jax.grad(partial(loss, adjoint=otmjax.Checkpointed(len(REF["z=1"]) // 2))))(X0)
    # the same arithmetic, recomputed and fused differently: measured ≤ 2e-11 apart after 10³ steps
    np.testing.assert_allclose(np.asarray(grad), np.asarray(plain_grad), rtol=1e-8)


def test_checkpointed_program_does_not_grow_with_the_chunks():
    # under jit the checkpointed chunks are one scan: the traced gradient is the same program for 2 chunks
    # and for 52 (the chunks were inlined one by one: 100 chunks of this column took > 20 min to compile)
    def size(chunk):
        return len(jax.make_jaxpr(jax.grad(partial(loss, adjoint=otmjax.Checkpointed(chunk))))(X0).eqns)

    assert size(20) == size(520)  # 1,040 steps: 52 chunks, 2 chunks


@pytest.mark.slow
def test_checkpointed_default_chunks_eagerly_match_plain(plain_grad):
    # adjoint="checkpointed": √n-step chunks, differentiated eagerly through simulate's host loop of jitted
    # chunks, the way long runs are (≈ 50 s here, mostly compiling the chunk's forward and backward)
    grad = jax.grad(partial(loss, adjoint="checkpointed", run=otmjax.simulate))(X0)
    # as above (measured 7e-10 apart before the state carried F − I)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(plain_grad), rtol=1e-8)
