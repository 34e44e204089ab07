"""Properties every constitutive law must have (zero stress at rest, objectivity, small-strain Hooke,
exact gradients, no NaN), the spectral helpers they rest on, and parameter validation."""

import equinox as eqx
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from otmjax.materials import (
    DruckerPrager,
    EhlersEipper,
    NeoHookean,
    drucker_prager,
    ehlers_eipper,
    neo_hookean,
)
from otmjax.materials._common import _jacobi_eigh, embed3, lame_constants, log_spd, power_spd

E = 1.0e7
BASE = {"E": E, "nu": 0.3, "n0": 0.363, "cohesion": 2.0e4, "phi": 30.0, "psi": 10.0, "hardening": 1.0e5}
LAWS = {"neo_hookean": NeoHookean(), "ehlers_eipper": EhlersEipper(), "drucker_prager": DruckerPrager()}
STRONG = dict(BASE, cohesion=1.0e12)  # Drucker–Prager that stays elastic


class Params(eqx.Module):
    """Stand-in for otmjax.params.Params: the fields the laws read."""

    E: jax.Array
    nu: jax.Array
    n0: jax.Array
    cohesion: jax.Array
    phi: jax.Array
    psi: jax.Array
    hardening: jax.Array


def make_params(**values):
    return Params(**{k: jnp.asarray(v, jnp.float64) for k, v in values.items()})


def rotation(angles):
    """Proper rotation from three angles (z-y-x), any batch shape (..., 3)."""
    a, b, c = jnp.moveaxis(jnp.asarray(angles), -1, 0)
    cz, sz, cy, sy, cx, sx = jnp.cos(a), jnp.sin(a), jnp.cos(b), jnp.sin(b), jnp.cos(c), jnp.sin(c)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    Rz = jnp.stack([jnp.stack([cz, -sz, z], -1), jnp.stack([sz, cz, z], -1), jnp.stack([z, z, o], -1)], -2)
    Ry = jnp.stack([jnp.stack([cy, z, sy], -1), jnp.stack([z, o, z], -1), jnp.stack([-sy, z, cy], -1)], -2)
    Rx = jnp.stack([jnp.stack([o, z, z], -1), jnp.stack([z, cx, -sx], -1), jnp.stack([z, sx, cx], -1)], -2)
    return Rz @ Ry @ Rx


def evaluate(law, params, F):
    """(τ, bᵉ or None, εᵖ) of one step from rest with ΔF = F."""
    tau, history, eps_p = law.stress(params, F, F, law.init_history(F.shape[0], F.dtype))
    return tau, getattr(history, "be", None), eps_p


evaluate_jit = jax.jit(evaluate, static_argnums=0)


LOG, POWER = jax.jit(log_spd), jax.jit(power_spd)


def random_F(rng, n, scale):
    return jnp.asarray(np.eye(3) + scale * rng.standard_normal((n, 3, 3)))


# ---------------------------------------------------------------- spectral helpers


def test_jacobi_reaches_round_off_on_hard_spectra():
    rng = np.random.default_rng(0)
    Q = np.linalg.qr(rng.standard_normal((4000, 3, 3)))[0]
    spectra = [[1, 1 + 1e-8, 2], [1, 1 + 1e-4, 1 + 2e-4], [1e-2, 1, 1e2], [1, 1, 1 + 1e-9], [0.3, 3, 3]]
    matrices = [Q @ np.diag(spectrum) @ np.swapaxes(Q, -1, -2) for spectrum in spectra]
    F = np.eye(3) + rng.standard_normal((4000, 3, 3))
    matrices.append(F @ np.swapaxes(F, -1, -2))  # generic, strongly distorted
    eigh = jax.jit(_jacobi_eigh)
    for A in matrices:
        A = 0.5 * (A + np.swapaxes(A, -1, -2))
        lam, V = eigh(jnp.asarray(A))
        rebuilt = np.einsum("...ia,...a,...ja->...ij", V, lam, V)
        size = np.max(np.abs(A), axis=(-2, -1))
        assert np.max(np.max(np.abs(rebuilt - A), axis=(-2, -1)) / size) < 1e-14  # a few ulps of ||A||
        assert np.max(np.abs(np.swapaxes(V, -1, -2) @ V - np.eye(3))) < 1e-14  # orthonormal to round-off


def test_log_and_power_match_numpy():
    rng = np.random.default_rng(1)
    F = np.eye(3) + 0.5 * rng.standard_normal((500, 3, 3))
    A = F @ np.swapaxes(F, -1, -2) + 0.1 * np.eye(3)
    w, V = np.linalg.eigh(A)
    r = rng.uniform(-1, 2, 500)
    log_ref = np.einsum("...ia,...a,...ja->...ij", V, np.log(w), V)
    pow_ref = np.einsum("...ia,...a,...ja->...ij", V, w ** r[:, None], V)
    scale = np.max(np.abs(pow_ref), axis=(-2, -1), keepdims=True)
    assert np.max(np.abs(LOG(jnp.asarray(A)) - log_ref)) < 1e-12  # round-off of eigh vs Jacobi
    assert np.max(np.abs(POWER(jnp.asarray(A), jnp.asarray(r)) - pow_ref) / scale) < 1e-12  # idem


@pytest.mark.parametrize(
    "spectrum", [[1.0, 1.0, 1.0], [1.2, 1.2, 0.7], [1.0, 1.0 + 1e-9, 2.0], [0.5, 1.5, 3.0]]
)
def test_spectral_derivatives_match_finite_differences(spectrum):
    rng = np.random.default_rng(2)
    Q = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    A = jnp.asarray(Q @ np.diag(spectrum) @ Q.T)
    dA = rng.standard_normal((3, 3))
    dA = jnp.asarray(dA + dA.T)
    r, dr = jnp.asarray(0.7), jnp.asarray(0.3)
    h = 1e-5
    for f, primals, tangents in [
        (LOG, (A,), (dA,)),
        (POWER, (A, r), (dA, dr)),
    ]:
        _, jvp = jax.jit(jax.jvp, static_argnums=0)(f, primals, tangents)
        plus = f(*[p + h * t for p, t in zip(primals, tangents)])
        minus = f(*[p - h * t for p, t in zip(primals, tangents)])
        fd = (plus - minus) / (2 * h)
        assert np.all(np.isfinite(jvp))
        assert np.max(np.abs(jvp - fd)) < 1e-8 * np.max(np.abs(fd))  # O(h²) truncation, 1e-11/h round-off


def test_second_derivative_is_exact_for_distinct_eigenvalues():
    """Second order differentiates the eigensolver; checked on the one-rotation in-plane solver (cheap to
    compile), whose derivative chain is the same as the 3-D sweeps'."""
    rng = np.random.default_rng(7)
    c, s = np.cos(0.4), np.sin(0.4)
    Q = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    A = jnp.asarray(Q @ np.diag([0.5, 1.5, 3.0]) @ Q.T)
    V = jnp.asarray(Q @ np.array([[1.0, 0.3, 0.0], [0.3, -2.0, 0.0], [0.0, 0.0, 0.5]]) @ Q.T)
    W = jnp.asarray(rng.standard_normal((3, 3)))
    grad = jax.jit(jax.grad(lambda A: jnp.sum(W * log_spd(A, in_plane=True))))
    hessian_v = jax.jit(lambda A, V: jax.jvp(grad, (A,), (V,))[1])(A, V)
    h = 1e-5
    fd = (grad(A + h * V) - grad(A - h * V)) / (2 * h)
    error = np.max(np.abs(hessian_v - fd))
    assert error < 1e-7 * np.max(np.abs(fd))  # O(h²) truncation, O(1e-16/h) round-off


def test_log_derivative_at_identity_is_identity():
    dA = jnp.asarray([[0.3, 0.1, -0.2], [0.1, -0.5, 0.4], [-0.2, 0.4, 0.9]])
    _, jvp = jax.jit(jax.jvp, static_argnums=0)(LOG, (jnp.eye(3),), (dA,))
    np.testing.assert_allclose(jvp, dA, atol=1e-15)  # d ln A = dA exactly at A = I


# ---------------------------------------------------------------- laws: stress properties


@pytest.mark.parametrize("name", LAWS)
def test_zero_stress_at_rest(name):
    F = jnp.eye(3)[None]  # one point: the compiled law is shared with the small-strain test
    tau, be, eps_p = evaluate_jit(LAWS[name], make_params(**BASE), F)
    assert np.max(np.abs(tau)) < 1e-12 * E  # Ehlers–Eipper's 1/n0 − 1 − (1 − n0)/n0 cancels to round-off
    assert np.all(eps_p == 0)
    if be is not None:
        np.testing.assert_array_equal(be, F)


@pytest.mark.parametrize("name", LAWS)
def test_objectivity(name):
    rng = np.random.default_rng(3)
    F = random_F(rng, 64, 0.15)
    Q = rotation(rng.uniform(-np.pi, np.pi, (64, 3)))
    law, params = LAWS[name], make_params(**BASE)
    tau, be, eps_p = evaluate_jit(law, params, F)
    tau_r, be_r, eps_p_r = evaluate_jit(law, params, Q @ F)
    QT = jnp.swapaxes(Q, -1, -2)
    assert np.max(np.abs(tau_r - Q @ tau @ QT)) < 1e-12 * np.max(np.abs(tau))  # round-off
    if be is not None:
        assert np.any(eps_p > 0) and np.any(eps_p == 0)  # both elastic and plastic points were checked
        assert np.max(np.abs(be_r - Q @ be @ QT)) < 1e-13  # round-off on O(1) entries
        np.testing.assert_allclose(eps_p_r, eps_p, rtol=1e-10, atol=1e-15)  # round-off through Φ_trial


@pytest.mark.parametrize("name", LAWS)
def test_small_strain_limit_is_hooke(name):
    rng = np.random.default_rng(4)
    H = rng.standard_normal((3, 3))
    G, lam, _ = lame_constants(E, BASE["nu"])
    errors = []
    for delta in (1e-3, 5e-4):
        eps = delta * 0.5 * (H + H.T)
        hooke = lam * np.trace(eps) * np.eye(3) + 2 * G * eps
        tau, _, _ = evaluate_jit(LAWS[name], make_params(**STRONG), jnp.asarray(np.eye(3) + delta * H)[None])
        errors.append(np.max(np.abs(tau[0] - hooke)))
        assert errors[-1] < 1e-2 * np.max(np.abs(hooke))  # first-order agreement
    assert 3.5 < errors[0] / errors[1] < 4.5  # error ∝ δ²: halving δ divides it by 4


def test_ehlers_eipper_diverges_at_compaction_point():
    n0 = BASE["n0"]
    G, lam, _ = lame_constants(E, BASE["nu"])
    gaps = np.array([1e-2, 1e-4, 1e-6, 1e-8])
    J = 1.0 - n0 + gaps
    F = jnp.asarray(np.cbrt(J)[:, None, None] * np.eye(3))
    p = np.trace(ehlers_eipper.kirchhoff_stress(F, G, lam, n0), axis1=-2, axis2=-1) / 3.0
    assert np.all(np.isfinite(p)) and np.all(np.diff(p) < 0)
    # p·gap → −λ n0²(1 − n0); the regular part λ n0²(J/n0 − 1)·gap is below 1e-3 of it from gap = 1e-4
    np.testing.assert_allclose(p[1:] * gaps[1:], -lam * n0**2 * (1 - n0), rtol=1e-3)


def test_ehlers_eipper_is_finite_and_monotone_beyond_compaction():
    n0, guard = BASE["n0"], ehlers_eipper.COMPACTION_GUARD
    G, lam, _ = lame_constants(E, BASE["nu"])
    J = jnp.asarray(1.0 - n0 + np.array([2 * guard, guard, 0.0, -0.1, -0.3]))

    def pressure(J):
        return jnp.trace(ehlers_eipper.kirchhoff_stress(jnp.cbrt(J) * jnp.eye(3), G, lam, n0)) / 3.0

    p = jax.jit(jax.vmap(pressure))(J)
    slope = jax.jit(jax.vmap(jax.grad(pressure)))(J)
    assert np.all(np.isfinite(p)) and np.all(np.diff(p) < 0) and np.all(p < -1e3 * E)
    assert np.all(np.isfinite(slope)) and np.all(slope > 0)  # still resists further compaction


@pytest.mark.parametrize("name", LAWS)
def test_float32_keeps_its_dtype_and_tracks_float64(name):
    F = random_F(np.random.default_rng(8), 64, 0.03)
    tau64, _, _ = evaluate_jit(LAWS[name], make_params(**BASE), F)
    params32 = Params(**{k: jnp.asarray(v, jnp.float32) for k, v in BASE.items()})
    tau32, _, eps_p32 = evaluate_jit(LAWS[name], params32, F.astype(jnp.float32))
    assert tau32.dtype == eps_p32.dtype == jnp.float32
    assert np.max(np.abs(tau32 - tau64)) < 1e-5 * np.max(np.abs(tau64))  # ~10 float32 ulps through log/exp


# ---------------------------------------------------------------- gradients


WEIGHTS = np.random.default_rng(5).standard_normal((3, 3, 3))
STATES = {  # (law, F, params, expected state of the Drucker–Prager point)
    "neo_hookean": ("neo_hookean", [[1.05, 0.02, 0.0], [-0.01, 0.97, 0.03], [0.0, 0.01, 1.02]], BASE, None),
    "ehlers_eipper": (
        "ehlers_eipper",
        [[0.9, 0.02, 0.0], [-0.01, 0.85, 0.03], [0.0, 0.01, 0.95]],
        BASE,
        None,
    ),
    "dp_elastic": (
        "drucker_prager",
        [[1.001, 0.0005, 0.0], [0.0, 0.999, 0.0], [0.0, 0.0, 1.0]],
        BASE,
        "elastic",
    ),
    "dp_cone": ("drucker_prager", [[1.0, 0.04, 0.0], [0.003, 0.995, 0.001], [0.0, 0.0, 1.0]], BASE, "cone"),
    "dp_apex": ("drucker_prager", [[1.01, 0.0001, 0.0], [0.0, 1.012, 0.0], [0.0, 0.0, 1.0]], BASE, "apex"),
    "dp_cone_repeated": ("drucker_prager", np.diag([0.97, 1.01, 1.01]), BASE, "cone"),
    "dp_apex_repeated": ("drucker_prager", 1.01 * np.eye(3), BASE, "apex"),
    "dp_rest": ("drucker_prager", np.eye(3), BASE, "elastic"),
    "dp_rest_cohesionless": ("drucker_prager", np.eye(3), dict(BASE, cohesion=0.0), "elastic"),
}
PARAMETERS = {"neo_hookean": ("E", "nu"), "ehlers_eipper": ("E", "nu", "n0")}


def objective(name, values, F):
    """A scalar that mixes every output of the law, with O(1) terms."""
    tau, be, eps_p = evaluate(LAWS[name], make_params(**values), F[None])
    out = jnp.sum(WEIGHTS[0] * tau[0]) / E
    if be is not None:
        out += jnp.sum(WEIGHTS[1] * be[0]) + 100.0 * eps_p[0]
    return out


objective_jit = jax.jit(objective, static_argnums=0)
gradient_jit = jax.jit(jax.grad(objective, argnums=(1, 2)), static_argnums=0)


def point_state(values, F):
    tau, _be, eps_p = evaluate_jit(LAWS["drucker_prager"], make_params(**values), jnp.asarray(F)[None])
    deviator = tau[0] - jnp.trace(tau[0]) / 3 * jnp.eye(3)
    return "elastic" if eps_p[0] == 0 else ("apex" if jnp.max(jnp.abs(deviator)) < 1e-9 * E else "cone")


@pytest.mark.parametrize("state", STATES)
def test_gradients_match_central_differences(state):
    name, F, values, expected = STATES[state]
    F = jnp.asarray(F, jnp.float64)
    names = PARAMETERS.get(name, ("E", "nu", "cohesion", "phi", "psi", "hardening"))
    if expected is not None:
        assert point_state(values, F) == expected
    values = {k: jnp.asarray(v, jnp.float64) for k, v in values.items()}
    f = objective_jit
    grad_values, grad_F = gradient_jit(name, values, F)
    assert all(np.isfinite(g) for g in grad_values.values()) and np.all(np.isfinite(grad_F))
    if state.startswith("dp_rest"):
        return  # F = I sits on a kink of ||s|| (and, without cohesion, on the yield surface): finiteness only
    for k in names:
        h = 1e-6 * max(abs(float(values[k])), 1.0)
        fd = (
            f(name, dict(values, **{k: values[k] + h}), F) - f(name, dict(values, **{k: values[k] - h}), F)
        ) / (2 * h)
        scale = max(abs(float(fd)), 1e-6 / max(abs(float(values[k])), 1.0))  # parameters with no influence
        assert abs(grad_values[k] - fd) < 1e-5 * scale, k  # O(h²) truncation and O(1e-16/h) round-off
    h = 1e-7
    for i in range(3):
        for j in range(3):
            dF = jnp.zeros((3, 3)).at[i, j].set(h)
            fd = (f(name, values, F + dF) - f(name, values, F - dF)) / (2 * h)
            assert abs(grad_F[i, j] - fd) < 1e-5 * max(abs(float(fd)), 1.0), (i, j)  # idem, O(1) entries


def test_in_plane_drucker_prager_matches_the_3d_law():
    rng = np.random.default_rng(6)
    F = np.eye(3) + 0.02 * rng.standard_normal((64, 3, 3))
    F[:, 2, :] = F[:, :, 2] = 0.0
    F[:, 2, 2] = 1.0
    F = jnp.asarray(F)
    params = make_params(**BASE)
    general, planar = DruckerPrager(), DruckerPrager(in_plane=True)

    def loss(law, F):
        tau, be, eps_p = evaluate(law, params, F)
        return jnp.sum(WEIGHTS[0] * tau) / E + jnp.sum(WEIGHTS[1] * be) + jnp.sum(eps_p), (tau, be, eps_p)

    run = jax.jit(jax.value_and_grad(loss, argnums=1, has_aux=True), static_argnums=0)
    (_, out_3d), grad_3d = run(general, F)
    (_, out_2d), grad_2d = run(planar, F)
    assert np.any(out_3d[2] > 0) and np.any(out_3d[2] == 0)  # elastic and plastic points
    assert np.all(out_2d[0][:, :2, 2] == 0) and np.all(out_3d[0][:, :2, 2] == 0)  # no out-of-plane shear
    for a, b in zip(out_3d, out_2d):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * E)  # the same decomposition to round-off
    np.testing.assert_allclose(grad_2d, grad_3d, rtol=1e-10, atol=1e-10)  # out-of-plane directions included


@pytest.mark.parametrize("name", LAWS)
def test_plane_strain_stress_is_the_in_plane_block_of_the_3d_law(name):
    """``plane_strain_stress`` of a 2×2 F (the elastic laws' closed forms, the default embedding for
    Drucker–Prager) against ``stress`` of embed3(F): τ', history and εᵖ and the gradient in F."""
    rng = np.random.default_rng(7)
    F2 = jnp.asarray(np.eye(2) + 0.1 * rng.standard_normal((64, 2, 2)))
    law, params = LAWS[name], make_params(**BASE)

    def both(F2):
        h0 = law.init_history(F2.shape[0], F2.dtype)
        planar = law.plane_strain_stress(params, F2, F2, h0)
        general = law.stress(params, embed3(F2), embed3(F2), h0)
        return planar, general

    (tau2, hist2, eps2), (tau3, hist3, eps3) = jax.jit(both)(F2)
    np.testing.assert_allclose(tau2, tau3[:, :2, :2], rtol=1e-12, atol=1e-12 * E)  # same algebra, round-off
    np.testing.assert_allclose(eps2, eps3, rtol=1e-12, atol=1e-15)
    for a, b in zip(jax.tree.leaves(hist2), jax.tree.leaves(hist3), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    if name == "drucker_prager":
        assert np.any(eps2 > 0)  # the plastic return was exercised
    W = WEIGHTS[0][:2, :2]
    grads = jax.jit(jax.grad(lambda F2: jnp.sum(W * both(F2)[0][0]) / E))(F2)
    grads_3d = jax.jit(jax.grad(lambda F2: jnp.sum(W * both(F2)[1][0][:, :2, :2]) / E))(F2)
    np.testing.assert_allclose(grads, grads_3d, rtol=1e-10, atol=1e-12)  # the gradient in F2 too


# ---------------------------------------------------------------- random deformations (hypothesis)


def _property_residuals(name, F, Q):
    """(objectivity residual relative to the stress scale, any NaN in stress or gradient)."""
    params = make_params(**BASE)
    tau, _, _ = evaluate(LAWS[name], params, F[None])
    tau_r, _, _ = evaluate(LAWS[name], params, (Q @ F)[None])
    grad = jax.grad(lambda F: jnp.sum(WEIGHTS[0] * evaluate(LAWS[name], params, F[None])[0][0]))(F)
    residual = jnp.max(jnp.abs(tau_r[0] - Q @ tau[0] @ Q.T)) / jnp.maximum(jnp.max(jnp.abs(tau)), E)
    finite = jnp.all(jnp.isfinite(tau)) & jnp.all(jnp.isfinite(tau_r)) & jnp.all(jnp.isfinite(grad))
    return residual, finite


_PROPERTIES = jax.jit(_property_residuals, static_argnums=0)


@st.composite
def deformations(draw):
    """F = (J/det M)^(1/3) M with M = I + A, entries of A in [−0.4, 0.4], det M > 0.2, J in [0.5, 2]."""
    A = np.array(draw(st.lists(st.floats(-0.4, 0.4), min_size=9, max_size=9))).reshape(3, 3)
    M = np.eye(3) + A
    det = np.linalg.det(M)
    J = draw(st.floats(0.5, 2.0))
    if det < 0.2:
        M, det = np.eye(3), 1.0
    return np.cbrt(J / det) * M


@pytest.mark.parametrize("name", LAWS)
@settings(max_examples=25, deadline=None)
@given(F=deformations(), angles=st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3))
def test_random_deformations_are_finite_and_objective(name, F, angles):
    residual, finite = _PROPERTIES(name, jnp.asarray(F), rotation(jnp.asarray(angles)))
    assert bool(finite)
    # Ehlers–Eipper beyond compaction (J < 1 − n0) reaches ~1e9 λ: round-off scales with it
    assert float(residual) < 1e-9


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "module, name, value",
    [
        (neo_hookean, "E", -1.0),
        (neo_hookean, "nu", 0.5),
        (ehlers_eipper, "nu", -1.0),
        (ehlers_eipper, "n0", 1.0),
        (drucker_prager, "cohesion", -1.0),
        (drucker_prager, "phi", 90.0),
        (drucker_prager, "psi", 31.0),
        (drucker_prager, "psi", -1.0),
        (drucker_prager, "hardening", -1e9),
        (drucker_prager, "hardening", np.nan),
    ],
)
def test_validation_names_the_parameter(module, name, value):
    with pytest.raises(ValueError, match=name):
        module.validate(make_params(**dict(BASE, **{name: value})))


def test_validation_accepts_good_parameters_and_softening():
    for law in LAWS.values():
        law.validate(make_params(**BASE))
    bound = float(drucker_prager.hardening_lower_bound(make_params(**BASE)))
    assert bound < 0
    drucker_prager.validate(make_params(**dict(BASE, hardening=0.99 * bound)))
    with pytest.raises(ValueError, match="fit"):
        DruckerPrager(fit="bogus")
