"""Profiles and plots read the pw field (Σ N_a pw_a where it is drawn), not the nodal LME coefficients."""

import numpy as np

import otmjax
from otmjax import scenes
from otmjax.plotting import depth_profile, field_profile


def test_the_profile_is_the_field_linear_fields_exactly_and_the_checkerboard_averaged():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t")
    top = scene.nodes[:, 1].max()
    depth = np.linspace(0.0, 2.0, 17)
    # LME reproduces linear fields exactly (first-order consistency): the field is the line, to round-off
    linear = {"nodes_pw": 3.0 + 7.0 * (top - scene.nodes[:, 1])}
    got_depth, pw = field_profile(scene, params, linear, depth)
    np.testing.assert_allclose(pw, 3.0 + 7.0 * got_depth, rtol=0, atol=1e-9 * 17.0)
    # a two-node checkerboard of ±1 Pa in the coefficients (the equal-order mode) is halved in the field at
    # the nodes' depths and vanishes between them: measured 0.504 and < 3e-5 (LME γ = 1.8 spreads each N_a
    # over ~3 spacings); the bounds leave 10 % and 30x room
    rows = np.rint((top - scene.nodes[:, 1]) / 0.25).astype(int)
    checker = {"nodes_pw": np.where(rows % 2 == 0, 1.0, -1.0)}
    _, coeff = depth_profile(scene, checker)
    inner = (depth > 0.3) & (depth < 1.7)  # away from the boundaries, where LME is one-sided
    _, field = field_profile(scene, params, checker, depth)
    at_nodes = np.isclose(np.mod(depth, 0.25), 0.0) | np.isclose(np.mod(depth, 0.25), 0.25)
    assert np.abs(coeff).min() == 1.0 and np.abs(field[inner & at_nodes]).max() < 0.55
    assert np.abs(field[inner & ~at_nodes]).max() < 1e-3


def test_the_field_profile_reads_what_the_probes_record():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", probe_depths=(0.25, 0.5, 1.0))
    dt = 0.8 * otmjax.critical_time_step(scene, params)
    res = otmjax.simulate(scene, params, t_end=40 * dt, dt=dt)
    _, pw = field_profile(scene, params, res.snapshots[-1], [0.25, 0.5, 1.0])
    probes = [float(res.probes[f"z={z:g}"]["pw"][-1]) for z in (0.25, 0.5, 1.0)]
    np.testing.assert_allclose(pw, probes, rtol=1e-12)  # the same weights, the same state: round-off
