"""The reference solutions themselves, checked against the PDE they solve and known values."""

import numpy as np
import pytest

from otmjax import analytic

H, CV, Q0, T0 = 10.0, 3.0, 5000.0, 2.0


def _crank_nicolson(t_end, nz=201, nt=4000):
    """Independent reference: p_t = c_v p_zz + q'(t), p(0) = 0, p_z(H) = 0, Crank-Nicolson in time."""
    z = np.linspace(0.0, H, nz)
    dz, dt = z[1] - z[0], t_end / nt
    lap = (np.diag(np.full(nz, -2.0)) + np.diag(np.ones(nz - 1), 1) + np.diag(np.ones(nz - 1), -1)) / dz**2
    lap[-1, -2] = 2.0 / dz**2  # mirror node for the impermeable base
    lap[0, :] = 0.0  # drained top: p stays 0
    eye = np.eye(nz)
    A, B = eye - 0.5 * dt * CV * lap, eye + 0.5 * dt * CV * lap
    A[0, :], A[0, 0], B[0, :] = 0.0, 1.0, 0.0
    p = np.zeros(nz)
    for i in range(nt):
        tm = (i + 0.5) * dt
        src = np.full(nz, Q0 / T0 if tm < T0 else 0.0)
        src[0] = 0.0
        p = np.linalg.solve(A, B @ p + dt * src)
    return z, p


@pytest.mark.slow  # ~30 s; the ramp solution is checked against the column runs by default
def test_ramp_matches_finite_differences():
    # second-order FD (dz = 0.05 m, dt = 2.5e-4 s) of the same PDE agrees to 8e-6 of the load (measured);
    # 1e-4 of the load leaves room for that discretisation error and fails any wrong factor or mode.
    for t in (1.0, 4.0):
        z, p_fd = _crank_nicolson(t)
        p = analytic.terzaghi_ramp(z, t, H=H, c_v=CV, q0=Q0, t0=T0)
        np.testing.assert_allclose(p, p_fd, atol=1e-4 * Q0)


def test_boundary_conditions_and_limits():
    # drained top p = 0 and impermeable base p_z = 0 hold to series round-off (1e-9 of the load)
    assert abs(analytic.terzaghi_step(0.0, 1.0, H=H, c_v=CV, q0=Q0)) < 1e-9 * Q0
    dz = 1e-4
    base = analytic.terzaghi_step(np.array([H - dz, H]), 1.0, H=H, c_v=CV, q0=Q0)
    assert abs(base[1] - base[0]) / dz < 1e-3 * Q0
    # just after a step load the interior carries the full load (series converged at Tv = 3e-4: 0.1 %)
    assert abs(analytic.terzaghi_step(5.0, 1e-2, H=H, c_v=CV, q0=Q0) / Q0 - 1.0) < 1e-3
    # U(Tv) = 1 - 8/pi^2 exp(-pi^2 Tv/4) for large Tv (first mode only: error < 1e-6 at Tv = 1)
    t = 1.0 * H**2 / CV
    assert abs(analytic.degree_of_consolidation(t, H=H, c_v=CV) - (1 - 8 / np.pi**2 * np.exp(-np.pi**2 / 4))) < 1e-6


def test_reference_numbers_for_table1_column():
    # REFERENCE.md A.2: c_v = 5.285e-3 m^2/s, Vc = 5394 m/s; ramp to 100 Pa at 7.5 s gives
    # 45.2 / 80.8 / 97.8 Pa at 0.1 / 0.25 / 0.5 m depth (quoted to 3 digits, so tolerance 0.1 Pa).
    cv = analytic.consolidation_coefficient(4e6, 0.2857, 0.363, 2.2e10, 1e-5)
    assert abs(cv / 5.285e-3 - 1) < 1e-3
    assert abs(analytic.p_wave_speed(4e6, 0.2857, 0.363, 2700, 1000, 2.2e10) - 5394) < 1
    g = analytic.loading_efficiency(4e6, 0.2857, 0.363, 2.2e10)
    p = analytic.terzaghi_ramp(np.array([0.1, 0.25, 0.5]), 7.5, H=10, c_v=cv, q0=100, t0=7.5, g_le=g)
    np.testing.assert_allclose(p, [45.2, 80.8, 97.8], atol=0.1)


def test_oscillation_measure():
    depth = np.linspace(0, 1, 6)
    smooth = np.array([0.0, 50, 90, 100, 100, 100])
    assert analytic.oscillation_measure(depth, smooth, 100.0) == 0.0
    wiggly = np.array([0.0, 60, 40, 100, 80, 100])  # two extra dips of 20 each: excess TV 80 / 100
    assert abs(analytic.oscillation_measure(depth, wiggly, 100.0) - 0.8) < 1e-12
