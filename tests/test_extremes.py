"""Edges of parameter space on a small column, against independent references (benchmarks/extremes.py).

Not duplicated here: dt above the CFL bound refused with the bound in the message (test_simulate.py,
test_validation.py) and the divergence report of the unstabilized predictor-corrector (test_robust.py).
"""

import dataclasses

import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.loads import Ramp
from otmjax.materials import NeoHookean

COLUMN = {"height": 2.0, "spacing": 0.25, "probe_depths": (0.25, 1.0, 2.0), "snapshot_times": ()}


@pytest.mark.parametrize("stabilization", ["adaptive", "stable-pairing"])
def test_sealed_undrained_column_carries_biot_undrained_ratio(stabilization):
    # Undrained 1-D constrained loading with incompressible grains: Δpw/Δσ = (Kw/n)/(Kw/n + D) (Biot). With
    # Kw = 2.2e6 Pa (compressible water) it is B = 0.539, far from 1, so the storage n/Kw and the constrained
    # modulus D are both tested. No node is drained (an undrained oedometer), so nothing can leak and pw
    # must be B·load at every depth. (Before the wide gradient dropped its boundary term the projection,
    # and so the default, diverged on a sealed column: see test_sealed_column_at_rest_stays_at_rest.)
    scene, params = scenes.get("consolidation", **COLUMN, k=1e-12, Kw=2.2e6, load_history=Ramp(0.2))
    scene = dataclasses.replace(scene, drained=np.zeros_like(scene.drained), name="sealed")
    Q, D = 2.2e6 / 0.363, float(params.constrained_modulus)
    B = Q / (Q + D)
    assert abs(B - 0.5389) < 1e-4
    res = otmjax.simulate(scene, params, t_end=1.0, stabilization=stabilization)
    assert res.info["diverged_at"] is None
    t = np.asarray(res.times)
    hold = t >= 0.2
    for name in ("z=0.25", "z=1", "z=2"):
        pw = np.asarray(res.probes[name]["pw"])[hold]
        # Tolerance 1 %: the only departure from B·load is the elastic wave the 0.2 s ramp leaves behind. Its
        # fundamental (quarter wave, ω = π Vc / 2H = 58 rad/s, Vc = 74 m/s) has an amplitude at most
        # 2/(ω t_ramp) = 17 % of the static value, and its mean over the 0.8 s hold at most 2/(ω · 0.8 s)
        # of that amplitude: 0.7 %. Higher modes are smaller still.
        assert abs(pw.mean() / (B * 100.0) - 1.0) < 0.01, (name, pw.mean() / (B * 100.0))


@pytest.mark.parametrize("stabilization", ["projection", "adaptive"])
def test_sealed_column_at_rest_stays_at_rest(stabilization):
    # No drained node, no load: the exact solution is rest. The projection used to take the boundary term
    # ∮ N pw n of the free, undrained top for a pressure gradient and grew round-off as 1.15ⁿ (diverged at
    # step 288); now pw stays at round-off (measured 4e-11 Pa after 540 steps).
    scene, params = scenes.get("consolidation", **COLUMN, k=1e-12, load=0.0)
    scene = dataclasses.replace(scene, drained=np.zeros_like(scene.drained), name="sealed")
    res = otmjax.simulate(scene, params, t_end=0.02, stabilization=stabilization, chunk=100)
    assert res.info["diverged_at"] is None
    assert float(np.max(np.abs(np.asarray(res.final.pw)))) < 1e-8


def test_dt_twice_the_cfl_bound_without_the_check_is_reported_not_nan():
    # k = 1e-8: the diffusion bound (the α-Laplacian's) is 1.49 x the CFL bound, so at 2 x CFL with the check
    # off only the wave bound is broken. The linearized leapfrog + projection step then has spectral radius
    # 2.17 (benchmarks/results/extremes.json): the run must blow up, and the blow-up must be reported with
    # its step and time, the record before that step finite, instead of the run returning NaN.
    scene, params = scenes.get("consolidation", **COLUMN, k=1e-8, load_history=Ramp(0.01))
    dt = 2.0 * otmjax.critical_time_step(scene, params)
    res = otmjax.simulate(scene, params, t_end=400 * dt, dt=dt, check_cfl=False, chunk=50,
                          stabilization="projection")
    at = res.info["diverged_at"]
    assert at is not None, "2 x CFL ran 400 steps without a report"
    assert at["step"] <= res.info["steps_run"] < res.info["n_steps"] == 400  # stopped at the bad chunk
    assert at["t"] == float(np.asarray(res.times)[at["step"] - 1])
    report = res.info["report"]
    assert f"step {at['step']}" in report and f"t = {at['t']:.6g} s" in report
    before = np.stack([np.asarray(p["pw"])[: at["step"] - 1] for p in res.probes.values()])
    assert np.isfinite(before).all()


@pytest.mark.slow  # ~40 s on 2 cores
def test_load_needing_closed_pores_does_not_complete():
    # The neo-Hookean skeleton has no compaction point: drained (pw = 0) 1-D equilibrium under 2 E
    # (σ'_yy = [G(J² − 1) + λ ln J]/J = −8 MPa) needs J = 0.40, below 1 − n0 = 0.637 where the pores are
    # closed. Solved here by bisection, independent of the solver. Under the drained top the top cell gets
    # there at ~0.064 s, whatever the dt (dt_factor 0.2 and 0.05 alike: it is not the time step), so a run
    # to 0.1 s must stop with a report, its record finite before the step.
    E, nu, n0, load = 4.0e6, 0.2857, 0.363, 8.0e6
    G, lam = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    lo, hi = 1e-6, 1.0
    for _ in range(100):
        J = 0.5 * (lo + hi)
        lo, hi = (lo, J) if (G * (J * J - 1) + lam * np.log(J)) / J + load > 0 else (J, hi)
    assert J < 1 - n0 - 0.2
    scene, params = scenes.get("consolidation", **COLUMN, k=1e-3, Kw=2.2e8, load=load, material=NeoHookean(),
                               load_history=Ramp(0.1), capacity_slack=2.0)
    res = otmjax.simulate(scene, params, t_end=0.1, dt_factor=0.2, chunk=100)
    at = res.info["diverged_at"]
    assert at is not None and res.info["steps_run"] < res.info["n_steps"]
    before = np.stack([np.asarray(p["pw"])[: at["step"] - 1] for p in res.probes.values()])
    assert np.isfinite(before).all()
    # the cause is named, though the chunk's last state is all NaN: the failed chunk is replayed and the
    # J guard fires one step before the NaN (the same step as a run with chunk=1: measured 888; which of the
    # top cell's points closes first is a tie to ~1e-9, so the point may differ)
    assert at["check"] == "pores closed" and "point" in at, res.info["report"]
    one = otmjax.simulate(scene, params, t_end=0.07, dt_factor=0.2, chunk=1)
    assert one.info["diverged_at"]["step"] == at["step"] and one.info["diverged_at"]["check"] == "pores closed"


def test_compaction_beyond_the_initial_cfl_bound_is_explained():
    # Ehlers-Eipper under 2 E at the default dt: compaction shrinks h ∝ J^(1/2) and raises Kw/n, so the
    # CFL bound of the deformed state falls below the dt chosen at t = 0; the report must say so.
    scene, params = scenes.get("consolidation", **COLUMN, k=1e-3, Kw=2.2e8, load=8e6, load_history=Ramp(0.1),
                               capacity_slack=2.0)
    res = otmjax.simulate(scene, params, t_end=0.5, chunk=100)
    assert res.info["diverged_at"] is not None
    assert "exceeds the CFL bound of the deformed state" in res.info["report"], res.info["report"]
