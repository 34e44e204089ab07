"""Rigid plates under force control: an oedometer against Terzaghi's settlement, the plate's reaction
against the applied force, rigidity, records in the HDF5 file, and contradictory inputs refused."""

import dataclasses

import jax
import numpy as np
import pytest

import otmjax
from otmjax import analytic, scenes
from otmjax.io import read_h5, write_h5
from otmjax.plates import Plate

H, RAMP = 1.0, 0.1  # a 1 m sample, the plate's force ramped over 0.1 s


def terzaghi_settlement(params, t):
    """Small-strain settlement of a drained-top column under a ramped surface load, from Terzaghi's ramp
    solution (REFERENCE D.1): S = m_v (q(t) H − ∫₀ᴴ p dz), m_v = 1/D."""
    p = {k: float(getattr(params, k)) for k in ("E", "nu", "n0", "Kw", "k", "rho_w")}
    c_v = analytic.consolidation_coefficient(p["E"], p["nu"], p["n0"], p["Kw"], p["k"], p["rho_w"])
    g_le = analytic.loading_efficiency(p["E"], p["nu"], p["n0"], p["Kw"])
    q, z = float(params.load), np.linspace(0.0, H, 4001)
    pw = analytic.terzaghi_ramp(z, t, H=H, c_v=c_v, q0=q, t0=RAMP, g_le=g_le)
    return (q * min(t / RAMP, 1.0) * H - np.trapezoid(pw, z)) / float(params.constrained_modulus), c_v


@pytest.fixture(scope="module")
def oedometer():
    jax.config.update("jax_enable_x64", True)
    scene, params = scenes.get("oedometer", height=H, spacing=0.0625, width=0.125, probe_depths=(0.0, 0.5),
                               load_history=otmjax.loads.Ramp(RAMP))
    _, c_v = terzaghi_settlement(params, 1.0)
    res = otmjax.simulate(scene, params, t_end=2.5 * H**2 / c_v, stabilization="none")  # to T_v = 2.5
    return scene, params, res, c_v


@pytest.mark.slow  # 45 s; tests/test_scenefile.py runs the oedometer from its file (mesh path) by default
def test_the_oedometer_settles_as_terzaghi_and_the_plate_carries_the_force(oedometer):
    scene, params, res, c_v = oedometer
    t = np.asarray(res.times)
    settlement = -np.asarray(res.plates["plate"]["displacement"])
    s_inf = float(params.load) * H / float(params.constrained_modulus)  # m_v q H
    Tv = c_v * t / H**2
    pick = np.flatnonzero((Tv >= 0.05) & (Tv <= 1.0))[::40]
    ref = np.array([terzaghi_settlement(params, ti)[0] for ti in t[pick]])
    # the bars: within 2 % of S∞ over T_v ∈ [0.05, 1] (measured 0.12 %), the final settlement
    # (T_v = 2.5, U = 0.9985) within 1 % of m_v q H (measured 0.9975 m_v q H)
    assert np.abs(settlement[pick] - ref).max() < 0.02 * s_inf
    assert settlement[-1] == pytest.approx(s_inf, rel=0.01)
    # the plate's reaction equals the applied force once the ramp's waves have died out (measured: within
    # 7e-6 after 0.5 s); force = q × width
    force = np.asarray(res.plates["plate"]["force"])
    applied = float(params.load) * 0.125
    late = t > 5 * RAMP
    np.testing.assert_allclose(force[late], applied, rtol=0.01)
    # rigid: the plate's nodes share one vertical displacement (to round-off)
    top = scene.plates[0].index()
    uy = np.asarray(res.final.u)[top, 1]
    assert np.ptp(uy) <= 1e-12 * np.abs(uy).max()


@pytest.mark.slow  # shares the fixture's 32 s run; test_scenefile reads the plate back from the CLI's file
def test_the_plate_records_go_to_the_hdf5_file(oedometer, tmp_path):
    scene, params, res, _ = oedometer
    path = tmp_path / "oedometer.h5"
    write_h5(path, res, params=params, scene=scene)
    back = read_h5(path)
    np.testing.assert_array_equal(back.plates["plate"]["displacement"], np.asarray(res.plates["plate"]["displacement"]))
    assert back.plates["plate"]["force"].shape == back.time.shape


def test_contradictory_or_empty_plates_are_refused():
    scene, _ = scenes.get("oedometer", height=H, spacing=0.25, width=0.25)
    plate = scene.plates[0]
    base = np.flatnonzero(scene.fixed[:, 1])  # the base: y fixed
    with pytest.raises(ValueError, match=r"normal component \(y\) fixed or prescribed"):
        dataclasses.replace(scene, plates=(Plate("bottom", base, "-y", 1.0),))
    with pytest.raises(ValueError, match="has no nodes"):
        Plate("none", [], "+y", 1.0)
    with pytest.raises(ValueError, match="normal = 'up' must be an axis"):
        Plate("p", plate.index(), "up", 1.0)
    with pytest.raises(ValueError, match="belongs to plates 'plate' and 'again'"):
        dataclasses.replace(scene, plates=(plate, Plate("again", plate.index()[:1], "+y", 1.0)))
    with pytest.raises(ValueError, match=r"normal '\+z' in a 2-D scene"):
        dataclasses.replace(scene, plates=(Plate("p", plate.index(), "+z", 1.0),))
