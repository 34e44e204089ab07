"""Boundary conditions by name with their own histories (otmjax.conditions): a rigid plate under
displacement control against the drained oedometer's stiffness, the reactions of the constrained
boundaries against equilibrium and K0, named loads and motions against the scene-wide path they
generalize, HDF5 records, and contradictions refused. The strip footing on a mesh against the box."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import conditions, scenes
from otmjax.io import read_h5, write_h5
from otmjax.loads import Harmonic, Ramp
from otmjax.scenes.mesh import from_mesh, rectangle_mesh
from otmjax.sweep import traced_run

PARAMS = otmjax.Params(E=30e6, nu=0.2, n0=0.3, k=1e-3, Kw=1e8, rho_s=2000.0, rho_w=1000.0, load=5000.0)
WIDTH, H, DELTA = 0.125, 1.0, 1e-4  # the oedometer's sample and the plate's push [m]
SIDES = {"left": "x", "right": "x", "base": "xy"}


def _oedometer(**plate):
    return from_mesh(rectangle_mesh(WIDTH, H, 0.0625), fixed=SIDES, drained=("top",), probes=(("mid", (0.0625, 0.5)),),
                     plates={"top": {"displacement": DELTA, "history": Ramp(0.1), "tangential": "fixed", **plate}},
                     t_end=0.6)


@pytest.fixture(scope="module")
def pushed():
    jax.config.update("jax_enable_x64", True)
    scene = _oedometer()
    return scene, otmjax.simulate(scene, PARAMS, stabilization="none", record_every=25)


def test_a_plate_under_displacement_control_meets_the_drained_stiffness_and_the_supports_balance_it(pushed):
    _scene, res = pushed
    m = float(PARAMS.constrained_modulus)
    drained = m * DELTA / H * WIDTH  # N/m: the drained oedometer's stress M δ/H over the plate's width
    t, force = np.asarray(res.times), np.asarray(res.plates["top"]["force"])
    np.testing.assert_allclose(res.plates["top"]["displacement"][t >= 0.1], -DELTA, rtol=1e-12)  # as prescribed
    # consolidated (T_v = c_v t ≈ 1.8 at 0.6 s, pw < 1e-4 of its peak): the drained force, to 0.1 %
    # (measured 0.02 %: the rest is consolidation and the triangles' plane-strain stiffness)
    assert force[-1] == pytest.approx(drained, rel=1e-3)
    assert force.max() > 1.5 * drained  # undrained first: the water carried the push (715 vs 417 N/m)
    base, left = np.asarray(res.reactions["base"]), np.asarray(res.reactions["left"])
    # equilibrium once the waves have died out: the base carries what the plate pushes (measured 1e-4)
    np.testing.assert_allclose(-base[t > 0.4, 1], force[t > 0.4], rtol=1e-3)
    # K0: the drained lateral stress ν/(1-ν) M δ/H on the 1 m side (measured 0.05 %); the side holds x
    # only, so its y reaction is zero (the base corner's y is the base's)
    assert -left[-1, 0] == pytest.approx(PARAMS.nu / (1 - PARAMS.nu) * m * DELTA / H * H, rel=5e-3)
    assert np.all(left[:, 1] == 0.0)
    assert set(res.reactions) == {"left", "right", "base", "top"}


def test_a_named_motion_is_the_scene_wide_prescribed_displacement(pushed):
    """The plate's Motion against ``Scene.prescribed`` × ``load_history`` (the path the vertical cut uses):
    the same displacements at every time, and the top's recorded reaction against ``reaction_force`` of
    that scene on the same state."""
    named, res = pushed
    top = np.flatnonzero(named.nodes[:, 1] == H)
    prescribed = np.zeros_like(named.nodes)
    prescribed[top, 1] = -DELTA  # per unit load: params.load = 1
    plain = dataclasses.replace(named, motions=(), supports=(), prescribed=prescribed, load_history=Ramp(0.1))
    params = PARAMS.replace(load=1.0)
    for t in (0.0, 0.03, 0.1, 0.4):
        np.testing.assert_array_equal(np.asarray(conditions.prescribed_displacement(named, params, t)),
                                      np.asarray(conditions.prescribed_displacement(plain, params, t)))
    model = otmjax.step.build_model(plain, params, otmjax.stabilization.get("none"))
    # no traction, no gravity on the plate's nodes: f_ext - f_int there is -f_int (the quasi-static reaction)
    assert float(res.reactions["top"][-1, 1]) == pytest.approx(
        float(otmjax.reaction_force(model, params, res.final)[1]), rel=1e-10)


def test_a_named_load_with_its_own_history_is_the_scene_load_with_that_history():
    """The external forces of named loads against the scene-wide traction × load_history they generalize:
    the same at every time, to round-off (the step reads nothing else of them)."""
    mesh = rectangle_mesh(0.25, 1.0, 0.125, strips={"strip": ("top", 0.0, 0.125)})
    common = {"fixed": SIDES, "drained": ("top", "strip"), "reactions": False}
    named = from_mesh(mesh, pressure={"strip": {"factor": 2.0, "history": Harmonic(10.0)}, "top": 1.0},
                      load_history=Ramp(0.02), **common)
    assert [load.name for load in named.loads] == ["strip"] and not named.supports
    # the same forces split the other way: the strip on the scene history, the rest named
    other = from_mesh(mesh, pressure={"strip": 2.0, "top": {"factor": 1.0, "history": Ramp(0.02)}},
                      load_history=Harmonic(10.0), **common)
    mass = np.ones(named.n_nodes)
    for t in (0.0, 0.01, 0.03, 0.07):
        a, b = (np.asarray(conditions.external_force(s, PARAMS, t, mass, np.float64)) for s in (named, other))
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-12 * float(PARAMS.load))
        assert t == 0.0 or np.abs(a).max() > 0.01 * float(PARAMS.load)  # loaded
    # both parts: the strip's 2 × 0.125 m and the rest's 0.125 m of top, at their histories
    np.testing.assert_allclose(a.sum(axis=0)[1], -float(PARAMS.load) * (2 * 0.125 * Harmonic(10.0)(0.07)
                                                                       + 0.125 * Ramp(0.02)(0.07)), rtol=1e-12)


def test_a_traction_by_name_is_the_vector_times_the_boundary_measure():
    """The nodal forces of ``traction={b: {...}}`` (t ∮ N dΓ) against the pressure path (−p ∮ N n dΓ): a
    downward unit traction on the top is a unit pressure, bit for bit; a shear on the right side sums to
    the shear × its length."""
    mesh = rectangle_mesh(0.5, 1.0, 0.125)
    pressed = from_mesh(mesh, fixed=SIDES, pressure={"top": 1.0})
    pulled = from_mesh(mesh, fixed=SIDES, traction={"top": {"y": -1.0}})
    np.testing.assert_array_equal(pulled.traction, pressed.traction + 0.0)
    sheared = from_mesh(mesh, fixed={"base": "xy"}, traction={"right": {"y": 0.3, "history": Ramp(0.5)}})
    assert [load.name for load in sheared.loads] == ["right (traction)"] and not np.any(sheared.traction)
    np.testing.assert_allclose(sheared.load_tractions[0].sum(axis=0), [0.0, 0.3 * 1.0], atol=1e-15)


def test_reactions_are_written_and_read_back(pushed, tmp_path):
    _, res = pushed
    write_h5(tmp_path / "r.h5", res)
    back = read_h5(tmp_path / "r.h5")
    np.testing.assert_array_equal(back.reactions["base"], np.asarray(res.reactions["base"]))
    np.testing.assert_array_equal(back.plates["top"]["force"], np.asarray(res.plates["top"]["force"]))


@pytest.mark.parametrize("kwargs, message", [
    ({"plates": {"top": {"force": 1.0, "displacement": 1e-3}}}, "either 'force'.*not both"),
    ({"plates": {"top": {"history": Ramp(1.0)}}}, "either 'force'.*not neither"),
    ({"displacement": {"top": {"x": 1e-3}}}, "x component is also fixed or prescribed on 2 of its nodes"),
    ({"displacement": {"top": {"y": 1e-3, "speed": 1}}}, r"unknown key\(s\) \['speed'\]"),
    ({"displacement": {"top": {"history": Ramp(1.0)}}}, "names no component"),
    ({"displacement": {"top": {"y": 1e-3}}, "plates": {"top": {"force": 1.0}}}, "fixed or prescribed"),
    ({"pressure": {"top": {"factor": 1.0, "when": 2}}}, r"unknown key\(s\) \['when'\]"),
    ({"fixed": {"base": "w"}}, r"fixed\['base'\] = 'w'"),
    ({"traction": {"top": {"z": 1.0}}}, r"traction\['top'\] = \{'z': 1.0\}: give"),
])
def test_contradictory_or_unknown_conditions_are_refused(kwargs, message):
    conditions = {"fixed": SIDES, "drained": ("top",), **kwargs}
    with pytest.raises(ValueError, match=message):
        from_mesh(rectangle_mesh(WIDTH, H, 0.0625), **conditions)


@pytest.mark.slow  # 50 s: two runs of the footing at the paper's spacing
def test_the_strip_footing_on_a_mesh_file_reproduces_the_box_peak_pw(tmp_path):
    """Issue 16: the paper's footing (scenes.strip_footing, a box of one point per square) against the same
    problem from a meshio-written .msh (two triangles per square, conditions by boundary name): peak pw at
    both probes and the largest pw at the points at the load's peak, within 2 % (measured 0.02 %,
    0.07 % and 1.0 %)."""
    import meshio

    jax.config.update("jax_enable_x64", True)
    box, params = scenes.get("strip-footing")
    meshio.write(tmp_path / "footing.msh", rectangle_mesh(5.0, 10.0, 0.25, strips={"footing": ("top", 0.0, 1.0)}),
                 file_format="gmsh22")
    mesh = from_mesh(tmp_path / "footing.msh", name="footing-mesh", fixed={"left": "x", "right": "x", "base": "y"},
                     drained=("top", "footing"), pressure={"footing": {"factor": 1.0, "history": Harmonic(5.0)}},
                     material=box.material, probes=box.probes, t_end=box.t_end, snapshot_times=(0.1,),
                     neighbor_every=box.neighbor_every)
    a, b = otmjax.simulate(box, params), otmjax.simulate(mesh, params)
    for probe in ("A", "B"):
        assert float(b.probes[probe]["pw"].max()) == pytest.approx(float(a.probes[probe]["pw"].max()), rel=0.02)
    peak = [next(s for s in r.snapshots if abs(s["t"] - 0.1) < 1e-3)["points_pw"].max() for r in (a, b)]
    assert peak[1] == pytest.approx(peak[0], rel=0.02)
    # the supports carry the footing: the base's vertical reaction at the load's peak within 1 % of the
    # applied 6 MN/m (a dynamic load: measured 0.1 %)
    i = int(np.argmin(np.abs(np.asarray(b.times) - 0.1)))
    assert -float(b.reactions["base"][i, 1]) == pytest.approx(float(params.load) * 1.0, rel=0.01)


def _coarse_oedometer(t_end):
    return from_mesh(rectangle_mesh(WIDTH, H, 0.125), fixed=SIDES, drained=("top",), t_end=t_end,
                     plates={"top": {"displacement": DELTA, "history": Ramp(0.05), "tangential": "fixed"}})


@pytest.mark.slow  # 45 s cold (a reverse-mode compile); the twin calibration below differentiates them too
def test_the_plate_force_and_reactions_are_differentiable_with_respect_to_k():
    """d(∫ plate force)/dk and d(∫ base reaction)/dk by reverse mode against central differences (float64)."""
    jax.config.update("jax_enable_x64", True)
    scene = _coarse_oedometer(0.1)

    def total(log_k):
        res = traced_run(scene, PARAMS.replace(k=jnp.exp(log_k)), stabilization="none", dt=2e-4)
        return jnp.sum(res.plates["top"]["force"]) + 0.5 * jnp.sum(res.reactions["base"][:, 1])

    x0, eps = float(np.log(1e-3)), 1e-4
    grad = float(jax.grad(total)(x0))
    fd = (float(total(x0 + eps)) - float(total(x0 - eps))) / (2 * eps)
    # central differences at eps = 1e-4 in log k: truncation ~eps² × the third derivative, far below 1e-5
    assert grad == pytest.approx(fd, rel=1e-5)
    assert abs(grad) > 1.0  # k moves the force: the relaxation rate is c_v ∝ k


@pytest.mark.slow  # 70 s: 15 Adam steps, each a forward and reverse run of 1,600 steps
def test_k_is_recovered_from_the_plate_force_and_the_base_reaction():
    """A twin experiment: data from a run at k = 1e-3 m/s (the plate's force and the base's reaction as they
    relax from undrained to drained), the fit from 3× off: k to 1 % (measured 0.28 % in 15 steps)."""
    jax.config.update("jax_enable_x64", True)
    scene = _coarse_oedometer(0.3)
    opts = {"stabilization": "none", "record_every": 20}
    res = otmjax.simulate(scene, PARAMS, **opts)
    t = np.asarray(res.times)
    data = {"plate:top:force": (t, np.asarray(res.plates["top"]["force"])),
            "reaction:base:y": (t, np.asarray(res.reactions["base"][:, 1]))}
    fit = otmjax.calibrate(scene, PARAMS.replace(k=3e-3), data, fit=("k",), steps=15, sim_kwargs=opts)
    assert float(fit.params.k) == pytest.approx(1e-3, rel=0.01)


def test_series_naming_a_missing_plate_or_support_are_refused():
    scene = _coarse_oedometer(0.1)
    t = np.array([0.05, 0.1])
    for name, message in (("plate:lid:force", "has no plate 'lid'"), ("reaction:side:x", "has no reaction 'side'"),
                          ("plate:top:speed", "quantity one of \\['force', 'displacement'\\]"),
                          ("reaction:base:z", "quantity one of \\['x', 'y'\\]")):
        with pytest.raises(ValueError, match=message):
            otmjax.calibrate(scene, PARAMS, {name: (t, t)}, fit=("k",), steps=1)
