"""The local projection (``stabilization.local_flux``) and its per-region weight (``region_weights``)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import otmjax
from otmjax import scenes
from otmjax.regions import Labels
from otmjax.scenes.strip_footing import triangle_mesh_footing
from otmjax.stability import simulate_time_step, spectral_radius
from otmjax.stabilization import NONE, dynamic_weight, linear_local_flux, local_flux, region_weights
from otmjax.step import build_model, initial_state

PARAMS = otmjax.Params()


# the paper's grading (0.5 m below, 0.25 m on top) on a short column: one build shared by the tests below
SCENE = scenes.column(PARAMS, height=4.0, width=1.0, spacing=((3.0, 0.5), (1.0, 0.25)), name="g", probe_depths=())


@pytest.fixture(scope="module")
def built():
    model = build_model(SCENE, PARAMS, NONE)
    s0 = initial_state(model, PARAMS)
    return model, s0, model.stencil(s0)


def _operator(stencil, volume, alpha, weights, xp=None):
    """The matrix of pw ↦ Σ_P V ∇N_a · q_P(pw) (the flux's part of S ṗ) for fixed weights; with the points'
    positions ``xp``, of the linear projection's flux."""
    def apply(pw):
        grad = stencil.gradient(pw)
        q = (local_flux(stencil, volume, alpha, grad, weights) if xp is None
             else linear_local_flux(stencil, volume, alpha, grad, xp, weights))
        return stencil.weak_form(jnp.zeros_like(volume), volume[:, None] * q)
    return np.asarray(jax.jacfwd(apply)(jnp.zeros(stencil.n_nodes)))


def _random_operator(built, linear=False):
    """The operator with random ω per node and α per point (of the linear projection with ``linear``)."""
    _, s0, st = built
    rng = np.random.default_rng(0)
    alpha = jnp.asarray(rng.uniform(0.5, 2.0, SCENE.n_points))
    weights = jnp.asarray(rng.uniform(0.0, 1.0, SCENE.n_nodes))
    return _operator(st, s0.volume, alpha, weights, s0.xp if linear else None)


def _assert_dissipative(a):
    """Symmetric and negative semi-definite to round-off (1e-12 of its norm); returns the norm."""
    norm = np.abs(a).max()
    assert norm > 0
    assert np.abs(a - a.T).max() <= 1e-12 * norm
    assert np.linalg.eigvalsh(0.5 * (a + a.T)).max() <= 1e-12 * norm
    return norm


def test_local_projection_dissipates_for_any_weights(built):
    # The energy argument of local_flux: E = Σ_c ω_c Σ_P V N_c |∇pw_P - ḡ_c|² ≥ 0 for any ω_c ≥ 0, and the
    # operator is -∂E/∂pw, so it must be symmetric and negative semi-definite whatever the weights: here
    # random ω per node and α per point on the paper's graded layout (the projection's weight could not vary,
    # its wide term is not symmetric then). Round-off: 1e-12 of the operator's norm.
    scene = SCENE
    a = _random_operator(built)
    norm = _assert_dissipative(a)
    # and it is not zero on a checkerboard: the mode it exists to damp loses energy
    x = np.asarray(scene.nodes)
    ix, iy = (np.searchsorted(np.unique(x[:, i]), x[:, i]) for i in (0, 1))  # row and column of each node
    checker = np.where((ix + iy) % 2 == 0, 1.0, -1.0)
    assert checker @ a @ checker < -1e-3 * norm * checker @ checker


def test_local_projection_leaves_a_uniform_gradient_alone(built):
    # a pw whose gradient is the same at every point (linear pw, exact gradients) has ḡ_c = ∇pw: no flux
    scene = SCENE
    _, s0, st = built
    grad = jnp.tile(jnp.asarray([[3.0, -2.0]]), (scene.n_points, 1))
    q = local_flux(st, s0.volume, jnp.full(scene.n_points, 2.0), grad, jnp.linspace(0, 1, scene.n_nodes))
    assert float(jnp.abs(q).max()) <= 1e-13 * 3.0 * 2.0


def test_linear_projection_dissipates_and_leaves_quadratic_pw_and_boundary_layers_alone(built):
    # linear_local_flux projects ∇pw on linear fields per support: (I - Π_c) is an orthogonal projector in
    # the V N_c weighting, so the operator is symmetric negative semi-definite for any weights (the same
    # energy argument as the mean's; round-off 1e-12 of its norm) ...
    scene = SCENE
    _, s0, st = built
    a = _random_operator(built, linear=True)
    norm = _assert_dissipative(a)
    # ... it still damps the mode that alternates row by row along depth (the column's two-node
    # checkerboard): measured 0.27 of the operator's norm per unit mode, against 0.73 for the mean's
    x = np.asarray(scene.nodes)
    rows = np.where(np.searchsorted(np.unique(x[:, 1]), x[:, 1]) % 2 == 0, 1.0, -1.0)
    assert rows @ a @ rows < -0.1 * norm * rows @ rows
    # ... a gradient linear in x gives no flux, where the mean's gives one of the gradient's spread
    # (0.71 here): the ridge that keeps a degenerate support solvable biases it by ~1e-12 relative
    xp = np.asarray(s0.xp)
    g = jnp.asarray(np.stack([1 + 2 * xp[:, 0] - 3 * xp[:, 1], -2 + 0.5 * xp[:, 0] + 4 * xp[:, 1]], 1))
    q = linear_local_flux(st, s0.volume, jnp.full(scene.n_points, 2.0), g, s0.xp, jnp.linspace(0, 1, scene.n_nodes))
    assert float(jnp.abs(q).max()) <= 1e-9 * float(jnp.abs(g).max())
    # ... and a drained boundary layer pw = 1 - exp(-depth / 0.2 m) (thickness ~h on the 0.25 m top) is
    # pushed 10× less than by the mean's projection (nodal residual 0.016 vs 0.17 measured): the boundary
    # nodes' truncated supports no longer shift the mean away from the point
    pw = jnp.asarray(1.0 - np.exp(-(x[:, 1].max() - x[:, 1]) / 0.2))
    one = jnp.ones(scene.n_points)
    residual = [np.abs(np.asarray(st.weak_form(jnp.zeros_like(s0.volume), s0.volume[:, None] * q))).max()
                for q in (linear_local_flux(st, s0.volume, one, st.gradient(pw), s0.xp),
                          local_flux(st, s0.volume, one, st.gradient(pw)))]
    assert residual[0] < 0.2 * residual[1], residual


# slow: ~50-75 s each on 2 cores (a dense Jacobian); the local projection is what the default (auto) runs
# where a law is plastic or the layout fails the inf-sup test; the default suite checks auto's none
# (test_stability) and keeps under its time budget
@pytest.mark.slow
@pytest.mark.parametrize(("k", "tau0"), [(1e-12, 0.5), (1e-12, 1.0), (1e-5, 0.5), (1e-5, 1.0)])
def test_local_is_stable_at_cfl_0_8(k, tau0):
    # leapfrog + local, linearized with W = 1 at dt = 0.8 h/Vc: stable for τ0 ≤ 1 (the projection's window
    # there ends at 0.5: ρ = 1.38 at τ0 = 1, measured with this harness)
    p = PARAMS.replace(k=k, tau0=tau0)
    scene = scenes.column(p, height=1.5, width=0.5, spacing=0.25, name="stability", probe_depths=())
    assert spectral_radius(scene, p, stabilization="local", cfl=0.8) <= 1 + 1e-12


@pytest.mark.slow  # ~60 s: two dense Jacobians
def test_local_is_stable_at_the_time_step_simulate_chooses():
    # beyond τ0 = 1 the α-Laplacian's diffusion bound, not the wave bound, limits dt (ρ = 5.6 at τ0 = 4 with
    # dt = 0.8 h/Vc); simulate's dt takes both bounds, and there the step is stable
    p = PARAMS.replace(k=1e-12, tau0=4.0)
    scene = scenes.column(p, height=1.5, width=0.5, spacing=0.25, name="stability", probe_depths=())
    assert spectral_radius(scene, p, stabilization="local", cfl=0.8) > 2.0
    dt = simulate_time_step(scene, p, stabilization="local")
    assert spectral_radius(scene, p, stabilization="local", dt=dt) <= 1 + 1e-12


def test_region_weights_are_the_adaptive_weight_of_each_region(built):
    # each node's W is tanh(K/(q0 U_w)) of its own region's nodes: with the velocity only in the upper
    # layer and pw everywhere, the lower layer's W is 0 and the upper's equals the global formula applied to
    # the upper nodes alone; a scene of one region gets the global weight
    scene = SCENE
    model, s0, _ = built
    upper_points = np.asarray(scene.points)[:, 1] > 3.0
    layered = dataclasses.replace(model, node_region=Labels((np.asarray(scene.nodes)[:, 1] > 3.0 - 1e-9).astype(int)))
    upper = np.asarray(layered.node_region) == 1
    rng = np.random.default_rng(1)
    v = jnp.asarray(np.where(upper[:, None], rng.normal(size=(scene.n_nodes, 2)), 0.0))
    pw = jnp.asarray(rng.uniform(1.0, 2.0, scene.n_nodes))
    s = dataclasses.replace(s0, mass=jnp.asarray(rng.uniform(1, 2, scene.n_nodes)),
                            storage=jnp.asarray(rng.uniform(1, 2, scene.n_nodes)) * 100.0)
    w = np.asarray(region_weights(layered, s, v, pw, 0.01))
    assert np.all(w[~upper] == 0.0)
    only = dynamic_weight(s.mass[upper], v[upper], s.storage[upper], pw[upper], 0.01)
    np.testing.assert_allclose(w[upper], float(only), rtol=1e-14)
    assert 0.0 < float(only) < 1.0  # the draw is not saturated: a real test of the ratio
    assert upper_points.any()
    np.testing.assert_allclose(region_weights(model, s, v, pw, 0.01), dynamic_weight(s.mass, v, s.storage, pw, 0.01))


@pytest.mark.slow  # ~44 s on 2 cores; local is what the default (auto) runs where a law is plastic or the layout fails
def test_gradient_through_a_run_with_the_local_strategy_matches_central_differences():
    # the per-region W, the support averages and the flux are smooth in τ0: d/dτ0 of Σ pw² at two probes over
    # a 0.05 s run (the column's waves: W ≈ 1) against central differences (h = 1e-4: measured 1.0e-8 apart;
    # 1e-6 leaves room for the differences' truncation error)
    scene, p = scenes.consolidation(height=3.0, spacing=0.25, width=0.5, t_end=0.05, probe_depths=(0.5, 1.0))
    dt = 0.8 * otmjax.critical_time_step(scene, p)

    def f(tau0):
        res = otmjax.simulate(scene, p.replace(tau0=tau0), t_end=0.05, dt=dt, stabilization="local")
        return sum(jnp.sum(res.probes[name]["pw"] ** 2) for name in res.probes)

    grad = float(jax.grad(f)(0.5))
    fd = float((f(0.5 + 1e-4) - f(0.5 - 1e-4)) / 2e-4)
    assert grad == pytest.approx(fd, rel=1e-6)


# --- auto: stabilize only the scenes and regions that need it (issue 18) ---------------------------------


@pytest.mark.slow  # 105 s on 2 cores: each scene's inf-sup test builds its model (the default suite keeps the
# triangle mesh against the box, below)
def test_auto_leaves_elastic_scenes_unstabilized_and_stabilizes_plastic_ones():
    from otmjax.stabilization import PLASTIC, STABLE_PAIRING, choose

    for name, want in (("consolidation", NONE), ("terzaghi", NONE), ("strip-footing", NONE), ("vertical-cut", PLASTIC)):
        scene, _ = scenes.get(name, **({"spacing": 0.5} if name == "strip-footing" else {}))
        assert choose(scene)[0] == want, name
    # the paper's predictor-corrector grows unstabilized (E.4 item 1) and diverges with the projections at
    # CFL 0.8 (README's column table): auto gives it the stable pairing, which completes
    assert choose(scenes.get("consolidation")[0], "predictor-corrector")[0] == STABLE_PAIRING


@pytest.mark.slow  # 78 s on 2 cores: four layouts' dense eigenproblems
def test_the_inf_sup_test_passes_the_box_and_fails_the_triangle_mesh_as_chapelle_and_bathe_predict():
    """The numerical inf-sup test (Chapelle & Bathe 1993): equal-order interpolation on triangles (P1-P1) is
    the textbook unstable pair, its min λ falling under refinement; the box layout with one point per cell
    (its nodal checkerboard is zero at every point, so not in the field) keeps λ bounded. Measured: box
    0.955 / 0.960 at h = 1 / 0.5 m, triangles 7.4e-3 / 2.1e-3 (÷3.6 per halving, ~h²). Bars: box ≥ 0.9 at
    both; triangles < 0.02 and falling ≥ 2.5× per halving. The patch test reads the same per patch: box
    median 0.98, triangles 0.42 (bars 0.84 / 0.5 around THRESHOLD 0.6, the stable and unstable layouts'
    extremes in the measured set)."""
    from otmjax import infsup

    box = [infsup.global_inf_sup(scenes.get("strip-footing", spacing=h)[0]) for h in (1.0, 0.5)]
    tri = [infsup.global_inf_sup(triangle_mesh_footing(h)) for h in (1.0, 0.5)]
    assert min(box) >= 0.9 and abs(box[1] - box[0]) < 0.02, box
    assert tri[0] < 0.02 and tri[1] < tri[0] / 2.5, tri


def test_the_layout_verdict_does_not_depend_on_the_runs_precision():
    # a float32 session built the test's operators in float32: the shape functions' round-off made the
    # fields zero at the points look visible and unfelt (median λ 3.7e-7 against 0.975 on the oedometer
    # column), so auto stabilized it in float32 only, with a smaller dt (9,245 steps against 6,015)
    from otmjax import infsup

    scene, _ = scenes.get("oedometer")
    verdicts = []
    for x64 in (False, True):
        infsup._CACHE.clear()
        infsup._VERDICTS.clear()
        with jax.enable_x64(x64):
            verdicts.append(infsup.region_inf_sup(scene))
    (median32, min32), (median64, min64) = verdicts[0][0], verdicts[1][0]
    # the same float64 computation: measured equal (0.0); 1e-6 leaves room for a scene built in float32
    assert median32 == pytest.approx(median64, rel=1e-6) and min32 == pytest.approx(min64, rel=1e-6)
    assert median64 > infsup.THRESHOLD  # the box-like column passes: auto runs it unstabilized in both


def test_auto_stabilizes_the_triangle_mesh_whose_pressure_modes_show_at_the_points_and_not_the_box():
    """The footing's box layout passes the patch inf-sup test (median λ 0.98 measured) and runs unstabilized;
    its triangle mesh (one point per triangle) fails it (0.42) and gets the local projection. Bars 0.84 / 0.5
    around THRESHOLD 0.6: the stable and unstable layouts' extremes over the measured set (box, columns,
    one-point cut ≥ 0.84; triangle, Delaunay, gmsh meshes, 2 × 2-point cut ≤ 0.43). What it changes, measured
    (0.25 m, 0.1 s): probe A on the mesh 2.291 MPa with auto against the box's 2.276 read from its points
    (h/4: 2.257); before, auto ran the mesh unstabilized: 1.138 as the field, 1.979 from the points."""
    from otmjax import infsup
    from otmjax.stabilization import LOCAL, choose

    box, tri = scenes.get("strip-footing", spacing=0.5)[0], triangle_mesh_footing(0.5)
    assert infsup.region_inf_sup(box)[0][0] > 0.84 and infsup.region_inf_sup(tri)[0][0] < 0.5
    assert choose(box)[0] == NONE
    strategy, why = choose(tri)
    assert strategy == LOCAL and "inf-sup" in why


def test_auto_stabilizes_only_the_regions_that_fail_the_test_and_names_them(monkeypatch):
    """choose's region logic with the test's answer given (the test itself is checked above): a layered scene
    whose sand fails it gets the local projection in the sand only, named so ``get`` reads it back; a failing
    clay next to a plastic sand gets both; a test that cannot be taken keeps the law's rule and says why."""
    from otmjax import infsup
    from otmjax.materials import DruckerPrager
    from otmjax.stabilization import LOCAL, PLASTIC, choose, get

    scene, _ = scenes.get("terzaghi", height=4.0, spacing=0.5, layers=(("clay", 2.0), ("sand", 2.0)))
    monkeypatch.setattr(infsup, "region_inf_sup", lambda sc: [(0.97, 0.95), (0.4, 0.3)])
    strategy, why = choose(scene)
    assert strategy.name == "local@sand" and strategy.regions_on == (1,) and "sand" in why
    assert get("local@sand", scene) == strategy
    with pytest.raises(ValueError, match=r"no region\(s\) \['silt'\]"):
        get("local@silt", scene)
    plastic_sand = dataclasses.replace(scene, region_materials=(scene.material, DruckerPrager()))
    monkeypatch.setattr(infsup, "region_inf_sup", lambda sc: [(0.4, 0.3), (0.97, 0.95)])
    assert choose(plastic_sand)[0] == LOCAL  # clay by its layout, sand by its law: every region
    monkeypatch.setattr(infsup, "region_inf_sup", lambda sc: [(0.97, 0.95), (0.4, 0.3)])
    assert choose(plastic_sand)[0] == PLASTIC  # the failing region is the plastic one anyway

    def broken(sc):
        raise np.linalg.LinAlgError("singular")

    monkeypatch.setattr(infsup, "region_inf_sup", broken)
    strategy, why = choose(scene)
    assert strategy == NONE and "could not be taken" in why


@pytest.mark.slow  # 60 s on 2 cores: two cuts' inf-sup tests and a layered model
def test_auto_stabilizes_the_elastic_cut_with_four_points_per_cell_and_a_failing_layer_alone():
    """An elastic vertical cut with 2 × 2 points per cell fails the inf-sup test (its field was measured rough
    unstabilized, 1.9 % of its peak, which the law-only rule missed); with one point per cell it passes.
    α on some regions only (``regions_on``, for a failing layer) is the plastic strategy's mask when those
    regions are the plastic ones."""
    from otmjax.materials import DruckerPrager, NeoHookean
    from otmjax.stabilization import LOCAL, PLASTIC, Stabilization, choose

    cut, _ = scenes.get("vertical-cut")
    strategy, why = choose(dataclasses.replace(cut, material=NeoHookean()))
    assert strategy == LOCAL and "inf-sup" in why
    assert choose(dataclasses.replace(scenes.get("vertical-cut", points_per_cell=1)[0], material=NeoHookean()))[0] == NONE
    scene, params = scenes.get("terzaghi", height=4.0, spacing=0.5, layers=(("clay", 2.0), ("sand", 2.0)),
                               layer_materials={"sand": DruckerPrager()})
    model = build_model(scene, params, PLASTIC)
    s = initial_state(model, params)
    pw = jnp.asarray(np.random.default_rng(1).normal(size=scene.n_nodes))
    grad = model.stencil(s).gradient(pw)
    flux = [np.asarray(st.add_terms(model, params, s, s.v, pw, grad, (), 0.0, jnp.zeros_like(grad), 0.0)[1])
            for st in (Stabilization("m", 0, 0, False, local=True, plastic_only=True),
                       Stabilization("m", 0, 0, False, local=True, regions_on=(scene.regions.index("sand"),)))]
    assert np.abs(flux[0]).max() > 0
    np.testing.assert_array_equal(flux[0], flux[1])


def test_in_a_scene_with_a_plastic_layer_only_that_layer_is_stabilized():
    from otmjax.materials import DruckerPrager
    from otmjax.stabilization import PLASTIC, Stabilization, choose

    scene, params = scenes.get("terzaghi", height=4.0, spacing=0.5, layers=(("clay", 2.0), ("sand", 2.0)),
                               layer_materials={"sand": DruckerPrager()})
    strategy, why = choose(scene)
    assert strategy == PLASTIC and "regions of DruckerPrager" in why
    model = build_model(scene, params, PLASTIC)
    s = initial_state(model, params)
    rng = np.random.default_rng(0)
    pw = jnp.asarray(rng.normal(size=scene.n_nodes))  # a rough field, which the local flux acts on
    sand = np.asarray(scene.point_region) == scene.regions.index("sand")
    grad = model.stencil(s).gradient(pw)
    # the mask alone (at rest the adaptive weight is 0) against the same terms everywhere
    masked = Stabilization("masked", 0, 0, False, local=True, plastic_only=True)
    flux, full = (st.add_terms(model, params, s, s.v, pw, grad, (), 0.0, jnp.zeros_like(grad), 0.0)[1]
                  for st in (masked, PLASTIC.fully_on()))
    # the clay's points get no α; a node's weight averages α over its support, so points near the interface
    # feel the other layer's nodes. Far from it (> 1.2 m, ~2.5 spacings) the sand gets the whole flux and
    # the clay what LME's tails leave: measured 2.9e-4 and 2.3e-4 of it; the bounds leave 3-4x
    flux, full = np.abs(np.asarray(flux)), np.abs(np.asarray(full))
    y = np.asarray(scene.points[:, 1])
    far_sand, far_clay = sand & (y < 0.8), ~sand & (y > 3.2)
    np.testing.assert_allclose(flux[far_sand], full[far_sand], rtol=1e-3)
    assert flux[far_clay].max() < 1e-3 * full[far_clay].max()


@pytest.mark.slow  # ~27 s on 2 cores; auto is the default: the default suite checks its choice (above)
@pytest.mark.parametrize("cells", [12])
def test_auto_stabilizes_the_vertical_cut_whose_field_is_rough_without(cells):
    # The cut (Drucker-Prager, psi = 0, undrained) is the scene that needs a stabilization: unstabilized,
    # the pw field at the points is rough (mean deviation from its 4 nearest points 4.1 kPa at 0.5 s, 14.5 at
    # 5 s; benchmarks/stabilization_study.py), with auto's plastic strategy 0.44 kPa (0.42-0.49 from 1 to
    # 10 s). Bars: <= 0.5 kPa (issue 18's) for auto; > 5x that unstabilized: fails if auto did nothing.
    from otmjax.scenes.vertical_cut import cut
    from otmjax.stabilization import field_roughness

    scene, params = cut(cells=cells, snapshot_times=(), t_end=0.5)
    rough = {}
    for s in ("auto", "none"):
        res = otmjax.simulate(scene, params, t_end=0.5, dt=1e-3, stabilization=s, chunk=500)
        snap = res.snapshots[-1]
        rough[s] = field_roughness(np.asarray(snap["points_x"]), np.asarray(snap["points_pw"]))
        if s == "auto":  # and it says what it chose
            assert res.info["stabilization"] == "plastic" and "DruckerPrager" in res.info["stabilization_choice"]
    assert rough["auto"] <= 500.0 and rough["none"] > 2500.0, rough
