"""Drucker–Prager elastoplasticity at finite strain (Navas et al. 2023 Eqs. 16–21; REFERENCE F.1–F.2).

Multiplicative split with the elastic left Cauchy–Green tensor bᵉ as history: bᵉ_trial = ΔF bᵉ ΔFᵀ
(Eq. 16), ε_trial = ½ ln bᵉ_trial (Eq. 17), p_trial = K tr ε, s_trial = 2G dev ε (Eqs. 18–19), and the
Sanavia form of the yield function with tension-positive p:

    Φ = ||s|| + 3 α_F p − β c,   plastic potential ||s|| + 3 α_Q p,   c = c0 + H εᵖ (linear hardening),

εᵖ the accumulated norm of the plastic (logarithmic) strain increments. Returns are the classical cone
(Eq. 20: linear in Δγ for linear hardening, so its one Newton step from Δγ = 0 is exact) and the apex
(Eq. 21 in the volumetric plastic strain x = 3α_Q(Δγ1 + Δγ2): closed-form root polished by Newton; this
form also holds for ψ = 0, where the apex return moves the stress to the vertex with the plastic
dilation that requires).

A return only rescales the deviatoric and shifts the volumetric part of the trial stress, so

    τ = p I + r s_trial,   bᵉ_new = exp(2 ε_new) = exp(⅔((1 − r) ε_vol − Δε_vol^p)) (bᵉ_trial)^r,

with the scalars p and r ∈ [0, 1] chosen by `jnp.where` among the elastic, cone and apex results. One
Jacobi eigendecomposition of bᵉ_trial serves both tensor functions ln and (·)^r, whose derivatives are
eigenvector-free (`_common.log_from_spectrum`, `power_from_spectrum`); every branch is guarded so that
`jax.grad` is finite everywhere, including F = I and repeated principal stretches.

Hardening H may be any real above the bound `validate` states (below it the local return has no
solution); with H < 0 the cohesion c0 + H εᵖ is not floored and may become negative, as the linear law says.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._common import (
    Material,
    Scalars,
    Tensors,
    check_elastic,
    check_range,
    identity_like,
    lame_constants,
    log_from_spectrum,
    matmul,
    power_from_spectrum,
    safe_norm,
    spectral_decomposition,
)

FITS = ("plane_strain", "outer", "inner")
APEX_NEWTON_STEPS = 2  # polish of the closed-form apex root; residual tested ≤ 1e-12


def cone_coefficients(phi_deg, psi_deg, fit: str = "plane_strain"):
    """(α_F, α_Q, β) of the cone matched to Mohr–Coulomb with friction φ and dilatancy ψ [degrees].

    ``fit``: "plane_strain" (collapse load in plane strain), "outer" (compression meridian) or "inner"
    (extension meridian); formulas in REFERENCE F.2. α_Q is α_F's formula with ψ in place of φ."""
    if fit not in FITS:
        raise ValueError(f"cone fit {fit!r} is not one of {FITS}")

    def alpha_and_beta(angle_deg):
        angle, k = jnp.deg2rad(angle_deg), math.sqrt(2.0 / 3.0)
        if fit == "plane_strain":
            tan = jnp.tan(angle)
            root = jnp.sqrt(3.0 + 4.0 * tan**2)
            return k * tan / root, k * 3.0 / root
        sin, cos = jnp.sin(angle), jnp.cos(angle)
        denominator = 3.0 - sin if fit == "outer" else 3.0 + sin
        return k * 2.0 * sin / denominator, k * 6.0 * cos / denominator

    alpha_F, beta = alpha_and_beta(phi_deg)
    alpha_Q, _ = alpha_and_beta(psi_deg)
    return alpha_F, alpha_Q, beta


def _safe_sqrt(x: Scalars) -> Scalars:
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def _safe_divide(a, b):
    """a/b, and 0 where b = 0 (only ever selected away: keeps unused branches finite)."""
    nonzero = b != 0
    return jnp.where(nonzero, a / jnp.where(nonzero, b, 1.0), 0.0)


def _apex_return(dgamma1, p_trial, K, alpha_F, beta, c, H):
    """Volumetric plastic strain x of the apex return and the equivalent plastic strain increment.

    Eq. 21 times 3α_F/β reads g(x) = k √(Δγ1² + x²/3) − (A − B x) = 0 with A = 3 α_F p_trial − β c,
    B = 3 α_F K, k = β H. Squaring gives a quadratic whose admissible root, free of cancellation for
    H ≥ 0, is x = (A² − k² Δγ1²)/(A B + k √(A²/3 + (B² − k²/3) Δγ1²)); `APEX_NEWTON_STEPS` Newton steps
    on g remove the round-off left where that denominator cancels (H < 0). Without friction (α_F = 0)
    the cone has no apex and x = 0."""
    friction = alpha_F > 0
    aF = jnp.where(friction, alpha_F, 1.0)
    A, B, k = 3.0 * aF * p_trial - beta * c, 3.0 * aF * K, beta * H
    root = _safe_sqrt(A**2 / 3.0 + (B**2 - k**2 / 3.0) * dgamma1**2)
    x = _safe_divide(A**2 - k**2 * dgamma1**2, A * B + k * root)
    for _ in range(APEX_NEWTON_STEPS):
        h = _safe_sqrt(dgamma1**2 + x**2 / 3.0)
        x = x - _safe_divide(k * h - A + B * x, k * _safe_divide(x, 3.0 * h) + B)
    x = jnp.where(friction, x, 0.0)
    return x, _safe_sqrt(dgamma1**2 + x**2 / 3.0)


def return_map(be_trial: Tensors, eps_p: Scalars, G, K, alpha_F, alpha_Q, beta, c0, H, *, in_plane=False):
    """Return mapping from the trial elastic left Cauchy–Green tensor.

    Arguments: ``be_trial`` (..., 3, 3), ``eps_p`` equivalent plastic strain before the step (...), moduli
    G, K [Pa], cone coefficients (`cone_coefficients`), initial cohesion c0 [Pa], hardening modulus H [Pa];
    ``in_plane`` (static): bᵉ_trial has no out-of-plane shear (see `DruckerPrager`).
    Returns (τ Kirchhoff stress [Pa], bᵉ after the step, εᵖ after the step)."""
    spectrum = spectral_decomposition(be_trial, in_plane)
    eps = 0.5 * log_from_spectrum(be_trial, *spectrum)  # Eq. 17
    eps_vol = jnp.trace(eps, axis1=-2, axis2=-1)
    eye = identity_like(eps_vol)
    e = eps - (eps_vol / 3.0)[..., None, None] * eye
    s_norm = 2.0 * G * safe_norm(e)  # ||s_trial||, Eq. 19
    p_trial = K * eps_vol  # Eq. 18
    c = c0 + H * eps_p
    yield_trial = s_norm + 3.0 * alpha_F * p_trial - beta * c
    plastic = yield_trial > 0

    root = jnp.sqrt(1.0 + 3.0 * alpha_Q**2)  # ||n + α_Q I||
    # Eq. 20 = 0: one Newton step from Δγ = 0, exact for linear hardening
    dgamma = yield_trial / (2.0 * G + 9.0 * K * alpha_F * alpha_Q + beta * H * root)
    cone = s_norm - 2.0 * G * dgamma >= 0
    x_apex, deps_apex = _apex_return(s_norm / (2.0 * G), p_trial, K, alpha_F, beta, c, H)

    def pick(elastic_value, cone_value, apex_value):
        return jnp.where(plastic, jnp.where(cone, cone_value, apex_value), elastic_value)

    r = pick(1.0, 1.0 - 2.0 * G * dgamma / jnp.where(s_norm > 0, s_norm, 1.0), 0.0)
    dvol = pick(0.0, 3.0 * alpha_Q * dgamma, x_apex)  # volumetric plastic strain increment
    deps = pick(0.0, root * dgamma, deps_apex)  # equivalent plastic strain increment
    p = p_trial - K * dvol
    tau = p[..., None, None] * eye + (2.0 * G * r)[..., None, None] * e
    scale = jnp.exp(2.0 / 3.0 * ((1.0 - r) * eps_vol - dvol))
    be_plastic = scale[..., None, None] * power_from_spectrum(be_trial, r, *spectrum)
    be = jnp.where(plastic[..., None, None], be_plastic, be_trial)
    return tau, be, eps_p + deps


def hardening_lower_bound(params, fit: str = "plane_strain"):
    """The H [Pa] at or below which the local return has no solution (cone or apex Newton slope ≤ 0)."""
    G, _, K = lame_constants(params.E, params.nu)
    alpha_F, alpha_Q, beta = cone_coefficients(params.phi, params.psi, fit)
    cone = -(2.0 * G + 9.0 * K * alpha_F * alpha_Q) / (beta * jnp.sqrt(1.0 + 3.0 * alpha_Q**2))
    apex = jnp.where(alpha_F > 0, -3.0 * math.sqrt(3.0) * alpha_F * K / beta, 0.0)
    return jnp.maximum(cone, apex)


def validate(params, fit: str = "plane_strain") -> None:
    """E > 0, −1 < ν < 0.5, c ≥ 0, 0 ≤ ψ ≤ φ < 90°, H real above `hardening_lower_bound`."""
    check_elastic(params)
    check_range(params, "cohesion", 0.0, math.inf, low_closed=True)
    check_range(params, "phi", 0.0, 90.0, low_closed=True)
    check_range(params, "psi", 0.0, 90.0, low_closed=True)
    check_range(params, "hardening", -math.inf, math.inf)
    if np.any(np.asarray(params.psi) > np.asarray(params.phi)):
        raise ValueError(f"parameter 'psi' = {params.psi} is outside its valid range [0, phi = {params.phi}]")
    bound = np.asarray(hardening_lower_bound(params, fit))
    if np.any(np.asarray(params.hardening) <= bound):
        raise ValueError(
            f"parameter 'hardening' = {params.hardening} Pa is outside its valid range ({np.max(bound):g}, inf): "
            "softening that strong leaves the return mapping without a solution"
        )


class DruckerPragerHistory(eqx.Module):
    """Per-point history: elastic left Cauchy–Green tensor bᵉ and equivalent plastic strain εᵖ."""

    be: Float[Array, "points 3 3"]
    eps_p: Float[Array, " points"]


class DruckerPrager(Material):
    """Finite-strain Drucker–Prager with linear hardening.

    ``fit``: the Mohr–Coulomb match of the cone (`cone_coefficients`). ``in_plane``: promise that F and ΔF
    never shear out of the x–y plane (F13 = F23 = F31 = F32 = 0, as in the 2-D solver's embedding), so
    bᵉ is block-diagonal and one Jacobi rotation diagonalizes it exactly: about 10× cheaper spectral work.
    With that promise broken the out-of-plane shear of bᵉ is ignored."""

    fit: str = eqx.field(default="plane_strain", static=True)
    in_plane: bool = eqx.field(default=False, static=True)

    def __check_init__(self):
        if self.fit not in FITS:
            raise ValueError(f"DruckerPrager(fit={self.fit!r}): fit must be one of {FITS}")

    def init_history(self, n_points: int, dtype) -> DruckerPragerHistory:
        be = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (n_points, 3, 3))
        return DruckerPragerHistory(be=be, eps_p=jnp.zeros((n_points,), dtype))

    def stress(self, params, F: Tensors, dF: Tensors, history: DruckerPragerHistory):
        G, _, K = lame_constants(params.E, params.nu)
        alpha_F, alpha_Q, beta = cone_coefficients(params.phi, params.psi, self.fit)
        be_trial = matmul(matmul(dF, history.be), jnp.swapaxes(dF, -1, -2))  # Eq. 16
        material = (G, K, alpha_F, alpha_Q, beta, params.cohesion, params.hardening)
        tau, be, eps_p = return_map(be_trial, history.eps_p, *material, in_plane=self.in_plane)
        return tau, DruckerPragerHistory(be=be, eps_p=eps_p), eps_p

    def validate(self, params) -> None:
        validate(params, self.fit)
