"""Regions: layered soils with their own parameters and laws, checked against an independent finite-volume
solution of layered 1-D consolidation, against central finite differences, and against the single-law
path they must reproduce."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import analytic, regions, scenes
from otmjax.materials import DruckerPrager, NeoHookean
from otmjax.scenes.column import terzaghi_params

H = 4.0  # m: the D.1 parameter set on a 4 m column, clay (top 2 m) over sand
LAYERS = (("clay", 2.0), ("sand", 2.0))
CLAY = {"k": 1e-4, "E": 10e6}  # the sand keeps D.1's k = 1e-3 m/s, E = 30 MPa
DEPTHS = (0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.75)


def layered_consolidation(depth_layers, z_out, t_out, *, load, t_ramp, rho_w, g, n0, Kw, cells=400, steps=4000,
                          settlement=False):
    """pw(z, t) [Pa] of 1-D consolidation of a layered column (drained top, impermeable base) under a
    surface load ramped to ``load`` over ``t_ramp`` (independent of otmjax: cell-centred finite volumes,
    harmonic-mean face conductances, Crank-Nicolson in time):

        (m_v + n/Kw) ∂p/∂t = ∂/∂z (k/(ρw g) ∂p/∂z) + m_v ∂q/∂t,   m_v = 1/D = (1+ν)(1−2ν)/(E(1−ν)).

    ``depth_layers``: ((thickness, E, ν, k), ...) top down. Returns (len(t_out), len(z_out)), and with
    ``settlement`` also the surface settlement ∫ m_v (q − p) dz (len(t_out),) [m] (small strain)."""
    thick = np.array([lay[0] for lay in depth_layers])
    height = thick.sum()
    dz = height / cells
    zc = (np.arange(cells) + 0.5) * dz
    which = np.minimum(np.searchsorted(np.cumsum(thick), zc), len(thick) - 1)
    E, nu, k = (np.array([lay[i] for lay in depth_layers])[which] for i in (1, 2, 3))
    mv = (1 + nu) * (1 - 2 * nu) / (E * (1 - nu))
    S = mv + n0 / Kw
    c = k / (rho_w * g)
    face = 2 * c[:-1] * c[1:] / (c[:-1] + c[1:]) / dz**2  # between cells i and i+1
    A = np.zeros((cells, cells))
    for i in range(cells - 1):
        A[i, i] -= face[i]
        A[i, i + 1] += face[i]
        A[i + 1, i + 1] -= face[i]
        A[i + 1, i] += face[i]
    A[0, 0] -= 2 * c[0] / dz**2  # drained top: p = 0 half a cell above the first centre
    A /= S[:, None]
    t_end = max(t_out)
    dt = t_end / steps
    eye = np.eye(cells)
    lhs, rhs = eye - 0.5 * dt * A, eye + 0.5 * dt * A
    step = np.linalg.solve(lhs, rhs)
    source = np.linalg.solve(lhs, dt * mv / S)  # m_v dq/dt / S, per unit dq/dt
    p = np.zeros(cells)
    out, sett, t = {}, {}, 0.0
    targets = sorted(t_out)
    for n in range(steps):
        rate = load / t_ramp if t + 0.5 * dt < t_ramp else 0.0  # dq/dt at the midpoint (ramp kink on a step)
        p = step @ p + source * rate
        t = (n + 1) * dt
        for tt in targets:
            if abs(t - tt) < 0.5 * dt:
                out[tt] = np.interp(z_out, np.concatenate([[0.0], zc]), np.concatenate([[0.0], p]))
                sett[tt] = np.sum(mv * (load * min(t / t_ramp, 1.0) - p)) * dz
    pw = np.array([out[tt] for tt in t_out])
    return (pw, np.array([sett[tt] for tt in t_out])) if settlement else pw


def _layers(params):
    clay, sand = regions.region_params(params, "clay"), regions.region_params(params, "sand")
    return [(2.0, float(clay.E), float(clay.nu), float(clay.k)), (2.0, float(sand.E), float(sand.nu), float(sand.k))]


def _reference(params, z, times, **kw):
    return layered_consolidation(_layers(params), z, times, load=float(params.load), t_ramp=2.0,
                                 rho_w=float(params.rho_w), g=float(params.g), n0=float(params.n0),
                                 Kw=float(params.Kw), **kw)


def test_the_finite_volume_reference_is_terzaghi_for_one_layer_and_converges_for_two():
    p = terzaghi_params()
    one = [(4.0, float(p.E), float(p.nu), float(p.k))]
    z, times = np.linspace(0.1, 4.0, 40), (0.5, 1.0, 2.5)
    c_v = analytic.consolidation_coefficient(float(p.E), float(p.nu), float(p.n0), float(p.Kw), float(p.k),
                                             float(p.rho_w))
    g_le = analytic.loading_efficiency(float(p.E), float(p.nu), float(p.n0), float(p.Kw))
    fv = layered_consolidation(one, z, times, load=5000.0, t_ramp=2.0, rho_w=1000.0, g=9.81, n0=0.3, Kw=1e8)
    exact = np.array([analytic.terzaghi_ramp(z, t, H=4.0, c_v=c_v, q0=5000.0, t0=2.0, g_le=g_le) for t in times])
    # second order in dz and dt: 400 cells reach Terzaghi's series to well below 0.1 % of the load
    assert np.abs(fv - exact).max() < 1e-3 * 5000.0
    two = _layers(p.replace(**{f"{f}@clay": v for f, v in CLAY.items()}))
    coarse = layered_consolidation(two, z, times, load=5000.0, t_ramp=2.0, rho_w=1000.0, g=9.81, n0=0.3, Kw=1e8,
                                   cells=200, steps=2000)
    fine = layered_consolidation(two, z, times, load=5000.0, t_ramp=2.0, rho_w=1000.0, g=9.81, n0=0.3, Kw=1e8)
    assert np.abs(fine - coarse).max() < 2e-3 * 5000.0  # halving dz and dt moves it by < 0.2 % of the load


def _two_layer_scene(**kw):
    scene, params = scenes.get("terzaghi", height=H, layers=LAYERS, probe_depths=DEPTHS, **kw)
    return scene, params.replace(**{f"{f}@clay": v for f, v in CLAY.items()})


def test_a_two_layer_column_follows_the_layered_consolidation_reference():
    scene, params = _two_layer_scene()
    times = (1.0, 2.0, 3.0)
    res = otmjax.simulate(scene, params, t_end=max(times), stabilization="none")
    ref = _reference(params, np.array(DEPTHS), times)
    uniform = _reference(params.replace(regions={}), np.array(DEPTHS), times)  # the sand everywhere
    load = float(params.load)
    for row, flat, t in zip(ref, uniform, times):
        i = int(np.argmin(np.abs(np.asarray(res.times) - t)))
        got = np.array([res.probes[f"z={z:g}"]["pw"][i] for z in DEPTHS])
        # the bar: within 2 % of the load (measured with the probes reading the points, the default since
        # session 20: 1.10 % at 1 s and 1.27 % at 2 s one node below the drained top, ≤ 0.43 % elsewhere; read
        # as the field 0.37 % / 0.31 % / 0.43 % at 1 / 2 / 3 s;
        # with the paper's strong-form fluid-inertia term 2.7 % at 3 s and growing, see step.pressure_rate)
        np.testing.assert_allclose(got, row, atol=0.02 * load, err_msg=f"t = {t}")
        assert np.abs(got - flat).max() > 0.2 * load  # the layering matters: 10x the tolerance off uniform


@pytest.mark.slow  # ~30 s
def test_per_region_values_equal_to_the_scene_wide_ones_reproduce_the_single_law_run():
    scene, params = scenes.get("terzaghi", height=H, spacing=0.5, layers=LAYERS)
    plain, _ = scenes.get("terzaghi", height=H, spacing=0.5)
    a = otmjax.simulate(plain, params, t_end=0.1)
    # E@sand forces the region-by-region stress path, n0@clay per-point porosity, mass and storage; the
    # values equal the scene's, so the same numbers (a per-region k also switches the fluid-inertia term to
    # its weak form, step.pressure_rate: other numbers by design)
    b = otmjax.simulate(scene, params.replace(**{"E@sand": float(params.E), "n0@clay": float(params.n0)}), t_end=0.1)
    for name in a.probes:
        np.testing.assert_array_equal(a.probes[name]["pw"], b.probes[name]["pw"])


@pytest.mark.slow  # ~30 s on 2 cores; test_stabilization's plastic-layer test builds a scene with per-region laws
def test_regions_with_their_own_laws_give_each_point_its_laws_stress():
    """Clay neo-Hookean, sand Drucker-Prager (cohesive enough to stay elastic, so its stress at F is the
    elastic response from bᵉ = F Fᵀ): every point's stress in the mixed run is its own law's at its F."""
    dp = DruckerPrager(in_plane=True)
    scene, params = scenes.get("terzaghi", height=H, spacing=0.5, layers=LAYERS,
                               layer_materials={"clay": NeoHookean(), "sand": dp})
    params = params.replace(cohesion=1e9)
    res = otmjax.simulate(scene, params, t_end=0.1)
    clay_h, sand_h = res.final.history
    labels = np.asarray(scene.point_region)
    assert clay_h == () and sand_h.eps_p.shape == (int(np.sum(labels == 1)),)
    tau = np.asarray(res.final.sigma) * np.asarray(res.final.J)[:, None, None]
    for law, layer in ((NeoHookean(), 0), (dp, 1)):
        mine = labels == layer
        Hp = jnp.asarray(res.final.H)[mine]
        F = Hp + jnp.eye(2)
        # from the undeformed state in one increment (bᵉ = F I Fᵀ): the elastic response at F
        want = law.plane_strain_stress_h(params, Hp, F, law.init_history(int(mine.sum()), Hp.dtype))[0]
        assert np.abs(tau[mine]).max() > 5.0  # loaded (~30 Pa at 0.1 s): the comparison is not of zeros
        np.testing.assert_allclose(tau[mine], np.asarray(want), rtol=1e-9, atol=1e-9 * np.abs(tau).max())


@pytest.mark.slow  # ~32 s on 2 cores; the default suite keeps test_leastsquares' three-layer fit (k@a, k@b, k@c)
def test_the_gradient_with_respect_to_layer_parameters_matches_central_differences():
    scene, params = _two_layer_scene(spacing=0.5)
    names = ("k@clay", "E@sand")
    v0 = [float(params.get(name)) for name in names]

    def loss(*values):
        res = otmjax.simulate(scene, params.replace(**dict(zip(names, values))), t_end=0.1, stabilization="none",
                              dt=2e-4)
        return sum(res.probes[f"z={z:g}"]["pw"].sum() for z in (0.75, 2.75))

    grads = jax.grad(loss, argnums=(0, 1))(*v0)
    for j, (name, g) in enumerate(zip(names, grads)):
        h = 1e-4 * v0[j]
        up, down = list(v0), list(v0)
        up[j] += h
        down[j] -= h
        fd = (float(loss(*up)) - float(loss(*down))) / (2 * h)
        # central differences at h = 1e-4 v: truncation ~(h/v)² ~ 1e-8, round-off ~ 1e-16/1e-4: both < 1e-5
        assert float(g) == pytest.approx(fd, rel=1e-5), name
        assert abs(float(g)) > 0


def test_bad_region_inputs_are_refused_with_their_names():
    scene, params = scenes.get("terzaghi", height=H, spacing=0.5, layers=LAYERS)
    with pytest.raises(ValueError, match=r"region\(s\) \['silt'\]"):
        otmjax.simulate(scene, params.replace(**{"k@silt": 1e-5}), t_end=0.01)
    with pytest.raises(ValueError, match="k@clay = -1"):
        params.replace(**{"k@clay": -1.0})
    with pytest.raises(ValueError, match="the scene's, not a region's"):
        params.replace(**{"load@clay": 1.0})
    with pytest.raises(ValueError, match="psi@clay = 30.0 exceeds phi@clay = 20.0"):
        params.replace(**{"psi@clay": 30.0})
    with pytest.raises(ValueError, match="layer interface at elevation 2.9 m is not on a grid line"):
        scenes.get("terzaghi", height=H, layers=(("clay", 1.1), ("sand", 2.9)))
    with pytest.raises(ValueError, match="sum to height"):
        scenes.get("terzaghi", height=H, layers=(("clay", 1.0), ("sand", 2.0)))


def test_a_layered_scene_keeps_its_regions_when_a_field_is_replaced():
    """``dataclasses.replace`` (as ``simulate(t_end=...)`` and users do) passes the scene's labels back through
    their converter: they must survive it (a converter that dropped them refused every replaced scene)."""
    import dataclasses

    scene, _ = scenes.get("terzaghi", height=H, spacing=0.5, layers=LAYERS)
    again = dataclasses.replace(scene, t_end=2.0)
    np.testing.assert_array_equal(np.asarray(again.point_region), np.asarray(scene.point_region))


@pytest.mark.slow  # 120 s on 2 cores (35 optimizer steps, each a forward and reverse run of 5,800 steps)
def test_both_layers_k_are_recovered_from_pw_and_settlement_curves_from_five_times_off():
    """A twin experiment: curves of a run at the true values (clay k = 1e-4, sand k = 3e-4 m/s), both
    layers' k from 5x off in opposite directions, pw at five depths and the surface settlement together.

    With the independent finite-volume curves as data instead (model error 0.4 % of the load in pw, 1.1 %
    in settlement), the same fit gives k_clay +3.5 % and k_sand +21 %: the sand drains through the clay,
    so its k is weakly determined and the model error maps into it (measured, not asserted)."""
    import optax

    depths = (0.75, 1.75, 2.5, 3.25, 4.0)
    scene, params = scenes.get("terzaghi", height=H, layers=LAYERS, probe_depths=(0.0,) + depths, width=0.5)
    true = params.replace(**{"k@clay": 1e-4, "E@clay": 10e6, "k@sand": 3e-4})
    t_data = np.linspace(0.1, 2.5, 25)
    res = otmjax.simulate(scene, true, t_end=2.5, stabilization="none")
    data = {f"z={z:g}": (t_data, np.interp(t_data, res.times, res.probes[f"z={z:g}"]["pw"])) for z in depths}
    data["z=0:settlement"] = (t_data, np.interp(t_data, res.times, -res.probes["z=0"]["u"][:, 1]))
    start = true.replace(**{"k@clay": 5e-4, "k@sand": 3e-4 / 5})
    # b2 = 0.9: with the default 0.999 Adam remembers the early, large k_sand gradients and crawls (with one
    # sand probe: k_sand at 0.7 of its value after 40 steps, measured)
    cal = otmjax.calibrate(scene, start, data, fit=("k@clay", "k@sand"), steps=60, tol=1e-4,
                           optimizer=optax.adam(0.2, b1=0.5, b2=0.9), sim_kwargs={"stabilization": "none"})
    # the bar: each to 3 % (measured: 0.002 % and 0.2 %, 35 steps)
    assert float(cal.params.get("k@clay")) == pytest.approx(1e-4, rel=0.03)
    assert float(cal.params.get("k@sand")) == pytest.approx(3e-4, rel=0.03)


@pytest.mark.slow  # ~35 s; sweep members equal single runs is tested without regions by default
def test_a_sweep_over_a_layers_k_equals_separate_runs():
    scene, params = scenes.get("terzaghi", height=H, spacing=0.5, layers=LAYERS)
    values = [1e-4, 3e-4]
    res = otmjax.sweep(scene, otmjax.batch_params(params, **{"k@clay": values}), t_end=0.05, dt=2e-4)
    for i, k in enumerate(values):
        one = otmjax.simulate(scene, params.replace(**{"k@clay": k}), t_end=0.05, dt=2e-4)
        # vmapped vs one run: the same program batched, equal to round-off
        np.testing.assert_allclose(res.probes["z=1"]["pw"][i], one.probes["z=1"]["pw"], rtol=1e-10, atol=1e-9)
    # k matters: the members differ far beyond the round-off above (measured 0.018 Pa unstabilized, the default;
    # with adaptive it was > 1 Pa, most of it through the global weight W, which k's damping of the waves moves)
    assert abs(float(res.probes["z=1"]["pw"][0, -1] - res.probes["z=1"]["pw"][1, -1])) > 1e-3


def test_a_layered_run_resumes_from_its_state_file_and_a_changed_layer_value_is_named(tmp_path):
    from otmjax.io import load_checkpoint, save_state

    scene, params = scenes.get("terzaghi", height=H, spacing=0.5, layers=LAYERS,
                               layer_materials={"sand": DruckerPrager(in_plane=True)})
    params = params.replace(**{"k@clay": 1e-4, "cohesion@sand": 1e9})
    # one dt (250 and 500 steps) and one chunk length: one compiled chunk for the three runs
    whole = otmjax.simulate(scene, params, t_end=0.1, dt=2e-4, chunk=50)
    half = otmjax.simulate(scene, params, t_end=0.05, dt=2e-4, chunk=50)
    path = tmp_path / "state.h5"
    save_state(path, half.final, scene=scene, params=params, dt=half.info["dt"])
    rest = otmjax.simulate(scene, params, t_end=0.1, initial_state=load_checkpoint(path), chunk=50)
    # the per-region history (a tuple: () for the clay, Drucker-Prager's for the sand) round-trips
    np.testing.assert_allclose(rest.probes["z=1"]["pw"][-1], whole.probes["z=1"]["pw"][-1], rtol=1e-12)
    with pytest.raises(ValueError, match=r"k@clay: 0.0001 in the file, 0.0002 now"):
        otmjax.simulate(scene, params.replace(**{"k@clay": 2e-4}), t_end=0.1, initial_state=load_checkpoint(path))
