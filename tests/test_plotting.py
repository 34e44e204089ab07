"""Profiles and plots read the pw field where it is drawn (from the material points, the default, or Σ N_a pw_a), not
the nodal LME coefficients."""

import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.plotting import depth_profile, field_profile


def test_the_profile_is_the_field_linear_fields_exactly_and_the_checkerboard_averaged():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t")
    top = scene.nodes[:, 1].max()
    depth = np.linspace(0.0, 2.0, 17)
    # LME reproduces linear fields exactly (first-order consistency): the field is the line, to round-off
    linear = {"nodes_pw_coefficients": 3.0 + 7.0 * (top - scene.nodes[:, 1])}
    got_depth, pw = field_profile(scene, params, linear, depth, read="field")
    np.testing.assert_allclose(pw, 3.0 + 7.0 * got_depth, rtol=0, atol=1e-9 * 17.0)
    # a two-node checkerboard of ±1 Pa in the coefficients (the equal-order mode) is halved in the field at
    # the nodes' depths and vanishes between them: measured 0.504 and < 3e-5 (LME γ = 1.8 spreads each N_a
    # over ~3 spacings); the bounds leave 10 % and 30x room
    rows = np.rint((top - scene.nodes[:, 1]) / 0.25).astype(int)
    checker = {"nodes_pw_coefficients": np.where(rows % 2 == 0, 1.0, -1.0)}
    _, coeff = depth_profile(scene, checker, "nodes_pw_coefficients")
    inner = (depth > 0.3) & (depth < 1.7)  # away from the boundaries, where LME is one-sided
    _, field = field_profile(scene, params, checker, depth, read="field")
    at_nodes = np.isclose(np.mod(depth, 0.25), 0.0) | np.isclose(np.mod(depth, 0.25), 0.25)
    assert np.abs(coeff).min() == 1.0 and np.abs(field[inner & at_nodes]).max() < 0.55
    assert np.abs(field[inner & ~at_nodes]).max() < 1e-3


def test_the_profile_read_from_the_points_is_exact_for_quadratic_fields_and_without_the_checkerboard():
    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t")
    top = scene.nodes[:, 1].max()
    depth = np.linspace(0.0, 2.0, 17)
    # read='points' fits a quadratic through the nearest points: a pw quadratic in depth, given at the
    # points, is read exactly at any depth (to round-off); the drained top reads 0
    z = top - np.asarray(scene.points)[:, 1]
    quadratic = {"points_pw": 3.0 + 7.0 * z - 2.0 * z**2}
    got_depth, pw = field_profile(scene, params, quadratic, depth, read="points")
    exact = np.where(got_depth == 0.0, 0.0, 3.0 + 7.0 * got_depth - 2.0 * got_depth**2)
    np.testing.assert_allclose(pw, exact, rtol=0, atol=1e-9 * 17.0)
    # a two-node checkerboard of ±1 Pa in the coefficients (the equal-order mode) is (nearly) zero at the
    # points, so the profile does not show it, at the nodes' depths either: read as the field (above) it is
    # 0.504 there (LME γ = 1.8 spreads each N_a over ~3 spacings); measured now ≤ 3.0e-3 (next to the
    # one-sided rows, where the mode is not quite zero at the points; 2e-8 in the middle): bound 3× that
    rows = np.rint((top - scene.nodes[:, 1]) / 0.25).astype(int)
    checker = {"nodes_pw_coefficients": np.where(rows % 2 == 0, 1.0, -1.0)}
    _, coeff = depth_profile(scene, checker, "nodes_pw_coefficients")
    inner = (depth > 0.3) & (depth < 1.7)  # away from the boundaries, where LME is one-sided
    _, field = field_profile(scene, params, checker, depth, read="points")
    assert np.abs(coeff).min() == 1.0 and np.abs(field[inner]).max() < 1e-2


def test_the_field_profile_reads_what_the_probes_record():
    import dataclasses

    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", probe_depths=(0.25, 0.5, 1.0))
    scene = dataclasses.replace(scene, probe_reading="field")  # the default reads the points (next tests)
    dt = 0.8 * otmjax.critical_time_step(scene, params)
    res = otmjax.simulate(scene, params, t_end=40 * dt, dt=dt)
    _, pw = field_profile(scene, params, res.snapshots[-1], [0.25, 0.5, 1.0])
    probes = [float(res.probes[f"z={z:g}"]["pw"][-1]) for z in (0.25, 0.5, 1.0)]
    np.testing.assert_allclose(pw, probes, rtol=1e-12)  # the same weights, the same state: round-off


def test_the_reported_nodal_pw_is_the_projected_field_linear_in_the_interior_and_without_the_checkerboard():
    from otmjax.stabilization import NONE
    from otmjax.step import build_model, initial_state, node_field

    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, width=1.0, spacing=0.25, name="t", probe_depths=())
    model = build_model(scene, params, NONE)
    s0 = initial_state(model, params)
    y = np.asarray(scene.nodes[:, 1])
    top = y.max()
    depth = top - y
    inner = (depth > 0.6) & (depth < 1.4) & (np.abs(scene.nodes[:, 0] - 0.5) < 0.3)  # the centroid of V N_a is x_a
    linear = node_field(model, s0.__class__(**{**vars(s0), "pw": 3.0 + 7.0 * depth}))
    # a linear field is reproduced where the centroid of V N_a is x_a: in this short column's interior it is
    # off by ~1.5e-6 m (LME's tails reach the boundaries), 1.1e-5 Pa at 7 Pa/m measured; 1e-4 leaves 9x
    np.testing.assert_allclose(np.asarray(linear)[inner], (3.0 + 7.0 * depth)[inner], atol=1e-4)
    assert np.all(np.asarray(linear)[np.asarray(scene.drained)] == 0.0)  # drained nodes report their 0
    # the equal-order mode, ±1 in the coefficients, is invisible at the points; the nodal output shows
    # 5e-8 of it in the interior (0.047 next to the boundaries; the LME field at the nodes keeps half of it)
    rows = np.rint(depth / 0.25).astype(int)
    checker = node_field(model, s0.__class__(**{**vars(s0), "pw": np.where(rows % 2 == 0, 1.0, -1.0)}))
    assert np.abs(np.asarray(checker)[inner]).max() < 1e-6


def test_reading_from_the_points_is_exact_for_quadratic_fields_on_any_layout():
    # point_field_weights fits a quadratic through the nearest points: a field quadratic in x and y is read
    # exactly at random positions of a wide column, and on one two points wide (x² cannot be told from 1 and x
    # there: left out, so a field quadratic in depth and linear across is still exact), round-off
    from otmjax.step import point_field_weights

    params = otmjax.Params()
    rng = np.random.default_rng(1)
    for width, field in ((2.0, lambda x, y: 1 + 2 * x - 3 * y + 0.5 * x * x - x * y + 2 * y * y),
                         (0.5, lambda x, y: 1 + 2 * x - 3 * y + 2 * y * y)):
        scene = scenes.column(params, height=2.0, width=width, spacing=0.25, name="q")
        points = np.asarray(scene.points)
        where = rng.uniform((0.0, 0.0), (width, 2.0), size=(50, 2))
        W, idx = point_field_weights(scene, where)
        got = (W * field(points[:, 0], points[:, 1])[idx]).sum(1)
        np.testing.assert_allclose(got, field(where[:, 0], where[:, 1]), rtol=0, atol=1e-9)


def test_an_unknown_reading_is_refused_with_the_valid_ones():
    import dataclasses

    params = otmjax.Params()
    scene = scenes.column(params, height=1.0, spacing=0.25, name="t", probe_depths=(0.5,))
    with pytest.raises(ValueError, match=r"probe_reading = 'nodes'.*\['field', 'points'\]"):
        otmjax.simulate(dataclasses.replace(scene, probe_reading="nodes"), params, t_end=1e-4)
    with pytest.raises(ValueError, match=r"read = 'nodes'"):
        field_profile(scene, params, {"points_pw": np.zeros(scene.n_points)}, 5, read="nodes")


def test_probes_reading_the_points_record_what_the_profile_reads_from_them():
    import dataclasses

    params = otmjax.Params()
    scene = scenes.column(params, height=2.0, spacing=0.25, name="t", probe_depths=(0.25, 0.5, 1.0))
    scene = dataclasses.replace(scene, probe_reading="points")
    dt = 0.8 * otmjax.critical_time_step(scene, params)
    res = otmjax.simulate(scene, params, t_end=40 * dt, dt=dt)
    _, pw = field_profile(scene, params, res.snapshots[-1], [0.25, 0.5, 1.0])  # the scene's reading
    probes = [float(res.probes[f"z={z:g}"]["pw"][-1]) for z in (0.25, 0.5, 1.0)]
    np.testing.assert_allclose(pw, probes, rtol=1e-12)  # the same weights, the same points' pw: round-off
    # and it is not the field's reading (the run rings: the mode is in the coefficients)
    _, field = field_profile(scene, params, res.snapshots[-1], [0.25, 0.5, 1.0], read="field")
    assert np.abs(field - pw).max() > 1e-6 * np.abs(pw).max()
