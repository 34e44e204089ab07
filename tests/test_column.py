"""The paper's consolidation column and the Terzaghi column: claims of the default scheme and of the stabilizations.

The default-suite tests are short (≤ 0.05 s simulated on a 4 m graded column); the full runs to 7.5 s
and T_v = 0.3 are marked slow (``pytest -m slow``) and their figures are in benchmarks/column_study.py.
"""

import dataclasses

import numpy as np
import pytest

import otmjax
from otmjax import scenes

GRADED = ((3.0, 0.5), (1.0, 0.25))  # the paper's 0.25 m top metre over 0.5 m, on a 4 m column


def _oscillation(stabilization, t=0.05, reading="field", **kw):
    scene, params = scenes.get("consolidation", height=4.0, spacing=GRADED, **kw)
    scene = dataclasses.replace(scene, probe_reading=reading)
    res = otmjax.simulate(scene, params, t_end=t, stabilization=stabilization)
    return scenes.profile_metrics(scene, params, res.snapshots[-1], read=reading)


# the always-on projection slow (~20 s on 2 cores): adaptive's claim (the default until session 20) stays in the default suite
@pytest.mark.parametrize("stabilization", ["adaptive", pytest.param("projection", marks=pytest.mark.slow)])
def test_stabilization_cuts_early_oscillation_five_times(stabilization):
    # REFERENCE E.4 item 7: the unstabilized 2-D column alternates high/low near the drained top at early
    # times (measure ~10 at 0.05 s); the bar for the stabilized default of then (adaptive) is a cut of at least 5x.
    none = _oscillation("none")
    ours = _oscillation(stabilization)
    assert none["oscillation"] > 5.0  # the pathology is there to be cured
    assert ours["oscillation"] < none["oscillation"] / 5.0, (none, ours)
    assert ours["min_pw"] >= -1e-9  # no sign change


def test_read_from_the_points_the_unstabilized_early_column_does_not_oscillate():
    # the same profile read from the points (probe_reading="points"), where the equal-order mode is zero:
    # measured 0.14 (adaptive 0.21; read as the field 8.9 and 0.90): the alternation above is the mode
    # (issue 18); the bound leaves 3x room. Below 1 m it is as close to Terzaghi (0.032 Pa at a load of
    # 0.67 Pa): within 10 % of the load
    none = _oscillation("none", reading="points")
    assert none["oscillation"] < 0.5, none
    assert none["err_below_1m"] < 0.1 * none["load"] and none["min_pw"] >= -1e-9, none


@pytest.mark.slow  # 24 s: the column at h/4 (to 0.05 s only)
def test_the_probes_read_the_refined_field_without_stabilization():
    # the paper's column at 0.05 s unstabilized, probes every 0.25 m (the node depths of the top metre, where
    # the equal-order mode sits between the points), against the same run at h/4: read from the points
    # (probe_reading="points"), max error 0.041 Pa (adaptive: 0.040) at a load of 0.67 Pa; read as the field
    # (Σ N_a pw_a, the default until session 20) 0.31.
    # Bound 0.1 Pa (15 % of the load): 2.4x room, 3x below the coefficients' reading
    depths = tuple(float(z) for z in np.arange(0.25, 9.76, 0.25))
    read = {}
    for f in (1, 4):
        scene, params = scenes.consolidation(spacing=((9.0, 0.5 / f), (1.0, 0.25 / f)), probe_depths=depths,
                                             t_end=0.05, snapshot_times=())
        scene = dataclasses.replace(scene, probe_reading="points")
        res = otmjax.simulate(scene, params, t_end=0.05, stabilization="none")
        read[f] = np.array([float(res.probes[f"z={z:g}"]["pw"][-1]) for z in depths])
    assert np.abs(read[1] - read[4]).max() < 0.1, np.abs(read[1] - read[4]).max()


@pytest.mark.slow  # 25 s; the predictor-corrector is not the default integrator (its growth: test_stability)
def test_paper_scheme_fails_unstabilized_and_completes_stabilized():
    # The paper's claim (§5.1) for its predictor-corrector: without stabilization the run breaks down.
    # Undrained, it grows by sqrt(1 + CFL^2) per step (E.4 item 1), so it diverges within ~0.01 s here;
    # with the stable pairing (E.4 item 2, DME with +α on the Laplacian) it completes.
    scene, params = scenes.get("consolidation", height=4.0, spacing=GRADED)
    bad = otmjax.simulate(scene, params, t_end=0.05, integrator="predictor-corrector", stabilization="none")
    assert bad.info["diverged_at"] is not None
    good = otmjax.simulate(scene, params, t_end=0.05, integrator="predictor-corrector",
                           stabilization="stable-pairing")
    assert good.info["diverged_at"] is None
    assert np.all(np.isfinite(np.asarray(good.final.pw)))


@pytest.mark.slow
def test_consolidation_at_7_5_s():
    # Issue bars at 7.5 s: max pw within 3 % of the 100 Pa load, min >= -2 Pa, within 3 Pa of the Terzaghi
    # ramp solution below 2 m depth (goal: below 1 m). Read as the field (profile_metrics' default). The default
    # (auto) runs this column unstabilized: 1.006 and 0.59 Pa below 1 m (README, "Also measured for auto");
    # adaptive, the default until session 20: 1.0289, 0 Pa, 1.15 Pa, 1.15 Pa; the always-on projection 1.062.
    scene, params = scenes.get("consolidation")
    res = otmjax.simulate(scene, params)
    m = scenes.profile_metrics(scene, params, res.snapshots[-1])
    assert abs(m["max_over_load"] - 1) <= 0.03, m
    assert m["min_pw"] >= -2.0
    assert m["err_below_2m"] <= 3.0
    assert m["err_below_1m"] <= 3.0
    # and the state is quasi-static consolidation, K/U_w ≪ q0: the adaptive weight would have faded
    # (measured W = 0.006 on adaptive's own run)
    from otmjax.stabilization import ADAPTIVE, dynamic_weight

    s = res.final
    assert float(dynamic_weight(s.mass, s.v, s.storage, s.pw, ADAPTIVE.sensor_q0)) < 0.1


@pytest.mark.slow
def test_terzaghi_l2_error_below_one_percent():
    # D.1 set at T_v ≈ 0.3, 0.25 m spacing: relative L2 error of the pw profile ≤ 1 % (measured 0.37 %).
    from otmjax.plotting import depth_profile

    scene, params = scenes.get("terzaghi")
    res = otmjax.simulate(scene, params)
    depth, pw = depth_profile(scene, res.snapshots[-1])
    ref = scenes.terzaghi_reference(scene, params, depth, res.snapshots[-1]["t"])
    assert np.linalg.norm(pw - ref) / np.linalg.norm(ref) <= 0.01
