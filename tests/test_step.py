"""The step's physics modules, each against a conservation law or an exact property of the continuum that
the discrete operators must keep (float64): kinematics (rigid motions are strain-free), momentum (the
lumped mass is the total mass, internal forces sum to zero) and mass balance (the weak source sums to the
volume change). Each on both stencils: scatter-add (a scene that re-maps) and read by node (one that
does not)."""

import dataclasses
import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from otmjax import scenes
from otmjax.kinematics import move
from otmjax.mass_balance import pressure_rate
from otmjax.momentum import accelerate

# each part compiled whole (eagerly, op by op, the module took ~60 s in the suite)
move, pressure_rate, accelerate = (eqx.filter_jit(f) for f in (move, pressure_rate, accelerate))
from otmjax.stabilization import get as get_stabilization
from otmjax.step import build_model, initial_state


@functools.cache  # one model and state per stencil for the module's tests
def _column(remap_every):
    # a graded column (0.5 m over 0.25 m) whose consistency-corrected gradients differ from the raw ones
    scene, params = scenes.get("consolidation", height=2.0, width=1.0, spacing=((1.0, 0.5), (1.0, 0.25)),
                               remap_every=remap_every, probe_depths=())
    model = build_model(scene, params, get_stabilization("none"))
    assert bool(model.by_node_width) == (remap_every == 0)
    return scene, params, model, eqx.filter_jit(initial_state)(model, params)


@pytest.mark.parametrize("remap_every", [1])  # move reads the stencil only for the transport (test_stencil)
def test_a_rigid_translation_moves_the_points_without_strain(remap_every):
    # Reference: a rigid motion. The LME functions are a partition of unity (Σ N = 1) and the corrected
    # gradients sum to zero (Σ ∇Ñ = 0) at every point, so a uniform Δu moves every point by Δu and leaves
    # F = I, J = 1 and the stress zero, re-mapped or not (round-off of the 0.01 m shift: 1e-15 m; the
    # bound 1e-12 leaves room for the LME's Newton tolerance on the re-mapped functions).
    _, params, model, s = _column(remap_every)
    shift = jnp.asarray([0.01, -0.02])
    g = move(model, params, s, jnp.broadcast_to(shift, s.x.shape))
    assert float(jnp.abs(g.xp - s.xp - shift).max()) < 1e-12
    assert float(jnp.abs(g.H).max()) < 1e-12
    assert float(jnp.abs(g.J - 1.0).max()) < 1e-12
    assert float(jnp.abs(g.sigma).max()) < 1e-12 * float(params.E)


@pytest.mark.parametrize("remap_every", [1])
def test_an_affine_motion_moves_the_points_affinely_and_changes_volume_by_det_f(remap_every):
    # Reference: the affine map x -> x + G X. LME reproduces linear fields exactly (Σ N_a x_a = x: first-
    # order consistency), so each point moves by G X_p (bar 1e-9 of the 1e-3 m motion: the Newton
    # tolerance); J, V = J V0 and n = 1 - (1 - n0)/J follow F = I + H at every point, with J against
    # numpy's det of F (the step forms J - 1 from H).
    scene, params, model, s = _column(remap_every)
    G = jnp.asarray([[1e-3, 2e-4], [-3e-4, -2e-3]])
    g = move(model, params, s, s.x @ G.T)
    assert float(jnp.abs(g.xp - s.xp - s.xp @ G.T).max()) < 1e-9 * 1e-3 * 2.0
    F = np.eye(2) + np.asarray(g.H)
    det = np.linalg.det(F)
    assert np.abs(np.asarray(g.J) - det).max() < 1e-14
    assert np.abs(np.asarray(g.volume) - det * scene.volumes).max() < 1e-14 * scene.volumes.max()
    assert np.abs(np.asarray(g.n) - (1 - (1 - float(params.n0)) / det)).max() < 1e-14


@pytest.mark.parametrize("remap_every", [1, 0])
def test_lumped_mass_is_the_total_mass_and_internal_forces_sum_to_zero(remap_every):
    # References: Σ_a Ms_a = Σ_P ρ_P V_P (partition of unity: no mass created by lumping), Σ_a S_a =
    # Σ_P V_P n_P / Kw likewise, and Newton's third law for the internal forces: for any stress field,
    # Σ_a Σ_P V σ ∇Ñ_a = 0 because Σ_a ∇Ñ_a = 0 at every point (bar 1e-12 of Σ|f|: round-off). On a
    # sealed box without gravity or load, Σ_a M_a ü_a is then zero too (the fixed components carry
    # what the supports take, so summed only over free components it is not; we check the forces).
    _, params, model, s = _column(remap_every)
    rng = np.random.default_rng(2)
    sigma = jnp.asarray(rng.standard_normal(s.sigma.shape)) * 1e3
    pw = jnp.asarray(rng.standard_normal(s.pw.shape)) * 1e3
    s = dataclasses.replace(s, sigma=0.5 * (sigma + jnp.swapaxes(sigma, 1, 2)))
    g, _, _ = accelerate(model, params, s, pw, 0.0)
    assert abs(float(g.mass.sum()) - float((s.rho * s.volume).sum())) < 1e-12 * float(g.mass.sum())
    storage = float((s.volume * s.n).sum()) / float(params.Kw)
    assert abs(float(g.storage.sum()) - storage) < 1e-12 * storage
    st = model.stencil(g)
    V = g.volume
    f_eff, f_pw = st.node_sums(divergences=(V[:, None, None] * g.sigma,), gradients=(V * st.interpolate(pw),))
    for f in (f_eff, f_pw):
        assert float(jnp.abs(f.sum(axis=0)).max()) < 1e-12 * float(jnp.abs(f).sum())


@pytest.mark.parametrize("remap_every", [1, 0])
def test_the_weak_mass_balance_sums_to_the_volume_change(remap_every):
    # Reference: global mass conservation of the weak form. Summed over all nodes (none drained here, no
    # gravity, pw = 0, no stabilization), Σ_a S_a ṗw_a = Σ_P V_P [-div v + κρw div ü] (Σ N = 1, and the
    # flux terms vanish because Σ ∇Ñ = 0), for any nodal v and ü: bar 1e-12 of Σ_P V |div v|.
    scene, params, model, s = _column(remap_every)
    sealed = dataclasses.replace(scene, drained=np.zeros_like(scene.drained))
    model = dataclasses.replace(model, scene=sealed)
    rng = np.random.default_rng(3)
    v, a = (jnp.asarray(rng.standard_normal(s.x.shape)) for _ in range(2))
    rate = pressure_rate(model, params, s, v, a, jnp.zeros_like(s.pw), jnp.zeros_like(s.a))
    st = model.stencil(s)
    _, _, (div_v, div_a) = st.at_points(divergences=(v, a))
    expected = float((s.volume * (-div_v + float(params.kappa * params.rho_w) * div_a)).sum())
    got = float((s.storage * rate).sum())
    assert abs(got - expected) < 1e-12 * float((s.volume * jnp.abs(div_v)).sum())
